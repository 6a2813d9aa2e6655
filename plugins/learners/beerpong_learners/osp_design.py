"""OSP's initial design: the throws of a cold start before it plans.

The first rollout is the initial guess.  A cold start (no warm start, no
model file) then throws perturbations of that first throw, ``N(0,
initial_std^2 I)``, until ``n_initial`` rollouts are told (``n_initial = 1``:
the paper's single start), so the model sees more than one family of throws
before it plans.  Whatever the start, while no throw is a data point of the
forward model (none has come down on the table) the model has nothing to
plan with, and the design goes on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["InitialDesign"]


@dataclass(frozen=True)
class InitialDesign:
    """The rule of the module docstring, for ``n_initial`` rollouts of perturbations of std ``std`` (rad)."""

    n_initial: int = 8
    std: float = 0.3

    def wants(self, n_told: int, warm: bool, model_has_data: bool) -> bool:
        """Whether the next rollout (after ``n_told`` >= 1 told) is a design point rather than a plan.

        ``warm``: the learner started from stored rollouts or a model file.
        """
        return (not warm and 1 <= n_told < self.n_initial) or not model_has_data

    def point(self, base: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A perturbation (n_params,) of ``base`` (n_params,), not yet clipped to the bounds."""
        return base + self.std * rng.standard_normal(base.shape[0])
