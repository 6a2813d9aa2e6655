"""The signals that stop a run or a bench (SIGINT, SIGTERM, SIGHUP), handled in one place.

SIGINT is Ctrl-C; SIGTERM what ``timeout``, systemd, Slurm and ``docker
stop`` send; SIGHUP what a closed terminal sends.  :func:`handling` installs
one handler for all three and puts the previous ones back.  A signal that was
*ignored* when the process started stays ignored: ``nohup bp learn`` sets
SIGHUP to be ignored, and a closed terminal must then not stop the run.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["STOP_SIGNALS", "handling"]

#: The signals that stop a run, by name (those this platform has).
STOP_SIGNALS = tuple(name for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


@contextmanager
def handling(handler: Callable[[int, Any], None]) -> Iterator[dict[int, Any]]:
    """Within the block, ``handler`` for every stop signal not ignored; yields ``{signal number: previous handler}``
    of those it replaced.  Outside the main thread (where Python allows no handler) it replaces none."""
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for name in STOP_SIGNALS:
            number = getattr(signal, name)
            if signal.getsignal(number) is signal.SIG_IGN:  # nohup's SIGHUP, a shell's backgrounded SIGINT
                continue
            previous[number] = signal.signal(number, handler)
    try:
        yield previous
    finally:
        for number, old in previous.items():
            signal.signal(number, old)
