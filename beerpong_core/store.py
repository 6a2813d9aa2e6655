"""The HDF5 rollout store: every rollout of every run, crash-safe and self-describing.

One file holds one or more *runs* (``/runs/run-0000``, ``/runs/run-0001``, ...).
A run is one learner working on one scenario with one simulator; its
metadata are attributes of the run group, its rollouts rows of resizable
datasets appended one at a time.  The layout is specified, item by item, in
``docs/store-format.md`` (schema version :data:`SCHEMA_VERSION`).

Writing::

    with RolloutStore.create_run("runs.h5", learner="pi2", learner_params={...},
                                 scenario="fixed-cup", scenario_config={...},
                                 simulator="drake", simulator_config={...},
                                 seed=1) as run:
        run.append(rollout, iteration=0, sample=3)

Reading::

    with open_store("runs.h5") as store:
        for info in store.runs():
            print(info.run_id, info.n_rollouts)
        rollouts = store.rollouts(learner="pi2", cup=2.1)

Crash safety.  The writer creates the file and all datasets of the run,
flushes, and switches to HDF5 SWMR (single writer, multiple readers) mode
before the first rollout.  Each :meth:`RunWriter.append` writes the row,
flushes, then writes the run's ``n_complete`` counter and flushes again;
readers read only ``n_complete`` rows.  A writer killed with SIGKILL leaves a
file that :func:`open_store` reads (it opens with ``swmr=True``) with every
rollout whose ``append`` returned.  Plain HDF5 readers (``h5py.File(p, "r")``,
HDFView) refuse such a file until its consistency flags are cleared with
:func:`repair` (``bp store repair FILE``).
"""

from __future__ import annotations

import ctypes
import datetime
import hashlib
import json
import math
import operator
import os
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Iterable, Mapping, Sequence

import h5py
import numpy as np

from . import __version__
from .errors import StoreError
from .rollout import BODIES, N_PARAMS, STATUSES, Bounce, Rollout

try:  # POSIX only; without it the single-writer check is skipped
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "SCHEMA_VERSION",
    "FORMAT",
    "STATUS_NAMES",
    "BODY_NAMES",
    "RolloutStore",
    "RunWriter",
    "StoreReader",
    "RunInfo",
    "open_store",
    "repair",
    "config_hash",
]

#: Version of the layout described in docs/store-format.md.
SCHEMA_VERSION = 1

#: Value of the root attribute ``format`` that marks a beerpong store.
FORMAT = "beerpong-rollouts"

#: HDF5 format bounds: SWMR needs at least the 1.10 format; a lower bound of
#: "v110" (not "latest") keeps files readable by HDF5 1.10+ tools such as HDFView.
_LIBVER = ("v110", "latest")

# Integer codes of ``status`` and ``bounces_body``: the index in these tuples.
# The first entries are frozen (files written with them must keep decoding);
# names added to rollout.STATUSES / BODIES later get the next free codes.  The
# mapping is also written into each file, and readers decode with the file's.
_FROZEN_STATUSES = ("ok", "no_release", "joint_limit", "solver_failed", "invalid_parameters")
_FROZEN_BODIES = ("table", "cup_bottom", "cup_wall", "cup_rim", "floor", "other")

#: Status names in code order: ``STATUS_NAMES[code]``.
STATUS_NAMES: tuple[str, ...] = _FROZEN_STATUSES + tuple(s for s in STATUSES if s not in _FROZEN_STATUSES)
#: Bounce body names in code order: ``BODY_NAMES[code]``.
BODY_NAMES: tuple[str, ...] = _FROZEN_BODIES + tuple(b for b in BODIES if b not in _FROZEN_BODIES)
_STATUS_CODE = {name: code for code, name in enumerate(STATUS_NAMES)}
_BODY_CODE = {name: code for code, name in enumerate(BODY_NAMES)}

_RUN_PREFIX = "run-"
_CUP_TOLERANCE = 1e-6  # m, for a cup filter given as one distance
_REPAIR_COMMAND = "bp store repair {path}"
_H5CLEAR_COMMAND = "h5clear -s -i {path}"


# --------------------------------------------------------------------------- layout
@dataclass(frozen=True)
class _Column:
    """One dataset of a run: its table, dtype, trailing shape, units and meaning."""

    name: str
    table: str  # "rollout" (one row per rollout), "bounce", "trajectory" or "flags" (flat tables)
    dtype: Any
    tail: tuple[int, ...]  # trailing shape; _P stands for the run's n_params
    units: str
    description: str


_P = -1
_STATUS_DTYPE = h5py.enum_dtype({name: code for code, name in enumerate(STATUS_NAMES)}, basetype="u1")
_BODY_DTYPE = h5py.enum_dtype({name: code for code, name in enumerate(BODY_NAMES)}, basetype="u1")

_COLUMNS: tuple[_Column, ...] = (
    _Column("parameters", "rollout", "f8", (_P,), "policy-defined",
            "policy parameter vector of the rollout (layout: beerpong_core.dmp)"),
    _Column("cup_position", "rollout", "f8", (3,), "m",
            "world position of the centre of the cup's bottom; [1] (y) is the cup distance"),
    _Column("reward", "rollout", "f8", (), "1", "reward exp(-10 * delta); 0 with fewer than two bounces"),
    _Column("delta", "rollout", "f8", (), "m^2",
            "dist2_bottom + 0.1 * dist2_mid + 0.1 * dist2_top; NaN with fewer than two bounces"),
    _Column("dist2_bottom", "rollout", "f8", (), "m^2",
            "minimal squared distance ball centre - cup bottom centre around the second bounce; NaN if none"),
    _Column("dist2_mid", "rollout", "f8", (), "m^2",
            "minimal squared distance ball centre - cup middle centre around the second bounce; NaN if none"),
    _Column("dist2_top", "rollout", "f8", (), "m^2",
            "minimal squared distance ball centre - cup top centre around the second bounce; NaN if none"),
    _Column("d2", "rollout", "f8", (), "m",
            "derived, for convenience: y of the second bounce, NaN with fewer than two bounces"),
    _Column("n_bounces", "rollout", "i4", (), "count",
            "number of bounces; rows bounce_start .. bounce_start + n_bounces - 1 of bounces_*"),
    _Column("bounce_start", "rollout", "i8", (), "row index", "first row of this rollout in bounces_*"),
    _Column("success", "rollout", np.bool_, (), "bool",
            "the game's rule (one table bounce, then only the cup, in the cup at the end), on a safe throw"),
    _Column("status", "rollout", _STATUS_DTYPE, (), "code",
            "outcome status: HDF5 enum, names in code order in attribute 'codes'"),
    _Column("release_time", "rollout", "f8", (), "s", "episode time of ball release; NaN if never released"),
    _Column("release_position", "rollout", "f8", (3,), "m", "ball centre at release; NaN if never released"),
    _Column("release_velocity", "rollout", "f8", (3,), "m/s", "ball velocity at release; NaN if never released"),
    _Column("final_position", "rollout", "f8", (3,), "m", "ball centre when the episode ended"),
    _Column("end_time", "rollout", "f8", (), "s", "episode time when simulation stopped"),
    _Column("peak_torque_ratio", "rollout", "f8", (), "1",
            "peak |commanded torque| / limit over the active joints until release; NaN: not measured"),
    _Column("saturated_time", "rollout", "f8", (), "s",
            "time until release during which a commanded torque exceeded its limit; NaN: not measured"),
    _Column("flags_start", "rollout", "i8", (), "byte index", "first byte of this rollout's flags in flags_json"),
    _Column("flags_len", "rollout", "i8", (), "bytes", "length of this rollout's flags JSON in flags_json"),
    _Column("iteration", "rollout", "i8", (), "index", "learner update index the rollout belongs to"),
    _Column("sample", "rollout", "i8", (), "index", "index of the rollout within its batch"),
    _Column("traj_start", "rollout", "i8", (), "row index",
            "first row of this rollout in trajectory; -1 when no trajectory was recorded"),
    _Column("traj_len", "rollout", "i8", (), "rows", "number of trajectory rows of this rollout (0: none)"),
    _Column("bounces_time", "bounce", "f8", (), "s", "flat bounce table: episode time of first contact"),
    _Column("bounces_position", "bounce", "f8", (3,), "m", "flat bounce table: ball centre at contact"),
    _Column("bounces_body", "bounce", _BODY_DTYPE, (), "code",
            "flat bounce table: body hit, HDF5 enum, names in code order in attribute 'codes'"),
    _Column("trajectory", "trajectory", "f4", (4,), "s, m, m, m",
            "flat ball trajectories after release, rows [t, x, y, z]; gzip-compressed"),
    _Column("flags_json", "flags", "u1", (), "ASCII bytes",
            "flat byte table: each rollout's flags as a JSON list of strings (ASCII, \\u-escaped)"),
)
_COLUMN = {c.name: c for c in _COLUMNS}
# Columns added to schema version 1 after its first files were written (beerpong-core 0.2): a run without
# them reads as NaN there; every other column is required.
_ADDED_COLUMNS = ("peak_torque_ratio", "saturated_time")
_ROLLOUT_COLUMNS = tuple(c for c in _COLUMNS if c.table == "rollout")
_CHUNK_ROWS = {"rollout": 128, "bounce": 256, "trajectory": 4096, "flags": 4096}
_TABLE_ROWS = {
    "rollout": "one row per rollout",
    "bounce": "flat table, rows located by bounce_start / n_bounces",
    "trajectory": "flat table, rows located by traj_start / traj_len",
    "flags": "flat table, bytes located by flags_start / flags_len",
}
# Bookkeeping datasets (shape (1,)): not rollout data.
_N_COMPLETE = "n_complete"
_CLOSED = "closed"
_ERROR = "error"  # (k,) uint8: the message of the error that ended the run (added in beerpong-core 0.2)
_CLOSED_NORMALLY, _ENDED_BY_ERROR = 1, 2
# Run attributes holding JSON text.
_JSON_ATTRS = ("learner_params", "scenario_config", "simulator_config", "extra")


# ------------------------------------------------------------------ small helpers
def _json_default(obj: Any) -> Any:
    """Make numpy scalars/arrays, mappings and paths JSON-serialisable."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Mapping):
        return dict(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _to_json(value: Any, what: str, *, compact: bool = False) -> str:
    """``value`` as JSON text, or a StoreError naming ``what``."""
    try:
        if compact:
            return json.dumps(value, sort_keys=True, separators=(",", ":"), default=_json_default)
        return json.dumps(value, sort_keys=True, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise StoreError(
            f"{what} cannot be stored as JSON: {exc}",
            f"pass only numbers, strings, booleans, None, lists and dicts with string keys in {what}",
        ) from None


def config_hash(config: Mapping[str, Any]) -> str:
    """A stable 16-hex-digit hash of a configuration mapping.

    The first 16 hex digits of the SHA-256 of
    ``json.dumps(config, sort_keys=True, separators=(",", ":"))``; numpy
    scalars and arrays hash like the equivalent Python numbers and lists.
    """
    text = _to_json(config, "the configuration", compact=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _attr_str(value: Any) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _run_id(index: int) -> str:
    return f"{_RUN_PREFIX}{index:04d}"


def _run_index(run_id: str) -> int | None:
    """4 for "run-0004"; None for a name that is not a run id."""
    if not run_id.startswith(_RUN_PREFIX):
        return None
    digits = run_id[len(_RUN_PREFIX):]
    return int(digits) if digits.isdigit() else None


def _existing_file(path: str | os.PathLike[str]) -> Path:
    """``path`` as a Path, or a StoreError if it is not an existing regular file."""
    p = Path(path)
    if not p.exists():
        raise StoreError(f"{p} does not exist", "check the path; a store is created by the first run written to it")
    if not p.is_file():
        raise StoreError(f"{p} is not a file (a directory?)", "pass the path of an HDF5 rollout store (.h5) file")
    return p


_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _require_hdf5(path: Path) -> None:
    """StoreError unless ``path`` carries the HDF5 signature (at 0, 512, 1024, ...)."""
    size = path.stat().st_size
    if size == 0:
        raise StoreError(
            f"{path} is empty (0 bytes), not an HDF5 rollout store; a writer may have been killed while creating it",
            f"delete {path}; it holds no rollouts",
        )
    try:
        with path.open("rb") as fh:
            offset = 0
            while offset + len(_HDF5_SIGNATURE) <= size:
                fh.seek(offset)
                if fh.read(len(_HDF5_SIGNATURE)) == _HDF5_SIGNATURE:
                    return
                offset = 512 if offset == 0 else offset * 2
    except OSError as exc:
        raise StoreError(f"cannot read {path}: {exc.strerror or exc}", "check the file's permissions") from None
    raise StoreError(
        f"{path} is not an HDF5 file (no HDF5 signature)",
        "pass a rollout store written by beerpong (an .h5 file), or a new file name to create one",
    )


def _superblock(path: Path) -> tuple[int, bytes] | None:
    """``(offset, first 64 bytes)`` of the HDF5 superblock (at 0, 512, 1024, ...), or None if there is none."""
    with path.open("rb") as fh:
        size = path.stat().st_size
        offset = 0
        while offset + 64 <= size:
            fh.seek(offset)
            head = fh.read(64)
            if head.startswith(_HDF5_SIGNATURE):
                return offset, head
            offset = 512 if offset == 0 else offset * 2
    return None


def _hdf5_end_of_allocation(path: Path) -> int | None:
    """The end of the file as its HDF5 superblock records it (bytes from the file's start), or None if unknown.

    Superblock versions 0-3 (HDF5 file format specification, "Superblock"):
    the base address and the end-of-file address, each ``size of offsets``
    bytes, little-endian, at a position that depends on the version.
    """
    found = _superblock(path)
    if found is None:
        return None
    offset, head = found
    version = head[8]
    if version in (2, 3):
        n = head[9]
        fields, start = 4, 12  # base, extension, end of file, root object header
    elif version in (0, 1):
        n = head[13]
        fields, start = 4, 24 if version == 0 else 28  # base, free space, end of file, driver info
    else:
        return None
    if n not in (2, 4, 8) or start + fields * n > len(head):
        return None
    values = [int.from_bytes(head[start + i * n:start + (i + 1) * n], "little") for i in range(fields)]
    base, eof = values[0], values[2]
    undefined = (1 << (8 * n)) - 1
    if eof == undefined or base == undefined:
        return None
    return offset + base + eof if base == 0 else base + eof


_LOST_WRITE = 1 << 16  # bytes: at most what one failed append (its chunks and metadata, measured 1.9 KB) leaves unwritten


def _superblock_flags(path: Path) -> int | None:
    """The superblock's file-consistency flags (bit 0: open for writing, bit 2: for SWMR writing), or None."""
    found = _superblock(path)
    if found is None:
        return None
    head = found[1]
    version = head[8]
    if version in (2, 3):
        return head[11]
    if version in (0, 1):
        return int.from_bytes(head[20:24], "little")
    return None


def _stopped_writing(path: Path, missing: int) -> bool:
    """Whether a file shorter than its superblock says is a writer's whose last write failed, not a cut copy.

    The writer still had it open (consistency flags set) and less than one
    append's worth is missing: a full disk or a file-size limit stopped it
    mid-append.  Every append it completed was flushed before, so those rows
    are on disk.  (A truncated copy of a closed store has its flags clear.)
    """
    flags = _superblock_flags(path)
    return flags is not None and bool(flags & 1) and missing <= _LOST_WRITE


def _require_complete(path: Path) -> None:
    """StoreError if ``path`` is shorter than its superblock says (a truncated copy, a file cut short).

    Readers open stores with ``swmr=True``, which skips HDF5's own
    end-of-file check: on a truncated file h5py then hangs or reads a part of
    it silently.  Live writers' files pass (measured: 4,598 checks while FD
    runs were written, and 8 files of killed writers, none shorter than its
    superblock); a writer whose last write failed (a full disk) leaves a file
    short by that write, which :func:`_stopped_writing` lets through.
    """
    try:
        end = _hdf5_end_of_allocation(path)
        size = path.stat().st_size
    except OSError as exc:
        raise StoreError(f"cannot read {path}: {exc.strerror or exc}", "check the file's permissions") from None
    if end is not None and size < end and _stopped_writing(path, end - size):
        return  # a writer's last write failed (a full disk): what it completed before is there, readable
    if end is not None and size < end:
        raise StoreError(
            f"{path} is truncated: it has {size:,} bytes, its HDF5 superblock says {end:,} "
            f"({100 * size / end:.1f} %): an incomplete copy or download, or a file cut short",
            "copy the file again from its source; a truncated store cannot be recovered",
        )


def _check_root(f: h5py.File, path: Path) -> int:
    """Return the file's schema version; StoreError if not a beerpong store or too new."""
    fmt = f.attrs.get("format")
    if fmt is None or _attr_str(fmt) != FORMAT or "schema_version" not in f.attrs:
        raise StoreError(
            f"{path} is an HDF5 file but not a beerpong rollout store (no root attribute format={FORMAT!r})",
            "pass a file written by beerpong, or a new file name to create a store",
        )
    version = _check_schema(f.attrs["schema_version"], f"{path}")
    runs = f.get("runs")
    if runs is not None and not isinstance(runs, h5py.Group):
        raise StoreError(
            f"{path} has the store's root attributes, but its /runs is a {type(runs).__name__.lower()}, not a group "
            "of runs: it was not written by beerpong, or was edited",
            "pass a store written by beerpong (or a new file name to create one)",
        )
    return version


def _check_schema(value: Any, where: str) -> int:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise StoreError(
            f"{where} has schema_version {value!r}: not a version this store format ever had "
            f"(an integer from 1 to {SCHEMA_VERSION})",
            "the file's attributes were changed or damaged; restore it from a copy",
        )
    version = value
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"{where} uses rollout-store schema version {version}; this beerpong-core {__version__} "
            f"reads versions up to {SCHEMA_VERSION}",
            "upgrade beerpong-core (pip install -U beerpong-core)",
        )
    return version


def _repair_fix(path: Path) -> str:
    return (
        f"if no program is writing it any more, run `{_REPAIR_COMMAND.format(path=path)}` "
        f"(or `{_H5CLEAR_COMMAND.format(path=path)}` from hdf5-tools)"
    )


# ---------------------------------------------------------------- writer lock
class _WriterLock:
    """An exclusive open-file-description lock (Linux ``F_OFD_SETLK``) on the store file.

    Held by a :class:`RunWriter` for its whole life and by :func:`repair`.
    It is advisory and independent of HDF5's own ``flock`` locking, so HDF5
    readers are not affected; the kernel drops it when the writer dies, even
    by SIGKILL.  Where OFD locks do not exist (non-Linux), it does nothing.
    """

    _SUPPORTED = fcntl is not None and hasattr(fcntl, "F_OFD_SETLK")

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None

    @staticmethod
    def _request(lock_type: int) -> bytes:
        # struct flock {short l_type, l_whence; off_t l_start, l_len; pid_t l_pid}; whole file, l_pid 0
        return struct.pack("hhqqi", lock_type, os.SEEK_SET, 0, 0, 0)

    def acquire(self, fd: int | None = None) -> None:
        """Take the lock (on ``fd`` if given, which then belongs to the lock); StoreError if another holds it."""
        if not self._SUPPORTED:
            if fd is not None:
                os.close(fd)
            return
        if fd is None:
            try:
                fd = os.open(self.path, os.O_RDWR)
            except OSError as exc:
                raise StoreError(
                    f"cannot open {self.path} for writing: {exc.strerror}", "check the file's permissions"
                ) from None
        try:
            fcntl.fcntl(fd, fcntl.F_OFD_SETLK, self._request(fcntl.F_WRLCK))
        except OSError:
            os.close(fd)
            raise StoreError(
                f"another process is writing a run to {self.path} (only one writer at a time)",
                "wait for that writer to finish, or write this run to another file",
            ) from None
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the open file description drops the OFD lock
            self._fd = None

    @classmethod
    def held_elsewhere(cls, path: Path) -> bool:
        """True if a writer (or :func:`repair`) holds the lock on ``path``, in this process or another."""
        if not cls._SUPPORTED:
            return False
        try:
            fd = os.open(path, os.O_RDONLY)
        except OSError:
            return False
        try:
            answer = fcntl.fcntl(fd, fcntl.F_OFD_GETLK, cls._request(fcntl.F_WRLCK))
            return struct.unpack("hhqqi", answer[: struct.calcsize("hhqqi")])[0] != fcntl.F_UNLCK
        except OSError:
            return False
        finally:
            os.close(fd)


# ------------------------------------------------------------- opening files
def _classify_open_error(exc: OSError) -> str:
    """Sort an h5py open failure: "locked", "flags", "not_hdf5", "truncated" or "other"."""
    msg = str(exc)
    if "unable to lock file" in msg:
        return "locked"  # another process holds HDF5's flock: a non-SWMR writer, or readers vs. a writer
    if "already open for" in msg or "not already open for SWMR writing" in msg:
        return "flags"  # superblock consistency flags: a live or killed writer
    if "file signature not found" in msg:
        return "not_hdf5"
    if "truncated file" in msg:
        return "truncated"
    return "other"


def _open_error(path: Path, kind: str, exc: OSError) -> StoreError:
    if kind == "locked":
        return StoreError(
            f"{path} is locked by another program that has it open for writing outside SWMR mode "
            "(for example a writer adding a new run)",
            "wait until that program has finished or closed the file, then retry",
        )
    if kind == "flags":
        return StoreError(
            f"{path} is marked as open for writing by a program that is not (or no longer) writing in SWMR "
            "mode, e.g. a writer killed while it was creating a run",
            _repair_fix(path),
        )
    if kind == "not_hdf5":
        return StoreError(f"{path} is not an HDF5 file", "pass a rollout store written by beerpong")
    if kind == "truncated":
        return StoreError(
            f"{path} is truncated: it is shorter than its HDF5 metadata say (killed while being created, or an "
            "incomplete copy)",
            "copy the file again if it is a copy; otherwise it cannot be recovered, delete it",
        )
    return StoreError(f"cannot open {path} as an HDF5 file: {exc}", _repair_fix(path))


_H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError)  # what h5py raises for damaged files


_ABANDONED: list = []  # handles of files whose writes failed (RunWriter._abandon): never closed nor freed


def _disk_error(exc: BaseException, what: str, then: str) -> StoreError:
    """A failed HDF5 write as one line: which limit stopped it (from the errno in HDF5's message), and the fix."""
    text = str(exc)
    if "errno = 28" in text or "No space left" in text:
        why, fix = "the disk is full", "free disk space (or give --out a file on another disk), "
    elif "errno = 27" in text or "File too large" in text:
        why, fix = ("the file reached the size limit of this process (ulimit -f) or its file system",
                    "raise the limit (or give --out a file on another file system), ")
    else:
        why, fix = f"writing failed ({text.splitlines()[0] if text else type(exc).__name__})", "check the disk, "
    return StoreError(f"{why}: {what}", fix + then)


def write_failed() -> bool:
    """Whether a store write of this process failed (a full disk): see :func:`exit_after_write_failure`."""
    return bool(_ABANDONED)


def exit_after_write_failure(code: int) -> None:
    """End the process at once with ``code``, without HDF5's teardown of a file it can no longer write.

    The file's last complete state is already on disk (every finished append
    was flushed); HDF5's own close would only retry the failed write and can
    crash the process.
    """
    import sys

    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


class _Corrupt(Exception):
    """A stored value that no writer of this format produces (an index outside its table, an unknown code)."""


def _damaged(path: Path, exc: BaseException) -> StoreError:
    return StoreError(
        f"{path} is damaged: {exc}",
        f"if its writer was killed while creating a run, run `{_REPAIR_COMMAND.format(path=path)}`; "
        "otherwise restore the file from a copy",
    )


def _open_for_read(path: Path, wait: float) -> h5py.File:
    """Open ``path`` read-only in SWMR mode, waiting up to ``wait`` s while a writer is creating a run."""
    deadline = time.monotonic() + wait
    while True:
        try:
            return h5py.File(path, "r", swmr=True)
        except OSError as exc:
            kind = _classify_open_error(exc)
            transient = kind == "locked" or (kind == "flags" and _WriterLock.held_elsewhere(path))
            if transient and time.monotonic() < deadline:
                time.sleep(0.02)
                continue
            if kind == "flags" and _WriterLock.held_elsewhere(path):
                raise StoreError(
                    f"{path} is being set up by a writer that did not switch to SWMR mode within {wait:g} s",
                    "retry in a moment; if it persists, stop that writer and repair the file",
                ) from None
            raise _open_error(path, kind, exc) from None
        except (RuntimeError, ValueError) as exc:
            raise _damaged(path, exc) from None


def _check_store(f: h5py.File, path: Path) -> int:
    """:func:`_check_root` with h5py failures turned into a StoreError; closes ``f`` on failure."""
    try:
        return _check_root(f, path)
    except StoreError:
        f.close()
        raise
    except _H5_ERRORS as exc:
        f.close()
        raise _damaged(path, exc) from None


def _open_for_append(path: Path, wait: float) -> h5py.File:
    """Open an existing store read-write (not yet SWMR) to add a run."""
    deadline = time.monotonic() + wait
    while True:
        try:
            return h5py.File(path, "r+", libver=_LIBVER)
        except OSError as exc:
            kind = _classify_open_error(exc)
            if kind == "locked" and time.monotonic() < deadline:
                time.sleep(0.02)
                continue
            if kind == "locked":
                raise StoreError(
                    f"{path} is open in another program (a reader such as open_store, HDFView or a live plot); "
                    "a new run can only be added while no other program has the file open",
                    "close the other program's handle on the file and retry, or write the run to another file",
                ) from None
            if kind == "flags":
                raise StoreError(
                    f"{path} is still marked as open for writing: its last writer was killed (or another "
                    "program is writing it), so a new run cannot be added",
                    _repair_fix(path),
                ) from None
            if isinstance(exc, PermissionError):
                raise StoreError(f"{path} is not writable", "check the file's permissions") from None
            raise _open_error(path, kind, exc) from None


# ---------------------------------------------------------------- writer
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
        self._ds: dict[str, h5py.Dataset] = {c.name: group[c.name] for c in _COLUMNS}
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
        if self._file is None:
            raise StoreError(
                f"run {self.run_id} of {self.path} is closed", "start a new run with RolloutStore.create_run"
            )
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
        # Encode everything before the first write, so a bad rollout writes nothing.
        status = _STATUS_CODE[rollout.status]
        bodies = np.array([_BODY_CODE[b.body] for b in rollout.bounces], dtype=np.uint8)  # (n_bounces,)
        bounce_times = np.array([b.time for b in rollout.bounces], dtype=np.float64)  # (n_bounces,)
        bounce_pos = np.array([b.position for b in rollout.bounces], dtype=np.float64).reshape(-1, 3)  # (n_bounces, 3)
        flags = np.frombuffer(json.dumps(list(rollout.flags), ensure_ascii=True).encode("ascii"), dtype=np.uint8)
        traj = rollout.ball_trajectory  # (k, 4) float32 or None
        rows = dict(self._rows)
        i = rows["rollout"]
        values: dict[str, Any] = {
            "parameters": rollout.parameters,
            "cup_position": rollout.cup_position,
            "reward": rollout.reward,
            "delta": rollout.delta,
            "dist2_bottom": rollout.dist2_bottom,
            "dist2_mid": rollout.dist2_mid,
            "dist2_top": rollout.dist2_top,
            "d2": rollout.d2,
            "n_bounces": rollout.n_bounces,
            "bounce_start": rows["bounce"],
            "success": rollout.success,
            "status": status,
            "release_time": rollout.release_time,
            "release_position": rollout.release_position,
            "release_velocity": rollout.release_velocity,
            "final_position": rollout.final_position,
            "end_time": rollout.end_time,
            "peak_torque_ratio": rollout.peak_torque_ratio,
            "saturated_time": rollout.saturated_time,
            "flags_start": rows["flags"],
            "flags_len": flags.size,
            "iteration": operator.index(iteration),
            "sample": operator.index(sample),
            "traj_start": -1 if traj is None else rows["trajectory"],
            "traj_len": 0 if traj is None else traj.shape[0],
        }
        if self._failed is not None:
            raise self._failed
        try:
            for name, value in values.items():
                ds = self._ds[name]
                ds.resize(i + 1, axis=0)
                ds[i] = value
            self._write_flat("bounces_time", rows["bounce"], bounce_times)
            self._write_flat("bounces_position", rows["bounce"], bounce_pos)
            self._write_flat("bounces_body", rows["bounce"], bodies)
            self._write_flat("flags_json", rows["flags"], flags)
            if traj is not None:
                self._write_flat("trajectory", rows["trajectory"], traj)
            self._file.flush()  # all rows on disk before the counter says they exist
            self._n_complete[0] = i + 1
            self._n_complete.flush()
        except (OSError, RuntimeError) as exc:
            self._failed = self._write_failure(exc, i)
            raise self._failed from None
        self._rows = {
            "rollout": i + 1,
            "bounce": rows["bounce"] + len(bodies),
            "trajectory": rows["trajectory"] + (0 if traj is None else traj.shape[0]),
            "flags": rows["flags"] + flags.size,
        }

    def _write_failure(self, exc: BaseException, row: int) -> StoreError:
        """The one-line error for a write that failed; the file is written no more from here on."""
        return _disk_error(exc, f"rollout {row + 1} could not be written to {self.path}; the {row} rollouts before "
                                "it are stored and readable", "then run again: a new run is added to the file")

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
                message = np.frombuffer(error.encode("utf-8")[:10_000], dtype=np.uint8)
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
        fault at exit).  So the handles are kept alive (``_ABANDONED``) and a
        process that must end cleanly ends with :func:`exit_after_write_failure`.
        """
        _ABANDONED.append((self._file, self._ds, self._group, self._n_complete, self._closed))
        self._file = None
        self._lock.release()

    def __enter__(self) -> "RunWriter":
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc is None or isinstance(exc, (KeyboardInterrupt, GeneratorExit)):
            self.close()
            return
        try:
            self.close(error=f"{type(exc).__name__}: {exc}".strip())  # releases the lock whatever happens
        except Exception:  # the file itself failed (a full disk): the error being raised is the one to see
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
        group.attrs[key] = value
    for col in _COLUMNS:
        tail = tuple(n_params if t == _P else t for t in col.tail)
        extra: dict[str, Any] = {}
        if col.table == "trajectory":
            extra = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
        ds = group.create_dataset(
            col.name, shape=(0, *tail), maxshape=(None, *tail), chunks=(_CHUNK_ROWS[col.table], *tail),
            dtype=col.dtype, **extra,
        )
        ds.attrs["units"] = col.units
        ds.attrs["description"] = col.description
        ds.attrs["rows"] = _TABLE_ROWS[col.table]
        if col.name == "status":
            ds.attrs["codes"] = json.dumps(list(STATUS_NAMES))
        elif col.name == "bounces_body":
            ds.attrs["codes"] = json.dumps(list(BODY_NAMES))
    # The counters last: a run group is complete once n_complete exists.
    error = group.create_dataset(_ERROR, shape=(0,), maxshape=(None,), chunks=(256,), dtype="u1")
    error.attrs["units"] = "UTF-8 bytes"
    error.attrs["description"] = "the message of the error that ended the run (closed = 2); empty otherwise"
    closed = group.create_dataset(_CLOSED, shape=(1,), maxshape=(1,), chunks=(1,), dtype="u1")
    closed.attrs["units"] = "code"
    closed.attrs["description"] = ("1 once the writer closed the run normally; 2 if an error ended it (message in "
                                   "'error'); 0 while written or after a crash")
    done = group.create_dataset(_N_COMPLETE, shape=(1,), maxshape=(1,), chunks=(1,), dtype="i8")
    done.attrs["units"] = "count"
    done.attrs["description"] = "rows of the per-rollout datasets that are complete; read only these"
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
    """Entry points of the store: :meth:`create_run`, :meth:`open` and :meth:`repair`."""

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
    ) -> RunWriter:
        """Start a new run in the store at ``path`` (created if missing) and return its writer.

        An existing store gets an additional run; nothing is overwritten.  An
        existing file that is not a beerpong store is a :class:`StoreError`.
        ``n_params`` is the length of every rollout's parameter vector in this
        run.  ``wait`` (s) is how long to wait for readers holding the file
        open to close it before giving up.  Only one writer may write a file at
        a time.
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
            "start_time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds"),
            "host": socket.gethostname(),
            "writer_pid": os.getpid(),
            "n_params": int(n_params),
            "extra": _to_json({} if extra is None else extra, "extra"),
        }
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
                f.attrs["format"] = FORMAT
                f.attrs["schema_version"] = SCHEMA_VERSION
                f.attrs["description"] = "beerpong rollout store; layout: docs/store-format.md of beerpong-core"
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
            _ABANDONED.append(f)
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

    @staticmethod
    def open(path: str | os.PathLike[str], *, wait: float = 5.0) -> "StoreReader":
        """Same as :func:`open_store`."""
        return open_store(path, wait=wait)

    @staticmethod
    def repair(path: str | os.PathLike[str]) -> bool:
        """Same as :func:`repair`."""
        return repair(path)


# ---------------------------------------------------------------- reader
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

        Keys and shapes (N rollouts): ``parameters`` (N, P), ``cup_position``
        (N, 3), ``reward``, ``d2`` (N,) float; ``success`` (N,) bool;
        ``status`` (N,) str; ``run`` (N,) int (the number in the run id),
        ``index`` (N,) int (row within its run), ``iteration``, ``sample`` (N,) int.
        """
        names = ["parameters", "cup_position", "reward", "d2", "success", "status", "iteration", "sample"]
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
            "parameters": np.zeros((0, p)), "cup_position": np.zeros((0, 3)), "reward": np.zeros(0), "d2": np.zeros(0),
            "success": np.zeros(0, dtype=bool), "status": np.zeros(0, dtype=object),
        }
        out: dict[str, np.ndarray] = {}
        for k, chunks in parts.items():
            out[k] = np.concatenate(chunks) if chunks else empty.get(k, np.zeros(0, dtype=np.int64))
        out["status"] = out["status"].astype(str)  # (N,) str
        return out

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


# ---------------------------------------------------------------- repair
def _hdf5_function(name: str, argtypes: list[Any]) -> Any:
    """A function of the HDF5 library h5py is using, via ctypes.

    ``dlsym`` on h5py's own extension module resolves through its dependencies
    to the very libhdf5 h5py loaded, so HDF5 ids from h5py are valid here.
    """
    lib = ctypes.CDLL(h5py.h5f.__file__)
    func = getattr(lib, name)
    func.argtypes = argtypes
    func.restype = ctypes.c_int
    return func


def _clear_status_flags(path: Path) -> None:
    """What ``h5clear -s -i 0`` does: clear the superblock flags and set EOA to the end of file.

    Clearing the flags alone (``h5clear -s``) is not enough for a SWMR file:
    its stored end-of-allocation is stale, and closing the file truncates it
    to that size, losing the rollouts (measured: 10175 -> 447 bytes).
    """
    hid = ctypes.c_int64
    h5p_set = _hdf5_function("H5Pset", [hid, ctypes.c_char_p, ctypes.c_void_p])
    h5p_exist = _hdf5_function("H5Pexist", [hid, ctypes.c_char_p])
    h5p_get_size = _hdf5_function("H5Pget_size", [hid, ctypes.c_char_p, ctypes.POINTER(ctypes.c_size_t)])
    h5f_increment_filesize = _hdf5_function("H5Fincrement_filesize", [hid, ctypes.c_uint64])
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    # Private file-access properties h5clear itself sets (HDF5 >= 1.10.2).
    for prop in (b"clear_status_flags", b"skip_eof_check"):
        if h5p_exist(fapl.id, prop) <= 0:
            raise RuntimeError(f"this HDF5 ({h5py.version.hdf5_version}) has no file-access property {prop.decode()}")
        size = ctypes.c_size_t()
        if h5p_get_size(fapl.id, prop, ctypes.byref(size)) < 0:
            raise RuntimeError(f"H5Pget_size({prop.decode()}) failed")
        true = {1: ctypes.c_uint8, 2: ctypes.c_uint16, 4: ctypes.c_uint32, 8: ctypes.c_uint64}[size.value](1)
        if h5p_set(fapl.id, prop, ctypes.byref(true)) < 0:
            raise RuntimeError(f"H5Pset({prop.decode()}) failed")
    fid = h5py.h5f.open(os.fsencode(path), h5py.h5f.ACC_RDWR, fapl=fapl)
    try:
        if h5f_increment_filesize(fid.id, 0) < 0:
            raise RuntimeError("H5Fincrement_filesize failed")
    finally:
        fid.close()


_ROOM = 1 << 17  # bytes a writer wants free before it touches a file: adding a run writes ~60 KB of metadata


def _require_room(path: Path) -> None:
    """StoreError before anything is written if the disk (or this process's file size limit) leaves no room.

    Adding a run to a file on a full disk fails half-way, in HDF5's non-SWMR
    mode, and leaves the file needing a repair; checked first, the file is
    not touched at all.
    """
    import resource
    import shutil

    where = path if path.exists() else path.parent
    try:
        free = shutil.disk_usage(where).free
    except OSError:
        return
    if free < _ROOM:
        raise StoreError(f"the disk is full: {free:,} bytes free where {path} is; nothing was written",
                         "free disk space (or give --out a file on another disk), then run again")
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    size = path.stat().st_size if path.exists() else 0
    if soft != resource.RLIM_INFINITY and size + _ROOM > soft:
        raise StoreError(f"the file size limit of this process ({soft:,} bytes, ulimit -f) leaves no room to write "
                         f"{path} ({size:,} bytes); nothing was written",
                         "raise the limit (ulimit -f unlimited), then run again")


def _remove_stale_creating_files(path: Path) -> None:
    """Delete ``.NAME.creating-PID`` files of writers that were killed while creating the store ``path``."""
    for tmp in path.parent.glob(f".{path.name}.creating-*"):
        pid = tmp.name.rsplit("-", 1)[-1]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
            continue  # that process still lives (it may be creating the file right now)
        except ProcessLookupError:
            pass
        except PermissionError:
            continue  # alive, another user's
        tmp.unlink(missing_ok=True)


def _opens_plainly(path: Path) -> bool:
    """True if a plain (non-SWMR) HDF5 reader opens ``path``."""
    try:
        with h5py.File(path, "r"):
            return True
    except OSError:
        return False


def _check_readable(path: Path) -> None:
    """StoreError unless every object header and attribute of ``path`` reads."""

    def visit(name: str, obj: Any) -> None:
        dict(obj.attrs)

    try:
        with h5py.File(path, "r") as f:
            dict(f.attrs)
            f.visititems(visit)
    except _H5_ERRORS as exc:
        raise StoreError(
            f"{path} opens again after clearing its flags, but its metadata are damaged ({exc}); a writer was "
            "killed while it was creating a run",
            "restore the file from a copy; rollouts of damaged runs cannot be recovered",
        ) from None


def repair(path: str | os.PathLike[str]) -> bool:
    """Make a file left by a killed writer readable by every HDF5 reader again.

    Clears the superblock's "open for writing" flags and sets the file's
    end-of-allocation to its real end (what ``h5clear -s -i`` does), using the
    HDF5 library h5py ships.  Returns True if the file needed it, False if it
    was already clean.  Refuses while a writer is alive.  Rows a killed
    writer had begun but not completed stay hidden behind ``n_complete``.

    A file whose writer stopped because a write failed (a full disk, a file
    size limit) is shorter than its superblock says by that last write; it is
    first extended to its recorded end with zeros (the failed write's rows
    are past ``n_complete``), which needs the space or limit to allow it.
    """
    p = _existing_file(path)
    _require_hdf5(p)
    _require_complete(p)
    if _WriterLock.held_elsewhere(p):
        raise StoreError(
            f"a writer is still writing {p}; repairing a file while it is written corrupts it",
            "wait for the writer to finish (or stop it), then repair",
        )
    lock = _WriterLock(p)
    lock.acquire()
    try:
        if _opens_plainly(p):
            return False
        end = _hdf5_end_of_allocation(p)
        size = p.stat().st_size
        if end is not None and size < end:  # _require_complete let it through: a failed last write
            try:
                os.truncate(p, end)
            except OSError as exc:
                raise StoreError(
                    f"cannot recover {p} yet: extending it to its recorded end failed ({exc.strerror or exc}); "
                    "its completed rows are intact and bp reads them",
                    "free disk space (or raise the file size limit), then run the same command again",
                ) from None
        try:
            _clear_status_flags(p)
        except OSError as exc:
            if _classify_open_error(exc) == "locked":
                raise StoreError(
                    f"{p} is open in another program", "close every program using the file, then repair"
                ) from None
            raise StoreError(
                f"cannot repair {p}: {exc}",
                "the file is damaged beyond its consistency flags; restore it from a copy",
            ) from None
        except (AttributeError, RuntimeError) as exc:  # symbol or property missing in this HDF5 build
            raise StoreError(
                f"cannot clear the consistency flags of {p} from Python with this HDF5 build: {exc}",
                f"install hdf5-tools and run `{_H5CLEAR_COMMAND.format(path=p)}`",
            ) from None
        try:
            if not _opens_plainly(p):
                raise StoreError(f"{p} still does not open after clearing its flags", "restore the file from a copy")
            _check_readable(p)
        except StoreError:
            if end is not None and size < end:
                os.truncate(p, size)  # give the file back its own length: it was no failed write after all
            raise
        return True
    finally:
        lock.release()
