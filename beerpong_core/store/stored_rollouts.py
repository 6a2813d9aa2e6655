"""Stored rollouts held as their columns, each built as a :class:`~beerpong_core.rollout.Rollout` only when asked for.

A warm start from a bench's store is tens of thousands of rollouts, of which a learner fits on a few hundred:
:meth:`StoreReader.stored_rollouts <beerpong_core.store.StoreReader.stored_rollouts>` reads a run's columns
(arrays, in one read per dataset) and checks them, and :class:`StoredRollouts` is a ``Sequence[Rollout]`` over
them: ``len`` and the columns (:meth:`~StoredRollouts.arrays`, :meth:`~StoredRollouts.bounces`) cost no
objects, ``seq[i]`` builds rollout ``i``.  A learner that chooses on the columns builds only what it keeps;
one that iterates gets every rollout, as from a list.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, overload

import numpy as np

from ..errors import StoreError
from ..rollout import Rollout
from .faults import _Corrupt
from .layout import ARRAY_COLUMNS

__all__ = ["StoredRollouts", "RunColumns", "concat_rollouts"]


@dataclass
class RunColumns:
    """The rows ``rows`` of one run's per-rollout columns ``d`` and its flat tables ``flat`` (read and checked),
    with the code tables that decode them; ``decode(d, i, flat, statuses, bodies, None)`` builds row ``i``."""

    path: Path
    run_id: str
    rows: np.ndarray  # (m,) rows of the run selected
    d: dict[str, np.ndarray]
    flat: dict[str, np.ndarray]
    statuses: tuple[str, ...]
    bodies: tuple[str, ...]
    decode: Any

    def rollout(self, j: int) -> Rollout:
        i = int(self.rows[j])
        try:
            return self.decode(self.d, i, self.flat, self.statuses, self.bodies, None)
        except (_Corrupt, IndexError, KeyError, ValueError) as exc:
            raise StoreError(f"{self.path}: run {self.run_id}, rollout {i} is damaged: {exc}",
                             "restore the file from a copy") from None


class StoredRollouts(Sequence[Rollout]):
    """Rollouts of one or more runs (:class:`RunColumns`), in order, built one at a time on demand."""

    def __init__(self, parts: Sequence[RunColumns] = ()) -> None:
        self.parts = [p for p in parts if len(p.rows)]
        self._ends = np.cumsum([len(p.rows) for p in self.parts], dtype=np.int64)  # (parts,)
        self._arrays: dict[str, np.ndarray] | None = None

    @classmethod
    def concat(cls, seqs: Sequence[StoredRollouts]) -> StoredRollouts:
        return cls([p for s in seqs for p in s.parts])

    def __len__(self) -> int:
        return int(self._ends[-1]) if len(self._ends) else 0

    @overload
    def __getitem__(self, k: int) -> Rollout: ...

    @overload
    def __getitem__(self, k: slice) -> list[Rollout]: ...

    def __getitem__(self, k: int | slice) -> Rollout | list[Rollout]:
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        n = len(self)
        i = int(k) + n if int(k) < 0 else int(k)
        if not 0 <= i < n:
            raise IndexError(f"rollout {k} of {n}")
        part = int(np.searchsorted(self._ends, i, side="right"))
        start = int(self._ends[part - 1]) if part else 0
        return self.parts[part].rollout(i - start)

    def __iter__(self) -> Iterator[Rollout]:
        for p in self.parts:
            for j in range(len(p.rows)):
                yield p.rollout(j)

    def take(self, rows: Sequence[int] | np.ndarray) -> list[Rollout]:
        """The rollouts at ``rows`` (indices into this sequence), built."""
        return [self[int(i)] for i in rows]

    def arrays(self) -> dict[str, np.ndarray]:
        """The columns of every rollout, concatenated, as :meth:`StoreReader.arrays
        <beerpong_core.store.StoreReader.arrays>` gives them (one key per array column, with its shape over N
        rollouts; ``status`` as text), computed once."""
        if self._arrays is None:
            out: dict[str, list[np.ndarray]] = {c.name: [] for c in ARRAY_COLUMNS}
            for p in self.parts:
                for c in ARRAY_COLUMNS:
                    values = p.d[c.name][p.rows]
                    out[c.name].append(np.asarray(p.statuses, dtype=str)[values] if c.codes is not None else values)
            self._arrays = {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}
        return self._arrays

    def bounces(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The first ``k`` bounces of every rollout: times (N, k), positions (N, k, 3) and bodies (N, k) str,
        NaN and ``""`` where a rollout bounced fewer times."""
        times, positions, bodies = [], [], []
        for p in self.parts:
            start = p.d["bounce_start"][p.rows]  # (m,)
            count = p.d["n_bounces"][p.rows]  # (m,)
            t = np.full((len(p.rows), k), np.nan)
            x = np.full((len(p.rows), k, 3), np.nan)
            b = np.full((len(p.rows), k), "", dtype=object)
            names = np.asarray(p.bodies, dtype=object)
            for j in range(k):
                has = count > j  # (m,)
                at = start[has] + j
                t[has, j] = p.flat["bounces_time"][at]
                x[has, j] = p.flat["bounces_position"][at]
                b[has, j] = names[p.flat["bounces_body"][at]]
            times.append(t)
            positions.append(x)
            bodies.append(b)
        if not times:
            return np.zeros((0, k)), np.zeros((0, k, 3)), np.zeros((0, k), dtype=object)
        return np.concatenate(times), np.concatenate(positions), np.concatenate(bodies)


def concat_rollouts(first: Sequence[Rollout], more: Sequence[Rollout]) -> Sequence[Rollout]:
    """``first`` followed by ``more``, without building stored rollouts that neither has built: two
    :class:`StoredRollouts` stay columns, an empty one gives the other as it is; otherwise a list."""
    if not len(first):
        return more
    if not len(more):
        return first
    if isinstance(first, StoredRollouts) and isinstance(more, StoredRollouts):
        return StoredRollouts.concat([first, more])
    return [*first, *more]
