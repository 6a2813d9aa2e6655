"""What a run logs to experiment trackers (``--log NAME[=TARGET]``): the one place where rollouts, run specs and
summaries become the loggers' primitives (:mod:`beerpong_core.loggers.protocol`).

A ``bp learn`` run is one tracker run, named after its store and run (``osp-20260101-120000-run-0000``):

* params: the run spec the store records, flattened (:func:`spec_params`: ``learner``,
  ``learner_settings.kappa``, ``cup``, ...; a None or an empty list left out), with ``store`` and ``store_run``;
* metrics, per rollout as it finishes, at step k (the rollout's number, from 1): :data:`ROLLOUT_METRICS`
  (``reward``, ``success`` and ``safe`` as 0/1, ``d2``, ``cup``, ``bounces``; a NaN, such as the ``d2`` of a
  throw with fewer than two bounces, left out);
* at the end, the summary's numbers as ``summary/...`` metrics (``summary/first_success``,
  ``summary/best_reward``, ...) at the step of the last rollout, the texts ``summary.json`` (what ``bp learn
  --json`` prints), ``command`` (the ``bp learn`` command that runs the spec again) and ``learner`` (the
  learner's own summary, when it has one), and the artifacts: the store and ``learning_curve.png``;
* its status: ``finished``, ``killed`` (Ctrl-C, a stop signal) or ``failed`` (an error ended it).

A bench is a parent run (params: the bench's protocol; at the end its learners' numbers as ``LEARNER/...``
metrics, and the store, ``bench.json``, ``summary.json``, ``report.md`` and the figures as artifacts) with a
child run per trial (:func:`log_trial`, as the driver stores the trial): the trial's spec, its rollouts and
its summary, as a ``bp learn`` run.

A logger that raises is dropped for the rest of the command with a :class:`LoggerWarning` (its open runs are
ended as failed where it still answers); the run goes on, and its store keeps every rollout.
"""

from __future__ import annotations

import difflib
import json
import math
import numbers
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import BeerpongError, BeerpongWarning, ConfigError, PluginError
from .protocol import RUN_STATUSES, Param

__all__ = ["LoggerWarning", "Tracking", "TrackedRun", "ROLLOUT_METRICS", "open_tracking", "parse_log_options",
           "check_log_options", "spec_params", "rollout_metrics", "summary_metrics", "learn_params",
           "learning_curve_png", "log_trial", "trial_summary", "bench_metrics", "bench_artifacts"]

#: What each rollout logs: metric name -> its value from the :class:`~beerpong_core.rollout.Rollout`.
ROLLOUT_METRICS: Mapping[str, Callable[[Any], float]] = {
    "reward": lambda r: float(r.reward),
    "success": lambda r: float(bool(r.success)),
    "safe": lambda r: float(bool(r.safe)),
    "d2": lambda r: float(r.d2),  # m, the second bounce's distance
    "cup": lambda r: float(r.cup_position[1]),  # m, the cup's distance
    "bounces": lambda r: float(r.n_bounces),
}

_INSTALL = "the built-in ones: pip install 'beerpong-core[mlflow]' or 'beerpong-core[tensorboard]'"


class LoggerWarning(BeerpongWarning):
    """A logger failed during a run: it is dropped, the run goes on (``bp`` prints one ``warning:`` line)."""


# ------------------------------------------------------------------------------------------------ the mapping
def spec_params(spec: Mapping[str, Any], prefix: str = "") -> dict[str, Param]:
    """A spec's dict (``RunSpec.to_dict()``, ``BenchSpec.to_dict()``) as flat params: nested mappings as dotted
    names (``learner_settings.kappa``), lists and other values as JSON text; None and empty lists or mappings
    left out."""
    out: dict[str, Param] = {}
    for key, value in spec.items():
        name = f"{prefix}{key}"
        if hasattr(value, "item") and not isinstance(value, (list, tuple, Mapping)):  # a numpy scalar
            value = value.item()
        if isinstance(value, Mapping):
            out.update(spec_params(value, f"{name}."))
        elif value is None or (isinstance(value, (list, tuple)) and not value):
            continue
        elif isinstance(value, (bool, int, float, str)):
            out[name] = value
        else:
            out[name] = json.dumps(value, default=str)
    return out


def rollout_metrics(rollout: Any) -> dict[str, float]:
    """The :data:`ROLLOUT_METRICS` of ``rollout``, each finite one."""
    values = {name: get(rollout) for name, get in ROLLOUT_METRICS.items()}
    return {name: v for name, v in values.items() if math.isfinite(v)}


def summary_metrics(summary: Mapping[str, Any], prefix: str = "summary/") -> dict[str, float]:
    """The numbers of a summary (``LearnResult.summary()``: ``first_success``, ``best_reward``, ...; a flag as
    0/1) as metrics named ``prefix + key``; None, text, lists and mappings left out."""
    out = {}
    for key, value in summary.items():
        if isinstance(value, numbers.Real) and math.isfinite(float(value)):
            out[f"{prefix}{key}"] = float(value)
    return out


def learn_params(spec: Any, *, store: str | Path, run_id: str | None) -> dict[str, Param]:
    """The params of a ``bp learn`` run: its resolved :class:`~beerpong_core.spec.RunSpec`, the store and run."""
    params = spec_params(spec.to_dict())
    params["store"] = str(store)
    if run_id:
        params["store_run"] = run_id
    return params


def learning_curve_png(rollouts: Sequence[Any], path: Path, *, title: str | None = None) -> Path | None:
    """``plots.learning_curve`` of ``rollouts`` written to ``path`` (None: no rollouts)."""
    if not rollouts:
        return None
    from ..plots import learning_curve, save

    return save(learning_curve(rollouts, title=title), path, dpi=90)


def trial_summary(result: Mapping[str, Any]) -> dict[str, Any]:
    """A bench trial's summary (``bench.execute.run_trial``'s result), as ``bp learn``'s, and when its learner's
    own policy first succeeded (``first_policy_success``, None: not yet or not measured)."""
    from ..learning import LearnResult

    rows = result["rows"]
    learned = LearnResult(rollouts=[r for r, _, _ in rows], n_updates=len({it for _, it, _ in rows}),
                          seconds=float(result["seconds"]))
    summary = learned.summary()
    policy = result.get("policy") or {}
    summary["first_policy_success"] = policy.get("first_success") if policy.get("measured") else None
    return summary


def bench_metrics(summary: Mapping[str, Any]) -> dict[str, float]:
    """A bench summary's numbers per learner, as ``LEARNER/...`` metrics (``osp/first_success_median``)."""
    out: dict[str, float] = {}
    for learner, values in (summary.get("learners") or {}).items():
        out.update(summary_metrics(values, prefix=f"{learner}/"))
    return out


def bench_artifacts(out: Path) -> list[Path]:
    """The files of the bench in ``out`` a parent run keeps: its store, protocol, summary, report and figures."""
    from ..bench.execute import SPEC_NAME, STORE_NAME
    from ..bench.report import REPORT_NAME, SUMMARY_NAME

    files = [out / STORE_NAME, out / SPEC_NAME, out / SUMMARY_NAME, out / REPORT_NAME, *sorted(out.glob("*.png"))]
    return [f for f in files if f.is_file()]


# ------------------------------------------------------------------------------------------------ --log
def parse_log_options(values: Iterable[str]) -> list[tuple[str, str | None]]:
    """``--log NAME`` and ``--log NAME=TARGET`` values as ``(name, target)``; a name given twice is refused."""
    out: list[tuple[str, str | None]] = []
    for value in values:
        name, sep, target = str(value).partition("=")
        name, target = name.strip(), target.strip()
        if not name:
            raise ConfigError(f"--log {value!r} names no logger", "write --log NAME or --log NAME=TARGET "
                                                                 "(bp plugins lists the loggers)")
        if sep and not target:
            raise ConfigError(f"--log {value!r} gives an empty target", f"write --log {name}, or --log {name}=TARGET")
        if any(name == seen for seen, _ in out):
            raise ConfigError(f"--log {name} is given twice", "log to each tracker once")
        out.append((name, target if sep else None))
    return out


def check_log_options(values: Iterable[str], registry: Any = None) -> list[tuple[Any, str | None]]:
    """``(entry, target)`` of every ``--log`` value, each naming a registered logger (nothing is built yet)."""
    if registry is None:
        from ..plugins import get_registry

        registry = get_registry()
    out = []
    for name, target in parse_log_options(values):
        table = registry.of("loggers")
        if name not in table:
            known = ", ".join(sorted(table)) or "none"
            close = difflib.get_close_matches(name, list(table), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ConfigError(f"--log {name}: no logger named {name!r} is registered (known: {known})",
                              f"{hint}check the spelling, or install the plugin that provides it ({_INSTALL})")
        out.append((table[name], target))
    return out


def open_tracking(values: Iterable[str], registry: Any = None, *, strict: bool = False) -> Tracking:
    """Build the logger of every ``--log`` value (``factory(target)``); a :class:`ConfigError` naming the value for
    a logger that cannot start (its library missing, a bad target).  ``strict``: a logger failing later raises
    :class:`AssertionError` instead of being dropped (:func:`beerpong_core.loggers.checks.check_logger`)."""
    built: list[tuple[str, Any]] = []
    try:
        for entry, target in check_log_options(values, registry):
            built.append((entry.name, _build(entry, target)))
    except BaseException:
        Tracking(built).close()
        raise
    return Tracking(built, strict=strict)


def _source(entry: Any) -> str:
    source = f"plugin {entry.plugin!r}"
    if entry.distribution != "(not installed)":
        source += f", {entry.distribution} {entry.version}".rstrip()
    return source


def _one_line(text: object, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _build(entry: Any, target: str | None) -> Any:
    given = f"--log {entry.name}" + ("" if target is None else f"={target}")
    try:
        logger = entry.factory(target)
    except BeerpongError:
        raise
    except Exception as exc:  # the plugin's own exception, of whatever type
        error = f"{type(exc).__name__}: {_one_line(exc)}" if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"{given}: logger {entry.name!r} ({_source(entry)}) failed to start: {error}",
                          "check the target (bp plugins --details says what it takes); if it is right, report it to "
                          f"the authors of {entry.distribution}") from exc
    if not callable(getattr(logger, "start_run", None)):
        raise PluginError(f"logger {entry.name!r} ({_source(entry)}) built a {type(logger).__name__}, which has no "
                          "start_run(name, params, *, parent=None)",
                          f"report it to the authors of {entry.distribution} (see beerpong_core.loggers.Logger)")
    return logger


# ------------------------------------------------------------------------------------------------ the driver
class Tracking:
    """The loggers of one command, each ``(name, logger)``; every call to a logger goes through :meth:`_call`."""

    def __init__(self, loggers: Sequence[tuple[str, Any]] = (), *, strict: bool = False) -> None:
        self.loggers = list(loggers)
        self.strict = strict
        self.broken: set[str] = set()

    def __bool__(self) -> bool:
        return bool(self.loggers)

    def start(self, name: str, params: Mapping[str, Param], *, parent: TrackedRun | None = None) -> TrackedRun:
        """A run ``name`` with ``params`` in every logger (a child of ``parent``'s run in each)."""
        runs: dict[str, Any] = {}
        for label, logger in self.loggers:
            parent_run = None if parent is None else parent.runs.get(label)
            if parent is not None and parent_run is None:
                continue  # this logger failed to start the parent
            run = self._call(label, "start_run", logger.start_run, name, dict(params), parent=parent_run)
            if run is not None:
                runs[label] = run
        return TrackedRun(self, runs)

    def close(self) -> None:
        """Let every logger that has ``close()`` release what it holds."""
        for label, logger in self.loggers:
            if callable(getattr(logger, "close", None)):
                self._call(label, "close", logger.close)

    def _call(self, label: str, what: str, method: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``method(*args, **kwargs)`` of logger ``label``; if it raises, the logger is dropped with a warning
        (None returned), or, ``strict``, an :class:`AssertionError` is raised."""
        if label in self.broken:
            return None
        try:
            return method(*args, **kwargs)
        except Exception as exc:  # a failing tracker must not cost the run (its store has it all)
            error = f"{type(exc).__name__}: {_one_line(exc)}" if str(exc).strip() else type(exc).__name__
            if self.strict:
                raise AssertionError(f"{what} raised {error}") from exc
            self.broken.add(label)
            warnings.warn(f"logger {label!r} failed ({what}: {error}); the run goes on without it, and its store "
                          "keeps every rollout", LoggerWarning, stacklevel=2)
            return None


class TrackedRun:
    """One run in every logger of a :class:`Tracking` (``runs``: logger name -> its run)."""

    def __init__(self, tracking: Tracking, runs: dict[str, Any]) -> None:
        self.tracking = tracking
        self.runs = runs
        self.ended = False

    def rollout(self, step: int, rollout: Any) -> None:
        """Log ``rollout``'s :data:`ROLLOUT_METRICS` at ``step`` (its number in the run, from 1)."""
        self.metrics(rollout_metrics(rollout), step)

    def metrics(self, metrics: Mapping[str, float], step: int) -> None:
        if metrics:
            self._each("log_metrics", dict(metrics), int(step))

    def text(self, key: str, text: str) -> None:
        self._each("log_text", key, text)

    def artifact(self, path: str | Path) -> None:
        self._each("log_artifact", str(path))

    def finish(self, status: str, *, summary: Mapping[str, Any] | None = None, step: int = 0,
               texts: Mapping[str, str] | None = None, artifacts: Iterable[str | Path] = ()) -> None:
        """Log ``summary``'s numbers (:func:`summary_metrics`) at ``step``, the ``texts`` that are not empty and the
        ``artifacts`` that exist, then :meth:`end` the run with ``status``."""
        if summary:
            self.metrics(summary_metrics(summary), step)
        for key, text in (texts or {}).items():
            if text:
                self.text(key, text)
        for path in artifacts:
            if Path(path).is_file():
                self.artifact(path)
        self.end(status)

    def end(self, status: str) -> None:
        """End the run in every logger with ``status`` (one of ``RUN_STATUSES``); in a logger that failed, as failed
        where it still answers (once)."""
        if status not in RUN_STATUSES:
            raise ValueError(f"status {status!r} is not one of {RUN_STATUSES}")
        if self.ended:
            return
        self.ended = True
        for label, run in self.runs.items():
            if label in self.tracking.broken:
                try:
                    run.end("failed")
                except Exception:  # noqa: BLE001 - it failed already, and was reported then
                    pass
            else:
                self.tracking._call(label, "end", run.end, status)

    def where(self) -> list[tuple[str, str]]:
        """``(logger, where)`` of each logger still running that says where its run went."""
        return [(label, str(run.where)) for label, run in self.runs.items()
                if label not in self.tracking.broken and getattr(run, "where", None)]

    def _each(self, what: str, *args: Any) -> None:
        for label, run in self.runs.items():
            self.tracking._call(label, what, getattr(run, what), *args)


def log_trial(tracking: Tracking, parent: TrackedRun, result: Mapping[str, Any]) -> TrackedRun:
    """A finished bench trial (``bench.execute.run_trial``'s result) as a child run of the bench's ``parent``:
    params its spec and ``trial`` (its index), its rollouts, its :func:`trial_summary` and ``command``."""
    trial = result["trial"]
    params = {**spec_params(trial.spec.to_dict()), "trial": int(trial.index)}
    run = tracking.start(f"{trial.learner}-{trial.index}", params, parent=parent)
    rows = result["rows"]
    for k, (rollout, _, _) in enumerate(rows, start=1):
        run.rollout(k, rollout)
    run.finish("finished", summary=trial_summary(result), step=len(rows),
               texts={"command": trial.spec.command_line()})
    return run
