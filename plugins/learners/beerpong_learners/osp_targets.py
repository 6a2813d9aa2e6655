"""What a rollout teaches OSP's models: the model targets, each with the rule that leaves a rollout out.

Every target is a function of one :class:`~beerpong_core.rollout.Rollout`.
Where a rollout is not a data point of a model, the reason is stated by the
same rule that decides it (the ``*_left_out`` functions, ``None``: it is a
data point), so ``bp gp fit``'s report and the learner cannot disagree.

* **The forward model** (:class:`ForwardTarget`, :func:`model_target`,
  :func:`forward_model_left_out`): ``target="rim"`` the y where the flight
  after the first bounce comes down through the cup's rim plane
  (:func:`rim_crossing`; independent of where the cup stood, so data from
  other cups agree), ``target="d2"`` the paper's y of the second bounce.  A
  lob whose second bounce falls after the episode's end keeps where it would
  have come down (``late_bounce="extrapolate"``, the same exact flight) or 0
  (``"zero"``); a throw straight into the cup counts 0; a first contact with
  the floor where it came down; every other failure 0.  With
  ``d2_data="table"`` only throws whose first contact was the table are data
  points (where "where it comes down next" is a continuous function of the
  parameters); ``d2_data="all"`` takes every rollout (the paper's).
* **The first contact** (:func:`first_contact`): the y of the ball's first
  contact after release, 0 without one.  Every rollout is a data point: a
  failure is what the first-bounce constraint must learn.
* **The second-bounce time** (:func:`second_bounce_time`,
  :func:`second_bounce_time_left_out`): when the flight after a first bounce on
  the table comes back down to the table's plane, exact (a projectile between
  two contacts) whether the second bounce came within the episode or not.
* **The release time** (:func:`release_time`, :func:`release_time_left_out`):
  when the ball left the holder.

The ball-flight geometry they share: between the first bounce and the next
contact (or the episode's end) the ball is a projectile without drag, so the
first bounce and the next known point of the flight fix it exactly
(:func:`flight_after_first_bounce`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from beerpong_core.rollout import Rollout

__all__ = ["GRAVITY", "FAILED", "ForwardTarget", "flight_after_first_bounce", "descent_crossing", "rim_crossing",
           "model_target", "in_forward_model", "forward_model_left_out", "first_contact", "second_bounce_time",
           "second_bounce_time_left_out", "release_time", "release_time_left_out", "table_first_left_out"]

GRAVITY = 9.81  # m/s^2

#: Statuses of rollouts whose ball never flew as simulated (not simulated, no release, solver failure).
FAILED = ("invalid_parameters", "solver_failed", "no_release")


# ------------------------------------------------------------------ ball flight
def flight_after_first_bounce(r: Rollout) -> tuple[float, float, float, float, float] | None:
    """``(t1, y1, z1, vy, vz)`` of the free flight leaving the first bounce, or None.

    Between the first bounce and the next contact (or the end of the
    episode) the ball is a projectile (no drag), so the first bounce and the
    next known point of the flight fix it exactly.
    """
    if r.n_bounces < 1:
        return None
    b1 = r.bounces[0]
    if r.n_bounces >= 2:
        t2, p2 = r.bounces[1].time, r.bounces[1].position
    else:
        t2, p2 = r.end_time, r.final_position
    dt = t2 - b1.time
    if not (dt > 1e-3 and np.all(np.isfinite(p2))):
        return None
    vy = (p2[1] - b1.position[1]) / dt
    vz = (p2[2] - b1.position[2] + 0.5 * GRAVITY * dt**2) / dt
    return float(b1.time), float(b1.position[1]), float(b1.position[2]), float(vy), float(vz)


def _descent(r: Rollout, height: float | None) -> tuple[float, float]:
    """``(y, t)`` where and when the flight after the first bounce comes down through z = ``height``.

    ``height=None`` is the first bounce's own height (the table plane). ``(NaN, NaN)`` if never.
    """
    flight = flight_after_first_bounce(r)
    if flight is None:
        return math.nan, math.nan
    t1, y1, z1, vy, vz = flight
    disc = vz**2 - 2.0 * GRAVITY * ((z1 if height is None else height) - z1)
    if disc < 0:
        return math.nan, math.nan
    dt = (vz + math.sqrt(disc)) / GRAVITY
    return y1 + vy * dt, t1 + dt


def descent_crossing(r: Rollout, height: float) -> float:
    """y where the flight after the first bounce comes down through the plane z = ``height`` (NaN if never)."""
    return _descent(r, height)[0]


def rim_crossing(r: Rollout, rim_height: float) -> float:
    """y where the ball, flying on from its first bounce, comes down through the cup's rim plane.

    The plane is ``rim_height`` above the cup's base.  NaN if the flight never reaches it.
    """
    return descent_crossing(r, float(r.cup_position[2]) + rim_height)


def table_first_left_out(r: Rollout) -> str | None:
    """Why ``r``'s first contact after release was not the table, or None when it was."""
    if r.status in FAILED or not r.released:
        return f"status {r.status}" if r.status != "ok" else "never released"
    if r.n_bounces < 1:
        return "no contact after release"
    if r.bounces[0].body != "table":
        return f"first contact on the {r.bounces[0].body}, not the table"
    return None


# ---------------------------------------------------------------- forward model
def model_target(r: Rollout, target: str = "d2", rim_height: float = 0.12, late_bounce: str = "extrapolate") -> float:
    """What the forward model learns from a rollout (the module docstring; defined for every rollout)."""
    if r.status in FAILED or not r.released or r.n_bounces < 1:
        return 0.0
    first = r.bounces[0].body
    if first.startswith("cup"):
        return 0.0  # straight into (or onto) the cup: against the game's rule, steer away like a failure
    if first == "floor":
        return float(r.bounces[0].position[1])  # flew past the table: where it came down
    late = r.n_bounces < 2  # no second bounce within the episode: a lob too high
    if late and late_bounce == "zero":
        return 0.0
    y = rim_crossing(r, rim_height) if target == "rim" else math.nan
    if math.isfinite(y):
        return y
    if late:  # where it would have come down, had the episode gone on
        y = descent_crossing(r, float(r.bounces[0].position[2]))
        return y if math.isfinite(y) else 0.0
    return float(r.d2)


def forward_model_left_out(r: Rollout, d2_data: str = "table", target: str = "d2", rim_height: float = 0.12,
                           late_bounce: str = "extrapolate") -> str | None:
    """Why ``r`` is not a data point of the forward model, or None when it is one.

    ``d2_data="all"`` (the paper's): every rollout is, failures at their
    :func:`model_target` (mostly 0).  ``"table"``: only throws whose first
    contact was the table and whose value is known.
    """
    if d2_data == "all":
        return None
    reason = table_first_left_out(r)
    if reason is not None:
        return reason
    if r.n_bounces < 2 and late_bounce != "extrapolate":
        return "no second bounce within the episode (late_bounce=zero)"
    if not math.isfinite(model_target(r, target, rim_height, late_bounce)):
        return "no second bounce to learn from"
    return None


def in_forward_model(r: Rollout, d2_data: str = "table", target: str = "d2", rim_height: float = 0.12,
                     late_bounce: str = "extrapolate") -> bool:
    """Whether the rollout is a data point of the forward model (:func:`forward_model_left_out` gives no reason)."""
    return forward_model_left_out(r, d2_data, target, rim_height, late_bounce) is None


@dataclass(frozen=True)
class ForwardTarget:
    """The forward model's target with one learner's settings (its fields of the same names): :func:`model_target`
    and the rule of its data points."""

    target: str  # "rim" or "d2"
    rim_height: float  # m above the cup position (the rim plane of target="rim")
    late_bounce: str  # "extrapolate" or "zero"
    d2_data: str  # "table" or "all"

    def value(self, r: Rollout) -> float:
        """What the forward model learns from ``r`` (defined for every rollout)."""
        return model_target(r, self.target, self.rim_height, self.late_bounce)

    def left_out(self, r: Rollout) -> str | None:
        """Why ``r`` is not a data point of the forward model (None: it is one)."""
        return forward_model_left_out(r, self.d2_data, self.target, self.rim_height, self.late_bounce)

    def includes(self, r: Rollout) -> bool:
        return self.left_out(r) is None


# ------------------------------------------------------------------ constraints
def first_contact(r: Rollout) -> float:
    """y of the ball's first contact after release, 0 without one (every rollout is a data point)."""
    if r.status in FAILED or r.n_bounces < 1:
        return 0.0
    return float(r.bounces[0].position[1])


def second_bounce_time_left_out(r: Rollout) -> str | None:
    """Why ``r`` has no second-bounce time, or None when it has one."""
    reason = table_first_left_out(r)
    if reason is not None:
        return reason
    if not math.isfinite(_descent(r, None)[1]):
        return "the flight after the first bounce is unknown"
    return None


def second_bounce_time(r: Rollout) -> float:
    """When the flight after a first bounce on the table comes back down to the table's plane (s).

    Exact (a projectile between two contacts) whether the second bounce came
    within the episode or, for a high lob, would have come after it.  NaN
    where :func:`second_bounce_time_left_out` gives a reason.
    """
    return _descent(r, None)[1] if table_first_left_out(r) is None else math.nan


def release_time_left_out(r: Rollout) -> str | None:
    """Why ``r`` has no release time (the ball never left the holder), or None."""
    return None if math.isfinite(r.release_time) else "never released"


def release_time(r: Rollout) -> float:
    """When the ball left the holder (s); NaN if it never did."""
    return float(r.release_time)
