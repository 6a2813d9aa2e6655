"""The HDF5 library h5py ships, where h5py has no wrapper: its functions via ctypes, and opening for SWMR reading.

:func:`hdf5_function` finds a C function of the very libhdf5 h5py loaded (HDF5 ids from h5py are valid there);
:func:`open_swmr_read` opens a file for SWMR reading with HDF5's metadata read attempts capped
(``H5Pset_metadata_read_attempts``, which h5py does not wrap); :func:`create_compact_group` makes a group whose
links and attributes stay under HDF5's checksums (``H5Pset_link_phase_change``, neither wrapped).
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path
from typing import Any

import h5py

# HDF5 retries a SWMR read of metadata whose checksum fails (it may have caught a writer mid-write), 100 times by
# default, sleeping 1 ns, 2 ns, 4 ns, ... in between: on a damaged file that is 2**100 ns, a hang inside HDF5 that
# ignores Ctrl-C (seen on damaged copies of run42.h5).  26 attempts sleep at most 2**26 ns = 67 ms in all: a torn
# read of a writer's flush, a single write, is over long before.
SWMR_METADATA_READ_ATTEMPTS = 26


def hdf5_function(name: str, argtypes: list[Any]) -> Any:
    """A function of the HDF5 library h5py is using, via ctypes, returning a C int (herr_t, htri_t).

    ``dlsym`` on h5py's own extension module resolves through its dependencies
    to the very libhdf5 h5py loaded, so HDF5 ids from h5py are valid here.
    """
    lib = ctypes.CDLL(h5py.h5f.__file__)
    func = getattr(lib, name)
    func.argtypes = argtypes
    func.restype = ctypes.c_int
    return func


def open_swmr_read(path: Path, attempts: int = SWMR_METADATA_READ_ATTEMPTS) -> h5py.File:
    """``h5py.File(path, "r", swmr=True)`` with at most ``attempts`` reads of a piece of metadata whose checksum fails.

    Raises what h5py raises (OSError for a file it cannot open); RuntimeError if this HDF5 lacks the setting.
    """
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_EARLIEST, h5py.h5f.LIBVER_LATEST)  # what h5py.File sets by default
    set_attempts = hdf5_function("H5Pset_metadata_read_attempts", [ctypes.c_int64, ctypes.c_uint])
    if set_attempts(fapl.id, attempts) < 0:
        raise RuntimeError("H5Pset_metadata_read_attempts failed")
    fid = h5py.h5f.open(os.fsencode(path), h5py.h5f.ACC_RDONLY | h5py.h5f.ACC_SWMR_READ, fapl=fapl)
    return h5py.File(fid)
