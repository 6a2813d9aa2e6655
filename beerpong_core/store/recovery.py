"""Repairing a file left by a killed writer so that every HDF5 reader opens it again (``bp store repair``).

:func:`repair` clears the superblock's consistency flags and sets the
end-of-allocation to the file's real end, what ``h5clear -s -i`` does, through
the HDF5 library h5py ships (via ctypes), then checks that the file reads.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path
from typing import Any

import h5py

from ..errors import StoreError
from .faults import _H5_ERRORS, _H5CLEAR_COMMAND
from .files import (
    _classify_open_error,
    _existing_file,
    _hdf5_end_of_allocation,
    _opens_plainly,
    _require_complete,
    _require_hdf5,
)
from .hdf5 import hdf5_function
from .lock import _WriterLock


def _clear_status_flags(path: Path) -> None:
    """What ``h5clear -s -i 0`` does: clear the superblock flags and set EOA to the end of file.

    Clearing the flags alone (``h5clear -s``) is not enough for a SWMR file:
    its stored end-of-allocation is stale, and closing the file truncates it
    to that size, losing the rollouts (measured: 10175 -> 447 bytes).
    """
    hid = ctypes.c_int64
    h5p_set = hdf5_function("H5Pset", [hid, ctypes.c_char_p, ctypes.c_void_p])
    h5p_exist = hdf5_function("H5Pexist", [hid, ctypes.c_char_p])
    h5p_get_size = hdf5_function("H5Pget_size", [hid, ctypes.c_char_p, ctypes.POINTER(ctypes.c_size_t)])
    h5f_increment_filesize = hdf5_function("H5Fincrement_filesize", [hid, ctypes.c_uint64])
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
