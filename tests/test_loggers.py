"""``--log``: ``bp learn`` and ``bp bench`` logged to experiment trackers, read back with the trackers' own readers.

MLflow is read through its client (``MlflowClient``: ``search_runs``, ``get_metric_history``,
``list_artifacts``) on a SQLite store, what ``--log mlflow`` writes to by default since MLflow 3; TensorBoard's
event files through its ``EventAccumulator``.  What is checked: every rollout's metrics equal the stored
rollouts, step by step; the params are the run spec the store records; the artifacts include the store; a
bench is a parent run with a child per trial; a logger registered by a third party through the hook receives
every call; a logger failing mid-run is dropped and the run kept; user mistakes are clean errors.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from beerpong_core import plugins
from beerpong_core.cli import cli
from beerpong_core.hookspecs import hookimpl
from beerpong_core.loggers.tracking import parse_log_options, spec_params
from beerpong_core.store import open_store
from beerpong_core.testing import LineSimulator, assert_user_error

mlflow_tracking = pytest.importorskip("mlflow.tracking")
pytest.importorskip("sqlalchemy")
event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")

# MLflow's own SQLAlchemy store on SQLAlchemy 2.1 (none of ours)
pytestmark = pytest.mark.filterwarnings("ignore:The ``noload`` loader strategy is deprecated")


# ------------------------------------------------------------------------------------------------ helpers
@pytest.fixture(scope="module")
def mlflow_uri(tmp_path_factory) -> str:
    """One SQLite tracking store for the module (MLflow builds its tables in 2-3 s); each test has an experiment."""
    return "sqlite:///" + str(tmp_path_factory.mktemp("mlflow") / "mlflow.db")


@pytest.fixture
def experiment(request, mlflow_uri, monkeypatch, tmp_path) -> str:
    """This test's MLflow experiment in the module's store (``MLFLOW_TRACKING_URI``, ``MLFLOW_EXPERIMENT_NAME``),
    and the working directory a fresh one."""
    name = request.node.name
    monkeypatch.setenv("MLFLOW_TRACKING_URI", mlflow_uri)
    monkeypatch.setenv("MLFLOW_EXPERIMENT_NAME", name)
    monkeypatch.chdir(tmp_path)
    return name


@pytest.fixture
def fresh_plugins():
    plugins.reset()
    yield plugins
    plugins.reset()


def mlflow_runs(uri: str, experiment: str) -> list:
    client = mlflow_tracking.MlflowClient(uri)
    found = client.get_experiment_by_name(experiment)
    assert found is not None, f"no MLflow experiment {experiment!r} in {uri}"
    return sorted(client.search_runs([found.experiment_id]), key=lambda r: r.info.start_time)


def history(client, run_id: str, key: str) -> list[tuple[int, float]]:
    return sorted((m.step, m.value) for m in client.get_metric_history(run_id, key))


def expected(rollouts, metric: str) -> list[tuple[int, float]]:
    """What the store's rollouts say a metric's history is: ``(step, value)``, NaN left out."""
    get = {"reward": lambda r: r.reward, "success": lambda r: float(r.success), "safe": lambda r: float(r.safe),
           "d2": lambda r: r.d2, "cup": lambda r: float(r.cup_position[1]), "bounces": lambda r: float(r.n_bounces)}
    values = [(k, float(get[metric](r))) for k, r in enumerate(rollouts, start=1)]
    return [(k, v) for k, v in values if math.isfinite(v)]


def stored(path: Path) -> tuple[str, dict, list]:
    """The last run of a store: its id, metadata and rollouts."""
    with open_store(path) as store:
        run = store.runs()[-1]
        return run.run_id, run.metadata, store.rollouts(run=run.run_id)


def accumulator(directory: Path):
    acc = event_accumulator.EventAccumulator(str(directory), size_guidance={"scalars": 0, "tensors": 0, "images": 0})
    acc.Reload()
    return acc


def tb_text(acc, tag: str) -> str:
    return acc.Tensors(tag)[-1].tensor_proto.string_val[0].decode()


def tb_hparams(acc) -> tuple[dict, int]:
    """The HParams dashboard's view of a run: its hparams, and its end status (api_pb2.Status)."""
    from tensorboard.plugins.hparams import metadata

    start = metadata.parse_session_start_info_plugin_data(
        acc.SummaryMetadata(metadata.SESSION_START_INFO_TAG).plugin_data.content)
    end = metadata.parse_session_end_info_plugin_data(
        acc.SummaryMetadata(metadata.SESSION_END_INFO_TAG).plugin_data.content)
    values = {k: getattr(v, v.WhichOneof("kind")) for k, v in start.hparams.items()}
    return values, end.status


def as_params(params: dict) -> dict[str, str]:
    """Params as MLflow keeps them: text."""
    return {k: str(v) for k, v in params.items()}


# ------------------------------------------------------------------------------------------------ bp learn
@pytest.mark.drake
def test_bp_learn_logs_every_rollout_the_spec_and_the_store_to_mlflow_and_tensorboard(experiment, mlflow_uri,
                                                                                      tmp_path, fresh_plugins):
    pytest.importorskip("pydrake")
    store, tb = tmp_path / "learn.h5", tmp_path / "tb"
    res = CliRunner().invoke(cli, ["learn", "--plugin", "osp", "--rollouts", "5", "--out", str(store),
                                   "--log", "mlflow", "--log", f"tensorboard={tb}", "--json"])
    assert res.exit_code == 0, (res.output, res.exception)
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    run_id, metadata, rollouts = stored(store)
    assert len(rollouts) == 5 and summary["run"] == run_id
    params = {**spec_params(metadata["spec"]), "store": str(store.resolve()), "store_run": run_id}
    assert params["learner"] == "osp" and params["rollouts"] == 5 and params["simulator"] == "drake"
    assert "logged to mlflow: sqlite:///" in res.stderr and "logged to tensorboard:" in res.stderr

    client = mlflow_tracking.MlflowClient(mlflow_uri)
    (run,) = mlflow_runs(mlflow_uri, experiment)
    assert run.info.status == "FINISHED" and run.info.run_name == f"learn-{run_id}"
    assert run.data.params == as_params(params)
    for metric in ("reward", "success", "safe", "d2", "cup", "bounces"):
        assert history(client, run.info.run_id, metric) == expected(rollouts, metric), metric
    assert run.data.metrics["summary/rollouts"] == 5 and run.data.metrics["summary/best_reward"] == \
        summary["best_reward"]
    assert ("summary/first_success" in run.data.metrics) == (summary["first_success"] is not None)
    artifacts = {f.path for f in client.list_artifacts(run.info.run_id)}
    assert artifacts >= {"learn.h5", "learning_curve.png", "summary.json", "command.txt"}
    local = Path(client.download_artifacts(run.info.run_id, "summary.json", str(tmp_path)))
    assert json.loads(local.read_text()) == summary
    copy = Path(client.download_artifacts(run.info.run_id, "learn.h5", str(tmp_path / "copy")))
    assert stored(copy)[2] == rollouts  # the store itself, every rollout

    (directory,) = tb.iterdir()
    assert directory.name == f"learn-{run_id}"
    acc = accumulator(directory)
    for metric in ("reward", "d2", "cup", "success"):
        assert [(e.step, e.value) for e in acc.Scalars(metric)] == \
            [(k, float(np.float32(v))) for k, v in expected(rollouts, metric)], metric
    hparams, status = tb_hparams(acc)
    assert hparams == {k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v for k, v in params.items()}
    from tensorboard.plugins.hparams import api_pb2

    assert status == api_pb2.Status.STATUS_SUCCESS
    assert json.loads(tb_text(acc, "summary.json")) == summary
    assert tb_text(acc, "command").startswith("bp learn --plugin osp")
    assert tb_text(acc, "artifacts/learn.h5") == str(store.resolve())
    (image,) = acc.Images("artifacts/learning_curve.png")
    assert image.width > 100 and image.height > 100


@pytest.mark.drake
@pytest.mark.slow
def test_bp_learn_logs_to_mlflow_s_default_store_in_the_working_directory(tmp_path, subprocess_env):
    """No MLFLOW_TRACKING_URI: MLflow 3's default, ./mlflow.db (SQLite, no server), artifacts in ./mlruns."""
    pytest.importorskip("pydrake")
    env = {k: v for k, v in subprocess_env.items() if not k.startswith("MLFLOW_")}
    res = subprocess.run([sys.executable, "-m", "beerpong_core.cli", "learn", "--plugin", "fd", "--rollouts", "3",
                          "--log", "mlflow", "--quiet"], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    database = tmp_path / "mlflow.db"
    uri = f"sqlite:///{database}"
    assert database.is_file() and f"logged to mlflow: {uri}" in res.stderr
    assert "mlflow ui --backend-store-uri" in res.stderr and "Traceback" not in res.stderr
    (store,) = (tmp_path / "bp-runs").glob("fd-*.h5")
    run_id, _, rollouts = stored(store)
    (run,) = mlflow_runs(uri, "beerpong")
    client = mlflow_tracking.MlflowClient(uri)
    assert history(client, run.info.run_id, "reward") == expected(rollouts, "reward")
    assert run.info.artifact_uri.startswith((tmp_path / "mlruns").as_uri())
    assert {f.path for f in client.list_artifacts(run.info.run_id)} >= {store.name, "learning_curve.png"}


# ------------------------------------------------------------------------------------------------ bp bench
@pytest.mark.drake
@pytest.mark.slow
def test_bp_bench_is_a_parent_run_with_a_child_run_per_trial(tmp_path, mlflow_uri, subprocess_env):
    pytest.importorskip("pydrake")
    out, tb = tmp_path / "bench", tmp_path / "tb"
    env = {**{k: v for k, v in subprocess_env.items() if not k.startswith("MLFLOW_")},
           "MLFLOW_EXPERIMENT_NAME": "bench"}
    res = subprocess.run([sys.executable, "-m", "beerpong_core.cli", "bench", "run", "--learners", "osp", "--trials",
                          "2", "--budget-rollouts", "3", "--cups", "2.8", "--workers", "1", "--out", str(out),
                          "--log", f"mlflow={mlflow_uri}", "--log", f"tensorboard={tb}", "--json"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    with open_store(out / "rollouts.h5") as store:
        trials = {run.metadata["extra"]["bench"]["trial"]["index"]: store.rollouts(run=run.run_id)
                  for run in store.runs()}
    assert sorted(trials) == [0, 1]

    client = mlflow_tracking.MlflowClient(mlflow_uri)
    runs = mlflow_runs(mlflow_uri, "bench")
    (parent,) = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = {r.info.run_name: r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id}
    assert len(runs) == 3 and set(children) == {"osp-0", "osp-1"}
    assert parent.info.run_name == "bench" and parent.info.status == "FINISHED"
    assert parent.data.params["learners"] == '["osp"]' and parent.data.params["trials"] == "2"
    assert parent.data.metrics["osp/trials_done"] == summary["learners"]["osp"]["trials_done"] == 2
    assert {f.path for f in client.list_artifacts(parent.info.run_id)} >= {
        "rollouts.h5", "bench.json", "summary.json", "report.md", "fig5_reward.png"}
    for index, rollouts in trials.items():
        child = children[f"osp-{index}"]
        assert child.info.status == "FINISHED" and child.data.params["trial"] == str(index)
        assert child.data.params["learner"] == "osp" and child.data.params["cup"] == "2.8"
        assert history(client, child.info.run_id, "reward") == expected(rollouts, "reward")
        assert child.data.metrics["summary/rollouts"] == 3

    parent_dir = tb / "bench"
    assert sorted(p.name for p in parent_dir.iterdir() if p.is_dir()) == ["osp-0", "osp-1"]
    assert [e.step for e in accumulator(parent_dir / "osp-1").Scalars("reward")] == [1, 2, 3]
    assert accumulator(parent_dir).Scalars("osp/trials_done")[-1].value == 2


# ------------------------------------------------------------------------------------------------ a third party
class Spy:
    """A third-party logger: keeps every call (``calls``, shared by the class) and, ``fail_at``, raises at that call
    of ``log_metrics``."""

    calls: list[tuple] = []
    fail_at: int | None = None
    name = "spy"
    target_help = "--log spy=WHERE: anything"

    def __init__(self, target=None):
        self.calls.append(("init", target))
        self.metrics_calls = 0

    def start_run(self, name, params, *, parent=None):
        self.calls.append(("start_run", name, dict(params), parent))
        return SpyRun(self, name)


class SpyRun:
    def __init__(self, logger, name):
        self.logger, self.name = logger, name

    def log_metrics(self, metrics, step):
        self.logger.metrics_calls += 1
        if self.logger.fail_at is not None and self.logger.metrics_calls == self.logger.fail_at:
            raise RuntimeError("the tracker is gone")
        self.logger.calls.append(("log_metrics", dict(metrics), step))
        if getattr(self.logger, "interrupt_at", None) == step and "reward" in metrics:
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C during the run (at a rollout, not at the summary)

    def log_text(self, key, text):
        self.logger.calls.append(("log_text", key, text))

    def log_artifact(self, path):
        self.logger.calls.append(("log_artifact", path))

    def end(self, status):
        self.logger.calls.append(("end", status))


def spy_class(**attrs) -> type:
    return type("Spy", (Spy,), {"calls": [], **attrs})


def third_party(**loggers: type) -> types.SimpleNamespace:
    """A plugin registering ``loggers`` and the kit's LineSimulator (as a distribution's module would)."""

    @hookimpl
    def bp_register_loggers(register):
        for name, cls in loggers.items():
            register(name, cls, description=f"the test's {name}")

    @hookimpl
    def bp_register_simulators(register):
        register("line", LineSimulator, description="the kit's line")

    return types.SimpleNamespace(bp_register_loggers=bp_register_loggers,
                                 bp_register_simulators=bp_register_simulators)


def learn_on_line(tmp_path, *log: str, rollouts: int = 4):
    args = ["learn", "--plugin", "fd", "--sim", "line", "--set", "n_samples=2", "--rollouts", str(rollouts),
            "--out", str(tmp_path / "line.h5"), "--quiet"]
    return CliRunner().invoke(cli, [*args, *(a for value in log for a in ("--log", value))])


def test_a_logger_registered_through_the_hook_receives_every_call(tmp_path, fresh_plugins):
    spy = spy_class()
    fresh_plugins.get_registry(extra_plugins=[third_party(spy=spy)])
    listing = CliRunner().invoke(cli, ["plugins", "--details"])
    assert "loggers:" in listing.output and "--log spy=WHERE: anything" in listing.output, listing.output
    assert "mlflow" in listing.output and "tensorboard" in listing.output

    res = learn_on_line(tmp_path, "spy=somewhere")
    assert res.exit_code == 0, (res.output, res.exception)
    run_id, metadata, rollouts = stored(tmp_path / "line.h5")
    calls = spy.calls
    assert calls[0] == ("init", "somewhere")
    assert calls[1] == ("start_run", f"line-{run_id}", {**spec_params(metadata["spec"]),
                                                        "store": str((tmp_path / "line.h5").resolve()),
                                                        "store_run": run_id}, None)
    per_rollout = [c for c in calls if c[0] == "log_metrics" and "reward" in c[1]]
    assert [(step, m["reward"]) for _, m, step in per_rollout] == expected(rollouts, "reward")
    assert all(set(m) <= {"reward", "success", "safe", "d2", "cup", "bounces"} for _, m, _ in per_rollout)
    (final,) = [c for c in calls if c[0] == "log_metrics" and "summary/rollouts" in c[1]]
    assert final[2] == 4 and final[1]["summary/rollouts"] == 4.0
    texts = {c[1]: c[2] for c in calls if c[0] == "log_text"}
    assert set(texts) >= {"summary.json", "command"} and "--sim line" in texts["command"]
    artifacts = [Path(c[1]).name for c in calls if c[0] == "log_artifact"]
    assert artifacts == ["line.h5", "learning_curve.png"]
    assert calls[-1] == ("end", "finished")


def test_a_logger_failing_mid_run_is_dropped_and_the_run_and_the_other_loggers_go_on(tmp_path, fresh_plugins):
    flaky, steady = spy_class(fail_at=2), spy_class()
    fresh_plugins.get_registry(extra_plugins=[third_party(flaky=flaky, steady=steady)])
    res = learn_on_line(tmp_path, "flaky", "steady")
    assert res.exit_code == 0, (res.output, res.exception)
    warnings = [line for line in res.output.splitlines() if line.startswith("warning: logger 'flaky' failed")]
    assert warnings == ["warning: logger 'flaky' failed (log_metrics: RuntimeError: the tracker is gone); the run "
                        "goes on without it, and its store keeps every rollout"]
    assert len(stored(tmp_path / "line.h5")[2]) == 4
    assert [c for c in flaky.calls if c[0] == "log_metrics"] == [flaky.calls[2]]  # the first rollout only
    assert flaky.calls[-1] == ("end", "failed")  # ended as failed, and nothing after the failure but that
    assert len([c for c in steady.calls if c[0] == "log_metrics"]) == 5 and steady.calls[-1] == ("end", "finished")


def test_an_interrupted_run_ends_as_killed(tmp_path, fresh_plugins):
    spy = spy_class(interrupt_at=2)
    fresh_plugins.get_registry(extra_plugins=[third_party(spy=spy)])
    res = learn_on_line(tmp_path, "spy", rollouts=10)
    assert res.exit_code == 128 + signal.SIGINT, (res.output, res.exception)
    assert spy.calls[-1] == ("end", "killed")
    n = len(stored(tmp_path / "line.h5")[2])
    assert 2 <= n < 10 and len([c for c in spy.calls if c[0] == "log_metrics" and "reward" in c[1]]) == n


def test_check_logger_runs_the_built_in_loggers_into_their_targets(tmp_path, mlflow_uri):
    from tensorboard.plugins.hparams import api_pb2

    from beerpong_core.loggers.checks import check_logger
    from beerpong_core.loggers.mlflow_logger import MlflowLogger
    from beerpong_core.loggers.tensorboard_logger import TensorBoardLogger

    check_logger(TensorBoardLogger, str(tmp_path / "tb"))
    for status, code in (("finished", api_pb2.Status.STATUS_SUCCESS), ("killed", api_pb2.Status.STATUS_FAILURE)):
        acc = accumulator(tmp_path / "tb" / f"check-{status}" / f"check-{status}-trial")
        assert [e.step for e in acc.Scalars("reward")] == [1, 2, 3] and tb_hparams(acc)[1] == code
    check_logger(lambda target: MlflowLogger(target, experiment="check"), mlflow_uri, label="mlflow")
    runs = mlflow_runs(mlflow_uri, "check")
    assert sorted((r.info.run_name, r.info.status) for r in runs) == [
        ("check-failed", "FAILED"), ("check-failed-trial", "FAILED"), ("check-finished", "FINISHED"),
        ("check-finished-trial", "FINISHED"), ("check-killed", "KILLED"), ("check-killed-trial", "KILLED")]

    broken = spy_class(fail_at=1)
    with pytest.raises(AssertionError, match="^logger 'spy' fails calls: log_metrics raised RuntimeError: the tracker"):
        check_logger(broken)


# ------------------------------------------------------------------------------------------------ mistakes
@pytest.fixture
def line_registry(fresh_plugins):
    return fresh_plugins.get_registry(extra_plugins=[third_party()])


@pytest.mark.parametrize(("log", "fragments"), [
    (["mlfow"], ["no logger named 'mlfow' is registered (known: mlflow, tensorboard)", "did you mean 'mlflow'?",
                 "pip install 'beerpong-core[mlflow]'"]),
    (["=x"], ["--log '=x' names no logger"]),
    (["mlflow="], ["--log 'mlflow=' gives an empty target"]),
    (["tensorboard", "tensorboard=x"], ["--log tensorboard is given twice"]),
    (["mlflow=nope://nowhere"], ["--log mlflow=nope://nowhere: MLflow cannot use nope://nowhere"]),
])
def test_a_bad_log_option_is_a_clean_error(log, fragments, tmp_path, monkeypatch, line_registry):
    monkeypatch.chdir(tmp_path)
    assert_user_error(learn_on_line(tmp_path, *log), *fragments)
    assert not (tmp_path / "line.h5").exists()  # refused before the run


def test_a_tensorboard_target_that_is_a_file_is_a_clean_error(tmp_path, line_registry):
    (tmp_path / "taken").write_text("")
    assert_user_error(learn_on_line(tmp_path, f"tensorboard={tmp_path / 'taken'}"), "is a file, not a directory")


def test_a_missing_library_names_the_extra_to_install(tmp_path, monkeypatch, line_registry):
    monkeypatch.chdir(tmp_path)
    for module in ("mlflow", "mlflow.exceptions", "mlflow.tracking"):
        monkeypatch.setitem(sys.modules, module, None)  # what an uninstalled module imports as
    assert_user_error(learn_on_line(tmp_path, "mlflow"), "--log mlflow needs MLflow",
                      "fix: pip install 'beerpong-core[mlflow]'")
    monkeypatch.setitem(sys.modules, "tensorboard.summary.writer.event_file_writer", None)
    assert_user_error(learn_on_line(tmp_path, "tensorboard"), "--log tensorboard needs TensorBoard",
                      "fix: pip install 'beerpong-core[tensorboard]'")


def test_a_sqlite_store_without_sqlalchemy_says_what_to_install(tmp_path, monkeypatch, line_registry):
    """mlflow-skinny alone cannot open MLflow's default store, a SQLite file."""
    from beerpong_core.loggers import mlflow_logger

    monkeypatch.setattr(mlflow_logger, "importlib", types.SimpleNamespace(
        util=types.SimpleNamespace(find_spec=lambda name: None)))
    out = assert_user_error(learn_on_line(tmp_path, f"mlflow={tmp_path / 'x.db'}"), "is a SQLite file",
                            "not installed here", "pip install 'beerpong-core[mlflow]'")
    assert "mlflow-skinny" in out


def test_bp_bench_refuses_a_bad_log_option_before_its_cluster_starts(tmp_path):
    plugins.reset()
    out = tmp_path / "bench"
    res = CliRunner().invoke(cli, ["bench", "run", "--learners", "fd", "--trials", "1", "--out", str(out),
                                   "--log", "tensorbord"])
    assert_user_error(res, "no logger named 'tensorbord'", "did you mean 'tensorboard'?")
    assert not out.exists()


# ------------------------------------------------------------------------------------------------ the mapping
def test_a_spec_is_flattened_into_params():
    spec = {"version": 1, "learner": "osp", "learner_settings": {"kappa": 1.5, "deep": {"x": True}}, "cup": None,
            "warm_start": [], "model": None, "seed": np.int64(3), "cups": [2.2, 3.4]}
    assert spec_params(spec) == {"version": 1, "learner": "osp", "learner_settings.kappa": 1.5,
                                 "learner_settings.deep.x": True, "seed": 3, "cups": "[2.2, 3.4]"}
    assert parse_log_options(["mlflow", "tensorboard=a=b"]) == [("mlflow", None), ("tensorboard", "a=b")]
