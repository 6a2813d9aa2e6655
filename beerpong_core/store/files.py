"""Checking and opening store files.

Before h5py sees a file: that it exists, carries the HDF5 signature and is
not shorter than its superblock says (a truncated copy; a writer's failed last
write passes).  Opening it for reading (SWMR while a writer holds it, else plainly) or for adding a run, with h5py's
open errors sorted into StoreErrors that say what to do, and the check of its
root attributes.  Before writing: room on the disk and under the file size
limit, and the removal of temporary files of writers killed while creating a store.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import h5py

from ..errors import StoreError
from .faults import _H5_ERRORS, _damaged, _repair_fix
from .hdf5 import open_swmr_read
from .layout import _LIBVER, FORMAT, _attr_str, _check_schema
from .lock import _WriterLock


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


# bytes: at most what one failed append (its chunks and metadata, measured 1.9 KB) leaves unwritten
_LOST_WRITE = 1 << 16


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

    A SWMR reader (of a store a writer holds, or one a killed writer left) skips
    HDF5's own end-of-file check: on a truncated file h5py then hangs or reads
    a part of it silently.  Live writers' files pass (measured: 4,598 checks while FD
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
    if not f.id.links.exists(b"runs"):  # (not f.get: it answers None when HDF5 fails to read /runs)
        return version
    if f.id.links.get_info(b"runs").type != h5py.h5l.TYPE_HARD:
        raise StoreError(f"{path}: /runs is a link to elsewhere, not the group of runs the writer writes",
                         "restore the file from a copy: it was damaged, or not written by beerpong")
    runs = f["runs"]
    if runs is not None and not isinstance(runs, h5py.Group):
        raise StoreError(
            f"{path} has the store's root attributes, but its /runs is a {type(runs).__name__.lower()}, not a group "
            "of runs: it was not written by beerpong, or was edited",
            "pass a store written by beerpong (or a new file name to create one)",
        )
    return version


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


def _open_for_read(path: Path, wait: float) -> h5py.File:
    """Open ``path`` read-only: in SWMR mode while a writer holds it (the writer lock says so), else plainly.

    A plain reader sees a file that no one changes and retries nothing; a SWMR reader retries a read of metadata
    whose checksum fails (the writer may be mid-write), at most :data:`~.hdf5.SWMR_METADATA_READ_ATTEMPTS` times,
    so a damaged file is an error within a second, never a hang.  A file whose SWMR writer was killed or stopped
    by a full disk (its flags still set, the lock free) is read in SWMR mode too, so that reading it writes
    nothing to it.  While a writer
    is creating a run (a short moment in which the file cannot be read) this waits up to ``wait`` s.
    """
    deadline = time.monotonic() + wait
    while True:
        writer = _WriterLock.held_elsewhere(path)
        try:
            if writer:
                return open_swmr_read(path)
            try:
                return h5py.File(path, "r")
            except OSError as exc:
                # A killed SWMR writer's flags, or a file its writer's last write left short (a full disk, which
                # _require_complete let through): both are read in SWMR mode, as they are, never repaired.
                if _classify_open_error(exc) not in ("flags", "truncated"):
                    raise
                return open_swmr_read(path)  # "not ... for SWMR writing": a writer killed before SWMR mode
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
    except (*_H5_ERRORS, TypeError) as exc:  # TypeError: an attribute of a type h5py cannot read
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


# ------------------------------------------------------------- before writing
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
