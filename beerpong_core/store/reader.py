"""Reading a store: :func:`open_store`, :class:`StoreReader` (queries over runs and rollouts) and :class:`RunInfo`."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Iterable, Sequence

import h5py
import numpy as np

from ..errors import StoreError
from ..rollout import N_PARAMS, Bounce, Rollout
from .faults import _H5_ERRORS, _Corrupt, _damaged
from .files import _check_store, _existing_file, _open_for_read, _opens_plainly, _require_complete, _require_hdf5
from .layout import (
    BODY_NAMES,
    SCHEMA_VERSION,
    STATUS_NAMES,
    _ADDED_COLUMNS,
    _CLOSED,
    _CLOSED_NORMALLY,
    _ENDED_BY_ERROR,
    _ERROR,
    _JSON_ATTRS,
    _N_COMPLETE,
    _ROLLOUT_COLUMNS,
    _attr_str,
    _check_schema,
    _run_id,
    _run_index,
)
from .lock import _WriterLock
from .recovery import repair


_CUP_TOLERANCE = 1e-6  # m, for a cup filter given as one distance


@dataclass(frozen=True)
class RunInfo:
    """One run of a store: its id, metadata (JSON attributes decoded) and complete rollouts."""

    run_id: str
    metadata: dict[str, Any] = field(repr=False)
    n_rollouts: int
    closed: bool = False  # the writer finished normally (False while written, after a crash, or after an error)
    error: str | None = None  # the error that ended the run, if one did (its rollouts until then are stored)


RunSelector = str | int | Iterable[str | int] | None
CupSelector = float | tuple[float, float] | None


class StoreReader:
    """Read access to a store; made by :func:`open_store`.  A context manager.

    Every query first refreshes the run's ``n_complete`` counter, so a reader
    kept open while a writer appends sees the new rollouts.  Runs created after
    the reader was opened are not seen; open the store again for those.
    """

    def __init__(self, file: h5py.File, path: Path, schema_version: int) -> None:
        self.recovered = False  # open_store recovered the file (a writer killed while adding a run) first
        self._file: h5py.File | None = file
        self.path = path
        self.schema_version = schema_version

    # -------------------------------------------------------------- runs
    def _f(self) -> h5py.File:
        if self._file is None:
            raise StoreError(f"the reader of {self.path} is closed", "open the store again with open_store")
        return self._file

    def _groups(self) -> list[tuple[str, h5py.Group]]:
        """(run id, group) of every completely created run, in run order."""
        runs = self._f().get("runs")
        if runs is None:
            return []
        out = []
        for name in sorted(runs, key=lambda n: (_run_index(n) is None, _run_index(n) or 0, n)):
            group = runs[name]
            if isinstance(group, h5py.Group) and _N_COMPLETE in group:
                out.append((name, group))
        return out

    def _info(self, run_id: str, group: h5py.Group) -> RunInfo:
        meta: dict[str, Any] = {}
        for key, value in group.attrs.items():
            if isinstance(value, (bytes, str)):
                value = _attr_str(value)
                if key in _JSON_ATTRS:
                    value = json.loads(value)
            elif isinstance(value, np.generic):
                value = value.item()
            meta[key] = value
        _check_schema(meta.get("schema_version", SCHEMA_VERSION), f"run {run_id} of {self.path}")
        counter = group[_N_COMPLETE]
        closed = group[_CLOSED]
        counter.refresh()
        closed.refresh()
        n = int(counter[0])
        rows = group["reward"]
        rows.refresh()
        if not 0 <= n <= rows.shape[0]:
            raise StoreError(
                f"run {run_id} of {self.path} says it holds {n} rollouts, but its datasets have {rows.shape[0]} rows: "
                "its n_complete counter is damaged",
                "restore the file from a copy (the rows themselves may be intact: h5py can read them)",
            )
        code = int(closed[0])
        error = None
        if code == _ENDED_BY_ERROR:
            error = "an error (message not stored)"
            if _ERROR in group:
                ds = group[_ERROR]
                ds.refresh()
                error = ds[:].tobytes().decode("utf-8", errors="replace") or error
        return RunInfo(run_id=run_id, metadata=meta, n_rollouts=n, closed=code == _CLOSED_NORMALLY, error=error)

    def runs(self) -> list[RunInfo]:
        """Every run in the file, in order, with its current number of complete rollouts."""
        try:
            return [self._info(run_id, group) for run_id, group in self._groups()]
        except _H5_ERRORS as exc:
            raise _damaged(self.path, exc) from None

    def _select(
        self, run: RunSelector, learner: str | None, simulator_hash: str | None
    ) -> list[tuple[RunInfo, h5py.Group]]:
        groups = self._groups()
        if run is not None:
            wanted = [run] if isinstance(run, (str, int)) else list(run)
            by_id = dict(groups)
            chosen: list[tuple[str, h5py.Group]] = []
            for item in wanted:
                run_id = _run_id(item) if isinstance(item, int) else str(item)
                if run_id not in by_id:
                    have = ", ".join(r for r, _ in groups) or "none"
                    raise StoreError(f"{self.path} has no run {run_id!r}", f"pick one of the runs in the file: {have}")
                chosen.append((run_id, by_id[run_id]))
            groups = chosen
        out = []
        for run_id, group in groups:
            info = self._info(run_id, group)
            if learner is not None and info.metadata.get("learner") != learner:
                continue
            stored_hash = str(info.metadata.get("simulator_config_hash", ""))
            if simulator_hash is not None and not stored_hash.startswith(simulator_hash):
                continue
            out.append((info, group))
        return out

    @staticmethod
    def _cup_mask(cup_y: np.ndarray, cup: CupSelector) -> np.ndarray:
        """Boolean (n,) mask of rows whose cup distance (y) matches ``cup``."""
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

    def _read(self, group: h5py.Group, names: Sequence[str], n: int) -> dict[str, np.ndarray]:
        """The first ``n`` rows of per-rollout datasets ``names`` (NaN for a column added after the run was written)."""
        out = {}
        for name in names:
            if name in _ADDED_COLUMNS and name not in group:
                out[name] = np.full(n, np.nan)
                continue
            ds = group[name]
            ds.refresh()
            out[name] = ds[:n]
        return out

    @staticmethod
    def _codes(ds: h5py.Dataset, fallback: tuple[str, ...]) -> list[str]:
        codes = ds.attrs.get("codes")
        return list(json.loads(_attr_str(codes))) if codes is not None else list(fallback)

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
        try:
            out: list[Rollout] = []
            for info, group in self._select(run, learner, simulator_hash):
                out.extend(self._run_rollouts(info, group, cup, with_trajectories))
            return out
        except _H5_ERRORS as exc:
            raise _damaged(self.path, exc) from None

    def _run_rollouts(
        self, info: RunInfo, group: h5py.Group, cup: CupSelector, with_trajectories: bool
    ) -> list[Rollout]:
        n = info.n_rollouts
        if n == 0:
            return []
        d = self._read(group, [c.name for c in _ROLLOUT_COLUMNS], n)
        rows = np.flatnonzero(self._cup_mask(d["cup_position"][:, 1], cup))  # (n_selected,)
        n_bounce = int(d["bounce_start"][-1] + d["n_bounces"][-1])
        n_flag = int(d["flags_start"][-1] + d["flags_len"][-1])
        flat = {}
        for name, length in (("bounces_time", n_bounce), ("bounces_position", n_bounce),
                             ("bounces_body", n_bounce), ("flags_json", n_flag)):
            ds = group[name]
            ds.refresh()
            flat[name] = ds[:length]
        trajectory = group["trajectory"]
        if with_trajectories:
            trajectory.refresh()
        statuses = self._codes(group["status"], STATUS_NAMES)
        bodies = self._codes(group["bounces_body"], BODY_NAMES)
        out = []
        for i in rows:
            try:
                out.append(self._decode(d, i, flat, statuses, bodies, trajectory, with_trajectories,
                                        (len(flat["bounces_time"]), len(flat["flags_json"]))))
            except ValueError as exc:  # e.g. a status name this code does not know
                raise StoreError(
                    f"rollout {i} of run {info.run_id} in {self.path} cannot be decoded: {exc}",
                    "upgrade beerpong-core (pip install -U beerpong-core)",
                ) from None
            except (_Corrupt, IndexError, KeyError, UnicodeDecodeError) as exc:
                raise StoreError(
                    f"rollout {i} of run {info.run_id} in {self.path} is damaged: {exc}",
                    "restore the file from a copy; the other runs may still be read with run=...",
                ) from None
        return out

    @staticmethod
    def _decode(d, i, flat, statuses, bodies, trajectory, with_trajectories, flat_rows) -> Rollout:
        """Rollout ``i`` of a run from its columns ``d`` and flat tables; _Corrupt for an impossible index."""
        n_bounce, n_flag = flat_rows
        b0, nb = int(d["bounce_start"][i]), int(d["n_bounces"][i])
        f0, nf = int(d["flags_start"][i]), int(d["flags_len"][i])
        code = int(d["status"][i])
        if not (0 <= b0 and 0 <= nb and b0 + nb <= n_bounce):
            raise _Corrupt(f"its bounces (rows {b0} to {b0 + nb - 1}) lie outside the bounce table ({n_bounce} rows)")
        if not (0 <= f0 and 0 <= nf and f0 + nf <= n_flag):
            raise _Corrupt(f"its flags (bytes {f0} to {f0 + nf - 1}) lie outside the flag table ({n_flag} bytes)")
        if not 0 <= code < len(statuses):
            raise _Corrupt(f"status code {code} is not one of the file's {len(statuses)} codes")
        body_codes = flat["bounces_body"][b0:b0 + nb]
        if np.any(body_codes >= len(bodies)):
            raise _Corrupt(f"a bounce body code is not one of the file's {len(bodies)} codes")
        bounces = tuple(
            Bounce(time=flat["bounces_time"][j], position=flat["bounces_position"][j],
                   body=bodies[flat["bounces_body"][j]])
            for j in range(b0, b0 + nb)
        )
        flags = tuple(json.loads(flat["flags_json"][f0:f0 + nf].tobytes().decode("utf-8")))
        traj = None
        t0, nt = int(d["traj_start"][i]), int(d["traj_len"][i])
        if with_trajectories and t0 >= 0:
            traj = trajectory[t0:t0 + nt] if nt else np.zeros((0, 4), dtype=np.float32)
        return Rollout(
            parameters=d["parameters"][i],
            cup_position=d["cup_position"][i],
            reward=d["reward"][i],
            status=statuses[code],
            success=d["success"][i],
            delta=d["delta"][i],
            dist2_bottom=d["dist2_bottom"][i],
            dist2_mid=d["dist2_mid"][i],
            dist2_top=d["dist2_top"][i],
            bounces=bounces,
            release_time=d["release_time"][i],
            release_position=d["release_position"][i],
            release_velocity=d["release_velocity"][i],
            final_position=d["final_position"][i],
            end_time=d["end_time"][i],
            peak_torque_ratio=d["peak_torque_ratio"][i],
            saturated_time=d["saturated_time"][i],
            flags=flags,
            ball_trajectory=traj,
        )

    def arrays(
        self,
        run: RunSelector = None,
        learner: str | None = None,
        cup: CupSelector = None,
        simulator_hash: str | None = None,
    ) -> dict[str, np.ndarray]:
        """Columns of the matching rollouts (filters as :meth:`rollouts`), concatenated over runs.

        Keys and shapes (N rollouts): ``parameters`` (N, P), ``cup_position``,
        ``release_position``, ``release_velocity``, ``final_position`` (N, 3);
        ``reward``, ``d2``, ``delta``, ``dist2_bottom``, ``dist2_mid``,
        ``dist2_top``, ``release_time``, ``end_time``, ``peak_torque_ratio``,
        ``saturated_time`` (N,) float; ``n_bounces`` (N,) int; ``success``
        (N,) bool; ``status`` (N,) str; ``run`` (N,) int (the number in the
        run id), ``index`` (N,) int (row within its run), ``iteration``,
        ``sample`` (N,) int.  Ragged fields (bounces, flags, trajectories)
        come with :meth:`rollouts` or :meth:`table`.
        """
        names = ["parameters", "cup_position", "reward", "d2", "success", "status", "iteration", "sample",
                 "delta", "dist2_bottom", "dist2_mid", "dist2_top", "n_bounces", "release_time", "release_position",
                 "release_velocity", "final_position", "end_time", "peak_torque_ratio", "saturated_time"]
        parts: dict[str, list[np.ndarray]] = {k: [] for k in names + ["run", "index"]}
        n_params: set[int] = set()
        try:
            for info, group in self._select(run, learner, simulator_hash):
                n = info.n_rollouts
                n_params.add(int(group["parameters"].shape[1]))
                d = self._read(group, names, n)
                rows = np.flatnonzero(self._cup_mask(d["cup_position"][:, 1], cup))  # (n_selected,)
                statuses = np.array(self._codes(group["status"], STATUS_NAMES), dtype=object)
                bad = np.flatnonzero(d["status"][rows] >= len(statuses))
                if bad.size:
                    raise StoreError(
                        f"rollout {int(rows[bad[0]])} of run {info.run_id} in {self.path} is damaged: status code "
                        f"{int(d['status'][rows[bad[0]]])} is not one of the file's {len(statuses)} codes",
                        "restore the file from a copy; the other runs may still be read with run=...")
                for k in names:
                    parts[k].append(statuses[d[k][rows]] if k == "status" else d[k][rows])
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
        empty = {
            "parameters": np.zeros((0, p)), "success": np.zeros(0, dtype=bool), "status": np.zeros(0, dtype=object),
            **{k: np.zeros((0, 3)) for k in ("cup_position", "release_position", "release_velocity", "final_position")},
            **{k: np.zeros(0) for k in ("reward", "d2", "delta", "dist2_bottom", "dist2_mid", "dist2_top",
                                        "release_time", "end_time", "peak_torque_ratio", "saturated_time")},
        }
        out: dict[str, np.ndarray] = {}
        for k, chunks in parts.items():
            out[k] = np.concatenate(chunks) if chunks else empty.get(k, np.zeros(0, dtype=np.int64))
        out["status"] = out["status"].astype(str)  # (N,) str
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

    def __enter__(self) -> "StoreReader":
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<StoreReader {self.path} ({'closed' if self._file is None else 'open'})>"


def open_store(path: str | os.PathLike[str], *, wait: float = 5.0) -> StoreReader:
    """Open the store at ``path`` for reading.

    Opens in SWMR read mode, so files being written and files left by a
    killed writer open.  While a writer is creating a run (a short moment in
    which the file cannot be read) this waits up to ``wait`` seconds.
    Raises :class:`StoreError` for a missing file, a file that is not HDF5 or
    not a store, or a newer schema.

    A file that no reader can open because a writer was killed while it was
    adding a run (HDF5's consistency flags set outside SWMR mode) is
    recovered first when no process holds its writer lock, as the next
    writer would (:func:`repair`; the reader's ``recovered`` says so); a
    file this process may not write stays an error naming the repair.
    """
    p = _existing_file(path)
    _require_hdf5(p)
    _require_complete(p)
    recovered = False
    try:
        f = _open_for_read(p, wait)
    except StoreError:
        if _WriterLock.held_elsewhere(p) or not os.access(p, os.W_OK) or _opens_plainly(p):
            raise
        try:
            recovered = repair(p)
        except StoreError:
            recovered = False
        if not recovered:
            raise
        f = _open_for_read(p, wait)
    reader = StoreReader(f, p, _check_store(f, p))
    reader.recovered = recovered
    return reader
