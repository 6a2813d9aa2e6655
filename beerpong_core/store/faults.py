"""What goes wrong with a store file: the errors for damaged files and failed writes, and the write-failure state.

``_ABANDONED`` lives here and only here: the HDF5 handles of files whose
writes failed (a full disk), kept alive so that HDF5 never retries the write
by closing them (``RunWriter._abandon`` in :mod:`beerpong_core.store.writer`);
:func:`write_failed` reads it and :func:`exit_after_write_failure` ends such a
process without HDF5's teardown.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import StoreError

_REPAIR_COMMAND = "bp store repair {path}"
_H5CLEAR_COMMAND = "h5clear -s -i {path}"


def _repair_fix(path: Path) -> str:
    return (
        f"if no program is writing it any more, run `{_REPAIR_COMMAND.format(path=path)}` "
        f"(or `{_H5CLEAR_COMMAND.format(path=path)}` from hdf5-tools)"
    )


_H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError)  # what h5py raises for damaged files


_ABANDONED: list = []  # handles of files whose writes failed (RunWriter._abandon): never closed nor freed


def _disk_error(exc: BaseException, what: str, then: str) -> StoreError:
    """A failed HDF5 write as one line: which limit stopped it (from the errno in HDF5's message), and the fix."""
    text = str(exc)
    errno = getattr(exc, "errno", None)
    if "errno = 28" in text or "No space left" in text or errno == 28:
        why, fix = "the disk is full", "free disk space (or give --out a file on another disk), "
    elif "errno = 27" in text or "File too large" in text or errno == 27:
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
    text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)  # (KeyError's str quotes)
    return StoreError(
        f"{path} is damaged: {text}",
        f"if its writer was killed while creating a run, run `{_REPAIR_COMMAND.format(path=path)}`; "
        "otherwise restore the file from a copy",
    )
