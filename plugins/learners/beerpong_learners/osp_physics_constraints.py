"""The constraints of ``osp-physics``: the game's conditions and the robot's limits, on the nominal model.

Each is a :class:`~.osp_constraints.Constraint` (the protocol OSP's GP
constraints implement), whose prediction is one output of the nominal model
(:class:`~.physics_model.NominalModel`, shared with the forward model through
:meth:`.osp_physics_model.PhysicsForwardModel.evaluate`) with a fixed
Gaussian spread ``sd``, the model's uncertainty in that output.  The planner
multiplies the objective by ``P(low < output < high)``
(:func:`~.osp_interval.interval_log_prob`, with its gradient).  None has a
GP: the nominal model is right to millimetres and milliseconds (measured,
``docs`` and :mod:`.osp_physics`), far inside the margins below.

* :class:`FirstBounceOnTable`: ``P(table near edge < y1 < cup - margin)``:
  the first contact on the table, in front of the cup (the game's one bounce).
* :class:`SecondBounceInTime`: ``P(t2 < episode length)``.
* :class:`ClearRelease`: the release is no graze of the threshold: the
  margin crosses it rising at least ``slope_min`` (m/s^3), and every earlier
  peak of the margin stays ``clearance_min`` (m/s^2) below it.  Near a graze
  the robot's tracking error (about 0.5 mrad here) decides whether the ball
  leaves at this moment or at a much later one, a metre further on.  A plan
  the model says is never released scores :data:`~.osp_interval.UNDERFLOW`.
* :class:`WithinLimits`: the desired motion stays inside the chain's position
  and speed limits (the simulator clips a motion outside them, and such a
  throw is no success).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from beerpong_core.rollout import Rollout

from .osp_constraints import Aim
from .osp_gp_fits import GPFits
from .osp_interval import UNDERFLOW, interval_log_prob, log_interval
from .osp_physics_model import PhysicsForwardModel
from .osp_targets import first_contact, second_bounce_time

__all__ = ["NominalConstraint", "FirstBounceOnTable", "SecondBounceInTime", "ClearRelease", "WithinLimits"]


class _Point:
    """A deterministic prediction as :func:`~.osp_interval.interval_log_prob` reads a model: ``(value, 0, grad, 0)``."""

    __slots__ = ("value", "grad")

    def __init__(self, value: float, grad: np.ndarray) -> None:
        self.value, self.grad = value, grad

    def predict_with_grad(self, theta: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        return self.value, 0.0, self.grad, np.zeros_like(self.grad)


@dataclass(eq=False)
class NominalConstraint:
    """``P(low < output < high)`` for outputs of the nominal model, each with its own ``sd``; logs summed."""

    model: PhysicsForwardModel
    name: ClassVar[str] = "nominal"
    #: (output, sd) pairs; the subclasses' :meth:`intervals` give each one's interval.
    y_: np.ndarray = field(default_factory=lambda: np.empty(0), init=False)  # (n,) observed target, NaN: none

    def outputs(self) -> tuple[tuple[str, float], ...]:
        raise NotImplementedError

    def intervals(self, aim: Aim) -> tuple[tuple[float | None, float | None], ...]:
        raise NotImplementedError

    def target(self, rollout: Rollout) -> float:
        return math.nan

    def unobserved(self, model_values: np.ndarray) -> np.ndarray:
        return np.full(len(np.atleast_1d(model_values)), np.nan)

    def record(self, values: np.ndarray) -> None:
        self.y_ = np.concatenate([self.y_, np.atleast_1d(np.asarray(values, dtype=float))])

    def fit(self, X: np.ndarray, fits: GPFits) -> None:
        """Nothing to fit: the nominal model is refitted with the forward model."""

    def applies(self, aim: Aim) -> bool:
        return True

    def log_prob(self, theta: np.ndarray, aim: Aim) -> tuple[float, np.ndarray]:
        ev = self.model.evaluate(theta)
        total, grad = 0.0, np.zeros(np.asarray(theta).shape[0])
        for (name, sd), (low, high) in zip(self.outputs(), self.intervals(aim), strict=True):
            lp, g = interval_log_prob(_Point(ev.value(name), ev.jacobian[name]), theta, sd**2, low, high)
            total, grad = total + lp, grad + g
        return total, grad

    def log_prob_many(self, X: np.ndarray, aim: Aim) -> np.ndarray:
        pred = self.model.nominal_batch(np.atleast_2d(X))
        total = np.zeros(len(X))
        for (name, sd), (low, high) in zip(self.outputs(), self.intervals(aim), strict=True):
            total += log_interval(getattr(pred, name), np.full(len(X), sd), low, high)
        return total

    def met(self, aim: Aim) -> np.ndarray | None:
        return None


@dataclass(eq=False)
class FirstBounceOnTable(NominalConstraint):
    """``P(low < y1 < cup - margin)`` for the first contact's y (m); ``low``: the table's near edge (0: open)."""

    margin: float = 0.3
    low: float = 0.0
    sd: float = 0.02
    name: ClassVar[str] = "first_bounce"

    def outputs(self):
        return (("first_y", self.sd),)

    def intervals(self, aim):
        return ((self.low if self.low > 0 else None, aim.cup - self.margin),)

    def target(self, rollout: Rollout) -> float:
        return first_contact(rollout)

    def met(self, aim: Aim) -> np.ndarray:
        return self.y_ < aim.cup - self.margin


@dataclass(eq=False)
class SecondBounceInTime(NominalConstraint):
    """``P(t2 < deadline)`` for the time (s) the flight after the first bounce comes back down to the table."""

    deadline: float = 2.0
    sd: float = 0.01
    name: ClassVar[str] = "deadline"

    def outputs(self):
        return (("second_time", self.sd),)

    def intervals(self, aim):
        return ((None, self.deadline),)

    def target(self, rollout: Rollout) -> float:
        return second_bounce_time(rollout)

    def met(self, aim: Aim) -> np.ndarray:
        return self.y_ <= self.deadline


@dataclass(eq=False)
class ClearRelease(NominalConstraint):
    """The release margin crosses the threshold rising by at least ``slope_min`` and clear of earlier peaks."""

    slope_min: float = 20.0  # m/s^3
    slope_sd: float = 10.0
    clearance_min: float = 0.3  # m/s^2
    clearance_sd: float = 0.15
    name: ClassVar[str] = "clear_release"

    def outputs(self):
        return (("slope", self.slope_sd), ("clearance", self.clearance_sd))

    def intervals(self, aim):
        return ((self.slope_min, None), (self.clearance_min, None))

    def log_prob(self, theta: np.ndarray, aim: Aim) -> tuple[float, np.ndarray]:
        if not bool(self.model.evaluate(theta).prediction.released[0]):
            return UNDERFLOW, np.zeros(np.asarray(theta).shape[0])
        return super().log_prob(theta, aim)

    def log_prob_many(self, X: np.ndarray, aim: Aim) -> np.ndarray:
        out = super().log_prob_many(X, aim)
        return np.where(self.model.nominal_batch(np.atleast_2d(X)).released, out, UNDERFLOW)


@dataclass(eq=False)
class WithinLimits(NominalConstraint):
    """``P(position excess < 0) P(speed excess < 0)`` of the desired motion against the chain's limits."""

    position_sd: float = 0.01  # rad
    speed_sd: float = 0.1  # rad/s
    name: ClassVar[str] = "limits"

    def outputs(self):
        return (("limit_excess", self.position_sd), ("speed_excess", self.speed_sd))

    def intervals(self, aim):
        return ((None, 0.0), (None, 0.0))
