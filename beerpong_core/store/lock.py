"""The writer lock: at most one writer (or repair) per store file, held as a Linux open-file-description lock."""

from __future__ import annotations

import os
import struct
from pathlib import Path

from ..errors import StoreError

try:  # POSIX only; without it the single-writer check is skipped
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]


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
