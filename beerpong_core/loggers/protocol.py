"""The two protocols a logger plugin implements: :class:`Logger` and the run it starts, :class:`LoggerRun`.

They hold the tracker's primitives only; what a run logs through them is
decided in :mod:`beerpong_core.loggers.tracking`, once for every logger.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

__all__ = ["Logger", "LoggerRun", "Param", "RUN_STATUSES"]

#: A parameter's value: what every tracker takes.
Param = str | int | float | bool

#: How a run ends (:meth:`LoggerRun.end`): it ran to its end; it raised; it was interrupted (Ctrl-C, a signal).
RUN_STATUSES = ("finished", "failed", "killed")


@runtime_checkable
class LoggerRun(Protocol):
    """One run in a tracker, started by :meth:`Logger.start_run`.

    A run may also have ``where``, a ``str`` saying where it went and how to look at it (``bp`` prints it).
    """

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        """Record ``metrics`` (name -> finite float) at ``step`` (an ``int`` >= 0: the rollout's number, from 1).

        Called once per rollout as it finishes, so a logger talking to a server may buffer them; everything
        logged must be written by the time :meth:`end` returns."""
        ...

    def log_text(self, key: str, text: str) -> None:
        """Record ``text`` under ``key`` (``"summary.json"``, ``"command"``, ``"learner"``)."""
        ...

    def log_artifact(self, path: str) -> None:
        """Record the file at ``path`` (the store, a PNG figure, ``report.md``); the file stays where it is."""
        ...

    def end(self, status: str) -> None:
        """End the run; ``status`` is one of :data:`RUN_STATUSES`."""
        ...


@runtime_checkable
class Logger(Protocol):
    """An experiment tracker, built by its registered factory as ``factory(target)``.

    It may also have ``close()``, called once when the command is done with it.
    """

    def start_run(self, name: str, params: Mapping[str, Param], *, parent: LoggerRun | None = None) -> LoggerRun:
        """Start the run ``name`` with ``params`` (flat: ``"learner_settings.kappa"`` -> 1.5).

        ``parent`` is a run this logger started: the run is its child (a bench's trial in the bench)."""
        ...
