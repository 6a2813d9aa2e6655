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
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

__all__ = ["Bounce", "Rollout", "STATUSES", "BODIES", "N_PARAMS"]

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
    def from_dict(cls, d: Mapping[str, Any]) -> "Bounce":
        return cls(time=d["time"], position=d["position"], body=d["body"])


_NAN3 = (math.nan, math.nan, math.nan)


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
    """

    parameters: np.ndarray  # (15,) policy parameters, layout in beerpong_core.dmp
    cup_position: np.ndarray  # (3,) centre of the cup's bottom on the table, m
    reward: float
    status: str = "ok"
    success: bool = False
    delta: float = math.nan
    dist2_bottom: float = math.nan
    dist2_mid: float = math.nan
    dist2_top: float = math.nan
    bounces: tuple[Bounce, ...] = ()
    release_time: float = math.nan  # s
    release_position: np.ndarray = field(default=_NAN3)  # (3,) ball centre at release, m
    release_velocity: np.ndarray = field(default=_NAN3)  # (3,) ball velocity at release, m/s
    final_position: np.ndarray = field(default=_NAN3)  # (3,) ball centre when the episode ended, m
    end_time: float = math.nan  # s, episode time when simulation stopped (outcome decided)
    # How hard the motors were driven until release: the peak over the active joints of |commanded torque| /
    # torque limit (> 1: the controller asked for more than the motor gives and was clipped), and the time during
    # which any joint was so clipped.  NaN: not measured (a simulator without torque limits, or an old store).
    peak_torque_ratio: float = math.nan
    saturated_time: float = math.nan  # s
    flags: tuple[str, ...] = ()  # e.g. ("position_clipped", "torque_saturated")
    ball_trajectory: np.ndarray | None = None  # (n, 4) float32 rows [t, x, y, z], after release

    def __post_init__(self) -> None:
        object.__setattr__(self, "parameters", _frozen_array(self.parameters, None))
        if self.parameters.ndim != 1:
            raise ValueError(f"parameters must be one-dimensional, got shape {self.parameters.shape}")
        object.__setattr__(self, "cup_position", _frozen_array(self.cup_position, (3,)))
        for name in ("release_position", "release_velocity", "final_position"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name), (3,)))
        for name in ("reward", "delta", "dist2_bottom", "dist2_mid", "dist2_top", "release_time", "end_time",
                     "peak_torque_ratio", "saturated_time"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "success", bool(self.success))
        if self.status not in STATUSES:
            raise ValueError(f"unknown status {self.status!r}; expected one of {sorted(STATUSES)}")
        object.__setattr__(self, "bounces", tuple(self.bounces))
        object.__setattr__(self, "flags", tuple(str(f) for f in self.flags))
        if self.ball_trajectory is not None:
            traj = _frozen_array(self.ball_trajectory, None, np.float32)
            if traj.ndim != 2 or traj.shape[1] != 4:
                raise ValueError(f"ball_trajectory must have shape (n, 4), got {traj.shape}")
            object.__setattr__(self, "ball_trajectory", traj)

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
        return self.peak_torque_ratio > 1.0

    @property
    def safe(self) -> bool:
        """A throw a real arm can make as asked: status ``ok`` (no joint position or velocity limit hit) and no
        torque beyond a limit.  The benchmarks count only safe successes."""
        return self.status == "ok" and not self.saturated

    @property
    def released(self) -> bool:
        return not math.isnan(self.release_time)

    # --------------------------------------------------------------- equality
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Rollout):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self))

    __hash__ = None  # type: ignore[assignment]

    def differences(self, other: "Rollout", ignore: tuple[str, ...] = ("ball_trajectory",)) -> list[str]:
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

    def replace(self, **changes: Any) -> "Rollout":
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
    def from_dict(cls, d: Mapping[str, Any]) -> "Rollout":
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
        lines.append(f"reward        {self.reward:.4f}" + ("" if math.isnan(self.delta) else f"  (delta={self.delta:.4f} m^2)"))
        lines.append(f"success       {'yes' if self.success else 'no'}")
        if not math.isnan(self.peak_torque_ratio):
            lines.append(f"torque        peak {self.peak_torque_ratio:.2f} x the limit"
                         + (f", clipped for {self.saturated_time * 1e3:.0f} ms" if self.saturated_time > 0 else ""))
        if self.flags:
            lines.append(f"flags         {', '.join(self.flags)}")
        return "\n".join(lines)
