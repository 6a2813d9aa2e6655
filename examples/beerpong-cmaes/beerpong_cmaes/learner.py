"""CMA-ES as a beerpong learner: pycma's ``CMAEvolutionStrategy`` behind ask/tell.

One ``ask`` is one CMA-ES generation (``batch_size`` = the population size);
the rewards are maximised, so ``cma`` (a minimiser) is told ``-reward``.
The choices:

* **Start.**  The strategy is created at the first ``ask``, with its mean at
  ``theta_`` as it is then: the simulator's initial policy, or, after a warm
  start, the stored throw :class:`~beerpong_core.learner.BaseLearner` picked
  for the cup asked about.
* **Step size.**  Each parameter's initial standard deviation is
  ``sigma_fraction`` (0.15) of its range (``cma``'s ``CMA_stds``); the
  ``bounds`` option keeps every candidate inside the simulator's bounds
  (and :meth:`~beerpong_core.learner.BaseLearner.clip` guards the rest).
* **Seeding.**  ``cma`` draws its normal samples through the ``randn``
  option from the learner's seeded ``rng_``, never from NumPy's global
  generator, so the same seed gives the same proposals, another seed
  others, and two learners in one process do not disturb each other.
* **A prefix told.**  ``tell`` may get only the first rollouts of a
  generation (the run's budget ended inside it, or it was stopped).  They are
  kept, and the next ``ask`` returns the generation's remaining candidates
  only; when the generation is complete, ``cma`` is told all of it.  A
  generation is never told to ``cma`` incomplete (it refuses fewer solutions
  than its parent number) nor padded with made-up rewards.
* **Stopping and restarts.**  ``cma``'s absolute tolerances on the function
  value (``tolfun``, ``tolfunhist``) are off: far from the cup the rewards
  are tiny (``exp(-10 delta)``), they differ by less than 1e-11 without any
  convergence, and CMA-ES ranks them all the same.  When ``cma`` stops for
  another reason (collapsed step size, flat rewards for two generations,
  stagnation), a new strategy starts with the initial step size from the best
  throw so far (from the current mean if no throw scored), and
  ``n_restarts_`` counts it.
* **The cup.**  CMA-ES does not model the cup: it optimises the reward at
  the cup each generation is thrown at.  It suits a static cup; with a
  shifting cup its generations see a changing objective.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from beerpong_core.errors import ConfigError
from beerpong_core.learner import BaseLearner
from beerpong_core.rollout import Rollout

__all__ = ["CmaesLearner", "default_popsize"]


def default_popsize(n_params: int) -> int:
    """``cma``'s default population size in ``n_params`` dimensions: ``4 + floor(3 ln n)``."""
    return int(4 + 3 * math.log(n_params))


class _Normal:
    """``randn(*shape)`` for ``cma``'s ``randn`` option, drawing from one :class:`numpy.random.Generator`."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.standard_normal(shape)


@dataclass(eq=False, repr=False)
class CmaesLearner(BaseLearner):
    """CMA-ES on the policy parameters (see the module docstring)."""

    name: ClassVar[str] = "cmaes"
    capabilities: ClassVar[frozenset[str]] = frozenset({"warm_start"})

    #: initial standard deviation of each parameter, as a fraction of its range
    sigma_fraction: float = 0.15
    #: candidates per generation; 0: cma's default, 4 + floor(3 ln n_params) (12 for 15 parameters)
    popsize: int = 0

    def __post_init__(self) -> None:
        self._check_positive(sigma_fraction=self.sigma_fraction)
        p = self.popsize
        if isinstance(p, bool) or not isinstance(p, (int, np.integer)) or p < 0 or p == 1:
            raise ConfigError(f"cmaes: popsize must be 0 (cma's default) or an integer >= 2, got {self.popsize!r}",
                              "use --set popsize=0, or e.g. --set popsize=12")

    @property
    def batch_size(self) -> int:
        """The population size (with ``popsize`` 0, known once ``setup`` has given the number of parameters)."""
        if self.popsize:
            return int(self.popsize)
        if not hasattr(self, "n_params_"):
            raise AttributeError("cmaes: the default population size depends on the number of parameters; "
                                 "it is known after setup()")
        return default_popsize(self.n_params_)

    # ---------------------------------------------------------------- state
    def _setup(self) -> None:
        if np.any(self.high_ <= self.low_):
            raise ConfigError("cmaes: every parameter needs a range (high > low) to scale its step size",
                              "give parameter bounds with low < high")
        self.es_: Any = None  # the cma.CMAEvolutionStrategy, created at the first ask
        self.generation_: np.ndarray | None = None  # (popsize, n_params): the generation being evaluated
        self.fvalues_: list[float] = []  # -reward of its candidates told so far, in order
        self.n_restarts_ = 0

    def _new_strategy(self, mean: np.ndarray):
        import cma

        options = {
            "CMA_stds": self.high_ - self.low_,
            "bounds": [list(self.low_), list(self.high_)],
            "randn": _Normal(self.rng_),
            "seed": float("nan"),  # cma seeds NumPy's global generator otherwise
            "verbose": -9,
            "verb_log": 0,  # no outcmaes/ files
            "verb_disp": 0,
            "tolfun": 0,  # see the module docstring: tiny rewards are not convergence
            "tolfunhist": 0,
        }
        if self.popsize:
            options["popsize"] = int(self.popsize)
        return cma.CMAEvolutionStrategy(np.asarray(mean, dtype=float), float(self.sigma_fraction), options)

    # -------------------------------------------------------------- ask/tell
    def _propose(self, cup_position: np.ndarray) -> np.ndarray:
        if self.es_ is None:
            self.es_ = self._new_strategy(self.theta_)
        if self.generation_ is None:
            if self.es_.stop():
                self.n_restarts_ += 1
                best = self.best_rollout_
                self.es_ = self._new_strategy(best.parameters if best is not None and best.reward > 0 else self.theta_)
            self.generation_ = np.array(self.es_.ask(), dtype=float)
            self.fvalues_ = []
        return self.clip(self.generation_[len(self.fvalues_):])

    def _update(self, rollouts: list[Rollout]) -> None:
        if self.generation_ is None:
            raise RuntimeError("cmaes: tell() without an ask() (CMA-ES is told the candidates it proposed)")
        remaining = len(self.generation_) - len(self.fvalues_)
        if len(rollouts) > remaining:
            raise ValueError(f"cmaes: told {len(rollouts)} rollouts, but only {remaining} candidates were asked for")
        self.fvalues_.extend(-float(r.reward) for r in rollouts)
        if len(self.fvalues_) == len(self.generation_):
            self.es_.tell(list(self.generation_), self.fvalues_)
            self.theta_ = self.clip(np.asarray(self.es_.result.xfavorite, dtype=float))
            self.generation_ = None
