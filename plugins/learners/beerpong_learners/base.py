"""Shared machinery of the built-in learners: seeding, bounds, hyperparameters, ask/tell bookkeeping.

A learner subclasses :class:`BaseLearner`, declares its hyperparameters as
keyword arguments of ``__init__`` *and* in the class attribute
``hyperparameters`` (name -> type, what ``bp learn --set`` validates), and
implements :meth:`_propose` and :meth:`_update`.  Learned state lives in
attributes ending in ``_`` and is created by :meth:`setup`.
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from beerpong_core.errors import ConfigError
from beerpong_core.rollout import Rollout

__all__ = ["BaseLearner"]


class BaseLearner:
    name: ClassVar[str] = "base"
    hyperparameters: ClassVar[Mapping[str, type]] = {}

    # ------------------------------------------------------------ sklearn-like
    def get_params(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.hyperparameters}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    def _check_positive(self, **values: float) -> None:
        for k, v in values.items():
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ConfigError(f"{self.name}: hyperparameter {k} must be a positive number, got {v!r}",
                                  f"set {k} to a positive value")

    # --------------------------------------------------------------- life cycle
    def setup(self, n_params: int, bounds: tuple[np.ndarray, np.ndarray], initial: np.ndarray, seed: int) -> None:
        low, high = (np.asarray(b, dtype=float) for b in bounds)
        if low.shape != (n_params,) or high.shape != (n_params,) or np.any(low > high):
            raise ConfigError(f"bad parameter bounds for {n_params} parameters", "give (low, high) arrays with low <= high")
        self.n_params_ = int(n_params)
        self.low_, self.high_ = low, high  # (n_params,) each
        self.rng_ = np.random.default_rng(seed)
        self.theta_ = self.clip(np.asarray(initial, dtype=float))  # (n_params,) current mean / guess
        self.history_: list[Rollout] = []  # every rollout told, in order
        self.prior_: list[Rollout] = []  # warm-start rollouts
        self.n_updates_ = 0
        self.best_rollout_: Rollout | None = None
        self._setup()

    def _setup(self) -> None:
        """Hook for learner-specific state."""

    def warm_start(self, rollouts: Sequence[Rollout]) -> None:
        self.prior_.extend(rollouts)

    def clip(self, theta: np.ndarray) -> np.ndarray:
        return np.clip(theta, self.low_, self.high_)

    def ask(self, cup_position: np.ndarray) -> np.ndarray:
        if not hasattr(self, "theta_"):
            raise RuntimeError(f"{type(self).__name__}.ask() before setup()")
        batch = np.atleast_2d(self._propose(np.asarray(cup_position, dtype=float)))  # (n_batch, n_params)
        return batch.copy()

    def tell(self, rollouts: Sequence[Rollout]) -> None:
        rollouts = list(rollouts)
        self.history_.extend(rollouts)
        for r in rollouts:
            if self.best_rollout_ is None or r.reward > self.best_rollout_.reward:
                self.best_rollout_ = r
        self._update(rollouts)
        self.n_updates_ += 1

    @property
    def best_params_(self) -> np.ndarray:
        return self.theta_ if self.best_rollout_ is None else self.best_rollout_.parameters

    # ---------------------------------------------------------------- subclass
    def _propose(self, cup_position: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _update(self, rollouts: list[Rollout]) -> None:
        raise NotImplementedError
