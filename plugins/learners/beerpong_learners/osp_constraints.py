"""OSP's constraints: the game's conditions besides "come down at the cup", each a GP of one model target.

The paper's reward rates a throw by where its second bounce lands, but the
game also asks that the ball bounce once on the table in front of the cup and
come down before the episode ends.  Each condition is a :class:`Constraint`:
a GP on one of the targets of :mod:`.osp_targets`, and the interval that
target must lie in.  The planner multiplies the objective by the
probability that the prediction (latent variance plus the model's noise)
lies in it, ``log J + sum log P`` in SLSQP, with the analytic gradient
(:mod:`.osp_interval`).

* :class:`FirstBounce` (``first_bounce_margin`` > 0): ``P(first_bounce_min <
  y1 < t - first_bounce_margin)`` for the first contact's y: on the table
  (beyond its near edge; ``first_bounce_min = 0`` drops that side) and at
  least the margin in front of the cup.  A throw straight into the cup, which
  the paper's reward rates about 1, scores 0 in the game.
* :class:`Deadline` (``deadline`` > 0): ``P(t2 < deadline)`` for the time the
  flight after the first bounce comes back down to the table's plane: a ball
  that has not come down into the cup when the episode ends scores nothing.
* :class:`ReleaseBranch` (``release_window`` > 0): ``P(|release - r0| <
  release_window)`` for the release time, where ``r0`` is the release of the
  throw an SQP start begins from.  Where the holder's deceleration only just
  reaches the release threshold, a tiny change of the parameters moves the
  release to a later moment and the landing point by a metre; one GP smooths
  over such a jump, and a plan next to it lands on either side.  The factor
  keeps each plan inside its start's release branch.  It has no value without
  a start (:class:`Aim`), so it does not rank the starts.

A constraint owns its targets of the learner's points (``y_``, NaN where a
point is not one of its data points) and its GP; the learner tells it the
points' targets (:meth:`Constraint.record`), fits it with the round's
:class:`~.osp_gp_fits.GPFits`, and asks for ``log_prob(theta, aim)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Protocol, cast, runtime_checkable

import numpy as np

from beerpong_core.rollout import Rollout

from .gp import GaussianProcess
from .osp_gp_fits import GPFits
from .osp_interval import interval_log_prob, log_interval
from .osp_targets import first_contact, release_time, second_bounce_time

__all__ = ["Aim", "Constraint", "FirstBounce", "Deadline", "ReleaseBranch", "log_factor", "log_prob_many",
           "T2_NOISE_STD", "RELEASE_NOISE_STD"]

#: Noise std (s) of the second-bounce-time model: the simulator is exact, this only regularises.
T2_NOISE_STD = 0.01
#: Noise std (s) of the release-time model: the release is decided on the 1 ms control grid.
RELEASE_NOISE_STD = 0.002

LogFactor = Callable[[np.ndarray], tuple[float, np.ndarray]]


@dataclass(frozen=True)
class Aim:
    """What a plan aims at: the cup's distance ``cup`` (m, the target), and the release time (s) of the throw
    its SQP start begins from (``start_release``; NaN: no start, as when the starts are ranked)."""

    cup: float
    start_release: float = math.nan


@runtime_checkable
class Constraint(Protocol):
    """A condition on the throw, modelled from the learner's points (see the module docstring)."""

    name: ClassVar[str]
    y_: np.ndarray  # (n,) its target at each of the learner's points, NaN: not a data point

    def target(self, rollout: Rollout) -> float:
        """What ``rollout`` teaches this constraint's model (NaN: not a data point)."""
        ...

    def unobserved(self, model_values: np.ndarray) -> np.ndarray:
        """Its targets (m,) of points without a rollout (a discarded plan, a format-1 model file's points),
        given their forward-model values (m,)."""
        ...

    def record(self, values: np.ndarray) -> None:
        """Append the targets (m,) of the learner's new points."""
        ...

    def fit(self, X: np.ndarray, fits: GPFits) -> None:
        """Fit its model on the learner's points ``X`` (n, n_params) where its target is defined."""
        ...

    def applies(self, aim: Aim) -> bool:
        """Whether it constrains a plan for ``aim`` (fitted, and meaningful there)."""
        ...

    def log_prob(self, theta: np.ndarray, aim: Aim) -> tuple[float, np.ndarray]:
        """``log P(met)`` at ``theta`` (n_params,) and its gradient (n_params,)."""
        ...

    def log_prob_many(self, X: np.ndarray, aim: Aim) -> np.ndarray:
        """``log P(met)`` at each row of ``X`` (m, n_params): (m,)."""
        ...

    def met(self, aim: Aim) -> np.ndarray | None:
        """Which of the learner's points met it, by their observed target (n,) bool; None: it says nothing."""
        ...


@dataclass(eq=False)
class _IntervalConstraint:
    """A GP on one target and an interval for it: the shared part of the constraints below."""

    name: ClassVar[str] = "interval"
    #: Its model's noise std (the target's units); None: the learner's noise schedule (``GPFits.noise_var``).
    noise_std: ClassVar[float | None] = None
    y_: np.ndarray = field(default_factory=lambda: np.empty(0), init=False)  # (n,)
    gp_: GaussianProcess | None = field(default=None, init=False)
    noise_var_: float = field(default=0.0, init=False)  # the noise (variance) its last fit used

    def target(self, rollout: Rollout) -> float:
        raise NotImplementedError

    def interval(self, aim: Aim) -> tuple[float | None, float | None]:
        """``(low, high)`` the target must lie in for ``aim`` (None: open)."""
        raise NotImplementedError

    def unobserved(self, model_values: np.ndarray) -> np.ndarray:
        return np.full(len(model_values), np.nan)

    def record(self, values: np.ndarray) -> None:
        self.y_ = np.concatenate([self.y_, np.atleast_1d(values)])

    def fit(self, X: np.ndarray, fits: GPFits) -> None:
        mask = np.isfinite(self.y_)
        if not mask.any():
            return
        noise_var = fits.noise_var if self.noise_std is None else self.noise_std**2
        self.gp_ = fits.fit(self.gp_, X[mask], self.y_[mask], noise_var, fits.refit, first=self.gp_ is None)
        self.noise_var_ = noise_var

    def applies(self, aim: Aim) -> bool:
        return self.gp_ is not None

    def log_prob(self, theta: np.ndarray, aim: Aim) -> tuple[float, np.ndarray]:
        low, high = self.interval(aim)
        return interval_log_prob(self.gp_, theta, self.noise_var_, low, high)

    def log_prob_many(self, X: np.ndarray, aim: Aim) -> np.ndarray:
        low, high = self.interval(aim)
        assert self.gp_ is not None  # asked only when it applies: fitted
        m, v = self.gp_.predict(X)
        return log_interval(m, np.sqrt(v + self.noise_var_), low, high)

    def met(self, aim: Aim) -> np.ndarray | None:
        return None


@dataclass(eq=False)
class FirstBounce(_IntervalConstraint):
    """``P(low < y1 < t - margin)`` for the first contact's y (m); ``low = 0`` leaves the lower side open."""

    margin: float = 0.3  # m in front of the cup
    low: float = 0.0  # m: the table's near edge (0: no lower side)
    name: ClassVar[str] = "first_bounce"

    def target(self, rollout: Rollout) -> float:
        return first_contact(rollout)

    def unobserved(self, model_values: np.ndarray) -> np.ndarray:
        # a discarded plan is recorded, as in the paper, at 0 (its forward-model value); a format-1 model file's
        # points (no bounces stored) start from their forward-model values
        return np.atleast_1d(np.asarray(model_values, dtype=float))

    def interval(self, aim: Aim) -> tuple[float | None, float | None]:
        return (self.low if self.low > 0 else None), aim.cup - self.margin

    def met(self, aim: Aim) -> np.ndarray:
        return self.y_ < aim.cup - self.margin


@dataclass(eq=False)
class Deadline(_IntervalConstraint):
    """``P(t2 < deadline)`` for the time (s) the flight after the first bounce comes back down to the table."""

    deadline: float = 2.0  # s
    name: ClassVar[str] = "deadline"
    noise_std: ClassVar[float | None] = T2_NOISE_STD

    def target(self, rollout: Rollout) -> float:
        return second_bounce_time(rollout)

    def interval(self, aim: Aim) -> tuple[float | None, float | None]:
        return None, self.deadline

    def met(self, aim: Aim) -> np.ndarray:
        return self.y_ <= self.deadline  # NaN (undefined) compares False


@dataclass(eq=False)
class ReleaseBranch(_IntervalConstraint):
    """``P(|release - aim.start_release| < window)`` for the release time (s): a plan stays in its start's branch."""

    window: float = 0.02  # s
    name: ClassVar[str] = "release_branch"
    noise_std: ClassVar[float | None] = RELEASE_NOISE_STD

    def target(self, rollout: Rollout) -> float:
        return release_time(rollout)

    def applies(self, aim: Aim) -> bool:
        return self.gp_ is not None and math.isfinite(aim.start_release)

    def interval(self, aim: Aim) -> tuple[float | None, float | None]:
        return aim.start_release - self.window, aim.start_release + self.window


def log_factor(constraints: Sequence[Constraint], aim: Aim) -> LogFactor | None:
    """``theta -> (sum of log P, its gradient)`` over the constraints that apply at ``aim`` (None: none do).

    The planner's ``log_factor`` (:func:`~.osp_objective.plan`).  One constraint
    is its own ``log_prob``; several are summed in their order, from 0.
    """
    active = [c for c in constraints if c.applies(aim)]
    if not active:
        return None
    if len(active) == 1:
        only = active[0]
        return lambda theta: only.log_prob(theta, aim)

    def combined(theta: np.ndarray) -> tuple[float, np.ndarray]:
        parts = [c.log_prob(theta, aim) for c in active]
        # (sum starts from the int 0, which numpy's and the builtins' stubs do not see away)
        return cast(float, sum(p[0] for p in parts)), cast(np.ndarray, sum(p[1] for p in parts))

    return combined


def log_prob_many(constraints: Sequence[Constraint], X: np.ndarray, aim: Aim, into: np.ndarray) -> np.ndarray:
    """``into`` (m,) plus each applying constraint's ``log_prob_many`` at ``X`` (m, n_params), added in order."""
    for c in constraints:
        if c.applies(aim):
            into += c.log_prob_many(X, aim)
    return into
