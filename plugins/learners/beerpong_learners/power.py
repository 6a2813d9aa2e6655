"""PoWER: Policy learning by Weighting Exploration with the Returns (sections 2.3 and 3.1.2).

Each iteration samples ``n_samples`` (10) parameter vectors
``theta + eps_j``, ``eps_j ~ N(0, s^2 I)`` with the exploration
``s = std_scale (1 - R)`` (``R``: the mean reward of the last iteration), with a
floor ``min_std`` = 0.01 rad, and updates

    theta <- theta + sum_j eps_j r_j / sum_j r_j

over this iteration's samples and the reused best rollouts, with ``eps_j`` of
a reused rollout taken relative to the current ``theta``.

**The exploration scale.**  The paper's ``std_scale`` is 1/40.  In this
project's scene (docs/scene.md) the reward-weighted mean then moves d2 by
about a millimetre per rollout: the rewards of one batch differ little, the
update is nearly the plain mean of the samples, and ``(1 - R) / 40`` shrinks
as the reward rises.  Measured on seeds 0-9 x cups 2.2 / 2.8 / 3.4 m
(``benchmarks/results/power_fd_static.json``, ``power_std0.1_static.json``;
docs/performance.md): with 1/40 the policy succeeds in 17 of 30 runs within
800 rollouts, with ``std_scale = 0.1`` (the default, chosen on seeds 0-3) in
27 of 30, the median over all runs after 105 rollouts.  ``--set
std_scale=0.025`` gives the paper's rule.

**The exploration floor.**  The paper's reward rates a second bounce on the
cup's outside wall at ~0.93, a ball in the cup at ~0.95-0.99: once the
policy hits the wall, ``(1 - R) / 40`` is 0.002 rad and PoWER never leaves.
Measured (cup 2.8 m, seed 1): with a floor of 0.002 it sat at reward 0.925
for 380 rollouts; with 0.01 it succeeded at rollout 54.

**The reuse rule.**  The paper reuses the best 5 % of past rollouts and
reports that rollouts whose second bounce hit the cup's *outside* (high
reward, no success) then stayed among the best and locked the algorithm;
"a more elaborate reuse-rule incorporating the current reward" fixed it.
Ours: a past rollout is reused only while its reward exceeds the current
policy's reward ``R``, and it is weighted by the excess ``r_j - R`` instead of
``r_j``.  A reused rollout therefore pulls ever less as the policy catches
up with it and stops pulling once the policy is as good, so an
outside-the-cup local optimum cannot hold the mean in place.  Only rollouts
at the current cup position are reused (a reward earned for another cup says
nothing about this one).  ``reuse_fraction`` (0.05) and ``min_reuse`` (1) set
how many.

**Variants** (off by default: the default is ``reuse_rule="excess"``,
``reward_power=1``, the rule above):

* ``reuse_rule="plain"``: the paper's section 3.1.2 read literally: this
  iteration's samples plus the best 5 % of past rollouts at this cup, ranked
  by reward, every one weighted by its reward ``r`` (no comparison with the
  current reward: the rule the paper's section 3.3 says rim hits locked).
* ``reuse_rule="best"``: the importance sampler of Kober & Peters' PoWER
  (the paper's [4]): the update is over the best
  ``max(min_reuse, ceil(reuse_fraction * n))`` of all ``n`` rollouts at this
  cup *including* this iteration's, ranked by reward, weighted by ``r``; the
  rest of this iteration's samples are not used.
* ``reward_power = k``: every weight is ``r**k`` instead of ``r`` (with the
  excess rule ``r**k - R**k``), i.e. PoWER weights with ``exp(-10 k delta)``
  instead of the paper's ``exp(-10 delta)``: a sharper return, so that a ball
  in the cup (reward ~0.96) outweighs one on the rim (~0.93).  ``k = 1`` is
  the paper's reward.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from beerpong_core.learner import BaseLearner
from beerpong_core.rollout import Rollout

__all__ = ["PowerLearner", "power_update"]

#: ``reuse_rule``'s values (see the module docstring): the default rule, the paper's literal one, Kober's sampler.
_REUSE_RULES = ("excess", "plain", "best")


def power_update(theta: np.ndarray, samples: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``theta + sum_j (samples_j - theta) w_j / sum_j w_j``; unchanged if all weights are 0.

    ``samples`` (n, d), ``weights`` (n,) >= 0.
    """
    total = float(np.sum(weights))
    if not total > 0.0:
        return theta.copy()
    return theta + (weights @ (samples - theta)) / total


@dataclass(eq=False, repr=False)
class PowerLearner(BaseLearner):
    name: ClassVar[str] = "power"

    n_samples: int = 10
    std_scale: float = 0.1
    min_std: float = 0.01
    reuse_fraction: float = 0.05
    min_reuse: int = 1
    reuse_rule: str = "excess"
    reward_power: float = 1.0

    def __post_init__(self) -> None:
        self._check_positive(n_samples=self.n_samples, std_scale=self.std_scale, min_std=self.min_std)
        if not 0.0 <= self.reuse_fraction <= 1.0 or self.min_reuse < 0:
            from beerpong_core.errors import ConfigError

            raise ConfigError(f"power: reuse_fraction must be in [0, 1] and min_reuse >= 0, got "
                              f"{self.reuse_fraction!r}, {self.min_reuse!r}",
                              "use --set reuse_fraction=0.05 --set min_reuse=1")
        self._check_positive(reward_power=self.reward_power)
        if self.reuse_rule not in _REUSE_RULES:
            from beerpong_core.errors import ConfigError

            raise ConfigError(f"power: reuse_rule must be one of {', '.join(_REUSE_RULES)}, got {self.reuse_rule!r}",
                              "use --set reuse_rule=excess (the default), plain or best")

    @property
    def batch_size(self) -> int:
        return int(self.n_samples)

    def _setup(self) -> None:
        self.current_reward_ = 0.0

    def exploration_std(self) -> float:
        """``std_scale * (1 - R)`` (the paper: ``(1 - R) / 40``; ours ``(1 - R) / 10``), at least ``min_std``."""
        r = min(max(self.current_reward_, 0.0), 1.0)
        return max(self.std_scale * (1.0 - r), self.min_std)

    def _propose(self, cup_position: np.ndarray) -> np.ndarray:
        eps = self.exploration_std() * self.rng_.standard_normal((int(self.n_samples), self.n_params_))
        return self.clip(self.theta_ + eps)

    def _weight(self, rewards: np.ndarray) -> np.ndarray:
        """The weight of rewards ``r`` (n,): ``r ** reward_power`` (``r`` itself at the default 1), r < 0 as 0."""
        r = np.maximum(np.asarray(rewards, dtype=float), 0.0)
        return r if self.reward_power == 1.0 else r ** float(self.reward_power)

    def _n_reused(self, n_past: int) -> int:
        return max(int(self.min_reuse), int(np.ceil(self.reuse_fraction * n_past))) if n_past else 0

    def reused(self, cup_position: np.ndarray, exclude: list[Rollout]) -> list[Rollout]:
        """The best past rollouts at this cup (ranked by reward); with ``reuse_rule="excess"`` only those that beat
        the current reward (the reuse rule)."""
        ids = {id(r) for r in exclude}
        past = [r for r in self.history_ if id(r) not in ids and np.allclose(r.cup_position, cup_position)]
        best = sorted(past, key=lambda r: r.reward, reverse=True)[:self._n_reused(len(past))]
        if self.reuse_rule == "plain":
            return best
        return [r for r in best if r.reward > self.current_reward_]

    def _update(self, rollouts: list[Rollout]) -> None:
        if not rollouts:
            return
        cup = rollouts[-1].cup_position
        current = [r for r in rollouts if np.allclose(r.cup_position, cup)]
        if self.reuse_rule == "best":
            seen = [r for r in self.history_ if np.allclose(r.cup_position, cup)]  # this batch included
            chosen = sorted(seen, key=lambda r: r.reward, reverse=True)[:self._n_reused(len(seen))]
            samples = np.array([r.parameters for r in chosen])
            weights = self._weight(np.array([r.reward for r in chosen]))
            ids = {id(r) for r in current}
            reuse = [r for r in chosen if id(r) not in ids]
        else:
            samples = np.array([r.parameters for r in current])  # (n, n_params)
            weights = self._weight(np.array([r.reward for r in current]))  # (n,)
            reuse = self.reused(cup, rollouts)
            if reuse:
                samples = np.vstack([samples, [r.parameters for r in reuse]])
                past = self._weight(np.array([r.reward for r in reuse]))
                if self.reuse_rule == "excess":
                    past = past - self._weight(np.array([self.current_reward_]))[0]
                weights = np.concatenate([weights, past])
        self.theta_ = self.clip(power_update(self.theta_, samples, np.maximum(weights, 0.0)))
        self.current_reward_ = float(np.mean([r.reward for r in current]))
        self.reused_ = reuse
