"""Finite-difference gradient sampling (the paper's sections 2.2 and 3.1.1).

Each update draws ``n_samples`` (20) parameter vectors ``theta_i ~ N(theta,
sigma^2 I)`` with the paper's exploration rule
``sigma = min(30 (1 - r) sigma0, 10 sigma0)``, ``sigma0 = 0.01``, estimates
the gradient by least squares and takes a normalised step of length
``step_size``.

Choices the paper leaves open:

* The least-squares fit has an intercept, ``r_i ~ r0 + G . (theta_i - theta)``,
  so no extra rollout of ``theta`` itself is needed; ``r`` in the sigma rule
  is that intercept (the estimated reward of the current policy), clipped to
  [0, 1].  On a linear reward the estimate is exact.
* ``step_size`` (default 0.05 rad) is fixed; the paper tuned it but did not
  print it.
* A batch whose rewards are all equal (e.g. all 0: no second bounce) has no
  gradient; the mean stays and the next batch explores at the largest sigma.

**Variant** ``step_rule`` (default ``"fixed"``: a step of ``step_size``).
The paper's sentence reads "sigma = min(30 (1 - r(i)) sigma0, 10 sigma0) ...
for 20 parameter samples ~ N(theta, sigma^2) and step-size for the
normalized gradient": ``step_rule="sigma"`` reads it as one sigma for both,
the normalised step's length being that sigma, computed from this batch's
estimate ``r0`` of the current policy's reward (so the step shrinks from
0.1 rad to 0.3 (1 - r) rad as the reward passes 0.67); ``step_size`` is then
unused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from beerpong_core.learner import BaseLearner
from beerpong_core.rollout import Rollout

__all__ = ["FiniteDifferenceLearner", "least_squares_gradient"]


def least_squares_gradient(deltas: np.ndarray, rewards: np.ndarray) -> tuple[np.ndarray, float]:
    """``(G (d,), r0)`` minimising ``sum_i (r_i - r0 - G . delta_i)^2``; ``deltas`` (n, d), ``rewards`` (n,)."""
    design = np.hstack([deltas, np.ones((deltas.shape[0], 1))])  # (n, d + 1)
    coef, *_ = np.linalg.lstsq(design, rewards, rcond=None)
    return coef[:-1], float(coef[-1])


@dataclass(eq=False, repr=False)
class FiniteDifferenceLearner(BaseLearner):
    name: ClassVar[str] = "fd"

    n_samples: int = 20
    sigma0: float = 0.01
    step_size: float = 0.05
    step_rule: str = "fixed"

    def __post_init__(self) -> None:
        self._check_positive(n_samples=self.n_samples, sigma0=self.sigma0, step_size=self.step_size)
        if self.step_rule not in ("fixed", "sigma"):
            from beerpong_core.errors import ConfigError

            raise ConfigError(f"fd: step_rule must be fixed or sigma, got {self.step_rule!r}",
                              "use --set step_rule=fixed (the default) or step_rule=sigma")

    @property
    def batch_size(self) -> int:
        return int(self.n_samples)

    def _setup(self) -> None:
        self.reward_estimate_ = 0.0
        self.gradient_ = np.zeros(self.n_params_)

    def exploration_std(self) -> float:
        r = min(max(self.reward_estimate_, 0.0), 1.0)
        return min(30.0 * (1.0 - r) * self.sigma0, 10.0 * self.sigma0)

    def _propose(self, cup_position: np.ndarray) -> np.ndarray:
        sigma = self.exploration_std()
        noise = self.rng_.standard_normal((int(self.n_samples), self.n_params_))
        return self.clip(self.theta_ + sigma * noise)  # (n_samples, n_params)

    def _update(self, rollouts: list[Rollout]) -> None:
        thetas = np.array([r.parameters for r in rollouts])  # (n, n_params)
        rewards = np.array([r.reward for r in rollouts])  # (n,)
        if thetas.shape[0] < 2 or np.ptp(rewards) == 0.0:
            self.reward_estimate_ = float(rewards.mean()) if rewards.size else 0.0
            return
        grad, r0 = least_squares_gradient(thetas - self.theta_, rewards)
        self.gradient_ = grad
        self.reward_estimate_ = r0
        norm = np.linalg.norm(grad)
        if norm > 0:
            step = self.step_size if self.step_rule == "fixed" else self.exploration_std()
            self.theta_ = self.clip(self.theta_ + step * grad / norm)
