"""The rollout record: everything one throw produced.

A :class:`Rollout` is immutable and self-contained: a learner, the HDF5 store
and a plot need nothing else.  All lengths are metres, times seconds from the
start of the episode, velocities m/s, in the world frame of the simulator
(``z`` up, ``y`` from the robot towards the cup, ``x`` completing a right-handed
frame).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Bounce", "Rollout", "STATUSES", "BODIES", "N_PARAMS", "FIELD_KINDS", "safe_columns", "SAFE_STATUS",
           "TORQUE_LIMIT_RATIO"]

#: Number of policy parameters of the paper's DMP policy (3 joints x (goal + 4 weights)).
N_PARAMS = 15

#: Every value :attr:`Rollout.status` may take, with its meaning.
STATUSES: Mapping[str, str] = {
    "ok": "the throw was simulated to its end; reward and outcome are valid",
    "no_release": "the ball never left the holder within the episode; reward 0",
    "joint_limit": (
        "the desired trajectory left the joint position or velocity limits; it was "
        "clipped and simulated, reward and outcome are those of the clipped motion"
    ),
    "solver_failed": "the physics engine failed; reward 0, outcome invalid",
    "invalid_parameters": "the parameters were not finite or had the wrong shape; not simulated, reward 0",
}

#: Scene bodies a bounce can be on.
BODIES = ("table", "cup_bottom", "cup_wall", "cup_rim", "floor", "other", "cup_liquid")


#: What makes a throw safe (:attr:`Rollout.safe`, :func:`safe_columns`): this status, and no motor asked for more
#: than this ratio of its torque limit before release.
SAFE_STATUS = "ok"
TORQUE_LIMIT_RATIO = 1.0


def safe_columns(status: np.ndarray, peak_torque_ratio: np.ndarray) -> np.ndarray:
    """(n,) bool: :attr:`Rollout.safe` of n rollouts from their ``status`` (n,) and ``peak_torque_ratio`` (n,)
    columns (a store's, say)."""
    return (np.asarray(status) == SAFE_STATUS) & ~(np.asarray(peak_torque_ratio, dtype=float) > TORQUE_LIMIT_RATIO)


def _frozen_array(value: Any, shape: tuple[int, ...] | None, dtype: Any = np.float64) -> np.ndarray:
    arr = np.array(value, dtype=dtype, copy=True)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"expected an array of shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


def _same(a: Any, b: Any) -> bool:
    """Equality that treats NaN as equal to NaN and compares arrays elementwise."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if a is None or b is None:
            return a is None and b is None
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b, equal_nan=True))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


@dataclass(frozen=True, eq=False)
class Bounce:
    """One contact of the ball with a scene body after release.

    ``time`` is the episode time of first contact (s), ``position`` the ball
    centre at that moment (3,), ``body`` one of :data:`BODIES`.
    """

    time: float
    position: np.ndarray  # (3,)
    body: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", float(self.time))
        object.__setattr__(self, "position", _frozen_array(self.position, (3,)))
        if self.body not in BODIES:
            raise ValueError(f"unknown bounce body {self.body!r}; expected one of {BODIES}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Bounce):
            return NotImplemented
        return _same(self.time, other.time) and _same(self.position, other.position) and self.body == other.body

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        return {"time": self.time, "position": self.position.tolist(), "body": self.body}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Bounce:
        return cls(time=d["time"], position=d["position"], body=d["body"])


_NAN3 = (math.nan, math.nan, math.nan)

#: What a field of :class:`Rollout` holds, as ``field.metadata["kind"]``: the record coerces its value by it and the
#: store keeps it by it (``beerpong_core.store.layout``).  ``number``: a float; ``vector3``: a (3,) float array;
#: ``vector``: a 1-D float array (the policy's parameters); ``flag``: a bool; ``status``: one of :data:`STATUSES`;
#: ``bounces``, ``flags``, ``trajectory``: the ragged fields, kept in flat tables.
FIELD_KINDS = ("number", "vector3", "vector", "flag", "status", "bounces", "flags", "trajectory")


def _field(default: Any = dataclasses.MISSING, *, kind: str, units: str, doc: str, added: bool = False) -> Any:
    """A field of the record with its kind, units and meaning (the store's dataset attributes, the docs' table).

    ``added``: the field joined the record after stores were written: a run written before has no such dataset
    and reads as the field's default (docs/store-format.md marks it as added).  Any new field is ``added=True``.
    """
    assert kind in FIELD_KINDS, kind
    assert not added or default is not dataclasses.MISSING, "a field added to stored records needs a default"
    return field(default=default, metadata={"kind": kind, "units": units, "doc": doc, "added": added})


@dataclass(frozen=True, eq=False)
class Rollout:
    """The record of one simulated (or real) throw.

    Array fields are read-only numpy arrays; NaN marks "does not exist" (for
    example ``d2`` of a throw with fewer than two bounces).

    Reward (the paper's section 1.2): ``reward = exp(-10 * delta)`` with
    ``delta = dist2_bottom + 0.1 * dist2_mid + 0.1 * dist2_top``, the minimal
    squared distances (m^2) between the ball centre and the cup's bottom, middle
    and top centre points over the window from 20 ms before to 4 ms after the
    second bounce.  With fewer than two bounces the reward is 0 and the
    distance terms are NaN.

    Each field says what it is (``dataclasses.fields(Rollout)[i].metadata``: kind, units, meaning): a field added
    here is stored, read back, exported and listed by the store with no change to the store's code.
    """

    parameters: np.ndarray = _field(  # (P,) policy parameters, layout in beerpong_core.dmp
        kind="vector", units="policy-defined",
        doc="policy parameter vector of the rollout (layout: beerpong_core.dmp)")
    cup_position: np.ndarray = _field(  # (3,) centre of the cup's bottom on the table, m
        kind="vector3", units="m", doc="world position of the centre of the cup's bottom; [1] (y) is the cup distance")
    reward: float = _field(kind="number", units="1", doc="reward exp(-10 * delta); 0 with fewer than two bounces")
    status: str = _field("ok", kind="status", units="code",
                         doc="outcome status: HDF5 enum, names in code order in attribute 'codes'")
    success: bool = _field(False, kind="flag", units="bool",
                           doc="the game's rule (one table bounce, then only the cup, in the cup at the end), "
                               "on a safe throw")
    delta: float = _field(math.nan, kind="number", units="m^2",
                          doc="dist2_bottom + 0.1 * dist2_mid + 0.1 * dist2_top; NaN with fewer than two bounces")
    dist2_bottom: float = _field(math.nan, kind="number", units="m^2",
                                 doc="minimal squared distance ball centre - cup bottom centre around the second "
                                     "bounce; NaN if none")
    dist2_mid: float = _field(math.nan, kind="number", units="m^2",
                              doc="minimal squared distance ball centre - cup middle centre around the second "
                                  "bounce; NaN if none")
    dist2_top: float = _field(math.nan, kind="number", units="m^2",
                              doc="minimal squared distance ball centre - cup top centre around the second bounce; "
                                  "NaN if none")
    bounces: tuple[Bounce, ...] = _field((), kind="bounces", units="", doc="contacts after release, in time order")
    release_time: float = _field(math.nan, kind="number", units="s",
                                 doc="episode time of ball release; NaN if never released")
    release_position: np.ndarray = _field(_NAN3, kind="vector3", units="m",  # (3,)
                                          doc="ball centre at release; NaN if never released")
    release_velocity: np.ndarray = _field(_NAN3, kind="vector3", units="m/s",  # (3,)
                                          doc="ball velocity at release; NaN if never released")
    final_position: np.ndarray = _field(_NAN3, kind="vector3", units="m",  # (3,)
                                        doc="ball centre when the episode ended")
    end_time: float = _field(math.nan, kind="number", units="s",  # outcome decided
                             doc="episode time when simulation stopped")
    # How hard the motors were driven until release: the peak over the active joints of |commanded torque| /
    # torque limit (> 1: the controller asked for more than the motor gives and was clipped), and the time during
    # which any joint was so clipped.  NaN: not measured (a simulator without torque limits, or an old store).
    peak_torque_ratio: float = _field(math.nan, kind="number", units="1", added=True,
                                      doc="peak |commanded torque| / limit over the active joints until release; "
                                          "NaN: not measured")
    saturated_time: float = _field(math.nan, kind="number", units="s", added=True,
                                   doc="time until release during which a commanded torque exceeded its limit; "
                                       "NaN: not measured")
    flags: tuple[str, ...] = _field((), kind="flags", units="",  # e.g. ("position_clipped", "torque_saturated")
                                    doc="notes on the rollout, e.g. position_clipped, torque_saturated")
    ball_trajectory: np.ndarray | None = _field(None, kind="trajectory", units="s, m, m, m",
                                                doc="(n, 4) float32 rows [t, x, y, z], after release")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            kind, value = f.metadata["kind"], getattr(self, f.name)
            if kind == "number":
                value = float(value)
            elif kind == "vector3":
                value = _frozen_array(value, (3,))
            elif kind == "vector":
                value = _frozen_array(value, None)
                if value.ndim != 1:
                    raise ValueError(f"{f.name} must be one-dimensional, got shape {value.shape}")
            elif kind == "flag":
                value = bool(value)
            elif kind == "status":
                if value not in STATUSES:
                    raise ValueError(f"unknown {f.name} {value!r}; expected one of {sorted(STATUSES)}")
            elif kind == "bounces":
                value = tuple(value)
            elif kind == "flags":
                value = tuple(str(x) for x in value)
            elif kind == "trajectory" and value is not None:
                value = _frozen_array(value, None, np.float32)
                if value.ndim != 2 or value.shape[1] != 4:
                    raise ValueError(f"{f.name} must have shape (n, 4), got {value.shape}")
            object.__setattr__(self, f.name, value)

    # ------------------------------------------------------------------ derived
    @property
    def n_bounces(self) -> int:
        return len(self.bounces)

    @property
    def second_bounce(self) -> Bounce | None:
        return self.bounces[1] if len(self.bounces) >= 2 else None

    @property
    def d2(self) -> float:
        """y-coordinate (m) of the second bounce, NaN with fewer than two bounces."""
        b = self.second_bounce
        return float(b.position[1]) if b is not None else math.nan

    @property
    def saturated(self) -> bool:
        """Whether a motor was asked for more than its torque limit before release (False when not measured)."""
        return self.peak_torque_ratio > TORQUE_LIMIT_RATIO

    @property
    def safe(self) -> bool:
        """A throw a real arm can make as asked: status ``ok`` (no joint position or velocity limit hit) and no
        torque beyond a limit (:func:`safe_columns` on columns).  The benchmarks count only safe successes."""
        return self.status == SAFE_STATUS and not self.saturated

    @property
    def released(self) -> bool:
        return not math.isnan(self.release_time)

    # --------------------------------------------------------------- equality
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Rollout):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self))

    __hash__ = None  # type: ignore[assignment]

    def differences(self, other: Rollout, ignore: tuple[str, ...] = ("ball_trajectory",)) -> list[str]:
        """The fields in which ``other`` differs from this record, as ``"name: this -> other"`` lines.

        Compared as ``==`` compares them (NaN equals NaN, arrays elementwise);
        ``ignore`` names fields left out (by default the trajectory, which a
        store keeps only when asked).  Empty: the records are the same.
        """
        out = []
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if f.name in ignore or _same(a, b):
                continue
            if f.name == "bounces":
                a, b = [f"{x.body}@{x.position[1]:.6g}" for x in a], [f"{x.body}@{x.position[1]:.6g}" for x in b]
            elif isinstance(a, np.ndarray):
                a, b = np.round(a, 9).tolist(), np.round(np.asarray(b), 9).tolist()
            out.append(f"{f.name}: {a!r} -> {b!r}")
        return out

    def replace(self, **changes: Any) -> Rollout:
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------ JSON form
    def to_dict(self) -> dict[str, Any]:
        """A strict-JSON dict: NaN becomes ``None``, +-inf the strings ``"inf"``/``"-inf"`` (both read back)."""

        def clean(v: Any) -> Any:
            if isinstance(v, float):
                if math.isnan(v):
                    return None
                return v if math.isfinite(v) else ("inf" if v > 0 else "-inf")
            if isinstance(v, np.ndarray):
                return [clean(float(x)) for x in v]
            return v

        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "bounces":
                v = [b.to_dict() for b in v]
            elif f.name == "flags":
                v = list(v)
            elif f.name == "ball_trajectory":
                v = None if v is None else v.astype(float).tolist()
            else:
                v = clean(v)
            out[f.name] = v
        out["d2"] = clean(self.d2)
        out["n_bounces"] = self.n_bounces
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Rollout:
        def nan(v: Any) -> Any:
            if v is None:
                return math.nan
            if isinstance(v, str) and v in ("inf", "-inf"):
                return float(v)
            if isinstance(v, list):
                return [nan(x) for x in v]
            return v

        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in d:
                continue
            v = d[f.name]
            if f.name == "bounces":
                v = tuple(Bounce.from_dict(b) for b in v)
            elif f.name == "ball_trajectory":
                v = None if v is None else np.asarray(v, dtype=np.float32)
            elif f.name in ("status", "success", "flags"):
                pass
            else:
                v = nan(v)
            kwargs[f.name] = v
        return cls(**kwargs)

    def summary(self) -> str:
        """A few human-readable lines (used by ``bp throw``)."""
        lines = [f"status        {self.status}"]
        if self.released:
            p, v = self.release_position, self.release_velocity
            lines.append(
                f"release       t={self.release_time:.3f} s  at ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m"
                f"  v=({v[0]:+.2f}, {v[1]:+.2f}, {v[2]:+.2f}) m/s"
            )
        else:
            lines.append("release       none")
        lines.append(f"bounces       {self.n_bounces}")
        for i, b in enumerate(self.bounces, 1):
            p = b.position
            lines.append(f"  {i:2d}. t={b.time:.3f} s  {b.body:<10s} ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m")
        c = self.cup_position
        lines.append(f"cup           ({c[0]:+.3f}, {c[1]:+.3f}, {c[2]:+.3f}) m")
        lines.append("d2            " + ("none" if math.isnan(self.d2) else f"{self.d2:.3f} m"))
        lines.append(f"reward        {self.reward:.4f}"
                     + ("" if math.isnan(self.delta) else f"  (delta={self.delta:.4f} m^2)"))
        lines.append(f"success       {'yes' if self.success else 'no'}")
        if not math.isnan(self.peak_torque_ratio):
            lines.append(f"torque        peak {self.peak_torque_ratio:.2f} x the limit"
                         + (f", clipped for {self.saturated_time * 1e3:.0f} ms" if self.saturated_time > 0 else ""))
        if self.flags:
            lines.append(f"flags         {', '.join(self.flags)}")
        return "\n".join(lines)
