"""How far a re-simulated rollout is from a stored one: the largest difference per field, and the outcome.

A simulator is deterministic on one machine: the same parameters and cup give
the same rollout, bit for bit.  On another machine the last bits of a float
can differ, because numpy's ufuncs, OpenBLAS and the C library's ``exp``,
``sin`` and ``cos`` pick code paths by the CPU's instruction sets (AVX-512,
AVX2, FMA), and a ball rolling in the cup amplifies the difference up to the
integrator's accuracy.  So a re-simulation is judged by two things:

* the **outcome**, compared exactly: ``status``, ``success``, ``safe``,
  whether the ball was released, the sequence of bodies it bounced on and the
  ``flags``;
* every **number** (rewards, times, positions, velocities, the bounces'
  times and positions), within ``tolerance``: ``|a - b| <= tolerance *
  max(1, |a|, |b|)`` (absolute for numbers up to 1, relative above).

:data:`DEFAULT_TOLERANCE` and what it was chosen on: ``docs/results.md``,
"Reproducibility".  :func:`compare` does it for one pair,
:func:`compare_many` for two lists (a stored run and its rerun).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # numpy is imported inside the functions: the CLI imports this module for its default
    import numpy as np

    from .rollout import Rollout

__all__ = ["DEFAULT_TOLERANCE", "FieldDifference", "Comparison", "compare", "compare_many", "assert_same"]

#: The default ``tolerance`` of :func:`compare`: ten times below the Drake ball phase's integrator accuracy (1e-3),
#: twice the largest difference measured between two machines (docs/results.md, "Reproducibility").
DEFAULT_TOLERANCE = 1e-4

#: Fields that are the outcome of a throw, compared exactly (``bounces`` contributes its sequence of bodies).
OUTCOME_FIELDS = ("status", "success", "flags")

#: Fields left out: what the stored rollout was given, not what the simulator computed, and the optional path.
NOT_COMPARED = ("parameters", "cup_position", "ball_trajectory")


@dataclass(frozen=True)
class FieldDifference:
    """The largest difference of one numeric field.

    ``absolute`` is in the field's unit, ``relative`` to the larger of the two
    values, ``scaled`` to ``max(1, |a|, |b|)``: what the tolerance bounds.
    """

    absolute: float
    relative: float
    scaled: float

    def to_dict(self) -> dict[str, float]:
        return {"absolute": self.absolute, "relative": self.relative}


@dataclass(frozen=True)
class Comparison:
    """The result of :func:`compare` (or, pooled over many pairs, :func:`compare_many`).

    ``largest`` maps each numeric field that differs at all to its largest
    difference; ``outcome_changes`` lists, as ``"field: stored -> replayed"``,
    every part of the outcome that changed (empty: none did).
    """

    tolerance: float
    n_compared: int = 1
    n_identical: int = 0
    largest: Mapping[str, FieldDifference] = field(default_factory=dict)
    outcome_changes: tuple[str, ...] = ()

    @property
    def identical(self) -> bool:
        """Every field bit for bit the same (in every pair)."""
        return self.n_identical == self.n_compared

    @property
    def outcome_same(self) -> bool:
        return not self.outcome_changes

    @property
    def within_tolerance(self) -> bool:
        """Every number within ``tolerance``."""
        return all(d.scaled <= self.tolerance for d in self.largest.values())

    @property
    def same(self) -> bool:
        """The pass: the outcome identical and every number within ``tolerance``."""
        return self.outcome_same and self.within_tolerance

    def worst(self) -> tuple[str, FieldDifference] | None:
        """The field whose difference comes nearest the tolerance (or goes furthest beyond it); None when no
        number differs."""
        if not self.largest:
            return None
        name = max(self.largest, key=lambda k: self.largest[k].scaled)
        return name, self.largest[name]

    def verdict(self) -> str:
        """One line: bit for bit the same, the same within the tolerance (with the largest difference), or what
        is not."""
        many = self.n_compared != 1
        what = f"all {self.n_compared} rollouts" if many else "the rollout"
        if self.identical:
            return f"{what} bit for bit the same as stored"
        worst = self.worst()
        largest = "" if worst is None else f"largest difference {worst[1].absolute:.2g} in {worst[0]}"
        if self.same:
            bits = f", {self.n_identical} of them bit for bit" if many else ""
            return f"{what} the same as stored within {self.tolerance:g}: outcome identical, {largest}{bits}"
        parts = []
        if self.outcome_changes:
            n = len(self.outcome_changes)
            parts.append(f"{n} outcome change{'s' if n != 1 else ''}")
        beyond = [k for k, d in self.largest.items() if d.scaled > self.tolerance]
        if beyond:
            parts.append(f"{', '.join(beyond)} beyond {self.tolerance:g} ({largest})")
        return f"{'some rollouts differ' if many else 'the rollout differs'} from the stored: " + "; ".join(parts)

    def lines(self) -> list[str]:
        """The verdict, then a line per outcome change and per differing field (largest first)."""
        out = [self.verdict()]
        out += [f"outcome  {c}" for c in self.outcome_changes]
        for name, d in sorted(self.largest.items(), key=lambda kv: -kv[1].scaled):
            mark = "  beyond the tolerance" if d.scaled > self.tolerance else ""
            out.append(f"{name:<18} largest difference {d.absolute:.3g} (relative {d.relative:.3g}){mark}")
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"tolerance": self.tolerance, "same": self.same, "identical": self.identical,
                "outcome_same": self.outcome_same, "within_tolerance": self.within_tolerance,
                "n_compared": self.n_compared, "n_identical": self.n_identical,
                "largest_differences": {k: d.to_dict() for k, d in sorted(self.largest.items())},
                "outcome_changes": list(self.outcome_changes)}


def _numbers(r: Rollout) -> dict[str, np.ndarray]:
    """Every numeric field of ``r`` as a flat float array, the bounces' times and positions included."""
    import numpy as np
    out: dict[str, np.ndarray] = {}
    for f in dataclasses.fields(r):
        if f.name in NOT_COMPARED or f.name in OUTCOME_FIELDS or f.name == "bounces":
            continue
        value = getattr(r, f.name)
        if isinstance(value, (bool, str, tuple)):
            continue
        out[f.name] = np.atleast_1d(np.asarray(value, dtype=float))
    out["bounces.time"] = np.array([b.time for b in r.bounces], dtype=float)
    out["bounces.position"] = np.array([b.position for b in r.bounces], dtype=float).reshape(-1)
    return out


def _outcome(r: Rollout) -> dict[str, Any]:
    return {"status": r.status, "success": r.success, "safe": r.safe, "released": r.released,
            "bounces": [b.body for b in r.bounces], "flags": list(r.flags)}


def _difference(a: np.ndarray, b: np.ndarray) -> FieldDifference | None:
    """The largest difference of two equally long arrays (NaN equals NaN; NaN against a number is infinite)."""
    import numpy as np
    both_nan = np.isnan(a) & np.isnan(b)
    same = (a == b) | both_nan
    if same.all():
        return None
    with np.errstate(invalid="ignore"):
        gap = np.where(same, 0.0, np.abs(a - b))  # inf - inf and NaN against a number: NaN
    gap = np.where(np.isnan(gap), np.inf, gap)
    size = np.maximum(np.abs(np.nan_to_num(a)), np.abs(np.nan_to_num(b)))
    with np.errstate(invalid="ignore", divide="ignore"):
        relative = np.where(gap == 0, 0.0, gap / size)  # a difference from 0 is 100 %
    relative = np.where(np.isnan(relative), np.inf, relative)
    return FieldDifference(float(gap.max()), float(relative.max()), float((gap / np.maximum(1.0, size)).max()))


def compare(stored: Rollout, replayed: Rollout, tolerance: float = DEFAULT_TOLERANCE) -> Comparison:
    """How ``replayed`` differs from ``stored`` (see the module docstring)."""
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance must be a finite number >= 0, got {tolerance!r}")
    changes = []
    a_out, b_out = _outcome(stored), _outcome(replayed)
    for key, value in a_out.items():
        if b_out[key] != value:
            show = (lambda v: ", ".join(v) or "none") if isinstance(value, list) else repr
            changes.append(f"{key}: {show(value)} -> {show(b_out[key])}")
    largest: dict[str, FieldDifference] = {}
    a_num, b_num = _numbers(stored), _numbers(replayed)
    for name, a in a_num.items():
        b = b_num[name]
        if a.shape != b.shape:  # a different number of bounces: already an outcome change
            if a_out["bounces"] == b_out["bounces"]:
                largest[name] = FieldDifference(math.inf, math.inf, math.inf)
            continue
        d = _difference(a, b)
        if d is not None:
            largest[name] = d
    identical = not changes and not largest
    return Comparison(float(tolerance), 1, int(identical), largest, tuple(changes))


def compare_many(stored: Iterable[Rollout], replayed: Iterable[Rollout],
                 tolerance: float = DEFAULT_TOLERANCE, labels: Iterable[str] | None = None) -> Comparison:
    """:func:`compare` over pairs, pooled: the largest difference per field over all of them, every outcome change
    (prefixed with the pair's label, by default its index)."""
    stored, replayed = list(stored), list(replayed)
    if len(stored) != len(replayed):
        raise ValueError(f"{len(stored)} stored rollouts against {len(replayed)} replayed")
    names = list(labels) if labels is not None else [f"rollout {i}" for i in range(len(stored))]
    largest: dict[str, FieldDifference] = {}
    changes: list[str] = []
    n_identical = 0
    for label, a, b in zip(names, stored, replayed, strict=True):
        c = compare(a, b, tolerance)
        n_identical += c.n_identical
        changes += [f"{label}: {x}" for x in c.outcome_changes]
        for k, d in c.largest.items():
            old = largest.get(k)
            largest[k] = d if old is None else FieldDifference(*(max(x, y) for x, y in zip(
                (old.absolute, old.relative, old.scaled), (d.absolute, d.relative, d.scaled), strict=True)))
    return Comparison(float(tolerance), len(stored), n_identical, largest, tuple(changes))


def assert_same(stored: Rollout | Iterable[Rollout], replayed: Rollout | Iterable[Rollout],
                tolerance: float = DEFAULT_TOLERANCE) -> Comparison:
    """Raise :class:`AssertionError` with :meth:`Comparison.lines` unless ``replayed`` is ``stored`` within
    ``tolerance`` with the same outcome (one rollout each, or two lists); returns the comparison.

    For tests that compare a re-simulation with data recorded on another machine (``datasets/``): results of
    the same process or machine are compared bit for bit instead (``==``).
    """
    from .rollout import Rollout

    if isinstance(stored, Rollout) and isinstance(replayed, Rollout):
        comparison = compare(stored, replayed, tolerance)
    else:
        comparison = compare_many(stored, replayed, tolerance)  # type: ignore[arg-type]
    if not comparison.same:
        raise AssertionError("\n".join(comparison.lines()))
    return comparison
