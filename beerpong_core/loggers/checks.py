"""The conformance check of a logger plugin, for its author's tests: :func:`check_logger`.

Beside :mod:`beerpong_core.testing` (whose kit checks simulators, learners and scenarios, each alone in memory):
a logger writes to its tracker, so its check runs against a target its test gives, and what it wrote is read
back by the test with the tracker's own reader.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..plugins import resolve
from .protocol import RUN_STATUSES
from .tracking import Tracking, spec_params

__all__ = ["check_logger"]


def _members(obj: Any, names: tuple[str, ...], protocol: str) -> None:
    missing = [n for n in names if not callable(getattr(obj, n, None))]
    if missing:
        raise AssertionError(f"{type(obj).__name__} has no method {', '.join(missing)} "
                             f"(see beerpong_core.loggers.{protocol})")


def check_logger(factory: Any, target: str | None = None, *, n_rollouts: int = 3, label: str | None = None) -> None:
    """A logger plugin against every call beerpong makes of it, through the driver ``bp learn`` and ``bp bench``
    use (:mod:`beerpong_core.loggers.tracking`).

    ``factory`` is what the plugin registers (a class, a factory or a ``Lazy``), built as ``factory(target)``:
    give the ``target`` of a temporary place of your test's (a directory, a tracking URI).  For each end status
    (``finished``, ``failed``, ``killed``) a run is started with a spec's params, and a child run in it gets
    ``n_rollouts`` rollouts' metrics (of :class:`~beerpong_core.testing.LineSimulator`), a summary's metrics,
    texts and an artifact (a small text file) before both end.  Raises :class:`AssertionError` naming the logger
    and the call that failed (``logger 'mine' fails calls: log_metrics raised TypeError: ...``).  What the logger
    wrote it cannot read back: read that in your test with the tracker's own reader.
    """
    from ..learning import LearnResult
    from ..spec import RunSpec
    from ..testing import LineSimulator

    name = label or str(getattr(resolve(factory), "name", None) or getattr(factory, "__name__", None) or "logger")
    try:
        logger = factory(target)
        _members(logger, ("start_run",), "Logger")
        tracking = Tracking([(name, logger)], strict=True)
        sim = LineSimulator()
        rng = np.random.default_rng(0)
        cup = sim.cup_position(sim.default_cup)
        rollouts = [sim.simulate(sim.initial_parameters(rng), cup) for _ in range(n_rollouts)]
        spec = RunSpec(learner="fd", simulator="line", learner_settings={"n_samples": 2}, rollouts=n_rollouts)
        params = spec_params(spec.to_dict())
        with tempfile.TemporaryDirectory(prefix="bp-check-logger-") as tmp:
            artifact = Path(tmp) / "note.txt"
            artifact.write_text("an artifact of beerpong_core.loggers.checks.check_logger\n")
            for status in RUN_STATUSES:
                parent = tracking.start(f"check-{status}", params)
                if parent.runs.get(name) is None:
                    raise AssertionError("start_run returned None, not a run")
                _members(parent.runs[name], ("log_metrics", "log_text", "log_artifact", "end"), "LoggerRun")
                child = tracking.start(f"check-{status}-trial", {**params, "trial": 0}, parent=parent)
                for k, rollout in enumerate(rollouts, start=1):
                    child.rollout(k, rollout)
                child.finish(status, summary=LearnResult(rollouts=rollouts).summary(), step=n_rollouts,
                             texts={"summary.json": "{}", "command": spec.command_line()}, artifacts=[artifact])
                parent.finish(status, summary={"trials": 1}, step=1, artifacts=[artifact])
        tracking.close()
    except AssertionError as exc:
        raise AssertionError(f"logger {name!r} fails calls: {exc}") from exc
    except Exception as exc:  # the plugin's own exception (building it, or a call outside the driver)
        raise AssertionError(f"logger {name!r} fails calls: {type(exc).__name__}: {exc}") from exc
