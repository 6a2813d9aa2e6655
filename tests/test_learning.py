"""Tests of ``bp learn`` end to end: the real Drake simulator, real HDF5 stores, the real CLI.

* a short PoWER run writes a store whose metadata and rollouts read back, and
  every stored rollout replays bit-identically in a fresh simulator;
* a second run to the same file is appended (run-0001), the first kept;
* a run killed with SIGKILL leaves every rollout it had written readable; a
  run stopped with Ctrl-C (SIGINT) exits 130 with its run closed;
* user mistakes (``--set``, ``--scenario``, ``--plugin``, ``--rollouts`` with
  ``--updates``, bad warm-start files) exit 2 with a message, no traceback;
* ``--workers 2`` gives the same rollouts, in the same order, as a serial run;
* warm-start data of another simulator configuration is refused unless
  ``--allow-mixed-sim``.

Runs are kept short (12-25 rollouts, ~60 ms each).  The CLI runs in-process
through click's ``CliRunner`` except where a signal has to reach it.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import weakref
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from beerpong_core.cli import cli
from beerpong_core.rollout import STATUSES, Bounce, Rollout
from beerpong_core.store import RolloutStore, config_hash, open_store
from beerpong_core.testing import assert_user_error, last_json

pytestmark = pytest.mark.drake
pytest.importorskip("pydrake")
pytest.importorskip("beerpong_sim_drake")
pytest.importorskip("beerpong_learners")

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    """Every test runs in its own directory, so a default ``bp-runs/`` never lands in the repository."""
    monkeypatch.chdir(tmp_path)


def bp(*args: str):
    """``bp ARGS`` in this process; returns click's Result (``output`` holds stdout and stderr)."""
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)




# ----------------------------------------------------------------- a real run
@pytest.fixture(scope="module")
def power_run(tmp_path_factory):
    """``bp learn --plugin power --cup 2.8 --rollouts 12`` into a fresh store: (path, summary)."""
    out = tmp_path_factory.mktemp("power") / "power.h5"
    result = bp("learn", "--plugin", "power", "--cup", "2.8", "--rollouts", "12", "--out", out, "--quiet", "--json")
    return out, last_json(result)


def test_power_run_writes_a_store_with_its_metadata(power_run):
    from beerpong_learners.power import PowerLearner
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    path, summary = power_run
    assert summary["learner"] == "power" and summary["scenario"] == "static" and summary["cup"] == 2.8
    assert summary["rollouts"] == 12 and summary["run"] == "run-0000" and summary["out"] == str(path)
    assert summary["updates"] == 2  # batches of 10: the first, then the 2 evaluated rollouts of the cut second
    assert summary["interrupted"] is False and summary["seed"] == 0
    with open_store(path) as store:
        (run,) = store.runs()
        assert run.run_id == "run-0000" and run.n_rollouts == 12 and run.closed
        m = run.metadata
        sim = DrakeWamSimulator()
        assert m["learner"] == "power" and m["simulator"] == "drake" and m["scenario"] == "static"
        assert m["simulator_config"] == json.loads(json.dumps(dict(sim.config())))
        assert m["simulator_config_hash"] == config_hash(sim.config())
        assert m["seed"] == 0 and m["n_params"] == 15
        assert m["scenario_config"] == {"cup": 2.8}
        assert m["learner_params"] == PowerLearner().get_params()
        assert m["extra"]["workers"] == 1 and m["extra"]["warm_start"] == []
        rollouts = store.rollouts()
        cols = store.arrays()
    assert len(rollouts) == 12
    np.testing.assert_array_equal(cols["iteration"], [0] * 10 + [1] * 2)
    np.testing.assert_array_equal(cols["sample"], list(range(10)) + [0, 1])
    assert all(r.cup_position[1] == 2.8 for r in rollouts)
    assert all(r.status in STATUSES and 0.0 <= r.reward <= 1.0 and r.parameters.shape == (15,) for r in rollouts)
    assert summary["best_reward"] == pytest.approx(max(r.reward for r in rollouts))
    assert summary["successes"] == sum(r.success for r in rollouts)
    # the stored torque measure is what the summary counts
    assert all(math.isfinite(r.peak_torque_ratio) and r.peak_torque_ratio > 0 for r in rollouts)
    assert summary["saturated"] == sum(r.peak_torque_ratio > 1.0 for r in rollouts)
    assert summary["safe_successes"] == sum(r.success and r.status == "ok" and r.peak_torque_ratio <= 1.0
                                            for r in rollouts)
    # the first batch explores around the paper's initialisation with seed 0
    theta0 = sim.initial_parameters(np.random.default_rng(0))
    spread = np.array([r.parameters for r in rollouts[:10]]) - theta0
    assert 0.0 < np.abs(spread).max() < 5 * PowerLearner().std_scale  # within 5 exploration stds


def test_every_stored_rollout_replays_identically(power_run):
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    path, _ = power_run
    with open_store(path) as store:
        stored = store.rollouts()
    fresh = DrakeWamSimulator()
    for i, r in enumerate(stored):
        again = fresh.simulate(r.parameters, r.cup_position, record_trajectory=False)
        assert again == r, (i, r.summary(), again.summary())


def test_a_second_run_to_the_same_file_is_appended(power_run, tmp_path):
    path = tmp_path / "two-runs.h5"
    shutil.copyfile(power_run[0], path)
    with open_store(path) as store:
        before = store.rollouts()
    summary = last_json(bp("learn", "--plugin", "fd", "--cup", "3.1", "--rollouts", "3", "--seed", "5",
                            "--out", path, "--quiet", "--json"))
    assert summary["run"] == "run-0001" and summary["rollouts"] == 3
    with open_store(path) as store:
        runs = store.runs()
        assert [r.run_id for r in runs] == ["run-0000", "run-0001"]
        assert [r.n_rollouts for r in runs] == [12, 3] and all(r.closed for r in runs)
        assert runs[0].metadata["learner"] == "power" and runs[1].metadata["learner"] == "fd"
        assert runs[1].metadata["seed"] == 5
        assert store.rollouts(run="run-0000") == before  # untouched
        assert all(r.cup_position[1] == 3.1 for r in store.rollouts(run=1))


# -------------------------------------------------- progress off a terminal, the summary
PROGRESS_LINE = (r"^power on drake: (\d+)/12 rollouts \((\d+) %\) in \d+s, (\d+) success(?:es)?, "
                 r"best reward (\d\.\d{3})(?:, ETA \d+s)?$")


def test_learn_off_a_terminal_prints_progress_lines_and_quiet_prints_none(tmp_path, subprocess_env):
    """stderr a pipe (CI, nohup, a notebook): click's bar printed its label and nothing more until the summary."""
    import re

    cmd = [sys.executable, "-m", "beerpong_core.cli", "learn", "--plugin", "power", "--cup", "2.8", "--rollouts", "12"]
    run = subprocess.run([*cmd, "--out", str(tmp_path / "a.h5")], capture_output=True, text=True, timeout=300,
                         env=subprocess_env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    lines = [re.match(PROGRESS_LINE, line) for line in run.stderr.splitlines() if line.startswith("power on drake:")]
    assert lines and all(lines), run.stderr
    counts = [int(m.group(1)) for m in lines]
    assert counts == sorted(set(counts)) and counts[-1] == 12 and lines[-1].group(2) == "100" and len(lines) <= 11
    # the summary: the successes beside the reward, and what tells them apart; the last line agrees with it
    successes_line, reward_line = [line for line in run.stdout.splitlines()
                                   if line.startswith(("successes ", "reward "))]
    successes = int(re.match(r"successes (\d+) of 12", successes_line).group(1))
    best = float(reward_line.split()[2].rstrip(";"))
    assert int(lines[-1].group(3)) == successes and abs(float(lines[-1].group(4)) - best) <= 5e-4
    assert "(the reward rates how close the ball came to the cup; a success is the ball in the cup" in run.stdout
    quiet = subprocess.run([*cmd, "--out", str(tmp_path / "q.h5"), "--quiet"], capture_output=True, text=True,
                           timeout=300, env=subprocess_env, cwd=tmp_path)
    assert quiet.returncode == 0, quiet.stderr
    assert "rollouts (" not in quiet.stderr and "power on drake" not in quiet.stderr, quiet.stderr


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _lines_of(total: int, steps, **kwargs) -> tuple[list[tuple[float, str]], object]:
    """``ProgressLines`` on a pipe-like stream, fed ``steps`` = [(seconds later, rollouts)]: [(time, line)]."""
    import io

    from beerpong_core.progress import ProgressLines

    class Pipe(io.StringIO):
        def __init__(self):
            super().__init__()
            self.stamps = []

        def write(self, text):
            self.stamps.append((clock.now, text.strip()))
            return super().write(text)

    clock = _Clock()
    stream = Pipe()
    progress = ProgressLines(total, "fd on drake", stream=stream, clock=clock, **kwargs)
    for dt, n in steps:
        clock.now += dt
        progress.add(n, 0, 0.5)
    return stream.stamps, progress


def test_progress_lines_every_tenth_or_ten_seconds_and_an_eta_from_batches():
    # a fast run, FD's batches of 20 every second: a line at each tenth of it, no more
    stamps, progress = _lines_of(200, [(1.0, 20)] * 10)
    assert [line.split(": ")[1].split(" rollouts")[0] for _, line in stamps] == [f"{20 * k}/200" for k in range(1, 11)]
    # the ETA from the batches' rate (the old one, the median interval between single rollouts, said 0s: a batch's
    # rollouts arrive at once)
    assert "ETA 8s" in stamps[1][1] and "ETA" not in stamps[-1][1]
    # a slow run, a rollout every 2.5 s: a line every 10 s, long before a tenth of it (100 rollouts) is done
    stamps, _ = _lines_of(1000, [(2.5, 1)] * 60)
    times = [t for t, _ in stamps]
    assert len(times) == 15 and all(abs(b - a - 10.0) < 1e-9 for a, b in itertools.pairwise(times))
    assert stamps[0][1].startswith("fd on drake: 4/1000 rollouts (0 %) in 10s, 0 successes, best reward 0.500, ETA")
    # quiet, or a terminal: nothing (bp learn draws its bar there)
    assert _lines_of(200, [(1.0, 20)] * 10, quiet=True)[0] == []
    from beerpong_core.progress import ProgressLines

    class Terminal:
        def isatty(self):
            return True

        def write(self, text):
            raise AssertionError(f"wrote {text!r} on a terminal")

    quiet = ProgressLines(10, "x", stream=Terminal())
    quiet.add(10, 1, 0.9)
    assert not quiet.enabled and quiet.done == 10 and quiet.successes == 1


# ---------------------------------------------------------------- kill, Ctrl-C
def _start_learning(out: Path, env: dict, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "beerpong_core.cli", "learn", "--plugin", "fd", "--rollouts", "1000",
           "--out", str(out), "--quiet", *extra]
    # SIGINT back to the default, whatever the shell running pytest did to it (so Python installs its handler)
    return subprocess.Popen(cmd, cwd=out.parent, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _wait_for_rollouts(proc: subprocess.Popen, out: Path, at_least: int, timeout: float = 90.0) -> int:
    """Poll the store with the reader until it holds ``at_least`` rollouts; returns the count seen last."""
    deadline = time.monotonic() + timeout
    seen = 0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"bp learn ended early ({proc.returncode}): {proc.stderr.read().decode()}")
        if out.exists():
            try:
                with open_store(out, wait=1.0) as store:
                    runs = store.runs()
                    seen = runs[0].n_rollouts if runs else 0
            except Exception as exc:  # the reader must never fail on a live writer's file
                proc.kill()
                raise AssertionError(f"reading the live store failed: {exc!r}") from exc
            if seen >= at_least:
                return seen
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"only {seen} rollouts after {timeout} s")


def _check_sane(rollouts: list[Rollout], cup: float = 2.8) -> None:
    for r in rollouts:
        assert r.parameters.shape == (15,) and np.all(np.isfinite(r.parameters))
        assert r.status in STATUSES
        assert r.cup_position[1] == cup
        assert 0.0 <= r.reward <= 1.0
        assert r.n_bounces >= 2 or r.reward == 0.0


@pytest.mark.slow
def test_sigkill_leaves_every_written_rollout_readable(tmp_path, subprocess_env):
    out = tmp_path / "killed.h5"
    proc = _start_learning(out, subprocess_env)
    try:
        seen = _wait_for_rollouts(proc, out, 25)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    with open_store(out) as store:
        (run,) = store.runs()
        assert not run.closed  # killed: never marked closed
        assert run.n_rollouts >= seen >= 25
        rollouts = store.rollouts()
        cols = store.arrays()
    assert len(rollouts) == run.n_rollouts
    _check_sane(rollouts)
    n = len(rollouts)
    np.testing.assert_array_equal(cols["iteration"], np.arange(n) // 20)  # fd: batches of 20
    np.testing.assert_array_equal(cols["sample"], np.arange(n) % 20)
    assert len({tuple(r.parameters) for r in rollouts}) == n  # every sample its own draw
    assert not list(tmp_path.glob(".killed.h5.creating-*"))


@pytest.mark.slow
def test_ctrl_c_exits_130_with_the_run_closed(tmp_path, subprocess_env):
    out = tmp_path / "interrupted.h5"
    proc = _start_learning(out, subprocess_env, "--json")
    presses = 0
    try:
        _wait_for_rollouts(proc, out, 5)
        # Ctrl-C.  About 1 press in 15 is lost (see test_ctrl_c_during_a_weakref_callback_is_not_lost): the
        # interrupt lands in one of h5py's weakref callbacks, where Python drops it, and the run goes on.  A
        # user then presses again; so do we, once the first press has clearly been ignored (a run that got
        # it ends within a second).
        while presses < 4:
            proc.send_signal(signal.SIGINT)
            presses += 1
            try:
                stdout, stderr = proc.communicate(timeout=8)
                break
            except subprocess.TimeoutExpired:
                continue
        else:
            pytest.fail("bp learn ignored 4 SIGINTs")
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr.decode()
    text = stderr.decode()
    assert "Traceback" not in text or ("Exception ignored" in text and presses > 1), text
    rollouts = _check_stopped_cleanly(out, stdout)
    assert 5 <= len(rollouts) < 1000


def _check_stopped_cleanly(out: Path, stdout: bytes) -> list[Rollout]:
    """A run stopped by a signal: its JSON summary says interrupted, the run is closed with every row it reports
    (an interrupt inside the store's append, after the row was committed, can leave one more stored than reported,
    never fewer), and plain h5py opens the file (no repair needed).  Returns the stored rollouts."""
    summary = json.loads(stdout.decode().strip().splitlines()[-1])
    assert summary["interrupted"] is True
    with open_store(out) as store:
        (run,) = store.runs()
        assert run.closed
        rollouts = store.rollouts()
    assert summary["rollouts"] <= len(rollouts) <= summary["rollouts"] + 1
    _check_sane(rollouts)
    with h5py.File(out, "r") as f:
        assert int(f["runs/run-0000/n_complete"][0]) == len(rollouts)
    return rollouts


@pytest.mark.slow
@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_sigterm_and_sighup_stop_like_ctrl_c(tmp_path, subprocess_env, sig, code):
    """SIGTERM (timeout, systemd, Slurm, docker stop) and SIGHUP ended bp learn at once, leaving the file as a
    SIGKILL does; they stop it as Ctrl-C does: a message, the run closed, exit 128 + the signal."""
    out = tmp_path / "stopped.h5"
    proc = _start_learning(out, subprocess_env, "--json")
    try:
        _wait_for_rollouts(proc, out, 5)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, stderr.decode()
    text = stderr.decode()
    assert f"stopped by {signal.Signals(sig).name}" in text and "Traceback" not in text, text
    rollouts = _check_stopped_cleanly(out, stdout)
    # and the next run appends to the same file without a repair
    again = subprocess.run([sys.executable, "-m", "beerpong_core.cli", "learn", "--plugin", "fd", "--rollouts", "3",
                            "--out", str(out), "--quiet"], env=subprocess_env, capture_output=True, timeout=120)
    assert again.returncode == 0, again.stderr.decode()
    with open_store(out) as store:
        assert [r.n_rollouts for r in store.runs()] == [len(rollouts), 3]


@pytest.mark.slow
def test_nohup_s_sighup_leaves_the_run_going(tmp_path, subprocess_env):
    """nohup starts bp with SIGHUP ignored; the run's handler replaced that, and a closed terminal stopped it."""
    out = tmp_path / "nohup.h5"
    cmd = [sys.executable, "-m", "beerpong_core.cli", "learn", "--plugin", "fd", "--rollouts", "1000",
           "--out", str(out), "--quiet"]

    def as_nohup() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGHUP, signal.SIG_IGN)

    proc = subprocess.Popen(cmd, cwd=tmp_path, env=subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=as_nohup)
    try:
        seen = _wait_for_rollouts(proc, out, 5)
        proc.send_signal(signal.SIGHUP)
        assert _wait_for_rollouts(proc, out, seen + 20) >= seen + 20  # still throwing: the hang-up was ignored
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr.decode()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_ctrl_c_during_a_weakref_callback_is_not_lost(monkeypatch):
    """A SIGINT delivered while a weakref callback runs (deterministically, here) must still stop the run."""
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        pytest.skip("SIGINT is not handled by Python's default handler in this process")
    original = DrakeWamSimulator.simulate
    calls = []

    def simulate(self, params, cup_position, **kwargs):
        rollout = original(self, params, cup_position, **kwargs)
        calls.append(1)
        if len(calls) == 3:  # the user presses Ctrl-C while some object is being freed through a weakref
            class Token:
                pass

            token = Token()
            ref = weakref.ref(token, lambda _: signal.raise_signal(signal.SIGINT))  # noqa: F841 - must stay alive
            del token
        return rollout

    monkeypatch.setattr(DrakeWamSimulator, "simulate", simulate)
    result = bp("learn", "--plugin", "fd", "--rollouts", "20", "--out", "x.h5", "--quiet", "--json")
    assert result.exit_code == 130, (result.exit_code, result.output)
    assert len(calls) <= 4


# ------------------------------------------------------------------ bad input
def test_unknown_hyperparameter_lists_the_known_ones():
    out = assert_user_error(bp("learn", "--plugin", "fd", "--set", "nope=1", "--out", "x.h5"),
                            "has no hyperparameter 'nope'")
    for name in ("n_samples", "sigma0", "step_size"):
        assert name in out
    out = assert_user_error(bp("learn", "--plugin", "osp", "--set", "kapa=2", "--out", "x.h5"), "'kapa'")
    for name in ("kappa", "trust_region", "noise_ramp", "log_scale"):
        assert name in out
    assert not Path("x.h5").exists()


@pytest.mark.parametrize("setting, fragment", [
    ("n_samples=abc", "expected a value of type int"),
    ("n_samples=2.5", "expected a value of type int"),
    ("sigma0=fast", "expected a value of type float"),
    ("sigma0=nan", "expected a value of type float"),
    ("n_samples", "not of the form key=value"),
    ("=3", "not of the form key=value"),
    ("n_samples=0", "must be a positive number"),
    ("step_size=-1", "must be a positive number"),
])
def test_bad_hyperparameter_values(setting, fragment):
    assert_user_error(bp("learn", "--plugin", "fd", "--set", setting, "--out", "x.h5"), fragment)
    assert not Path("x.h5").exists()


def test_osp_sqp_iterations_must_be_positive():
    assert_user_error(bp("learn", "--plugin", "osp", "--set", "sqp_max_iter=0", "--out", "x.h5"),
                      "must be a positive number")
    assert not Path("x.h5").exists()


def test_osp_release_window_must_be_a_time():
    out = assert_user_error(bp("learn", "--plugin", "osp", "--set", "release_window=-0.01", "--out", "x.h5"),
                            "release_window must be a time in seconds >= 0")
    assert "release_window=0.02" in out  # the fix
    assert not Path("x.h5").exists()


def _osp_told_six_rollouts(monkeypatch, record, **settings):
    """An OSP on the test LineSimulator, told 6 rollouts, whose every ``plan()`` call is passed to ``record``.

    Returns ``(learner, cup)``; ``record(kwargs)`` is called with the planner's keyword arguments.
    """
    from beerpong_core.testing import LineSimulator
    from beerpong_learners import osp

    real_plan = osp.plan

    def plan(*args, **kwargs):
        record(kwargs)
        return real_plan(*args, **kwargs)

    monkeypatch.setattr(osp, "plan", plan)
    sim = LineSimulator()
    learner = osp.OneStepPilco(n_initial=1, **settings)
    learner.setup(sim.n_params, sim.parameter_bounds(), np.zeros(sim.n_params), 0)
    rng = np.random.default_rng(0)
    learner.tell([sim.simulate(x, sim.cup_position(2.8)) for x in rng.normal(0.0, 0.3, (6, sim.n_params))])
    return learner, sim.cup_position(2.8)


def test_osp_passes_its_sqp_iteration_limit_to_the_planner(monkeypatch):
    seen = []
    learner, cup = _osp_told_six_rollouts(monkeypatch, lambda kwargs: seen.append(kwargs["max_iter"]),
                                          sqp_max_iter=7)
    learner.ask(cup)
    assert seen and set(seen) == {7}


def test_osp_fits_and_plans_on_one_blas_thread(monkeypatch):
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    seen = []
    learner, cup = _osp_told_six_rollouts(monkeypatch, lambda kwargs: seen.append(blas_threads()))
    with threadpool_limits(limits=2, user_api="blas"):  # as on the 2-core machine (if this one has 2)
        before = blas_threads()
        learner.ask(cup)
        after = blas_threads()
    assert seen and all(s == {1} for s in seen)
    assert after == before  # the limit holds only while OSP plans


def test_bool_hyperparameter_of_osp_is_parsed():
    assert_user_error(bp("learn", "--plugin", "osp", "--set", "log_scale=maybe", "--out", "x.h5"),
                      "expected a value of type bool")


@pytest.mark.parametrize("args, fragments", [
    (["--plugin", "fd", "--scenario", "nope"], ["no scenario named 'nope'", "shifting", "static"]),
    (["--plugin", "nope"], ["no learner named 'nope'", "fd", "osp", "power"]),
    (["--plugin", "ops"], ["no learner named 'ops'", "did you mean 'osp'?"]),
    (["--plugin", "fd", "--sim", "nope"], ["no simulator named 'nope'", "drake"]),
    (["--plugin", "fd", "--rollouts", "5", "--updates", "1"], ["both a number of rollouts and of updates given"]),
    (["--plugin", "fd", "--cup", "9"], ["outside the scene's range"]),
    (["--plugin", "fd", "--workers", "0"], ["workers must be an integer >= 1"]),
    (["--plugin", "fd", "--scenario", "shifting", "--scenario-set", "every=0"], ["every >= 1"]),
    (["--plugin", "fd", "--model", "model.h5"], ["learner 'fd' takes no model file"]),
    (["--plugin", "fd", "--model", "model.h5"], ["learner 'fd' takes no model file", "drop --model"]),
    (["--plugin", "fd", "--scenario-set", "every=3"], ["scenario 'static' has no option 'every'"]),
    (["--plugin", "fd", "--scenario", "shifting", "--scenario-set", "evry=3"], ["did you mean 'every'"]),
    (["--plugin", "fd", "--set", "n_sample=3"], ["has no hyperparameter 'n_sample'", "did you mean 'n_samples'"]),
])
def test_bad_options_exit_2_with_a_clear_message(args, fragments):
    assert_user_error(bp("learn", *args, "--out", "x.h5", "--quiet"), *fragments)
    assert not Path("x.h5").exists()


def test_out_that_is_not_a_store_is_refused_and_left_alone(tmp_path):
    notes = tmp_path / "notes.h5"
    notes.write_text("my notes\n")
    assert_user_error(bp("learn", "--plugin", "fd", "--rollouts", "1", "--out", notes, "--quiet"),
                      "not an HDF5 file")
    assert notes.read_text() == "my notes\n"


def test_negative_seed_is_a_user_error():
    assert_user_error(bp("learn", "--plugin", "fd", "--rollouts", "1", "--seed", "-1", "--out", "x.h5", "--quiet"))


@pytest.mark.parametrize("length", [["--rollouts", "0"], ["--updates", "0"], ["--rollouts", "-3"]])
def test_zero_run_length_is_refused_before_anything_is_written(length):
    assert_user_error(bp("learn", "--plugin", "fd", *length, "--out", "x.h5", "--quiet"), "must be an integer >= 1")
    assert not Path("x.h5").exists()


# -------------------------------------------------------------------- workers
def test_two_workers_give_the_serial_rollouts_in_order(tmp_path):
    serial, parallel = tmp_path / "serial.h5", tmp_path / "parallel.h5"
    common = ["learn", "--plugin", "fd", "--updates", "1", "--seed", "7", "--cup", "3.0", "--quiet", "--json"]
    s1 = last_json(bp(*common, "--out", serial))
    s2 = last_json(bp(*common, "--out", parallel, "--workers", "2"))
    assert s1["rollouts"] == s2["rollouts"] == 20 and s1["updates"] == s2["updates"] == 1
    with open_store(serial) as a, open_store(parallel) as b:
        ra, rb = a.rollouts(), b.rollouts()
        ca, cb = a.arrays(), b.arrays()
        assert b.runs()[0].metadata["extra"]["workers"] == 2
    assert len(ra) == len(rb) == 20
    for i, (x, y) in enumerate(zip(ra, rb, strict=True)):
        assert x == y, i
    for k in ("iteration", "sample"):
        np.testing.assert_array_equal(ca[k], cb[k])
    for k in ("best_reward", "successes", "first_success", "final_mean_reward"):
        assert s1[k] == s2[k]


@given(n=st.integers(0, 500), workers=st.integers(1, 16))
def test_chunk_bounds_cover_the_batch_in_order_in_shrinking_tasks(n, workers):
    from beerpong_core.executors import chunk_bounds

    bounds = chunk_bounds(n, workers)
    assert bool(bounds) == (n > 0)
    assert [a for a, _ in bounds] == [0, *(b for _, b in bounds[:-1])][: len(bounds)]  # contiguous, in order
    assert (bounds[-1][1] if bounds else 0) == n
    sizes = [b - a for a, b in bounds]
    assert all(s >= 1 for s in sizes) and sizes == sorted(sizes, reverse=True)
    if n >= 2 * workers:
        assert sizes[-workers:] == [1] * workers  # the last tasks are single rollouts, to fill the gaps


def test_a_stop_returns_the_batch_s_finished_prefix_in_order():
    """DaskExecutor.map on a real LocalCluster: in order and equal to the serial rollouts, whole or (stopped) a
    prefix."""
    from beerpong_core.executors import DaskExecutor, SerialExecutor, SimulatorSpec
    from beerpong_core.plugins import get_registry

    sim = get_registry().get("simulators", "drake").factory()
    params = np.array([sim.initial_parameters(np.random.default_rng(seed)) for seed in range(8)])  # (8, 15)
    cups = np.repeat(sim.cup_position(3.0)[None, :], len(params), axis=0)  # (8, 3)
    serial = SerialExecutor(sim).map(params, cups)
    executor = DaskExecutor(SimulatorSpec("drake"), 2)
    try:
        assert executor.map(params, cups) == serial
        stopped = executor.map(params, cups, stop=lambda: True)  # stop asked from the start
        assert len(stopped) < len(serial) and stopped == serial[: len(stopped)]
        assert executor.map(params, cups) == serial  # the cancelled tasks left nothing behind
    finally:
        executor.close()


# ----------------------------------------------------------------- warm start
def _mixed_store(path: Path) -> None:
    """A store recorded with another simulator configuration, holding two rollouts."""
    with RolloutStore.create_run(path, learner="power", learner_params={}, scenario="static",
                                 scenario_config={"cup": 2.5}, simulator="drake", simulator_config={"other": 1},
                                 seed=0) as run:
        for j in range(2):
            theta = np.r_[1.25, 1.2, 0.0, np.zeros(12)] + 0.05 * j
            r = Rollout(parameters=theta, cup_position=[0.0, 2.5, 0.8], reward=0.3, release_time=0.1,
                        bounces=(Bounce(0.4, [0, 1.3, 0.82], "table"), Bounce(0.7, [0, 2.4 + 0.1 * j, 0.82], "table")),
                        final_position=[0.0, 2.6, 0.82], end_time=1.0)
            run.append(r, iteration=0, sample=j)


def test_bad_warm_start_files(tmp_path, not_stores):
    cases = [(path, [path.name, fragment]) for path, fragment in not_stores.values()]
    cases.append((tmp_path, ["is a directory"]))  # click.Path(dir_okay=False)
    text = not_stores["text"][0]
    for path, fragments in cases:
        out = tmp_path / f"out-{path.name}.h5"
        assert_user_error(bp("learn", "--plugin", "osp", "--rollouts", "1", "--warm-start", path, "--out", out,
                             "--quiet"), *fragments)
        assert not out.exists()
    assert text.read_text() == "not a store\n"


def test_warm_start_from_another_simulator_configuration_needs_allow_mixed_sim(tmp_path):
    mixed = tmp_path / "mixed.h5"
    _mixed_store(mixed)
    out = tmp_path / "out.h5"
    args = ["learn", "--plugin", "osp", "--rollouts", "1", "--warm-start", mixed, "--out", out]
    text = assert_user_error(bp(*args, "--quiet"), "different simulator configuration", "--allow-mixed-sim")
    assert config_hash({"other": 1}) in text
    assert not out.exists()
    result = bp(*args, "--allow-mixed-sim", "--json")
    assert result.exit_code == 0, (result.output, result.exception)
    assert "warm start: 2 rollouts from 1 file(s)" in result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["rollouts"] == 1
    with open_store(out) as store:
        (run,) = store.runs()
        assert run.metadata["extra"]["warm_start"] == [str(mixed)]
        assert run.n_rollouts == 1


def test_warm_start_from_a_store_of_this_simulator_is_accepted(power_run, tmp_path):
    out = tmp_path / "osp.h5"
    result = bp("learn", "--plugin", "osp", "--cup", "3.0", "--rollouts", "2", "--warm-start", power_run[0],
                "--out", out, "--json")
    summary = last_json(result)
    assert "warm start: 12 rollouts from 1 file(s)" in result.stderr
    assert summary["rollouts"] == 2 and summary["updates"] == 2
    with open_store(out) as store:
        rollouts = store.rollouts()
    _check_sane(rollouts, cup=3.0)
    with open_store(power_run[0]) as store:
        prior = store.rollouts()
    # OSP plans from the prior: its first throw is not one of the stored parameter vectors
    assert all(not np.array_equal(rollouts[0].parameters, r.parameters) for r in prior)


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out.extend(int(x) for x in text)
    return out


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc to find the worker processes")
def test_a_killed_worker_is_replaced_and_the_run_completes_with_the_serial_rollouts(tmp_path, subprocess_env):
    """SIGKILL of a dask worker mid-run: dask starts a new one and runs its chunk again; nothing is lost
    (the process pool before dask ended the run and lost the batch)."""
    out, serial = tmp_path / "workers.h5", tmp_path / "serial.h5"
    cmd = [sys.executable, "-m", "beerpong_core.cli", "learn", "--plugin", "fd", "--rollouts", "200", "--quiet"]
    proc = subprocess.Popen([*cmd, "--out", str(out), "--workers", "2"], cwd=tmp_path, env=subprocess_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_for_rollouts(proc, out, 25)
        # the dask worker processes are the children spawned by multiprocessing (not its resource tracker)
        workers = [p for p in _children(proc.pid) if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
        assert len(workers) == 2, "expected two worker processes"
        os.kill(workers[-1], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr.decode()
    assert "warning: 1 dask worker process died during the run" in stderr.decode(), stderr.decode()
    subprocess.run([*cmd, "--out", str(serial)], cwd=tmp_path, env=subprocess_env, check=True, timeout=300)
    with open_store(out) as a, open_store(serial) as b:
        (run,) = a.runs()
        assert run.closed and run.n_rollouts == 200
        assert a.rollouts() == b.rollouts()


@pytest.mark.slow
@pytest.mark.parametrize("entry", ["bp", "-m beerpong_core.cli"])
def test_ctrl_c_in_the_first_moments_is_a_clean_interrupt(tmp_path, subprocess_env, entry):
    """Ctrl-C within the first second printed click's 'Aborted!' (or a traceback) instead of '(interrupted)';
    at 0.3 s on a loaded machine, while Python still imported click (a raw KeyboardInterrupt, return code -2);
    and in one of 39 tries a press was swallowed (inside a finaliser) and the run went on to exit 0.  The bp
    script answers from its first line (about 25 ms after the interpreter starts here: the delays leave it 3x)."""
    outcomes = []
    for delay in (0.08, 0.15, 0.3, 0.6, 0.9):
        out = tmp_path / f"early{delay}.h5"
        if entry == "bp":
            cmd = [str(Path(sys.executable).parent / "bp"), "learn", "--plugin", "fd", "--rollouts", "1000",
                   "--out", str(out), "--quiet"]
            proc = subprocess.Popen(cmd, cwd=out.parent, env=subprocess_env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE,
                                    preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        else:
            proc = _start_learning(out, subprocess_env)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
        text = stderr.decode()
        outcomes.append((delay, proc.returncode, text))
        assert proc.returncode == 130, (delay, text)
        assert "Aborted!" not in text and "Traceback" not in text, (delay, text)
        assert "(interrupted)" in text or "interrupted" in stdout.decode(), (delay, text)
        if out.exists():  # whatever was written is a readable store
            with open_store(out) as store:
                store.runs()
