"""The ``mlflow`` logger: runs in an MLflow tracking store, through :class:`mlflow.tracking.MlflowClient`.

``--log mlflow`` logs to ``MLFLOW_TRACKING_URI`` when it is set, else to MLflow's own default, which in MLflow
3.18 is the SQLite file ``mlflow.db`` in the working directory, artifacts under ``./mlruns`` (it refuses its old
``./mlruns`` file store unless ``MLFLOW_ALLOW_FILE_STORE=true``).  No server is needed, and ``mlflow ui``
started in the same directory shows the runs.  ``--log mlflow=URI`` logs to ``URI`` instead
(``sqlite:///path/to/mlflow.db``, ``http://host:5000``, ...; a path ending in ``.db`` is taken as a SQLite
file).  The experiment is ``MLFLOW_EXPERIMENT_NAME``, else ``beerpong``; one this logger creates in a local
SQLite store keeps its artifacts in ``mlruns/`` beside the database file.

A run's params are logged when it starts, its metrics in batches: one ``log_batch`` for the rollouts of the
last second, not a request per value (400 values, a 100-rollout run's, took 2.5 s one by one and 0.07 s as one
batch on a local SQLite store).  A bench's trial is a nested run (the ``mlflow.parentRunId`` tag).

Needs the ``mlflow`` distribution (``pip install 'beerpong-core[mlflow]'``); ``mlflow-skinny`` alone logs to a
tracking server, and to SQLite with SQLAlchemy and Alembic installed.
"""

from __future__ import annotations

import importlib.util
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ConfigError

__all__ = ["MlflowLogger", "MlflowRun", "DEFAULT_EXPERIMENT"]

#: The experiment runs go to when ``MLFLOW_EXPERIMENT_NAME`` is not set.
DEFAULT_EXPERIMENT = "beerpong"

_INSTALL = "pip install 'beerpong-core[mlflow]'"
_STATUS = {"finished": "FINISHED", "failed": "FAILED", "killed": "KILLED"}
_FLUSH_SECONDS = 1.0  # metrics wait at most this long (while rollouts keep coming) before they are sent
_MAX_PARAM = 6000  # characters of a param's value MLflow takes
_MAX_METRICS = 1000  # metrics per log_batch request
_MAX_PARAMS = 100  # params per log_batch request


def _one_line(text: object, limit: int = 400) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _uri(target: str | None) -> str | None:
    """The tracking URI ``--log mlflow=TARGET`` names: a path ending in ``.db`` is a SQLite file."""
    if target is None:
        return None
    if "://" not in target and target.endswith(".db"):
        return "sqlite:///" + str(Path(target).expanduser().resolve())
    return target


def _sqlite_path(uri: str) -> Path | None:
    """The database file of a local ``sqlite:///`` URI, else None."""
    if not uri.startswith("sqlite:///"):
        return None
    rest = uri[len("sqlite:///"):].split("?")[0]
    return Path(rest) if rest and rest != ":memory:" else None


class MlflowLogger:
    """Logs runs to an MLflow tracking store (see the module docstring); ``target``: a tracking URI."""

    name = "mlflow"
    target_help = ("--log mlflow=URI: a tracking URI (default: MLFLOW_TRACKING_URI, else MLflow's default, "
                   "sqlite:///mlflow.db in the working directory)")
    requires = {"mlflow": _INSTALL}

    def __init__(self, target: str | None = None, *, experiment: str | None = None) -> None:
        try:
            import mlflow
            from mlflow.exceptions import MlflowException
            from mlflow.tracking import MlflowClient
        except ImportError as exc:
            raise ConfigError(f"--log mlflow needs MLflow, which does not import here ({exc})", _INSTALL) from None
        uri = _uri(target)
        given = "--log mlflow" + ("" if target is None else f"={target}")
        self.experiment = experiment or os.environ.get("MLFLOW_EXPERIMENT_NAME") or DEFAULT_EXPERIMENT
        self.tracking_uri = uri or str(mlflow.get_tracking_uri())  # MLFLOW_TRACKING_URI, else MLflow's default
        self._check_store(given)
        try:
            self.client = MlflowClient(tracking_uri=self.tracking_uri)
            self.experiment_id = self._experiment_id()
        except MlflowException as exc:
            raise ConfigError(f"{given}: MLflow cannot use {uri or 'its tracking store'}: {_one_line(exc.message)}",
                              "give a tracking URI MLflow takes (sqlite:///path/mlflow.db, http://host:5000), in "
                              "--log mlflow=URI or MLFLOW_TRACKING_URI") from None

    def _check_store(self, given: str) -> None:
        if self.tracking_uri.startswith("sqlite:") and importlib.util.find_spec("sqlalchemy") is None:
            raise ConfigError(f"{given}: the tracking store {self.tracking_uri} is a SQLite file, which MLflow "
                              "reads with SQLAlchemy, not installed here (mlflow-skinny comes without it)",
                              f"{_INSTALL} (the whole of MLflow, mlflow ui included), or set MLFLOW_TRACKING_URI to "
                              "a tracking server's http://host:port")

    def _experiment_id(self) -> str:
        from mlflow.exceptions import MlflowException

        found = self.client.get_experiment_by_name(self.experiment)
        if found is None:
            database = _sqlite_path(self.tracking_uri)
            location = None if database is None else (database.parent / "mlruns").resolve().as_uri()
            try:
                return str(self.client.create_experiment(self.experiment, artifact_location=location))
            except MlflowException:  # made meanwhile by another process
                found = self.client.get_experiment_by_name(self.experiment)
                if found is None:
                    raise
        if found.lifecycle_stage == "deleted":
            raise ConfigError(f"--log mlflow: the MLflow experiment {self.experiment!r} is deleted",
                              "restore it (mlflow experiments restore), or set MLFLOW_EXPERIMENT_NAME to another name")
        return str(found.experiment_id)

    def start_run(self, name: str, params: Mapping[str, Any], *, parent: MlflowRun | None = None) -> MlflowRun:
        from mlflow.entities import Param

        tags = {"mlflow.source.name": "bp"}
        if parent is not None:
            tags["mlflow.parentRunId"] = parent.run_id
        run = self.client.create_run(self.experiment_id, run_name=name, tags=tags)
        run_id = run.info.run_id
        items = [Param(str(k), _param_text(v)) for k, v in params.items()]
        for i in range(0, len(items), _MAX_PARAMS):
            self.client.log_batch(run_id, params=items[i:i + _MAX_PARAMS])
        return MlflowRun(self, run_id, name)


def _param_text(value: Any) -> str:
    text = str(value)
    return text if len(text) <= _MAX_PARAM else text[: _MAX_PARAM - 3] + "..."


class MlflowRun:
    """One MLflow run; metrics are sent in batches (at most a second late while rollouts come, all by :meth:`end`)."""

    def __init__(self, logger: MlflowLogger, run_id: str, name: str) -> None:
        self.logger = logger
        self.client = logger.client
        self.run_id = run_id
        self.name = name
        self._pending: list[Any] = []
        self._sent = time.monotonic()

    @property
    def where(self) -> str:
        uri = self.logger.tracking_uri
        text = f"{uri}, experiment {self.logger.experiment!r}, run {self.name!r} ({self.run_id})"
        if uri.startswith(("http:", "https:")):
            return text
        return f"{text}; see it with: mlflow ui --backend-store-uri {uri}"

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self._pending += [Metric(str(k), float(v), now, int(step)) for k, v in metrics.items()]
        if time.monotonic() - self._sent >= _FLUSH_SECONDS or len(self._pending) >= _MAX_METRICS:
            self.flush()

    def flush(self) -> None:
        """Send the metrics logged since the last flush."""
        pending, self._pending = self._pending, []
        for i in range(0, len(pending), _MAX_METRICS):
            self.client.log_batch(self.run_id, metrics=pending[i:i + _MAX_METRICS])
        self._sent = time.monotonic()

    def log_text(self, key: str, text: str) -> None:
        self.client.log_text(self.run_id, text, key if Path(key).suffix else f"{key}.txt")

    def log_artifact(self, path: str) -> None:
        self.client.log_artifact(self.run_id, str(path))

    def end(self, status: str) -> None:
        try:
            self.flush()
        finally:
            self.client.set_terminated(self.run_id, status=_STATUS[status])
