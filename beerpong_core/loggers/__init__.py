"""Experiment-tracker loggers: ``bp learn --log NAME[=TARGET]`` and ``bp bench ... --log NAME[=TARGET]``.

=========================  =====================================================================
module                     what it holds
=========================  =====================================================================
``protocol``               :class:`Logger` and :class:`LoggerRun`, what a logger plugin implements
``tracking``               what a run logs (the one mapping of rollouts, specs and summaries to
                           the loggers), ``--log``'s parsing, and the guard that drops a failing
                           logger without costing the run
``mlflow_logger``          the built-in ``mlflow`` logger (extra ``[mlflow]``)
``tensorboard_logger``     the built-in ``tensorboard`` logger (extra ``[tensorboard]``)
``builtin``                their registration (``bp_register_loggers``)
``checks``                 :func:`~beerpong_core.loggers.checks.check_logger`, for a logger's own tests
=========================  =====================================================================

Loggers are registered through the ``bp_register_loggers`` hook (:mod:`beerpong_core.hookspecs`).  This
package imports neither tracker's library: each is imported when a logger of it is built.
"""

from __future__ import annotations

from .protocol import RUN_STATUSES, Logger, LoggerRun, Param

__all__ = ["Logger", "LoggerRun", "Param", "RUN_STATUSES"]
