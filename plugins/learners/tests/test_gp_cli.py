"""Tests of the ``bp gp`` commands (beerpong_learners.gp_cli) on a real store.

The store comes from one short real ``bp learn --plugin power --rollouts 20``
run (session fixture).  ``bp gp fit`` must report hyperparameters and
held-out metrics and save a model that ``GaussianProcess.load`` reads and
``bp learn --plugin osp --model`` starts from; ``bp gp plot`` must write a PNG;
too little data and files that are not stores are user errors (exit 2).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from beerpong_core.cli import cli
from beerpong_core.rollout import Rollout
from beerpong_core.store import RolloutStore, open_store
from beerpong_core.testing import assert_user_error, last_json

pytest.importorskip("pydrake")
pytest.importorskip("beerpong_sim_drake")
pytest.importorskip("beerpong_learners")

from beerpong_learners.gp import GaussianProcess
from beerpong_learners.osp import OneStepPilco
from beerpong_learners.osp_targets import in_forward_model, model_target

pytestmark = pytest.mark.drake

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def bp(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)




@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


@pytest.fixture(scope="session")
def power_store(tmp_path_factory) -> Path:
    """A real store: ``bp learn --plugin power --rollouts 20`` (two PoWER updates at the default cup)."""
    out = tmp_path_factory.mktemp("gp-data") / "power20.h5"
    summary = last_json(bp("learn", "--plugin", "power", "--rollouts", "20", "--seed", "2", "--out", out,
                           "--quiet", "--json"))
    assert summary["rollouts"] == 20
    return out


@pytest.fixture(scope="session")
def fitted(power_store, tmp_path_factory):
    """``bp gp fit STORE --out MODEL.h5 --json``: (model path, report)."""
    model = tmp_path_factory.mktemp("gp-model") / "model.h5"
    report = last_json(bp("gp", "fit", power_store, "--out", model, "--json"))
    return model, report


def test_gp_fit_reports_hyperparameters_and_heldout_metrics(fitted):
    model, report = fitted
    assert report["n_train"] == 16  # 20 rollouts, 20 % held out
    assert report["signal_variance"] > 0 and math.isfinite(report["signal_variance"])
    assert report["noise_std"] > 0 and math.isfinite(report["noise_std"])
    assert len(report["length_scales"]) == 15 and all(v > 0 and math.isfinite(v) for v in report["length_scales"])
    h = report["heldout"]
    assert h["n"] == 4
    assert math.isfinite(h["rmse"]) and h["rmse"] >= 0 and math.isfinite(h["msll"])
    assert 0.0 <= h["within_1std"] <= h["within_2std"] <= 1.0
    assert report["saved"] == str(model)


def test_the_saved_model_loads_with_every_rollout_and_the_refitted_hyperparameters(fitted, power_store):
    model, report = fitted
    gp = GaussianProcess.load(model)
    with open_store(power_store) as store:
        rollouts = store.rollouts()
    osp = OneStepPilco()
    settings = dict(target=osp.target, rim_height=osp.rim_height_, late_bounce=osp.late_bounce)
    rollouts = [r for r in rollouts if in_forward_model(r, osp.d2_data, **settings)]  # OSP's model data
    X = np.array([r.parameters for r in rollouts])
    y = np.array([model_target(r, **settings) for r in rollouts])
    np.testing.assert_array_equal(gp.X_, X)  # the saved model uses all of them, not only the training rollouts
    np.testing.assert_array_equal(gp.y_, y)
    saved = report["saved_model"]
    assert saved["n"] == 20 and gp.signal_variance_ == saved["signal_variance"]
    assert gp.length_scales_.tolist() == saved["length_scales"]
    # refitted on all 20 from the 16-rollout fit's optimum: not the same hyperparameters
    assert saved["length_scales"] != report["length_scales"]
    mu, var = gp.predict(X)
    assert mu.shape == var.shape == (20,) and np.all(np.isfinite(mu)) and np.all(var >= 0)
    # a model conditioned on the data reproduces it about as well as its noise says
    assert np.sqrt(np.mean((mu - y) ** 2)) <= max(3 * math.sqrt(gp.noise_variance_), 0.05 * np.std(y)) + 1e-6


def test_gp_fit_report_names_the_target_the_baselines_and_what_it_left_out(fitted):
    _, report = fitted
    assert report["target"] == "rim" and "rim plane" in report["target_description"]
    assert report["rollouts"] == 20 and report["n_model"] + sum(report["left_out"].values()) == 20
    h = report["heldout"]
    assert h["rmse_baseline"] > 0 and isinstance(h["verdict"], str) and "baseline" in h["verdict"]
    assert len(report["parameter_names"]) == 15 and report["parameter_names"][0] == "goal.shoulder_pitch"


def test_a_model_file_is_as_good_as_the_warm_start_it_came_from(fitted, power_store, tmp_path):
    """bp learn --model MODEL throws exactly what bp learn --warm-start STORE throws (the same rollouts)."""
    model, _ = fitted
    runs = {}
    for flag, source in (("--model", model), ("--warm-start", power_store)):
        out = tmp_path / f"{flag.strip('-')}.h5"
        result = bp("learn", "--plugin", "osp", flag, source, "--cup", "3.0", "--rollouts", "3", "--seed", "1",
                    "--out", out, "--json")
        assert result.exit_code == 0, result.output
        with open_store(out) as store:
            runs[flag] = store.rollouts()
        if flag == "--model":
            assert "the 20 rollouts its rim model was fitted from" in last_json(result)["model"]["note"]
    assert [r.parameters.tolist() for r in runs["--model"]] == [r.parameters.tolist() for r in runs["--warm-start"]]


def test_a_format_1_model_file_still_loads_and_says_what_it_lacks(fitted, tmp_path):
    import h5py

    model, _ = fitted
    old = tmp_path / "old.h5"
    old.write_bytes(model.read_bytes())
    with h5py.File(old, "a") as f:
        del f["osp"]
        f.attrs["version"] = 1
    result = bp("learn", "--plugin", "osp", "--model", old, "--rollouts", "1", "--out", tmp_path / "o.h5", "--json")
    assert result.exit_code == 0, result.output
    assert "forward model only (a format-1 file" in last_json(result)["model"]["note"]


def test_gp_plot_of_a_saved_model_is_leave_one_out(fitted, tmp_path):
    from beerpong_learners.gp_cli import _leave_one_out

    model, _ = fitted
    result = bp("gp", "plot", model, "--out", tmp_path / "m.png")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "m.png").read_bytes()[:8] == PNG_SIGNATURE
    gp = GaussianProcess.load(model)
    y, mu, var = _leave_one_out(gp)
    # the closed form against conditioning on the other n - 1 points by brute force (normalised units)
    from scipy.spatial.distance import cdist

    signal, _, noise = gp._unpack(gp.log_params_)
    K = signal * np.exp(-0.5 * cdist(gp._Xs, gp._Xs, "sqeuclidean")) + (noise + gp.jitter_) * np.eye(len(y))
    for i in (0, 7, len(y) - 1):
        keep = np.arange(len(y)) != i
        w = np.linalg.solve(K[np.ix_(keep, keep)], K[keep, i])  # (n - 1,)
        m = gp.y_mean_ + gp.y_scale_ * float(w @ gp._yn[keep])
        v = gp.y_scale_**2 * float(K[i, i] - K[i, keep] @ w)
        assert mu[i] == pytest.approx(m, rel=1e-6, abs=1e-9) and var[i] == pytest.approx(v, rel=1e-5)


def test_gp_fit_is_deterministic_for_a_seed(power_store, fitted):
    again = last_json(bp("gp", "fit", power_store, "--json"))
    _, report = fitted
    assert "saved" not in again
    for k in ("n_train", "signal_variance", "noise_std", "length_scales", "heldout"):
        assert again[k] == report[k], k


def test_gp_fit_human_output(power_store):
    result = bp("gp", "fit", power_store, "--holdout", "0.25")
    assert result.exit_code == 0, result.output
    assert "fitted on 15 rollouts" in result.output
    assert "length-scales (shortest first" in result.output and "held out 5: RMSE" in result.output
    assert "target: rim" in result.output and "verdict: the model" in result.output


def test_osp_learns_from_the_saved_model(fitted, tmp_path):
    model, _ = fitted
    out = tmp_path / "osp.h5"
    summary = last_json(bp("learn", "--plugin", "osp", "--model", model, "--rollouts", "3", "--out", out, "--quiet",
                           "--json"))
    assert summary["rollouts"] == 3 and summary["updates"] == 3 and summary["learner"] == "osp"
    with open_store(out) as store:
        (run,) = store.runs()
        rollouts = store.rollouts()
    assert run.metadata["extra"]["model"] == str(model) and run.closed
    assert len(rollouts) == 3
    assert all(np.all(np.isfinite(r.parameters)) for r in rollouts)
    # the first throw is planned from the model's 20 points, not the paper's initial guess
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    theta0 = DrakeWamSimulator().initial_parameters(np.random.default_rng(0))
    assert not np.array_equal(rollouts[0].parameters, theta0)


def test_learn_refuses_a_file_that_is_not_a_gp_model(power_store, tmp_path):
    text = tmp_path / "model.txt"
    text.write_text("no model here\n")
    for bad in (text, power_store, tmp_path / "missing.h5"):
        assert_user_error(bp("learn", "--plugin", "osp", "--model", bad, "--rollouts", "1", "--out", tmp_path / "o.h5",
                             "--quiet"), "is not a beerpong GP model file")
    assert not (tmp_path / "o.h5").exists()


def test_gp_plot_writes_a_png(power_store, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "x.png"
    result = bp("gp", "plot", power_store, "--out", png)
    assert result.exit_code == 0, (result.output, result.exception)
    assert f"wrote {png}" in result.output
    data = png.read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 1000
    assert data[12:16] == b"IHDR"


def test_gp_fit_as_a_subprocess(power_store, tmp_path, subprocess_env):
    """The plugin's command group is found by a fresh ``bp`` process too."""
    proc = subprocess.run([sys.executable, "-m", "beerpong_core.cli", "gp", "fit", str(power_store), "--json"],
                          cwd=tmp_path, env=subprocess_env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["n_train"] == 16 and "heldout" in report
    proc = subprocess.run([sys.executable, "-m", "beerpong_core.cli", "gp", "fit", str(tmp_path / "nope.h5")],
                          cwd=tmp_path, env=subprocess_env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "does not exist" in proc.stderr and "Traceback" not in proc.stderr


def _store_with(path: Path, rollouts, simulator_config=None) -> Path:
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    config = dict(DrakeWamSimulator().config()) if simulator_config is None else simulator_config
    with RolloutStore.create_run(path, learner="power", learner_params={}, scenario="static",
                                 scenario_config={"cup": 2.8}, simulator="drake", simulator_config=config,
                                 seed=0) as run:
        for j, r in enumerate(rollouts):
            run.append(r, iteration=0, sample=j)
    return path


def test_gp_fit_on_two_rollouts_is_a_user_error(power_store, tmp_path):
    with open_store(power_store) as store:
        two = store.rollouts()[:2]
    small = _store_with(tmp_path / "two.h5", two)
    assert_user_error(bp("gp", "fit", small), "only 2 usable rollouts", "at least 3")
    assert_user_error(bp("gp", "plot", small, "--out", tmp_path / "p.png"), "only 2 usable rollouts")
    assert not (tmp_path / "p.png").exists()


def test_gp_fit_on_files_that_are_not_stores(tmp_path, not_stores):
    for path, fragment in not_stores.values():
        assert_user_error(bp("gp", "fit", path), fragment)
        assert_user_error(bp("gp", "fit", path, "--out", tmp_path / "m.h5"), fragment)
    assert not (tmp_path / "m.h5").exists()


def test_gp_fit_refuses_mixed_simulator_configurations(power_store, tmp_path):
    with open_store(power_store) as store:
        some = store.rollouts()[:3]
    other = _store_with(tmp_path / "other.h5", some, simulator_config={"other": 1})
    assert_user_error(bp("gp", "fit", power_store, other), "2 simulator configurations", "--allow-mixed-sim")
    report = last_json(bp("gp", "fit", power_store, other, "--allow-mixed-sim", "--json"))
    assert report["n_train"] == 18  # 23 rollouts, 5 held out


def test_gp_fit_names_the_parameters_a_store_holds(power_store, tmp_path):
    """A store whose rollouts hold fewer parameters than its simulator names: the report gave the simulator's 15
    names for 3 length-scales (the printout paired the first 3 with them); they are theta_i, as in bp store export."""
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    with open_store(power_store) as store:
        rollouts = store.rollouts()
    path = tmp_path / "three.h5"
    with RolloutStore.create_run(path, learner="power", learner_params={}, scenario="static",
                                 scenario_config={"cup": 2.8}, simulator="drake",
                                 simulator_config=dict(DrakeWamSimulator().config()), seed=0, n_params=3) as run:
        for j, r in enumerate(rollouts):
            run.append(r.replace(parameters=r.parameters[:3]), iteration=0, sample=j)
    report = last_json(bp("gp", "fit", path, "--json"))
    assert report["parameter_names"] == ["theta_0", "theta_1", "theta_2"] and len(report["length_scales"]) == 3
    result = bp("gp", "fit", path)
    assert result.exit_code == 0, result.output
    assert "theta_0" in result.output
    assert len(last_json(bp("gp", "fit", power_store, "--json"))["parameter_names"]) == 15  # the simulator's names


def test_gp_plot_refuses_a_holdout_that_is_not_a_number(power_store, tmp_path):
    """The check had slipped into gp plot's docstring: --holdout nan passed click's range and ended in a
    traceback, and bp gp plot --help showed the code."""
    assert_user_error(bp("gp", "plot", power_store, "--holdout", "nan", "--out", tmp_path / "p.png"),
                      "--holdout nan: not a fraction")
    assert not (tmp_path / "p.png").exists()
    help_text = bp("gp", "plot", "--help").output
    assert "Plot predicted against observed targets" in help_text and "isfinite" not in help_text


def test_gp_fit_skips_rollouts_with_invalid_parameters(power_store, tmp_path):
    with open_store(power_store) as store:
        good = store.rollouts()[:6]
    bad = Rollout(parameters=np.full(15, np.nan), cup_position=good[0].cup_position, reward=0.0,
                  status="invalid_parameters")
    path = _store_with(tmp_path / "with-invalid.h5", good + [bad])
    result = bp("gp", "fit", path, "--json")
    assert result.exit_code in (0, 2), (result.exit_code, repr(result.exception))
    assert "Traceback" not in result.output


def _live_writer(path: Path):
    """A real writer process holding a store open (SWMR, as bp learn does), with one rollout in it."""
    code = (
        "import sys, time\n"
        "import numpy as np\n"
        "from beerpong_core.rollout import Rollout\n"
        "from beerpong_core.store import RolloutStore\n"
        "run = RolloutStore.create_run(sys.argv[1], learner='x', learner_params={}, scenario='s', "
        "scenario_config={}, simulator='drake', simulator_config={}, seed=0)\n"
        "run.append(Rollout(parameters=np.zeros(15), cup_position=np.zeros(3), reward=0.5), iteration=0, sample=0)\n"
        "print('ready', flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    return proc


@pytest.mark.parametrize("victim", ["closed_store", "live_store", "killed_store", "text", "truncated_model", "empty"])
def test_gp_fit_never_writes_over_a_file_that_is_not_a_gp_model(power_store, tmp_path, victim):
    """`bp gp fit STORE --out STORE` overwrote a live or killed rollout store (its guard could not open it)."""
    import shutil
    import signal

    target = tmp_path / f"{victim}.h5"
    proc = None
    if victim == "closed_store":
        shutil.copy(power_store, target)
    elif victim in ("live_store", "killed_store"):
        proc = _live_writer(target)
        if victim == "killed_store":
            proc.send_signal(signal.SIGKILL)
            proc.wait()
    elif victim == "text":
        target.write_text("my notes\n")
    elif victim == "truncated_model":
        model = tmp_path / "model.h5"
        assert bp("gp", "fit", power_store, "--out", model, "--holdout", "0").exit_code == 0
        target.write_bytes(model.read_bytes()[:100])
    else:
        target.write_bytes(b"")
    before = target.read_bytes()
    try:
        result = bp("gp", "fit", power_store, "--out", target, "--holdout", "0")
        assert result.exit_code == 2, result.output
        assert "Error:" in result.output and "--out" in result.output and "Traceback" not in result.output
        assert target.read_bytes() == before  # not a byte changed
        if victim != "text" and victim != "empty" and victim != "truncated_model":
            with open_store(target) as store:  # the store is still readable by bp, every row there
                assert len(store.rollouts()) >= 1
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


def test_gp_fit_replaces_its_own_model_and_gp_plot_only_its_own_png(power_store, tmp_path):
    model = tmp_path / "model.h5"
    assert bp("gp", "fit", power_store, "--out", model, "--holdout", "0").exit_code == 0
    assert bp("gp", "fit", power_store, "--out", model, "--holdout", "0").exit_code == 0  # a model: replaced
    GaussianProcess.load(model)
    store_copy = tmp_path / "s.h5"
    store_copy.write_bytes(power_store.read_bytes())
    result = bp("gp", "plot", power_store, "--out", store_copy)
    assert result.exit_code == 2 and "not a PNG" in result.output and "Traceback" not in result.output
    assert store_copy.read_bytes() == power_store.read_bytes()


def _crafted_model(fitted_path: Path, path: Path, kind: str) -> Path:
    """A copy of a real model file made hostile in one way."""
    import gzip
    import shutil

    import h5py
    import numpy as np

    shutil.copy(fitted_path, path)
    with h5py.File(path, "a") as f:
        if kind == "gzip-bomb":  # 2 MB on disk that inflates to 2 GB of JSON
            import zlib

            deflater = zlib.compressobj(9, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
            block = b" " * 2**20
            blob = deflater.compress(b"[") + b"".join(deflater.compress(block) for _ in range(2048))
            blob += deflater.compress(b"]") + deflater.flush()
            del f["osp/rollouts_json"]
            f["osp"].create_dataset("rollouts_json", data=np.frombuffer(blob, dtype=np.uint8))
        elif kind == "huge-X":  # a dataset claiming 10^9 points, none written
            del f["X"]
            f.create_dataset("X", shape=(10**9, 15), dtype="f8", chunks=(1024, 15))
        elif kind == "nested-json":
            f["osp"].attrs["report"] = "[" * 100_000 + "]" * 100_000
        elif kind == "rollouts-not-a-list":
            del f["osp/rollouts_json"]
            f["osp"].create_dataset("rollouts_json", data=np.frombuffer(gzip.compress(b'{"a": 1}'), dtype=np.uint8))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["gzip-bomb", "huge-X", "nested-json", "rollouts-not-a-list"])
def test_a_hostile_model_file_is_one_line_within_seconds_and_bounded_memory(fitted, tmp_path, kind, subprocess_env):
    """A 3 MB gzip bomb kept bp learn --model busy for more than 60 s; a huge X and deeply nested JSON were
    tracebacks."""
    import resource
    import time

    model = _crafted_model(Path(fitted[0]), tmp_path / f"{kind}.h5", kind)

    def limited() -> None:  # 1 GiB of address space beyond what Python and numpy take to start
        resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))

    for args in (["learn", "--plugin", "osp", "--model", str(model), "--rollouts", "1", "--out",
                  str(tmp_path / "r.h5"), "--quiet"], ["gp", "plot", str(model), "-o", str(tmp_path / "p.png")]):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "beerpong_core", *args], capture_output=True, text=True,
                              timeout=60, env=subprocess_env, preexec_fn=limited)
        took = time.perf_counter() - t0
        assert proc.returncode == 2, (args, proc.stderr)
        assert "Traceback" not in proc.stderr and proc.stderr.startswith("Error: "), proc.stderr
        assert took < 15, (args, took)
