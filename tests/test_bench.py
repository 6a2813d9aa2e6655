"""``bp bench``: the paper's protocol on a real dask LocalCluster, the real Drake simulator and a real store.

What is checked: a small bench writes every output (store, summary,
figures, report), and ``--quick`` is the miniature it says; the rollouts are identical, compared with ``==``, with 1
and 2 workers and after a bench killed with SIGKILL and resumed; the
summary of the resumed bench equals the uninterrupted one's; ``bp bench
report`` rebuilds it from the store alone; mistakes are clean errors; ``bp
bench run`` benchmarks a third-party learner (examples/beerpong-cmaes) on a
third-party scenario, its cup moves read from the store, and every stored
trial reruns bit for bit from the run spec it carries.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from beerpong_core.store import open_store

pytestmark = [pytest.mark.drake, pytest.mark.slow]

SMALL = ["--learners", "fd,osp", "--trials", "2", "--budget-updates", "fd=1", "--budget-updates", "osp=6",
         "--seed", "3"]


def bp(*args, timeout=600, env=None):
    return subprocess.run([sys.executable, "-m", "beerpong_core.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env)


def trials_of(store_path: Path) -> dict[str, list]:
    """trial key -> its rollouts, from a bench store."""
    out = {}
    with open_store(store_path) as store:
        for run in store.runs():
            trial = run.metadata["extra"]["bench"]["trial"]
            if run.closed:
                out[f"{trial['spec']['learner']}/{trial['index']}"] = store.rollouts(run=run.run_id)
    return out


def comparable(summary: dict) -> dict:
    """A summary without what depends on when and where it ran."""
    return {k: v for k, v in summary.items() if k not in ("environment", "timing")}


def test_quick_is_a_miniature_of_the_protocol():
    """--quick's trials (running them is a minute of the suite; the small bench below runs the same code)."""
    from beerpong_core.bench.spec import quick_spec

    spec = quick_spec("static")
    trials = spec.trials_list()
    assert len(trials) == 18 and {t.learner for t in trials} == {"fd", "power", "osp"}
    assert {t.learner: t.spec.budget for t in trials} == {"fd": ("updates", 8), "power": ("updates", 10),
                                                           "osp": ("updates", 25)}
    assert {t.spec.scenario for t in trials} == {"static"} and {t.seed for t in trials} == set(range(6))
    by_learner = {name: [t.cup for t in trials if t.learner == name] for name in ("fd", "power", "osp")}
    assert by_learner["fd"] == by_learner["power"] == by_learner["osp"] and len(set(by_learner["fd"])) == 6
    assert all(2.0 <= c <= 3.7 for c in by_learner["fd"])


def test_static_bench_writes_store_summary_figures_and_report(tmp_path, subprocess_env):
    out = tmp_path / "small"
    budgets = ["--budget-updates", "fd=1", "--budget-updates", "power=2", "--budget-updates", "osp=4"]
    result = bp("bench", "static", "--learners", "fd,power,osp", "--trials", "2", *budgets, "--workers", "2",
                "--out", out, "--json", env=subprocess_env)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)  # stdout is one JSON document; progress went to stderr
    assert "[6/6]" in result.stderr and "ETA" in result.stderr
    assert set(summary["learners"]) == {"fd", "power", "osp"} and summary["stored_trials"] == 6
    for name, n in (("fd", 20), ("power", 20), ("osp", 4)):
        s = summary["learners"][name]
        assert s["trials_done"] == 2 and s["rollouts"] == n and len(s["success_fraction"]) == n
        assert all(0.0 <= x <= 1.0 for x in s["reward_mean"])
        assert [t["cup"] for t in s["trials"]] == [t["cup"] for t in summary["learners"]["fd"]["trials"]]
        # the policy (theta_ without exploration) thrown after every update, until it succeeds: at an update's end
        assert s["policy_measured"] and s["policy_succeeded"] == sum(t["first_policy_success"] is not None
                                                                    for t in s["trials"])
        batch = {"fd": 20, "power": 10, "osp": 1}[name]
        assert all(t["first_policy_success"] is None or t["first_policy_success"] % batch == 0 for t in s["trials"])
        # and after the last update: what the learner learned (a final success has a first one)
        assert all(isinstance(t["final_policy_success"], bool) for t in s["trials"])
        assert s["policy_final_succeeded"] == sum(t["final_policy_success"] for t in s["trials"])
        assert all(t["first_policy_success"] is not None for t in s["trials"] if t["final_policy_success"])
    assert "after_move" not in summary["learners"]["osp"]  # the cup stays: figure 5, no statistics of moves
    assert json.loads((out / "summary.json").read_text())["learners"] == summary["learners"]
    for png in ("fig5_reward.png", "fig5_success.png", "fig5_first_success.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / png).stat().st_size > 10_000
        assert f"({png})" in (out / "report.md").read_text()
    assert "| final policy succeeds |" in (out / "report.md").read_text()
    with open_store(out / "rollouts.h5") as store:
        runs = store.runs()
    assert len(runs) == 6 and all(r.closed for r in runs)
    assert {r.metadata["learner"] for r in runs} == {"fd", "power", "osp"}


def test_same_rollouts_with_one_or_two_workers_an_existing_cluster_and_after_a_kill_and_resume(tmp_path,
                                                                                               subprocess_env):
    one, two, killed = tmp_path / "one", tmp_path / "two", tmp_path / "killed"
    a = bp("bench", "static", *SMALL, "--workers", "1", "--out", one, "--json", env=subprocess_env)
    assert a.returncode == 0, a.stderr
    b = bp("bench", "static", *SMALL, "--workers", "2", "--out", two, "--json", env=subprocess_env)
    assert b.returncode == 0, b.stderr
    ra, rb = trials_of(one / "rollouts.h5"), trials_of(two / "rollouts.h5")
    assert set(ra) == {"fd/0", "fd/1", "osp/0", "osp/1"}
    assert ra == rb  # Rollout ==: every field, bit for bit
    assert comparable(json.loads(a.stdout)) == comparable(json.loads(b.stdout))
    # stderr a pipe: the rollouts as the workers throw them (fd 2 x 20, osp 2 x 6), not only a line per trial
    for run in (a, b):
        progress = [line for line in run.stderr.splitlines() if line.startswith("bench static: ")
                    and " rollouts (" in line]
        assert progress and progress[-1].startswith("bench static: 52/52 rollouts (100 %) in "), run.stderr
        assert len(progress) <= 11 and "best reward" in progress[-1]

    # an existing cluster (dask scheduler + dask worker, started single-threaded as the README says)
    env = {**subprocess_env, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    file = tmp_path / "scheduler.json"
    daemons = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--scheduler-file", str(file),
                                 "--port", "0", "--dashboard-address", ":0"], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        deadline = time.time() + 60
        while not file.exists() and time.time() < deadline:
            time.sleep(0.2)
        daemons.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                         str(file), "--nthreads", "1", "--nworkers", "2"], env=env,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        address = json.loads(file.read_text())["address"]
        e = bp("bench", "static", *SMALL, "--scheduler", address, "--out", tmp_path / "ext", "--quiet",
               env=subprocess_env)
        assert e.returncode == 0, e.stderr
        assert "rollouts (" not in e.stderr and "[1/4]" not in e.stderr, e.stderr  # --quiet: no progress at all
    finally:
        for d in daemons:
            os.killpg(d.pid, signal.SIGKILL)
            d.wait()
    assert trials_of(tmp_path / "ext" / "rollouts.h5") == ra

    # a bench killed (SIGKILL, driver and workers) once a trial is stored, then resumed
    proc = subprocess.Popen([sys.executable, "-m", "beerpong_core.cli", "bench", "static", *SMALL, "--workers", "1",
                             "--out", str(killed)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, env=subprocess_env)
    deadline = time.time() + 300
    try:
        while time.time() < deadline:
            if (killed / "rollouts.h5").exists() and len(trials_of(killed / "rollouts.h5")) >= 1:
                break
            if proc.poll() is not None:
                pytest.fail(f"the bench ended before it could be killed: {proc.stderr.read().decode()}")
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    stored = trials_of(killed / "rollouts.h5")
    assert 1 <= len(stored) < 4
    refused = bp("bench", "static", *SMALL, "--out", killed, env=subprocess_env)
    assert refused.returncode == 2 and "holds a bench already" in refused.stderr and "--resume" in refused.stderr
    c = bp("bench", "static", *SMALL, "--workers", "2", "--out", killed, "--resume", "--json", env=subprocess_env)
    assert c.returncode == 0, c.stderr
    assert f"{len(stored)} of 4 trials already stored" in c.stderr
    assert trials_of(killed / "rollouts.h5") == ra
    assert comparable(json.loads(c.stdout)) == comparable(json.loads(a.stdout))
    assert json.loads(c.stdout)["timing"]["resumed"] is True

    # the report rebuilt from the store alone: the same summary
    (one / "summary.json").unlink()
    (one / "fig5_reward.png").unlink()
    r = bp("bench", "report", one, "--json", env=subprocess_env)
    assert r.returncode == 0, r.stderr
    assert comparable(json.loads(r.stdout)) == comparable(json.loads(a.stdout))
    assert (one / "fig5_reward.png").is_file() and (one / "summary.json").is_file()


@pytest.mark.parametrize("args, fragment", [
    (["static", "--learners", "fd,nope"], "no learner named 'nope'"),
    (["static", "--set", "kappa=2"], "does not start with one of the bench's learners"),
    (["static", "--learners", "osp", "--set", "osp.kapa=2"], "did you mean 'kappa'"),
    (["static", "--learners", "osp", "--budget-updates", "fd=3"], "not among --learners"),
    (["static", "--trials", "0"], "--trials must be >= 1"),
    (["static", "--resume"], "--resume needs --out"),
    (["shifting", "--warm-start", "missing.h5"], "does not exist"),
    (["report", "."], "holds no bench"),
    (["static", "--cups", "2.5", "--cups", "far"], "--cups 'far' is not a distance in metres"),
])
def test_bench_mistakes_are_clean_errors(args, fragment, tmp_path, subprocess_env):
    result = subprocess.run([sys.executable, "-m", "beerpong_core.cli", "bench", *args], capture_output=True,
                            text=True, cwd=tmp_path, env=subprocess_env, timeout=120)
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert fragment in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize("args, fragment", [
    (["--scenario", "static"], "Missing option '--learners'"),
    (["--learners", "osp", "--scenario", "nope"], "no scenario named 'nope'"),
    (["--learners", "osp", "--scenario", "shifting", "--scenario-set", "evry=3"], "did you mean 'every'"),
    (["--learners", "osp", "--sim-set", "air_drgg=true"], "did you mean 'air_drag'"),
    (["--learners", "osp,fd", "--budget-updates", "osp=2", "--budget-rollouts", "osp=9"], "budgeted twice"),
    (["--learners", "osp", "--budget-rollouts", "osp=many"], "is not LEARNER=N or N"),
    (["--learners", "osp", "--budget-rollouts", "fd=5"], "--budget-rollouts names 'fd', which is not among"),
    (["--learners", "osp", "--cup-range", "3"], "--cup-range '3' is not LOW:HIGH"),
    (["--learners", "osp", "--cup-range", "3:2"], "is not a range of distances"),
    (["--learners", "osp", "--cups", "none", "--cups", "2.5"],
     "--cups 'none' is not a distance in metres (nor, given alone, 'random' or 'none')"),
])
def test_bench_run_mistakes_are_one_line_before_anything_starts(args, fragment, tmp_path, monkeypatch):
    from click.testing import CliRunner

    from beerpong_core.cli import cli
    from beerpong_core.testing import assert_user_error

    monkeypatch.chdir(tmp_path)
    assert_user_error(CliRunner().invoke(cli, ["bench", "run", *args]), fragment)
    assert list(tmp_path.iterdir()) == []


def test_a_resume_with_another_protocol_or_of_another_version_is_refused(tmp_path, subprocess_env):
    from beerpong_core.bench.spec import paper_static

    out = tmp_path / "b"
    out.mkdir()
    (out / "bench.json").write_text(json.dumps(paper_static(("fd",), trials=7).to_dict()))
    result = bp("bench", "static", "--learners", "fd", "--trials", "2", "--out", out, "--resume", env=subprocess_env)
    assert result.returncode == 2 and "holds another bench (static, learners fd, 7 trials)" in result.stderr, \
        result.stderr
    # a bench.json of the form before benches were specs of any scenario
    (out / "bench.json").write_text(json.dumps({"kind": "static", "learners": ["fd"], "trials": 7, "cups": None,
                                                "cup_range": [2.0, 3.7], "seed": 0, "budget_updates": {}}))
    for args in (["static", "--learners", "fd", "--trials", "7", "--out", out, "--resume"], ["report", out]):
        (out / "rollouts.h5").touch()
        result = bp("bench", *args, env=subprocess_env)
        assert result.returncode == 2 and "not a bench protocol of this beerpong version" in result.stderr, \
            result.stderr
        assert "Traceback" not in result.stderr


def test_a_resume_of_a_directory_without_a_bench_is_refused(tmp_path, subprocess_env):
    """--resume --out DIR, DIR empty (a typo, a wrong path): it started the whole 20-trial bench, silently."""
    empty = tmp_path / "empty"
    empty.mkdir()
    t0 = time.perf_counter()
    result = bp("bench", "static", *SMALL, "--out", empty, "--resume", env=subprocess_env, timeout=120)
    assert result.returncode == 2, result.stderr
    error, fix = result.stderr.strip().splitlines()  # nothing before the error: no "bench static: ..." header
    assert error == f"Error: --resume: {empty} holds no bench to continue (no bench.json, no rollouts.h5)"
    assert fix.startswith("  fix: drop --resume to start a new bench there")
    assert list(empty.iterdir()) == [] and time.perf_counter() - t0 < 60  # no cluster started, nothing written
    missing = bp("bench", "static", *SMALL, "--out", tmp_path / "nope", "--resume", env=subprocess_env, timeout=120)
    assert missing.returncode == 2 and "nope does not exist" in missing.stderr and "drop --resume" in missing.stderr
    assert not (tmp_path / "nope").exists()


def _a_worker_started(proc: subprocess.Popen) -> bool:
    """Whether ``proc`` has started a dask worker process (multiprocessing's spawn) yet."""
    import psutil

    try:
        return any("spawn_main" in " ".join(child.cmdline()) for child in psutil.Process(proc.pid).children())
    except psutil.Error:
        return False


def _stderr_lines(proc: subprocess.Popen) -> tuple[list[str], threading.Thread]:
    """Read ``proc``'s stderr line by line in a thread, as it comes: (the lines so far, the thread)."""
    lines: list[str] = []

    def read() -> None:
        for line in proc.stderr:
            lines.append(line)

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return lines, thread


@pytest.mark.parametrize("sig, whom, when", [
    (signal.SIGTERM, "driver", "rollouts ("),  # timeout, docker stop: the main process, trials running
    (signal.SIGINT, "group", "rollouts ("),  # Ctrl-C at a terminal: every process of the group, workers too
    (signal.SIGINT, "group", "a worker starting"),  # ... while the cluster starts its workers
], ids=["sigterm-to-the-driver-running", "sigint-to-the-group-running", "sigint-to-the-group-starting"])
def test_a_signal_stops_a_bench_with_its_cluster_closed(sig, whom, when, tmp_path, subprocess_env):
    """A SIGTERM killed the driver with its LocalCluster open: "resource_tracker: There appear to be 12 leaked
    semaphore objects"; a Ctrl-C while the workers started killed them ("Nanny failed to start", a traceback).
    Now the bench stops: the cluster closed, a line says how many trials are stored and how to resume, exit 128 + N,
    and no process of it is left."""
    out = tmp_path / "stopped"
    proc = subprocess.Popen([sys.executable, "-m", "beerpong_core.cli", "bench", "static", *SMALL, "--workers", "1",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env=subprocess_env)
    lines, reader = _stderr_lines(proc)
    try:
        deadline = time.time() + 300
        while not (any(when in line for line in lines) if when != "a worker starting" else _a_worker_started(proc)):
            if proc.poll() is not None or time.time() > deadline:
                pytest.fail(f"no {when!r} line before the bench ended ({proc.poll()}): {''.join(lines)}")
            time.sleep(0.02)
        if whom == "group":
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        proc.wait(timeout=120)
        reader.join(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = "".join(lines)
    assert proc.returncode == 128 + sig, text
    assert "leaked semaphore" not in text and "Traceback" not in text, text
    assert "trials stored in" in text and "--resume" in text, text
    deadline = time.time() + 30  # the workers and the resource tracker end with the driver
    while True:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.time() < deadline, "processes of the stopped bench are left"
        time.sleep(0.2)


def test_quick_shifting_bench_marks_the_moves_and_counts_the_first_throws_after_them(tmp_path, subprocess_env):
    out = tmp_path / "shift"
    result = bp("bench", "shifting", "--quick", "--workers", "2", "--out", out, "--json", env=subprocess_env)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    s = summary["learners"]["osp"]
    assert s["trials_done"] == 2 and s["rollouts"] == 20
    # moves every 5 rollouts: the first throws after them are rollout 5 (first half), 10 and 15 (second), 0-based
    assert s["after_move"]["first_half"]["moves"] == 2 and s["after_move"]["second_half"]["moves"] == 4
    for cups in s["cups"]:
        assert len(cups) == 20 and all(2.0 <= c <= 3.7 for c in cups)
        assert all(len(set(cups[b:b + 5])) == 1 for b in range(0, 20, 5))  # one cup per block of 5
        assert len(set(cups)) == 4  # and a new one at every move
    assert (out / "fig6_shifting.png").read_bytes()[:4] == b"\x89PNG"
    assert "first throw after a move" in (out / "report.md").read_text()


def test_cups_random_is_the_default_protocol():
    from beerpong_core.cli.bench import _cups

    assert _cups(()) == "random" and _cups(("random",)) == "random" and _cups(("Random",)) == "random"
    assert _cups(("none",)) == "none" and _cups(("2.5", "3.1")) == (2.5, 3.1)


def test_the_presets_are_benches_of_a_scenario_with_the_paper_s_budgets():
    """bp bench static and shifting as bp bench run specs: the trials are the run specs they always were."""
    from beerpong_core.bench.spec import PAPER_UPDATES, BenchSpec, paper_shifting, paper_static
    from beerpong_core.spec import RunSpec

    static = paper_static()
    assert static.budgets == {name: {"updates": n} for name, n in PAPER_UPDATES.items()}
    trial = static.trials_list()[0]
    assert trial.key == "fd/0" and trial.spec == RunSpec(learner="fd", cup=trial.cup, seed=0, updates=30)
    assert BenchSpec(learners=("fd", "power", "osp"), cup_range=(2.0, 3.7)).fingerprint() == static.fingerprint()
    shifting = paper_shifting(("osp", "power"), trials=3, every=5, rollouts=20)
    assert [t.spec for t in shifting.trials_list()[-1:]] == [RunSpec(
        learner="power", scenario="shifting", scenario_settings={"every": 5, "draw_first": True}, seed=2,
        rollouts=20)]
    assert BenchSpec.from_dict(json.loads(json.dumps(shifting.to_dict()))) == shifting


# a third-party scenario, registered by a test plugin: the cup goes to `far` and back every `every` rollouts
SEESAW = """
from beerpong_core.hookspecs import hookimpl


class Seesaw:
    name = "seesaw"
    options = {"every": int, "far": float}

    def __init__(self, cup, cup_range, seed, every=4, far=3.2):
        self.cup, self.every, self.far = float(cup), int(every), float(far)

    def cup_distance(self, k):
        return self.cup if (k // self.every) % 2 == 0 else self.far

    def config(self):
        return {"cup": self.cup, "every": self.every, "far": self.far}


@hookimpl
def bp_register_scenarios(register):
    register("seesaw", Seesaw, description="the cup to a far distance and back")
"""


def test_a_third_party_learner_on_a_third_party_scenario_with_figures_report_and_reruns(tmp_path):
    """examples/beerpong-cmaes's learner on the test plugin's scenario: nothing in core names either.  The cup's moves
    come from the stored cups (figure 6's statistics), and every stored trial reruns bit for bit from its spec."""
    from test_plugins import bp as bp_with
    from test_plugins import fake_distribution

    root = fake_distribution(tmp_path / "site", "beerpong-seesaw", "0.1", {"seesaw": "seesaw_mod"},
                             {"seesaw_mod": SEESAW})
    out = tmp_path / "bench"
    result = bp_with(["bench", "run", "--learners", "cmaes", "--scenario", "seesaw", "--scenario-set", "every=3",
                      "--cups", "2.4", "--cups", "2.6", "--trials", "2", "--budget-rollouts", "9",
                      "--set", "cmaes.popsize=3", "--workers", "1", "--out", str(out), "--json"], root, timeout=300)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["kind"] == "seesaw" and summary["stored_trials"] == 2
    s = summary["learners"]["cmaes"]
    assert s["trials_done"] == 2 and s["rollouts"] == 9 and s["policy_measured"]
    assert [t["cup"] for t in s["trials"]] == [2.4, 2.6] and [t["seed"] for t in s["trials"]] == [0, 1]
    assert s["cups"] == [[c] * 3 + [3.2] * 3 + [c] * 3 for c in (2.4, 2.6)]  # the distances, rollout by rollout
    # the moves at rollouts 3 (first half) and 6 (second), read from the stored cups
    assert {h: m["moves"] for h, m in s["after_move"].items()} == {"first_half": 2, "second_half": 2}
    assert (out / "fig6_shifting.png").read_bytes()[:4] == b"\x89PNG"
    assert not (out / "fig5_reward.png").exists()
    report = (out / "report.md").read_text()
    assert "# beerpong bench: seesaw" in report and "scenario `seesaw` (every=3)" in report
    assert "| cmaes | 2 |" in report and "first throw after a move" in report and "cmaes popsize=3" in report
    with open_store(out / "rollouts.h5") as store:
        runs = store.runs()
    assert len(runs) == 2 and all(r.closed for r in runs)
    for run in runs:
        spec = run.metadata["spec"]
        assert (spec["learner"], spec["scenario"], spec["scenario_settings"], spec["learner_settings"],
                spec["rollouts"]) == ("cmaes", "seesaw", {"every": 3}, {"popsize": 3}, 9)
        assert run.metadata["extra"]["bench"]["trial"]["spec"]["cup"] == spec["cup"]

    rebuilt = bp_with(["bench", "report", str(out), "--json"], root)
    assert rebuilt.returncode == 0, rebuilt.stderr
    assert comparable(json.loads(rebuilt.stdout)) == comparable(summary)
    rerun = bp_with(["rerun", str(out / "rollouts.h5"), "--out", str(tmp_path / "again.h5"), "--json"], root)
    assert rerun.returncode == 0, rerun.stderr
    assert [r["identical"] and r["spec_stored"] for r in json.loads(rerun.stdout)["reruns"]] == [True, True]


def test_the_final_policy_is_the_learners_theta_after_its_last_update_thrown_once():
    """run_trial's final policy: the same trial run again plainly, its theta_ thrown at the end, succeeds alike."""
    pytest.importorskip("pydrake")
    import numpy as np

    from beerpong_core.bench.execute import run_trial
    from beerpong_core.bench.spec import BenchSpec
    from beerpong_core.experiment import Experiment

    spec = BenchSpec(learners=("power",), trials=2, cups=(2.8, 3.3), seed=4, budgets={"power": {"rollouts": 60}})
    for trial in spec.trials_list():
        record = run_trial(trial)
        exp = Experiment(trial.spec)
        result = exp.run()
        assert [r.reward for r, _, _ in record["rows"]] == [r.reward for r in result.rollouts]  # probes change nothing
        cup = np.asarray(result.rollouts[-1].cup_position, dtype=float)
        thrown = exp.simulator_.simulate(exp.learner_.theta_.copy(), cup)
        assert record["policy"]["final_success"] == bool(thrown.success and thrown.safe)
