"""Reading a store: :func:`open_store`, :class:`StoreReader` (queries over runs and rollouts) and :class:`RunInfo`.

Every column is read and decoded as the layout's table says (:data:`~.layout.COLUMNS`): a field of the
:class:`~beerpong_core.rollout.Rollout` is read back into that field, and :meth:`StoreReader.arrays` returns every
column that is a field, a derived value or the append's context.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np

from ..errors import StoreError
from ..rollout import N_PARAMS, Bounce, Rollout
from .faults import _H5_ERRORS, _Corrupt, _damaged
from .files import _check_store, _existing_file, _open_for_read, _opens_plainly, _require_complete, _require_hdf5
from .layout import (
    _CLOSED,
    _CLOSED_NORMALLY,
    _ENDED_BY_ERROR,
    _ERROR,
    _N_COMPLETE,
    _P,
    ARRAY_COLUMNS,
    BOOKKEEPING,
    COLUMNS,
    FIELD_COLUMNS,
    ROLLOUT_COLUMNS,
    Column,
    _run_id,
    _run_index,
)
from .lock import _WriterLock
from .recovery import repair
from .schema import CHECKED_COLUMNS, RunLayout, check_claim, check_runs, check_values, damaged

_CUP_TOLERANCE = 1e-6  # m, for a cup filter given as one distance
_COLUMN = {c.name: c for c in (*COLUMNS, *BOOKKEEPING)}
_DEFAULTS = {f.name: f.default for f in fields(Rollout)}


@dataclass(frozen=True)
class RunInfo:
    """One run of a store: its id, metadata (JSON attributes decoded) and complete rollouts."""

    run_id: str
    metadata: dict[str, Any] = field(repr=False)
    n_rollouts: int
    closed: bool = False  # the writer finished normally (False while written, after a crash, or after an error)
    error: str | None = None  # the error that ended the run, if one did (its rollouts until then are stored)
    checksums: bool = True  # its datasets carry Fletcher-32 checksums (runs written before them do not)


RunSelector = str | int | Iterable[str | int] | None
CupSelector = float | tuple[float, float] | None


def cup_mask(cup_y: np.ndarray, cup: CupSelector) -> np.ndarray:
    """Boolean (n,) mask of the cup distances ``cup_y`` (n,) that ``cup`` selects, as every query's filter does.

    ``cup``: None (all), a distance in m (matched within 1e-6) or an inclusive ``(low, high)`` range.
    """
    if cup is None:
        return np.ones(cup_y.shape, dtype=bool)
    if isinstance(cup, (tuple, list)):
        if len(cup) != 2:
            raise StoreError(f"a cup range must be (low, high), got {cup!r}", "pass cup=(low, high) in metres")
        low, high = float(cup[0]), float(cup[1])
        return (cup_y >= low - _CUP_TOLERANCE) & (cup_y <= high + _CUP_TOLERANCE)
    try:
        distance = float(cup)
    except (TypeError, ValueError):
        raise StoreError(
            f"cup must be a distance in metres or a (low, high) range, got {cup!r}", "pass e.g. cup=2.1"
        ) from None
    return np.abs(cup_y - distance) <= _CUP_TOLERANCE


def _read_problem(exc: BaseException, checksummed: bool) -> str:
    message = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)  # KeyError's str quotes
    text = message.splitlines()[0] if message else type(exc).__name__
    if checksummed and "filter returned failure" in text:
        return "its data fail their Fletcher-32 checksum: the bytes on disk were changed after they were written"
    if "checksum" in text:
        return f"its HDF5 metadata fail their checksum ({text})"
    return f"HDF5 cannot read it ({text})"


#: A SWMR reader reads a dataset again this many times in all before its failure counts as damage, pausing
#: ``LIVE_READ_PAUSE`` seconds and refreshing the dataset between attempts: a writer that appends a row
#: rewrites the dataset's last (compressed, checksummed) chunk, and a read that overlaps the rewrite can see
#: the chunk half written.  A damaged file fails every attempt, within ``LIVE_READ_ATTEMPTS * LIVE_READ_PAUSE``.
LIVE_READ_ATTEMPTS = 5
LIVE_READ_PAUSE = 0.02


class StoreReader:
    """Read access to a store; made by :func:`open_store`.  A context manager.

    Every query first refreshes the run's ``n_complete`` counter, so a reader
    kept open while a writer appends sees the new rollouts.  Runs created after
    the reader was opened are not seen; open the store again for those.
    """

    def __init__(self, file: h5py.File, path: Path, schema_version: int) -> None:
        self.recovered = False  # open_store recovered the file (a writer killed while adding a run) first
        self.being_written = False  # a writer held the file's lock when open_store opened it
        self._file: h5py.File | None = file
        self.path = path
        self.schema_version = schema_version
        self._swmr = bool(file.swmr_mode)
        self._layouts: dict[str, RunLayout] = {lay.run_id: lay for lay in check_runs(file, path)}

    # -------------------------------------------------------------- runs
    def _f(self) -> h5py.File:
        if self._file is None:
            raise StoreError(f"the reader of {self.path} is closed", "open the store again with open_store")
        return self._file

    def _groups(self) -> list[tuple[str, RunLayout]]:
        """(run id, layout) of every completely created run, in run order."""
        self._f()
        return list(self._layouts.items())

    @contextmanager
    def _reading(self, lay: RunLayout, name: str) -> Iterator[None]:
        """h5py's failures while reading dataset ``name`` of a run, as one StoreError naming both."""
        try:
            yield
        except StoreError:
            raise
        except (*_H5_ERRORS, TypeError) as exc:
            raise damaged(self.path, lay.run_id, f"dataset {name!r}", _read_problem(exc, lay.checksums)) from None

    def _dataset(self, lay: RunLayout, name: str) -> h5py.Dataset:
        ds = lay.datasets[name]
        if self._swmr:
            ds.refresh()  # a SWMR reader's view of a dataset a writer grows (a plain reader's file does not change)
        return ds

    def _rows(self, lay: RunLayout, name: str, stop: int, col: Column | None = None) -> np.ndarray:
        """Rows ``0 .. stop - 1`` of dataset ``name`` of a run, checked to exist and to fit before they are read."""
        with self._reading(lay, name):
            ds = self._dataset(lay, name)
            if ds.shape[0] < stop:
                raise damaged(self.path, lay.run_id, f"dataset {name!r}", f"it has {ds.shape[0]} rows where the run's "
                              f"counters need {stop}")
            col = col or _COLUMN.get(name)
            if col is not None:
                tail = tuple(lay.n_params if t == _P else t for t in col.tail)
                check_claim(stop, col, tail, ds.dtype.itemsize, name in lay.deflated, self.path.stat().st_size,
                            lay.run_id, self.path)
            return self._read(ds, slice(0, stop))

    def _read(self, ds: h5py.Dataset, rows: slice) -> np.ndarray:
        """``ds[rows]``; a SWMR reader tries again (``LIVE_READ_ATTEMPTS``) while a writer may be rewriting it."""
        for attempt in range(1, LIVE_READ_ATTEMPTS + 1):
            try:
                return ds[rows]
            except _H5_ERRORS:
                if not self._swmr or attempt == LIVE_READ_ATTEMPTS:
                    raise
                time.sleep(LIVE_READ_PAUSE)
                ds.refresh()
        raise AssertionError("unreachable")

    def _info(self, run_id: str, lay: RunLayout) -> RunInfo:
        n = int(self._rows(lay, _N_COMPLETE, 1)[0])
        code = int(self._rows(lay, _CLOSED, 1)[0])
        with self._reading(lay, "reward"):
            rows = self._dataset(lay, "reward").shape[0]
        if not 0 <= n <= rows:
            raise damaged(self.path, run_id, f"dataset {_N_COMPLETE!r}",
                          f"it says the run holds {n} rollouts, but its datasets have {rows} rows: its n_complete "
                          "counter is damaged",
                          "restore the file from a copy (the rows themselves may be intact: h5py can read them)")
        if code not in (0, _CLOSED_NORMALLY, _ENDED_BY_ERROR):
            raise damaged(self.path, run_id, f"dataset {_CLOSED!r}", f"it holds {code}, not 0, 1 or 2")
        error = None
        if code == _ENDED_BY_ERROR:
            error = "an error (message not stored)"
            if _ERROR in lay.present:
                with self._reading(lay, _ERROR):
                    length = self._dataset(lay, _ERROR).shape[0]
                error = self._rows(lay, _ERROR, length).tobytes().decode("utf-8", errors="replace") or error
        return RunInfo(run_id=run_id, metadata=dict(lay.metadata), n_rollouts=n, closed=code == _CLOSED_NORMALLY,
                       error=error, checksums=lay.checksums)

    def runs(self) -> list[RunInfo]:
        """Every run in the file, in order, with its current number of complete rollouts."""
        try:
            return [self._info(run_id, lay) for run_id, lay in self._groups()]
        except _H5_ERRORS as exc:
            raise _damaged(self.path, exc) from None

    def _select(
        self, run: RunSelector, learner: str | None, simulator_hash: str | None
    ) -> list[tuple[RunInfo, RunLayout]]:
        groups = self._groups()
        if run is not None:
            wanted = [run] if isinstance(run, (str, int)) else list(run)
            by_id = dict(groups)
            chosen: list[tuple[str, RunLayout]] = []
            for item in wanted:
                run_id = _run_id(item) if isinstance(item, int) else str(item)
                if run_id not in by_id:
                    have = ", ".join(r for r, _ in groups) or "none"
                    raise StoreError(f"{self.path} has no run {run_id!r}", f"pick one of the runs in the file: {have}")
                chosen.append((run_id, by_id[run_id]))
            groups = chosen
        out = []
        for run_id, lay in groups:
            info = self._info(run_id, lay)
            if learner is not None and info.metadata.get("learner") != learner:
                continue
            stored_hash = str(info.metadata.get("simulator_config_hash", ""))
            if simulator_hash is not None and not stored_hash.startswith(simulator_hash):
                continue
            out.append((info, lay))
        return out

    def _columns(self, lay: RunLayout, names: Iterable[str], n: int) -> dict[str, np.ndarray]:
        """The first ``n`` rows of per-rollout columns ``names`` and of those :func:`check_values` checks, checked.

        A column added to the layout after the run was written reads as its field's default.
        """
        out: dict[str, np.ndarray] = {}
        for name in dict.fromkeys([*CHECKED_COLUMNS, *names]):
            col = _COLUMN[name]
            if name not in lay.present:  # an added column (check_runs refused any other missing one)
                tail = tuple(lay.n_params if t == _P else t for t in col.tail)
                out[name] = np.full((n, *tail), _DEFAULTS.get(name, np.nan), dtype=col.dtype)
                continue
            out[name] = self._rows(lay, name, n)
        check_values(out, lay, self.path)
        return out

    # ----------------------------------------------------------- queries
    def rollouts(
        self,
        run: RunSelector = None,
        learner: str | None = None,
        cup: CupSelector = None,
        simulator_hash: str | None = None,
        with_trajectories: bool = False,
    ) -> list[Rollout]:
        """The complete rollouts matching every filter given, in file order.

        ``run``: a run id ("run-0001"), its number (1) or several of them;
        ``learner``: the learner name; ``cup``: a cup distance along y (m,
        matched within 1e-6) or an inclusive ``(low, high)`` range;
        ``simulator_hash``: the run's ``simulator_config_hash`` or a prefix of
        it.  Ball trajectories are read only with ``with_trajectories``.
        """
        out: list[Rollout] = []
        for _, _, _, rollouts in self._selected(run, learner, cup, simulator_hash, with_trajectories):
            out.extend(rollouts)
        return out

    def _selected(
        self, run: RunSelector, learner: str | None, cup: CupSelector, simulator_hash: str | None,
        with_trajectories: bool,
    ) -> Iterator[tuple[RunInfo, np.ndarray, dict[str, np.ndarray], list[Rollout]]]:
        """Per matching run: its info, the rows chosen (n_selected,), its per-rollout columns and their rollouts."""
        try:
            for info, lay in self._select(run, learner, simulator_hash):
                if info.n_rollouts == 0:
                    continue
                yield self._run_rollouts(info, lay, cup, with_trajectories)
        except _H5_ERRORS as exc:
            raise _damaged(self.path, exc) from None

    def _run_columns(self, info: RunInfo, lay: RunLayout, cup: CupSelector):
        """A run's per-rollout columns (every row), the rows ``cup`` selects (n_selected,), and its flat tables."""
        n = info.n_rollouts
        d = self._columns(lay, [c.name for c in ROLLOUT_COLUMNS], n)
        rows = np.flatnonzero(cup_mask(d["cup_position"][:, 1], cup))  # (n_selected,)
        n_bounce = int(d["bounce_start"][-1] + d["n_bounces"][-1])
        n_flag = int(d["flags_start"][-1] + d["flags_len"][-1])
        flat: dict[str, Any] = {}
        for name, length in (("bounces_time", n_bounce), ("bounces_position", n_bounce),
                             ("bounces_body", n_bounce), ("flags_json", n_flag)):
            with self._reading(lay, name):
                length = max(0, min(length, self._dataset(lay, name).shape[0]))  # _decode names rows beyond it
            flat[name] = self._rows(lay, name, length)
        return d, rows, flat

    def stored_rollouts(
        self,
        run: RunSelector = None,
        learner: str | None = None,
        cup: CupSelector = None,
        simulator_hash: str | None = None,
    ):
        """The complete rollouts matching every filter (as :meth:`rollouts`), as a
        :class:`~beerpong_core.store.stored_rollouts.StoredRollouts`: their columns read and checked now, each
        rollout built only when it is asked for (no trajectories)."""
        from .stored_rollouts import RunColumns, StoredRollouts

        parts = []
        try:
            for info, lay in self._select(run, learner, simulator_hash):
                if info.n_rollouts == 0:
                    continue
                d, rows, flat = self._run_columns(info, lay, cup)
                _check_offsets(self.path, info.run_id, d, rows, flat, len(lay.codes["bounces_body"]))
                parts.append(RunColumns(self.path, info.run_id, rows, d, flat, tuple(lay.codes["status"]),
                                        tuple(lay.codes["bounces_body"]), self._decode))
        except _H5_ERRORS as exc:
            raise _damaged(self.path, exc) from None
        return StoredRollouts(parts)

    def _run_rollouts(self, info: RunInfo, lay: RunLayout, cup: CupSelector, with_trajectories: bool):
        d, rows, flat = self._run_columns(info, lay, cup)
        read_trajectory = None
        if with_trajectories:
            with self._reading(lay, "trajectory"):
                ds = self._dataset(lay, "trajectory")

            def read_trajectory(t0: int, nt: int) -> np.ndarray:  # rows t0 .. t0 + nt - 1, or _Corrupt
                if nt < 0 or t0 + nt > ds.shape[0]:
                    raise _Corrupt(f"its trajectory (rows {t0} to {t0 + nt - 1}) lies outside the trajectory table "
                                   f"({ds.shape[0]} rows)")
                with self._reading(lay, "trajectory"):
                    return self._read(ds, slice(t0, t0 + nt)) if nt else np.zeros((0, 4), dtype=np.float32)
        statuses = lay.codes["status"]
        bodies = lay.codes["bounces_body"]
        out = []
        for i in rows:
            try:
                out.append(self._decode(d, int(i), flat, statuses, bodies, read_trajectory))
            except ValueError as exc:  # e.g. a bounce body name this code does not know
                raise StoreError(
                    f"{self.path}: run {info.run_id}, rollout {i} cannot be decoded: {exc}",
                    "upgrade beerpong-core (pip install -U beerpong-core)",
                ) from None
            except (_Corrupt, IndexError, KeyError) as exc:
                raise StoreError(
                    f"{self.path}: run {info.run_id}, rollout {i} is damaged: {exc}",
                    "restore the file from a copy",
                ) from None
        return info, rows, d, out

    @staticmethod
    def _decode(d, i, flat, statuses, bodies, read_trajectory) -> Rollout:
        """Rollout ``i`` of a run from its columns ``d`` and flat tables (its trajectory by ``read_trajectory``,
        if given); _Corrupt for an impossible index."""
        n_bounce, n_flag = len(flat["bounces_time"]), len(flat["flags_json"])
        b0, nb = int(d["bounce_start"][i]), int(d["n_bounces"][i])
        f0, nf = int(d["flags_start"][i]), int(d["flags_len"][i])
        if not (0 <= b0 and 0 <= nb and b0 + nb <= n_bounce):
            raise _Corrupt(f"its bounces (rows {b0} to {b0 + nb - 1}) lie outside the bounce table ({n_bounce} rows)")
        if not (0 <= f0 and 0 <= nf and f0 + nf <= n_flag):
            raise _Corrupt(f"its flags (bytes {f0} to {f0 + nf - 1}) lie outside the flag table ({n_flag} bytes)")
        body_codes = flat["bounces_body"][b0:b0 + nb]
        if np.any(body_codes >= len(bodies)):
            raise _Corrupt(f"a bounce body code is not one of the file's {len(bodies)} codes")
        kwargs: dict[str, Any] = {}
        for col in FIELD_COLUMNS:  # the record's fields kept one per dataset, as the layout says
            value = d[col.name][i]
            kwargs[col.name] = statuses[int(value)] if col.codes is not None else value
        kwargs["bounces"] = tuple(
            Bounce(time=flat["bounces_time"][j], position=flat["bounces_position"][j],
                   body=bodies[flat["bounces_body"][j]])
            for j in range(b0, b0 + nb)
        )
        try:
            flags = json.loads(flat["flags_json"][f0:f0 + nf].tobytes().decode("ascii"))
        except (ValueError, RecursionError):
            flags = None
        if not isinstance(flags, list) or not all(isinstance(x, str) for x in flags):
            raise _Corrupt(f"its flags (bytes {f0} to {f0 + nf - 1} of flags_json) are no JSON list of strings")
        kwargs["flags"] = tuple(flags)
        t0, nt = int(d["traj_start"][i]), int(d["traj_len"][i])
        if read_trajectory is not None and t0 >= 0:
            kwargs["ball_trajectory"] = read_trajectory(t0, nt)
        return Rollout(**kwargs)

    def arrays(
        self,
        run: RunSelector = None,
        learner: str | None = None,
        cup: CupSelector = None,
        simulator_hash: str | None = None,
    ) -> dict[str, np.ndarray]:
        """Columns of the matching rollouts (filters as :meth:`rollouts`), concatenated over runs.

        One key per column of the layout that is a field of the rollout, a
        value derived from it or the append's context
        (:data:`~beerpong_core.store.layout.ARRAY_COLUMNS`), with its stored
        shape over N rollouts: ``parameters`` (N, P), ``cup_position``,
        ``release_position``, ``release_velocity``, ``final_position`` (N, 3);
        ``reward``, ``d2``, ``delta``, ``dist2_*``, ``release_time``,
        ``end_time``, ``peak_torque_ratio``, ``saturated_time`` (N,) float;
        ``n_bounces``, ``iteration``, ``sample`` (N,) int; ``success`` (N,)
        bool; ``status`` (N,) str; and ``run`` (N,) int (the number in the run
        id), ``index`` (N,) int (row within its run).  Ragged fields (bounces,
        flags, trajectories) come with :meth:`rollouts` or :meth:`table`.
        """
        names = [c.name for c in ARRAY_COLUMNS]
        parts: dict[str, list[np.ndarray]] = {k: [] for k in names + ["run", "index"]}
        n_params: set[int] = set()
        try:
            for info, lay in self._select(run, learner, simulator_hash):
                n_params.add(lay.n_params)
                if info.n_rollouts == 0:
                    continue
                d = self._columns(lay, names, info.n_rollouts)
                rows = np.flatnonzero(cup_mask(d["cup_position"][:, 1], cup))  # (n_selected,)
                statuses = np.array(lay.codes["status"], dtype=object)
                for k in names:
                    parts[k].append(statuses[d[k][rows]] if _COLUMN[k].codes is not None else d[k][rows])
                parts["run"].append(np.full(rows.size, _run_index(info.run_id) or 0, dtype=np.int64))
                parts["index"].append(rows.astype(np.int64))
        except _H5_ERRORS as exc:
            raise _damaged(self.path, exc) from None
        if len(n_params) > 1:
            raise StoreError(
                f"the selected runs of {self.path} have different parameter lengths {sorted(n_params)}",
                "select runs of one policy (run=..., learner=... or simulator_hash=...)",
            )
        p = n_params.pop() if n_params else N_PARAMS
        out: dict[str, np.ndarray] = {}
        for k, chunks in parts.items():
            if chunks:
                out[k] = np.concatenate(chunks)
            elif k in _COLUMN:
                col = _COLUMN[k]
                tail = tuple(p if t == _P else t for t in col.tail)
                out[k] = np.zeros((0, *tail), dtype=object if col.codes is not None else col.dtype)
            else:
                out[k] = np.zeros(0, dtype=np.int64)
        for k in names:
            if _COLUMN[k].codes is not None:
                out[k] = out[k].astype(str)  # (N,) str
        return out

    def table(self, run: RunSelector = None, learner: str | None = None, cup: CupSelector = None) -> dict[str, list]:
        """One row per matching rollout, every per-rollout field a column: see :mod:`beerpong_core.store.export`."""
        from .export import rollout_table

        return rollout_table(self, run=run, learner=learner, cup=cup)

    def to_dataframe(self, run: RunSelector = None, learner: str | None = None, cup: CupSelector = None):
        """:meth:`table` as a pandas ``DataFrame`` (needs pandas: ``pip install pandas``)."""
        from .export import to_dataframe

        return to_dataframe(self, run=run, learner=learner, cup=cup)

    # ---------------------------------------------------------- lifetime
    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> StoreReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<StoreReader {self.path} ({'closed' if self._file is None else 'open'})>"


def _check_offsets(path: Path, run_id: str, d: dict[str, np.ndarray], rows: np.ndarray, flat: dict[str, np.ndarray],
                   n_bodies: int) -> None:
    """What :meth:`StoreReader._decode` checks of each rollout's place in the flat tables, for ``rows`` at once:
    a StoreError naming the first rollout whose bounces or flags lie outside them, or whose body code is unknown."""
    b0, nb = d["bounce_start"][rows], d["n_bounces"][rows]  # (m,) each
    f0, nf = d["flags_start"][rows], d["flags_len"][rows]
    bad = ((b0 < 0) | (nb < 0) | (b0 + nb > len(flat["bounces_time"])) | (f0 < 0) | (nf < 0)
           | (f0 + nf > len(flat["flags_json"])))  # (m,)
    if np.any(flat["bounces_body"] >= n_bodies):
        first_bad_bounce = int(np.flatnonzero(flat["bounces_body"] >= n_bodies)[0])
        bad |= (b0 <= first_bad_bounce) & (first_bad_bounce < b0 + nb)
    if bad.any():
        i = int(rows[np.flatnonzero(bad)[0]])
        raise StoreError(f"{path}: run {run_id}, rollout {i} is damaged: its bounces or flags lie outside the "
                         "run's tables, or name an unknown body", "restore the file from a copy")


def _reader(f: h5py.File, p: Path) -> StoreReader:
    """The reader of the open file ``f``, once its root and every run passed their checks (else ``f`` is closed)."""
    version = _check_store(f, p)
    try:
        return StoreReader(f, p, version)
    except (*_H5_ERRORS, TypeError) as exc:  # e.g. /runs itself unreadable (check_runs names what it can)
        f.close()
        raise _damaged(p, exc) from None
    except BaseException:
        f.close()
        raise


def open_store(path: str | os.PathLike[str], *, wait: float = 5.0, recover: bool = True) -> StoreReader:
    """Open the store at ``path`` for reading, once it is checked to be what the writer writes.

    Opens in SWMR read mode while a writer holds the file (so it can read
    while the writer appends), plainly otherwise; a file left by a killed
    writer opens too.  While a writer is creating a run (a short moment in
    which the file cannot be read) this waits up to ``wait`` seconds.
    Raises :class:`StoreError` for a missing file, a file that is not HDF5 or
    not a store, a newer schema, and any run whose attributes or datasets are
    not what the writer writes (docs/store-format.md, "What readers refuse").

    A file that no reader can open because a writer was killed while it was
    adding a run (HDF5's consistency flags set outside SWMR mode) is
    recovered first when no process holds its writer lock, as the next
    writer would (:func:`repair`; the reader's ``recovered`` says so); a
    file this process may not write stays an error naming the repair.  With ``recover=False`` (a reader that
    must never write, such as ``bp dashboard``) such a file is that error too.
    """
    p = _existing_file(path)
    _require_hdf5(p)
    _require_complete(p)
    recovered = False
    try:
        f = _open_for_read(p, wait)
    except StoreError:
        if not recover or _WriterLock.held_elsewhere(p) or not os.access(p, os.W_OK) or _opens_plainly(p):
            raise
        try:
            recovered = repair(p)
        except StoreError:
            recovered = False
        if not recovered:
            raise
        f = _open_for_read(p, wait)
    reader = _reader(f, p)
    reader.recovered = recovered
    reader.being_written = _WriterLock.held_elsewhere(p)
    return reader
