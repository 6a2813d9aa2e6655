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
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from beerpong_core.rollout import Rollout

__all__ = ["GRAVITY", "FAILED", "Flights", "ForwardTarget", "flights_after_first_bounce", "descents",
           "table_first_codes", "model_targets", "forward_model_codes", "flight_after_first_bounce",
           "descent_crossing", "rim_crossing", "model_target", "in_forward_model", "forward_model_left_out",
           "first_contact", "second_bounce_time", "second_bounce_time_left_out", "release_time",
           "release_time_left_out", "table_first_left_out"]

GRAVITY = 9.81  # m/s^2

#: Statuses of rollouts whose ball never flew as simulated (not simulated, no release, solver failure).
FAILED = ("invalid_parameters", "solver_failed", "no_release")


# ------------------------------------------------------------------ ball flight
@dataclass(frozen=True)
class Flights:
    """n rollouts as the columns the forward model's target and its rule read.

    Every rule of this module is computed on these columns at once (so that a
    warm start chooses among 100,000 stored rollouts without building them);
    the functions of one rollout are these rules on a column of one.
    """

    status: np.ndarray  # (n,) str
    release_time: np.ndarray  # (n,) s, NaN if never released
    n_bounces: np.ndarray  # (n,) int
    body: np.ndarray  # (n, 2) str: the first two contacts' bodies, "" where there is none
    time: np.ndarray  # (n, 2) s: their times, NaN where none
    position: np.ndarray  # (n, 2, 3) m: where they were, NaN where none
    end_time: np.ndarray  # (n,) s
    final_position: np.ndarray  # (n, 3) m
    cup_z: np.ndarray  # (n,) m: the cup position's height
    d2: np.ndarray  # (n,) m

    @classmethod
    def of(cls, rollouts: Sequence[Rollout]) -> Flights:
        """The columns of ``rollouts``: read from a stored sequence's columns without building its rollouts
        (:class:`~beerpong_core.store.stored_rollouts.StoredRollouts`), else from each rollout."""
        from beerpong_core.store.stored_rollouts import StoredRollouts

        if isinstance(rollouts, StoredRollouts):
            a = rollouts.arrays()
            times, positions, bodies = rollouts.bounces(2)
            return cls(a["status"].astype(object), a["release_time"], a["n_bounces"], bodies, times, positions,
                       a["end_time"], a["final_position"], a["cup_position"][:, 2], a["d2"])
        n = len(rollouts)
        body = np.full((n, 2), "", dtype=object)
        time = np.full((n, 2), np.nan)
        position = np.full((n, 2, 3), np.nan)
        for i, r in enumerate(rollouts):
            for j, b in enumerate(r.bounces[:2]):
                body[i, j], time[i, j], position[i, j] = b.body, b.time, b.position
        return cls(np.array([r.status for r in rollouts], dtype=object),
                   np.array([r.release_time for r in rollouts], dtype=float),
                   np.array([r.n_bounces for r in rollouts], dtype=int), body, time, position,
                   np.array([r.end_time for r in rollouts], dtype=float),
                   np.array([r.final_position for r in rollouts], dtype=float).reshape(n, 3),
                   np.array([float(r.cup_position[2]) for r in rollouts]),
                   np.array([r.d2 for r in rollouts], dtype=float))

    def __len__(self) -> int:
        return len(self.status)


def _one(r: Rollout) -> Flights:
    return Flights.of([r])


def flights_after_first_bounce(f: Flights) -> tuple[np.ndarray, ...]:
    """``(known, t1, y1, z1, vy, vz)``, each (n,): the free flight leaving each first bounce (``known`` False: none).

    Between the first bounce and the next contact (or the end of the
    episode) the ball is a projectile (no drag), so the first bounce and the
    next known point of the flight fix it exactly.
    """
    second = f.n_bounces >= 2  # (n,)
    t1, p1 = f.time[:, 0], f.position[:, 0]  # (n,), (n, 3)
    t2 = np.where(second, f.time[:, 1], f.end_time)  # (n,)
    p2 = np.where(second[:, None], f.position[:, 1], f.final_position)  # (n, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        dt = t2 - t1
        known = (f.n_bounces >= 1) & (dt > 1e-3) & np.all(np.isfinite(p2), axis=1)
        vy = (p2[:, 1] - p1[:, 1]) / dt
        vz = (p2[:, 2] - p1[:, 2] + 0.5 * GRAVITY * (dt * dt)) / dt  # x * x: exact on every machine, as pow is not
    nan = np.full(len(f), np.nan)
    return (known, np.where(known, t1, nan), np.where(known, p1[:, 1], nan), np.where(known, p1[:, 2], nan),
            np.where(known, vy, nan), np.where(known, vz, nan))


def flight_after_first_bounce(r: Rollout) -> tuple[float, float, float, float, float] | None:
    """``(t1, y1, z1, vy, vz)`` of the free flight leaving the first bounce, or None
    (:func:`flights_after_first_bounce` of one rollout)."""
    known, *values = flights_after_first_bounce(_one(r))
    if not known[0]:
        return None
    t1, y1, z1, vy, vz = (float(v[0]) for v in values)
    return t1, y1, z1, vy, vz


def descents(f: Flights, height: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """``(y, t)``, each (n,): where and when the flight after each first bounce comes down through z = ``height``
    ((n,) m; None: the first bounce's own height, the table's plane); NaN where it never does."""
    known, t1, y1, z1, vy, vz = flights_after_first_bounce(f)
    with np.errstate(invalid="ignore"):
        disc = vz * vz - 2.0 * GRAVITY * ((z1 if height is None else height) - z1)
        ok = known & (disc >= 0)
        dt = (vz + np.sqrt(np.where(ok, disc, 0.0))) / GRAVITY
    return np.where(ok, y1 + vy * dt, np.nan), np.where(ok, t1 + dt, np.nan)


def _descent(r: Rollout, height: float | None) -> tuple[float, float]:
    y, t = descents(_one(r), None if height is None else np.array([height]))
    return float(y[0]), float(t[0])


def descent_crossing(r: Rollout, height: float) -> float:
    """y where the flight after the first bounce comes down through the plane z = ``height`` (NaN if never)."""
    return _descent(r, height)[0]


def rim_crossing(r: Rollout, rim_height: float) -> float:
    """y where the ball, flying on from its first bounce, comes down through the cup's rim plane.

    The plane is ``rim_height`` above the cup's base.  NaN if the flight never reaches it.
    """
    return descent_crossing(r, float(r.cup_position[2]) + rim_height)


#: Why a rollout is left out of a model, by code (0: it is a data point); the texts of the ``*_left_out`` rules.
_TABLE_FIRST, _NO_RELEASE, _NO_CONTACT, _NOT_TABLE, _LATE_ZERO, _NO_VALUE = 0, 1, 2, 3, 4, 5


def _failed(f: Flights) -> np.ndarray:
    return np.isin(f.status, FAILED) | np.isnan(f.release_time)  # (n,): failed, or never released


def table_first_codes(f: Flights) -> np.ndarray:
    """(n,) int: 0 where the first contact after release was the table, else why not (:func:`table_first_left_out`)."""
    codes = np.where(f.body[:, 0] != "table", _NOT_TABLE, _TABLE_FIRST)
    codes = np.where(f.n_bounces < 1, _NO_CONTACT, codes)
    return np.where(_failed(f), _NO_RELEASE, codes)


def _reason(code: int, f: Flights) -> str | None:
    """The words of ``code`` for the one rollout of ``f``."""
    if code == _TABLE_FIRST:
        return None
    status = str(f.status[0])
    return {_NO_RELEASE: f"status {status}" if status != "ok" else "never released",
            _NO_CONTACT: "no contact after release",
            _NOT_TABLE: f"first contact on the {f.body[0, 0]}, not the table",
            _LATE_ZERO: "no second bounce within the episode (late_bounce=zero)",
            _NO_VALUE: "no second bounce to learn from"}[code]


def table_first_left_out(r: Rollout) -> str | None:
    """Why ``r``'s first contact after release was not the table, or None when it was."""
    f = _one(r)
    return _reason(int(table_first_codes(f)[0]), f)


# ---------------------------------------------------------------- forward model
def model_targets(f: Flights, target: str = "d2", rim_height: float = 0.12,
                  late_bounce: str = "extrapolate") -> np.ndarray:
    """(n,): what the forward model learns from each rollout (the module docstring; defined for every rollout)."""
    late = f.n_bounces < 2  # no second bounce within the episode: a lob too high
    y_late = descents(f, f.position[:, 0, 2])[0]  # where it would have come down, had the episode gone on
    value = np.where(late, np.where(np.isfinite(y_late), y_late, 0.0), f.d2)
    if target == "rim":
        y_rim = descents(f, f.cup_z + rim_height)[0]
        value = np.where(np.isfinite(y_rim), y_rim, value)
    if late_bounce == "zero":
        value = np.where(late, 0.0, value)
    first = f.body[:, 0]
    value = np.where(first == "floor", f.position[:, 0, 1], value)  # flew past the table: where it came down
    into_cup = np.char.startswith(first.astype(str), "cup")  # straight into (or onto) the cup
    return np.where(into_cup | _failed(f) | (f.n_bounces < 1), 0.0, value)


def model_target(r: Rollout, target: str = "d2", rim_height: float = 0.12, late_bounce: str = "extrapolate") -> float:
    """What the forward model learns from a rollout (:func:`model_targets` of one)."""
    return float(model_targets(_one(r), target, rim_height, late_bounce)[0])


def forward_model_codes(f: Flights, d2_data: str = "table", target: str = "d2", rim_height: float = 0.12,
                        late_bounce: str = "extrapolate") -> np.ndarray:
    """(n,) int: 0 where a rollout is a data point of the forward model, else why not
    (:func:`forward_model_left_out`'s words).

    ``d2_data="all"`` (the paper's): every rollout is, failures at their
    :func:`model_target` (mostly 0).  ``"table"``: only throws whose first
    contact was the table and whose value is known.
    """
    if d2_data == "all":
        return np.zeros(len(f), dtype=int)
    codes = np.where(np.isfinite(model_targets(f, target, rim_height, late_bounce)), _TABLE_FIRST, _NO_VALUE)
    if late_bounce != "extrapolate":
        codes = np.where(f.n_bounces < 2, _LATE_ZERO, codes)
    table = table_first_codes(f)
    return np.where(table != _TABLE_FIRST, table, codes)


def forward_model_left_out(r: Rollout, d2_data: str = "table", target: str = "d2", rim_height: float = 0.12,
                           late_bounce: str = "extrapolate") -> str | None:
    """Why ``r`` is not a data point of the forward model, or None when it is one (:func:`forward_model_codes`)."""
    f = _one(r)
    return _reason(int(forward_model_codes(f, d2_data, target, rim_height, late_bounce)[0]), f)


def in_forward_model(r: Rollout, d2_data: str = "table", target: str = "d2", rim_height: float = 0.12,
                     late_bounce: str = "extrapolate") -> bool:
    """Whether the rollout is a data point of the forward model (:func:`forward_model_left_out` gives no reason)."""
    return forward_model_left_out(r, d2_data, target, rim_height, late_bounce) is None


@dataclass(frozen=True)
class ForwardTarget:
    """The forward model's target with one learner's settings (its fields of the same names): :func:`model_target`
    and the rule of its data points, of one rollout or of many (:class:`Flights`) at once."""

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

    def values(self, f: Flights) -> np.ndarray:
        """(n,): :meth:`value` of every rollout of ``f``."""
        return model_targets(f, self.target, self.rim_height, self.late_bounce)

    def included(self, f: Flights) -> np.ndarray:
        """(n,) bool: :meth:`includes` of every rollout of ``f``."""
        return forward_model_codes(f, self.d2_data, self.target, self.rim_height, self.late_bounce) == 0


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
