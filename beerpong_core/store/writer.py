"""Writing runs: :class:`RolloutStore` (the entry points) and :class:`RunWriter` (appends one run's rollouts).

:meth:`RolloutStore.create_run` builds a new store under a temporary name and
publishes it once complete and in SWMR mode (``_publish``), or adds a run to
an existing store (recovering it first if a killed writer left it); either way
the run's group and every dataset are created (``_create_run_group``) before
the first rollout.
"""

from __future__ import annotations

import datetime
import json
import math
import operator
import os
import socket
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np

from .. import __version__
from ..errors import StoreError
from ..rollout import N_PARAMS, Rollout
from . import faults
from .faults import _disk_error
from .files import (
    _check_store,
    _existing_file,
    _open_for_append,
    _open_for_read,
    _opens_plainly,
    _remove_stale_creating_files,
    _require_complete,
    _require_hdf5,
    _require_room,
)
from .layout import (
    _BODY_CODE,
    _CHUNK_ROWS,
    _CLOSED,
    _CLOSED_NORMALLY,
    _ENDED_BY_ERROR,
    _ERROR,
    _ERROR_BYTES,
    _LIBVER,
    _N_COMPLETE,
    _P,
    _TABLE_ROWS,
    BOOKKEEPING,
    COLUMNS,
    FORMAT,
    ROLLOUT_COLUMNS,
    SCHEMA_VERSION,
    _attr_str,
    _run_id,
    _run_index,
    _to_json,
    config_hash,
    dataset_options,
    text_attr,
)
from .lock import _WriterLock
from .recovery import repair

_CODE = {c.name: {name: code for code, name in enumerate(c.codes)} for c in ROLLOUT_COLUMNS if c.codes is not None}


def _validate_name(value: Any, what: str) -> str:
    if not isinstance(value, str) or not value:
        raise StoreError(f"{what} must be a non-empty string, got {value!r}", f"pass the registered {what} name")
    return value


class RunWriter:
    """Appends rollouts to one run of a store; made by :meth:`RolloutStore.create_run`.

    A context manager: leaving the ``with`` block marks the run closed and
    closes the file.  Every :meth:`append` is durable against the writer
    process being killed once it returns.
    """

    def __init__(self, file: h5py.File, group: h5py.Group, lock: _WriterLock, path: Path, n_params: int) -> None:
        self._file: h5py.File | None = file
        self._group = group
        self._lock = lock
        self.path = path
        self.run_id: str = group.name.rsplit("/", 1)[-1]
        self.n_params = n_params
        self.recovered = False  # the file was left by a killed writer and recovered before this run (create_run)
        self._failed: StoreError | None = None  # a write failed (a full disk): nothing more is written
        self._ds: dict[str, h5py.Dataset] = {c.name: group[c.name] for c in COLUMNS}
        self._n_complete: h5py.Dataset = group[_N_COMPLETE]  # (1,) int64
        self._closed: h5py.Dataset = group[_CLOSED]  # (1,) uint8
        # Rows in use of each table; the datasets may be longer after a failed append.
        self._rows = {"rollout": 0, "bounce": 0, "trajectory": 0, "flags": 0}

    @property
    def n_rollouts(self) -> int:
        """Rollouts appended (and flushed) so far."""
        return self._rows["rollout"]

    def append(self, rollout: Rollout, *, iteration: int, sample: int) -> None:
        """Append one rollout (of learner update ``iteration``, index ``sample`` in its batch) and flush it."""
        self.append_many([rollout], iteration=iteration, samples=[sample])

    def append_many(self, rollouts: Sequence[Rollout], *, iteration: int, samples: Sequence[int] | None = None) -> None:
        """Append a batch of rollouts of learner update ``iteration`` (``samples``: their indices in the batch,
        default 0, 1, ...) and flush them together.

        Crash safety as for :meth:`append`: the rows are written and flushed
        before the run's counter says they exist, so a kill leaves either the
        whole batch or none of it (and every earlier rollout).  One resize and
        one write per dataset and two flushes for the batch, instead of for
        every rollout: a 20-rollout batch is stored about ten times faster.
        """
        if self._file is None:
            raise StoreError(
                f"run {self.run_id} of {self.path} is closed", "start a new run with RolloutStore.create_run"
            )
        rollouts = list(rollouts)
        samples = list(range(len(rollouts))) if samples is None else [operator.index(k) for k in samples]
        if len(samples) != len(rollouts):
            raise ValueError(f"{len(rollouts)} rollouts but {len(samples)} sample indices")
        if not rollouts:
            return
        # Encode everything before the first write, so a bad rollout writes nothing.
        rows = dict(self._rows)
        encoded = [self._encode(r, rows, operator.index(iteration), k) for r, k in zip(rollouts, samples, strict=True)]
        if self._failed is not None:
            raise self._failed
        i0, n = self._rows["rollout"], len(rollouts)
        try:
            for name in encoded[0][0]:  # the per-rollout datasets
                ds = self._ds[name]
                ds.resize(i0 + n, axis=0)
                ds[i0:i0 + n] = np.array([e[0][name] for e in encoded])
            start = self._rows
            for name, key, part in (("bounces_time", "bounce", 1), ("bounces_position", "bounce", 2),
                                    ("bounces_body", "bounce", 3), ("flags_json", "flags", 4)):
                self._write_flat(name, start[key], np.concatenate([e[part] for e in encoded]))
            trajectories = [e[5] for e in encoded if e[5] is not None]
            if trajectories:
                self._write_flat("trajectory", start["trajectory"], np.concatenate(trajectories))
            self._file.flush()  # all rows on disk before the counter says they exist
            self._n_complete[0] = i0 + n
            self._n_complete.flush()
        except (OSError, RuntimeError) as exc:
            self._failed = self._write_failure(exc, i0, n)
            raise self._failed from None
        self._rows = rows

    def _encode(self, rollout: Rollout, rows: dict[str, int], iteration: int, sample: int):
        """``(row values, bounce times, bounce positions, bodies, flag bytes, trajectory)`` of one rollout, at
        the rows ``rows`` names; advances ``rows`` past it.  Raises before anything is written."""
        if not isinstance(rollout, Rollout):
            raise TypeError(f"expected a Rollout, got {type(rollout).__name__}")
        if rollout.parameters.shape != (self.n_params,):
            raise StoreError(
                f"the rollout has {rollout.parameters.size} parameters but run {self.run_id} of {self.path} "
                f"stores {self.n_params}",
                "store rollouts of one policy per run: create a new run with n_params="
                f"{rollout.parameters.size} for this policy",
            )
        self._refuse_impossible(rollout)
        bodies = np.array([_BODY_CODE[b.body] for b in rollout.bounces], dtype=np.uint8)  # (n_bounces,)
        bounce_times = np.array([b.time for b in rollout.bounces], dtype=np.float64)  # (n_bounces,)
        bounce_pos = np.array([b.position for b in rollout.bounces], dtype=np.float64).reshape(-1, 3)  # (n_bounces, 3)
        flags = np.frombuffer(json.dumps(list(rollout.flags), ensure_ascii=True).encode("ascii"), dtype=np.uint8)
        traj = rollout.ball_trajectory  # (k, 4) float32 or None
        values: dict[str, Any] = {}
        for col in ROLLOUT_COLUMNS:  # the record's fields and derived values as the layout lists them
            if col.role in ("field", "derived"):
                value = getattr(rollout, col.name)
                values[col.name] = _CODE[col.name][value] if col.codes is not None else value
        values.update(
            bounce_start=rows["bounce"], flags_start=rows["flags"], flags_len=flags.size,
            traj_start=-1 if traj is None else rows["trajectory"], traj_len=0 if traj is None else traj.shape[0],
            iteration=iteration, sample=sample,
        )
        rows["rollout"] += 1
        rows["bounce"] += len(bodies)
        rows["trajectory"] += 0 if traj is None else traj.shape[0]
        rows["flags"] += flags.size
        return values, bounce_times, bounce_pos, bodies, flags, traj

    def _write_failure(self, exc: BaseException, row: int, n: int = 1) -> StoreError:
        """The one-line error for a write that failed; the file is written no more from here on."""
        what = f"rollout {row + 1}" if n == 1 else f"rollouts {row + 1}-{row + n}"
        return _disk_error(exc, f"{what} could not be written to {self.path}; the {row} rollouts before "
                                f"{'it' if n == 1 else 'them'} are stored and readable",
                           "then run again: a new run is added to the file")

    def _refuse_impossible(self, rollout: Rollout) -> None:
        """StoreError for a rollout no correct simulator returns: the run stops there, the rows before it kept.

        A reward outside [0, 1] or not finite, a cup position that is not
        finite, or parameters that are not finite although the status says
        ``ok``: a bug in the simulator plugin, named in the message.  The run
        stops rather than storing data that a learner or a later warm start
        would take for real.
        """
        problems = []
        if not (math.isfinite(rollout.reward) and 0.0 <= rollout.reward <= 1.0):
            problems.append(f"reward {rollout.reward!r} (the paper's reward lies in [0, 1])")
        if not np.all(np.isfinite(rollout.cup_position)):
            problems.append(f"cup position {rollout.cup_position.tolist()}")
        if rollout.status == "ok" and not np.all(np.isfinite(rollout.parameters)):
            problems.append("non-finite parameters with status 'ok'")
        if problems:
            plugin = _attr_str(self._group.attrs.get("simulator", "?"))
            raise StoreError(
                f"simulator plugin {plugin!r} returned an impossible rollout ({'; '.join(problems)}); it was not "
                f"stored and the run stops here, its {self.n_rollouts} earlier rollouts kept",
                f"this is a bug in the {plugin!r} simulator plugin: report it to its authors",
            )

    def _write_flat(self, name: str, start: int, data: np.ndarray) -> None:
        """Write ``data`` at rows ``start ..`` of flat table ``name``, growing it as needed."""
        ds = self._ds[name]
        end = start + data.shape[0]
        if ds.shape[0] < end:
            ds.resize(end, axis=0)
        if data.shape[0]:
            ds[start:end] = data

    def close(self, error: str | None = None) -> None:
        """Mark the run closed (or ended by ``error``), close the file and release the writer lock (idempotent)."""
        if self._file is None:
            return
        if self._failed is not None:  # the disk refused a write: any further flush would fail (and HDF5 may crash)
            self._abandon()
            return
        try:
            if error is not None and _ERROR in self._group:
                message = np.frombuffer(error.encode("utf-8")[:_ERROR_BYTES], dtype=np.uint8)
                ds = self._group[_ERROR]
                ds.resize(message.size, axis=0)
                ds[:] = message
                self._file.flush()
            self._closed[0] = _CLOSED_NORMALLY if error is None else _ENDED_BY_ERROR
            self._file.flush()
            self._file.close()
        finally:
            self._file = None
            self._lock.release()

    def _abandon(self) -> None:
        """Let go of the file without flushing it again (its last complete state is on disk) and of the lock.

        HDF5 cannot close a file whose writes fail: every close, and every
        deallocation of its dataset handles, retries the write and fails
        (measured: tracebacks from h5py's finalisers, then a segmentation
        fault at exit).  So the handles are kept alive (``faults._ABANDONED``) and a
        process that must end cleanly ends with :func:`exit_after_write_failure`.
        """
        faults._ABANDONED.append((self._file, self._ds, self._group, self._n_complete, self._closed))
        self._file = None
        self._lock.release()

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc is None or isinstance(exc, (KeyboardInterrupt, GeneratorExit)):
            self.close()
            return
        try:
            self.close(error=f"{type(exc).__name__}: {exc}".strip())  # releases the lock whatever happens
        except Exception:  # noqa: BLE001 - the file failed (a full disk): the error being raised is the one to see
            pass

    def __repr__(self) -> str:
        state = "closed" if self._file is None else "open"
        return f"<RunWriter {self.path}:{self.run_id} {self.n_rollouts} rollouts, {state}>"


def _create_run_group(f: h5py.File, attrs: Mapping[str, Any], n_params: int) -> h5py.Group:
    """Create the next ``/runs/run-NNNN`` group with its attributes and every dataset."""
    runs = f.require_group("runs")
    used = [i for i in (_run_index(name) for name in runs) if i is not None]
    group = runs.create_group(_run_id(max(used, default=-1) + 1))
    for key, value in attrs.items():
        group.attrs[key] = text_attr(value) if isinstance(value, str) else value
    for col in COLUMNS:
        tail = tuple(n_params if t == _P else t for t in col.tail)
        ds = group.create_dataset(
            col.name, shape=(0, *tail), maxshape=(None, *tail), chunks=(_CHUNK_ROWS[col.table], *tail),
            dtype=col.dtype, **dataset_options(col),
        )
        ds.attrs["units"] = text_attr(col.units)
        ds.attrs["description"] = text_attr(col.description)
        ds.attrs["rows"] = text_attr(_TABLE_ROWS[col.table])
        if col.codes is not None:
            ds.attrs["codes"] = text_attr(json.dumps(list(col.codes)))
    # The counters last: a run group is complete once n_complete exists.
    for col in sorted(BOOKKEEPING, key=lambda c: c.name == _N_COMPLETE):
        one = col.name != _ERROR  # n_complete and closed: shape (1,); error: (k,)
        ds = group.create_dataset(col.name, shape=(1,) if one else (0,), maxshape=(1,) if one else (None,),
                                  chunks=(1,) if one else (256,), dtype=col.dtype, **dataset_options(col))
        ds.attrs["units"] = text_attr(col.units)
        ds.attrs["description"] = text_attr(col.description)
    return group


def _publish(tmp: Path, path: Path) -> None:
    """Give the finished file ``tmp`` its name ``path`` without replacing a file that appeared meanwhile."""
    raced = StoreError(f"{path} was created by another process meanwhile", "retry; the run will be added to it")
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise raced from None
    except OSError:  # no hard links on this file system
        if path.exists():
            raise raced from None
        os.rename(tmp, path)
        return
    tmp.unlink()


class RolloutStore:
    """Where runs are written: :meth:`create_run` (reading is :func:`~.reader.open_store`, recovery :func:`repair`)."""

    @staticmethod
    def create_run(
        path: str | os.PathLike[str],
        *,
        learner: str,
        learner_params: Mapping[str, Any],
        scenario: str,
        scenario_config: Mapping[str, Any],
        simulator: str,
        simulator_config: Mapping[str, Any],
        seed: int | None,
        extra: Mapping[str, Any] | None = None,
        n_params: int = N_PARAMS,
        wait: float = 5.0,
        spec: Mapping[str, Any] | None = None,
    ) -> RunWriter:
        """Start a new run in the store at ``path`` (created if missing) and return its writer.

        An existing store gets an additional run; nothing is overwritten.  An
        existing file that is not a beerpong store is a :class:`StoreError`.
        ``n_params`` is the length of every rollout's parameter vector in this
        run.  ``wait`` (s) is how long to wait for readers holding the file
        open to close it before giving up.  Only one writer may write a file at
        a time.  ``spec``: what the run was asked to be (the experiment's run
        spec as a JSON-able dict), stored as the run's ``spec`` attribute and
        read back as ``RunInfo.metadata["spec"]`` (None when not given).
        """
        p = Path(path)
        if operator.index(n_params) < 1:
            raise StoreError(f"n_params must be at least 1, got {n_params}", "pass the policy's parameter count")
        attrs: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "beerpong_version": __version__,
            "learner": _validate_name(learner, "learner"),
            "learner_params": _to_json(learner_params, "learner_params"),
            "scenario": _validate_name(scenario, "scenario"),
            "scenario_config": _to_json(scenario_config, "scenario_config"),
            "simulator": _validate_name(simulator, "simulator"),
            "simulator_config": _to_json(simulator_config, "simulator_config"),
            "simulator_config_hash": config_hash(simulator_config),
            "start_time": datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds"),
            "host": socket.gethostname(),
            "writer_pid": os.getpid(),
            "n_params": int(n_params),
            "extra": _to_json({} if extra is None else extra, "extra"),
        }
        if spec is not None:
            if not isinstance(spec, Mapping):
                raise StoreError(f"spec must be a mapping (a run spec's dict), got {type(spec).__name__}",
                                 "pass the spec as a dict, e.g. RunSpec.to_dict()")
            attrs["spec"] = _to_json(spec, "spec")
        if seed is not None:
            try:
                attrs["seed"] = np.int64(operator.index(seed))
            except (TypeError, OverflowError):
                raise StoreError(
                    f"seed must be an integer in the int64 range, got {seed!r}", "pass a smaller integer seed"
                ) from None

        lock = _WriterLock(p)
        created: Path | None = None  # the temporary file of a new store
        recovered = False
        _require_room(p)
        _remove_stale_creating_files(p)
        if p.exists():
            _existing_file(p)
            _require_hdf5(p)
            _require_complete(p)
            # A file a killed writer left (its consistency flags still set) is recovered here, as
            # `bp store repair` would: the writer lock is the kernel's, so a free lock means nobody writes it.
            if not _opens_plainly(p) and not _WriterLock.held_elsewhere(p):
                recovered = repair(p)  # its StoreError (e.g. the disk still full) says what to do
            # Probe read-only first (before taking the lock, which the probe would
            # mistake for a live writer), so a foreign file is never opened for writing.
            with _open_for_read(p, wait) as probe:
                _check_store(probe, p)
            lock.acquire()
            try:
                f = _open_for_append(p, wait)
                _check_store(f, p)
            except BaseException:
                lock.release()
                raise
        else:
            if not p.parent.is_dir():
                raise StoreError(f"the directory {p.parent} does not exist", f"create it first (mkdir -p {p.parent})")
            # A new file is built under a temporary name and appears at ``path`` only
            # once it is complete and in SWMR mode: a writer killed before that
            # leaves no half-made store (measured: such a file is unreadable).
            tmp = p.with_name(f".{p.name}.creating-{os.getpid()}")
            try:
                fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
            except OSError as exc:
                raise StoreError(f"cannot create {tmp}: {exc.strerror}", "check the directory's permissions") from None
            lock.acquire(fd)
            try:
                f = h5py.File(tmp, "w", libver=_LIBVER)
                f.attrs["format"] = text_attr(FORMAT)
                f.attrs["schema_version"] = SCHEMA_VERSION
                f.attrs["description"] = text_attr("beerpong rollout store; layout: docs/store-format.md of "
                                                   "beerpong-core")
            except (OSError, RuntimeError) as exc:
                lock.release()
                tmp.unlink(missing_ok=True)
                raise _disk_error(exc, f"a new store could not be created at {p}; nothing was written",
                                  "then run again") from None
            except BaseException:
                lock.release()
                tmp.unlink(missing_ok=True)
                raise
            created = tmp
        try:
            group = _create_run_group(f, attrs, int(n_params))
            f.flush()
            f.swmr_mode = True  # from here on, a kill leaves a file readers can open
            if created is not None:
                _publish(created, p)
        except (OSError, RuntimeError) as exc:  # the disk refused a write: HDF5 can no longer close the file
            faults._ABANDONED.append(f)
            lock.release()
            if created is not None:
                created.unlink(missing_ok=True)
                raise _disk_error(exc, f"a new store could not be created at {p}; nothing was written",
                                  "then run again") from None
            raise _disk_error(exc, f"a new run could not be added to {p}; its earlier runs are intact",
                              "then run again: the file is recovered then") from None
        except BaseException:
            f.close()
            lock.release()
            if created is not None:
                created.unlink(missing_ok=True)
            raise
        writer = RunWriter(f, group, lock, p, int(n_params))
        writer.recovered = recovered
        return writer
