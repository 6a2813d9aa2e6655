"""Progress of a long run as plain lines, for a stderr that is not a terminal (CI logs, ``nohup``, notebooks).

On a terminal ``bp learn`` draws a live bar; on a pipe or a file click's bar
prints its label once and nothing more, so a run of minutes looked dead.
:class:`ProgressLines` counts the rollouts of a run (``bp learn``, ``bp bench
static/shifting``, the throws ``bp plot --throws`` re-simulates) and, when its
stream is not a terminal, prints a line now and then::

    power on drake: 60/200 rollouts (30 %) in 6s, 1 success, best reward 0.951, ETA 14s

When: as soon as :data:`EVERY_SECONDS` (10 s) have passed since the last line
or another :data:`EVERY_FRACTION` (a tenth) of the run is done, whichever
comes first, and at the end.  So a short run prints at most 10 lines and a
long one a line every 10 s: a CI log shows a run is alive without drowning in
it.  Nothing on a terminal (the caller keeps its own display there), nothing
with ``quiet``.

The ETA is the rate of the last :data:`ETA_WINDOW` seconds (from the start
while the run is younger): batch learners report a batch's rollouts at once,
so the interval between single rollouts says nothing.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, TextIO

__all__ = ["ProgressLines", "EVERY_SECONDS", "EVERY_FRACTION", "ETA_WINDOW", "duration", "is_terminal"]

#: A line at least this often (s) while rollouts come in ...
EVERY_SECONDS = 10.0
#: ... and at least every this fraction of the run.
EVERY_FRACTION = 0.1
#: The ETA's rate is measured over this many seconds (s).
ETA_WINDOW = 30.0


def is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is a terminal (False for pipes, files, click's test streams, closed streams)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def duration(seconds: float) -> str:
    """``"42s"``, ``"3m05s"``, ``"1h02m"``."""
    seconds = max(0, int(round(seconds)))
    if seconds >= 3600:
        return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"


class ProgressLines:
    """Counts a run's rollouts (``add``) and prints a plain progress line when one is due (see the module).

    ``enabled`` is False on a terminal and with ``quiet``; the counts, ``eta()``
    and ``line()`` work either way (``bp learn``'s terminal bar shows the same
    ETA).  ``add`` may be called from another thread (the bench's dask events).
    """

    def __init__(self, total: int, label: str, *, stream: TextIO | None = None, quiet: bool = False,
                 every_seconds: float = EVERY_SECONDS, every_fraction: float = EVERY_FRACTION,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.total = max(0, int(total))
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = not quiet and not is_terminal(self.stream)
        self.every_seconds = float(every_seconds)
        self.every_fraction = float(every_fraction)
        self.clock = clock
        self.done = 0
        self.successes = 0
        self.best: float | None = None
        self.started = clock()
        self._last_line = self.started
        self._printed = 0  # the count of the last line printed
        self._next_mark = 1  # the next tenth (1..10) of the run that is due a line
        self._points: deque[tuple[float, int]] = deque([(self.started, 0)])  # (time, done): the ETA's window
        self._lock = threading.Lock()

    def add(self, n: int = 1, successes: int = 0, best: float | None = None) -> None:
        """``n`` more rollouts, ``successes`` of them successes, the best reward among them ``best``."""
        with self._lock:
            now = self.clock()
            self.done += int(n)
            self.successes += int(successes)
            if best is not None and math.isfinite(best) and (self.best is None or best > self.best):
                self.best = float(best)
            self._points.append((now, self.done))
            while len(self._points) > 2 and self._points[1][0] <= now - ETA_WINDOW:
                self._points.popleft()
            if self.enabled and self._due(now):
                self._write(now)

    def rollout(self, rollout: Any, success: bool | None = None) -> None:
        """One rollout: its reward, and ``success`` (default: its ``success`` flag, the game's rule)."""
        self.add(1, int(bool(rollout.success if success is None else success)), float(rollout.reward))

    def eta(self) -> str | None:
        """The time left, formatted (None before the third rollout, or once the run is done)."""
        seconds = self.eta_seconds()
        return None if seconds is None else duration(seconds)

    def eta_seconds(self) -> float | None:
        if self.done < min(3, self.total) or self.done >= self.total:
            return None
        t_ref, n_ref = self._points[0]
        t_now, n_now = self._points[-1]
        if n_now <= n_ref or t_now <= t_ref:
            return None
        return (self.total - self.done) * (t_now - t_ref) / (n_now - n_ref)

    def line(self) -> str:
        """The progress line for the counts now."""
        now = self.clock()
        pct = f" ({100 * self.done / self.total:.0f} %)" if self.total else ""
        best = "-" if self.best is None else f"{self.best:.3f}"
        eta = self.eta()
        return (f"{self.label}: {self.done}/{self.total} rollouts{pct} in {duration(now - self.started)}, "
                f"{self.successes} success{'' if self.successes == 1 else 'es'}, best reward {best}"
                + (f", ETA {eta}" if eta else ""))

    def _due(self, now: float) -> bool:
        if self.done == self._printed:
            return False
        if self.done >= self.total or now - self._last_line >= self.every_seconds:
            return True
        return self.total > 0 and self.done >= self._mark(self._next_mark)

    def _mark(self, k: int) -> int:
        """The rollout count at which the ``k``-th fraction of the run is done."""
        return max(1, math.ceil(self.total * self.every_fraction * k - 1e-9))

    def _write(self, now: float) -> None:
        try:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
        except (OSError, ValueError):  # a closed pipe must not end the run
            self.enabled = False
            return
        self._last_line = now
        self._printed = self.done
        while self._next_mark * self.every_fraction < 1.0 + 1e-9 and self._mark(self._next_mark) <= self.done:
            self._next_mark += 1
