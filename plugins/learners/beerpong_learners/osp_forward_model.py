"""OSP's forward model: ``theta -> N(mu, var)`` of where the ball comes down (:class:`~.osp_targets.ForwardTarget`).

:class:`ForwardModel` is what :class:`~.osp.OneStepPilco` needs of one: fit it
on the learner's points (:class:`Points`) each round, predict many points
(to rank where SQP starts), and give the model a plan from one of the points
uses (``predict_with_grad`` and ``X_``: :class:`.osp_objective.Predictor`),
and take what the rollouts behind new points teach beyond their targets
(``observe``: nothing, for the GP).  A physics-informed model
(:mod:`.osp_physics_model`) is a second implementation of the same interface.

:class:`GPForwardModel` is the paper's, with release branches: one GP on the
forward model's points (the paper's 2.4), and, with ``branch_window`` > 0,
for each SQP start a GP fitted only on the points released within
``branch_window`` of its start throw (once there are ``branch_min_points``
of them).  The one global GP must fit every release jump (see
:class:`~.osp_constraints.ReleaseBranch`), which gives it length-scales of
hundredths of a radian where such jumps are; inside one branch there is no
jump, and the same data give length-scales of tenths.  A branch model is
fitted from the GP's defaults when first needed and at every refit of the
global one (from its previous values), without restarts; between refits only
its data change.  None is used (the global one instead) while some of the
forward model's points have no known release time (those of a format-1
model file, or, with ``d2_data="all"``, throws never released and discarded
plans): their branch is unknown, and a branch model would drop them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, cast, runtime_checkable

import numpy as np

from beerpong_core.rollout import Rollout

from .gp import GaussianProcess
from .osp_gp_fits import GPFits
from .osp_objective import Predictor

__all__ = ["Points", "ForwardModel", "GPForwardModel", "BRANCH_MIN_POINTS", "Predictor"]

#: A release branch gets its own forward model once it holds this many of the forward model's points.
BRANCH_MIN_POINTS = 10


@dataclass(frozen=True)
class Points:
    """The learner's points, as a forward model is fitted on them."""

    X: np.ndarray  # (n, n_params) parameters
    y: np.ndarray  # (n,) forward-model targets
    in_model: np.ndarray  # (n,) bool: data points of the forward model
    release: np.ndarray  # (n,) release times (s), NaN where unknown


@runtime_checkable
class ForwardModel(Protocol):
    """What :class:`~.osp.OneStepPilco` needs of its forward model (see the module docstring)."""

    @property
    def fitted(self) -> bool:
        """Whether it has been fitted (the first fit is the learner's first refit)."""
        ...

    def fit(self, points: Points, fits: GPFits) -> bool:
        """Fit on ``points`` (``fits.refit``: re-optimise hyperparameters); returns whether they were optimised."""
        ...

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean (m,) and latent variance (m,) at the rows of ``X`` (m, n_params)."""
        ...

    def for_start(self, row: int) -> Predictor:
        """The model a plan that starts from point ``row`` of the last fit's points uses."""
        ...

    def observe(self, rollouts: Sequence[Rollout]) -> None:
        """Take what the rollouts behind the learner's new points teach beyond their targets (:class:`Points`
        holds only those): a physics-informed model reads their release and bounces.  Called before the points
        are added, in their order; a model that needs no more than :class:`Points` does nothing."""
        ...


@dataclass(eq=False)
class GPForwardModel:
    """The GP forward model, with a GP per release branch (see the module docstring)."""

    branch_window: float = 0.0  # s: release_window with branch models on, 0 without
    branch_min_points: int = BRANCH_MIN_POINTS
    gp_: GaussianProcess | None = None  # the global GP
    #: A GP to start the first fit from (a format-1 model file's: its hyperparameters), or None.
    loaded_gp_: GaussianProcess | None = None
    branch_gps_: dict[int, GaussianProcess] = field(default_factory=dict)  # by the row of their start throw
    refitted_: bool = False  # the last fit optimised the global GP's hyperparameters
    _points: Points | None = field(default=None, init=False, repr=False)  # the last fit's, for the branch models
    _fits: GPFits | None = field(default=None, init=False, repr=False)

    @property
    def fitted(self) -> bool:
        return self.gp_ is not None

    @property
    def X_(self) -> np.ndarray:
        return self._gp.X_

    @property
    def _gp(self) -> GaussianProcess:
        """The global GP (fitted: the learner plans only after the first fit)."""
        if self.gp_ is None:
            raise RuntimeError("GPForwardModel used before its first fit")
        return self.gp_

    def fit(self, points: Points, fits: GPFits) -> bool:
        first = self.gp_ is None
        X, y = points.X[points.in_model], points.y[points.in_model]  # (m, n_params), (m,)
        self.gp_ = fits.fit(self.gp_ or self.loaded_gp_, X, y, fits.noise_var, fits.refit, first)
        self.refitted_ = first or (fits.refit and len(y) >= 3)
        self._points, self._fits = points, fits
        return self.refitted_

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return cast(tuple[np.ndarray, np.ndarray], self._gp.predict(X))

    def predict_with_grad(self, theta: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        return self._gp.predict_with_grad(theta)

    def for_start(self, row: int) -> GaussianProcess:
        return self.branch_gp(row) or self._gp

    def observe(self, rollouts: Sequence[Rollout]) -> None:
        """Nothing: the GP learns the points' targets only."""

    def branch_gp(self, row: int) -> GaussianProcess | None:
        """The GP of the release branch of point ``row``, or None (then the global one: module docstring)."""
        points, fits = self._points, self._fits
        if points is None or fits is None:
            raise RuntimeError("GPForwardModel used before its first fit")
        release_time = float(points.release[row])
        if self.branch_window <= 0 or not math.isfinite(release_time):
            return None
        if np.isnan(points.release[points.in_model]).any():
            return None
        mask = points.in_model & (np.abs(points.release - release_time) <= self.branch_window)  # NaN: False
        if mask.sum() < self.branch_min_points:
            return None
        # first=False: no restarts, even for a new model (a new one is still optimised, as refit=True)
        gp = fits.fit(self.branch_gps_.get(row), points.X[mask], points.y[mask], fits.noise_var,
                      refit=self.refitted_ or row not in self.branch_gps_, first=False)
        self.branch_gps_[row] = gp
        return gp
