"""Tests of the ``bp`` command line, in process (click's CliRunner on ``beerpong_core.cli.cli``) and as a
real subprocess (``python -m beerpong_core.cli`` and the installed ``bp`` script).

``bp --help`` must stay light (no Drake import) and fast; user mistakes must give exit status 2, an
``Error:`` line and a ``fix:`` line, never a traceback.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from beerpong_core import __version__
from beerpong_core.cli import cli
from beerpong_core.comparison import assert_same
from beerpong_core.rollout import Rollout
from beerpong_core.testing import assert_user_error

REPO = Path(__file__).resolve().parents[1]

BP_SCRIPT = Path(sys.executable).parent / "bp"
PARAMS = [1.25, 1.2, 0.0, 0.1, -0.1, 0.2, 0.0, 0.05, 0.1, -0.2, 0.0, 0.3, -0.1, 0.0, 0.1]


def run_module(args, env=None, timeout=120, extra=()):
    return subprocess.run([sys.executable, *extra, "-m", "beerpong_core.cli", *args], capture_output=True,
                          text=True, env=env, timeout=timeout)


def runner() -> CliRunner:
    return CliRunner()


def _needs_drake():
    pytest.importorskip("pydrake")


# ------------------------------------------------------------------- --help
def test_help_in_process():
    res = runner().invoke(cli, ["--help"])
    assert res.exit_code == 0, res.output
    for word in ("throw", "plugins", "Examples"):
        assert word in res.output
    assert runner().invoke(cli, ["-h"]).exit_code == 0
    version = runner().invoke(cli, ["--version"])
    assert version.exit_code == 0 and __version__ in version.output


def test_help_subprocess_is_fast_and_does_not_import_drake(subprocess_env):
    # warm the file-system caches once, then time a cold interpreter
    run_module(["--help"], env=subprocess_env)
    t0 = time.perf_counter()
    res = run_module(["--help"], env=subprocess_env, extra=("-X", "importtime"))
    wall = time.perf_counter() - t0
    print(f"python -X importtime -m beerpong_core.cli --help: {wall:.3f} s wall")
    assert res.returncode == 0, res.stderr
    assert "throw" in res.stdout and "plugins" in res.stdout
    imported = {line.split("|")[-1].strip() for line in res.stderr.splitlines() if line.startswith("import time:")}
    assert imported, "-X importtime printed nothing"
    assert "beerpong_core" in imported and "beerpong_core.plugins" in imported  # (cli itself runs as __main__)
    # the cli module promises: Drake, h5py and scipy are imported inside the commands that need them
    heavy = sorted(m for m in imported if m.split(".")[0] in ("pydrake", "h5py", "scipy", "matplotlib", "dask"))
    assert not heavy, f"bp --help imports {heavy[:5]}"
    t0 = time.perf_counter()
    run_module(["--help"], env=subprocess_env)
    wall = time.perf_counter() - t0
    print(f"python -m beerpong_core.cli --help: {wall:.3f} s wall")
    assert wall < 2.0


def test_help_does_not_import_pydrake_sys_modules(subprocess_env):
    code = ("import sys\n"
            "from beerpong_core.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0, e.code\n"
            "assert 'pydrake' not in sys.modules, 'pydrake imported'\n"
            "assert 'beerpong_sim_drake.simulator' not in sys.modules\n"
            "print('OK')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=subprocess_env, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().endswith("OK")


@pytest.mark.skipif(not BP_SCRIPT.exists(), reason=f"no bp script next to {sys.executable}")
def test_bp_script_help(subprocess_env):
    t0 = time.perf_counter()
    res = subprocess.run([str(BP_SCRIPT), "--help"], capture_output=True, text=True, env=subprocess_env, timeout=60)
    print(f"bp --help: {time.perf_counter() - t0:.3f} s wall")
    assert res.returncode == 0, res.stderr
    assert "throw" in res.stdout
    assert "Traceback" not in res.stderr


# ------------------------------------------------------------------ plugins
def _dist_version(name: str) -> str:
    import importlib.metadata

    return importlib.metadata.version(name)


def test_plugins_lists_builtins_with_distribution_and_version():
    res = runner().invoke(cli, ["plugins"])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()

    def line_of(name):
        hits = [ln for ln in lines if ln.split()[:1] == [name]]
        assert len(hits) == 1, (name, res.output)
        return hits[0]

    core = _dist_version("beerpong-core")
    assert "beerpong-core" in line_of("static") and core in line_of("static")
    assert "beerpong-core" in line_of("shifting") and core in line_of("shifting")
    drake = line_of("drake")
    assert "beerpong-sim-drake" in drake and _dist_version("beerpong-sim-drake") in drake
    for header in ("simulators:", "learners:", "scenarios:"):
        assert header in lines


def test_plugins_json_parses():
    res = runner().invoke(cli, ["plugins", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    rows = {(r["kind"], r["name"]): r for r in data["plugins"]}
    assert ("simulator", "drake") in rows and ("scenario", "static") in rows and ("scenario", "shifting") in rows
    assert rows[("simulator", "drake")]["distribution"] == "beerpong-sim-drake"
    assert rows[("simulator", "drake")]["version"] == _dist_version("beerpong-sim-drake")
    assert rows[("scenario", "static")]["distribution"] == "beerpong-core"
    for r in data["plugins"]:
        assert set(r) >= {"kind", "name", "distribution", "version", "plugin", "description"}
    assert data["broken"] == []


def test_plugins_subprocess(subprocess_env):
    res = run_module(["plugins", "--json"], env=subprocess_env)
    assert res.returncode == 0, res.stderr
    names = {r["name"] for r in json.loads(res.stdout)["plugins"]}
    assert {"drake", "static", "shifting"} <= names


# -------------------------------------------------------------------- throw
def test_throw_json_subprocess(subprocess_env):
    _needs_drake()
    res = run_module(["throw", "--json"], env=subprocess_env)
    assert res.returncode == 0, res.stderr
    r = Rollout.from_dict(json.loads(res.stdout))
    assert r.status == "ok"
    assert r.parameters.shape == (15,) and r.released
    from beerpong_sim_drake.config import DrakeSimConfig

    assert r.cup_position[1] == DrakeSimConfig().default_cup  # no --cup: the simulator's default
    assert "Traceback" not in res.stderr


@pytest.fixture(scope="module")
def param_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("params")
    files = {
        "json_list": json.dumps(PARAMS),
        "json_object": json.dumps({"parameters": PARAMS, "note": "from a learner"}),
        "whitespace": "\n".join(" ".join(repr(x) for x in PARAMS[i:i + 5]) for i in range(0, 15, 5)) + "\n",
        "commas": ", ".join(repr(x) for x in PARAMS),
    }
    out = {}
    for name, text in files.items():
        p = d / f"{name}.txt"
        p.write_text(text)
        out[name] = p
    return out


def test_throw_params_file_formats_agree(param_files):
    _needs_drake()
    results = {}
    for name, path in param_files.items():
        res = runner().invoke(cli, ["throw", "--params", str(path), "--cup", "3.0", "--json"])
        assert res.exit_code == 0, (name, res.output)
        results[name] = Rollout.from_dict(json.loads(res.stdout))
    first = results["json_list"]
    assert first.parameters.tolist() == PARAMS
    assert first.cup_position[1] == 3.0
    for name, r in results.items():
        assert r == first, name


def test_throw_params_human_output_names_the_file(param_files):
    _needs_drake()
    res = runner().invoke(cli, ["throw", "--params", str(param_files["json_object"])])
    assert res.exit_code == 0, res.output
    assert str(param_files["json_object"]) in res.output and "reward" in res.output


BAD_PARAMS = {
    "missing": None,
    "fourteen": json.dumps(PARAMS[:14]),
    "fourteen_text": " ".join(map(str, PARAMS[:14])),
    "nan": json.dumps(PARAMS[:14] + [math.nan]),  # json writes NaN, which json.loads reads
    "nan_text": " ".join(map(str, PARAMS[:14])) + " nan",
    "not_numbers": json.dumps(["a"] * 15),
    "text": "these are not numbers\n",
    "object_without_key": json.dumps({"theta": PARAMS}),
    "nested": json.dumps([PARAMS]),
    "empty": "",
}


def _bad_file(tmp_path, name):
    path = tmp_path / f"{name}.json"
    if BAD_PARAMS[name] is not None:
        path.write_text(BAD_PARAMS[name])
    return path


@pytest.mark.parametrize("name", sorted(BAD_PARAMS))
def test_throw_bad_params_file_is_a_clean_error(tmp_path, name):
    _needs_drake()  # bp throw builds the (lazy) simulator object, which imports pydrake, before reading the file
    path = _bad_file(tmp_path, name)
    res = runner().invoke(cli, ["throw", "--params", str(path)])
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    assert "Error:" in res.stderr and "fix:" in res.stderr, res.stderr
    assert "Traceback" not in res.output
    assert res.stdout == ""


@pytest.mark.parametrize("name", ["missing", "nan", "object_without_key"])
def test_throw_bad_params_file_subprocess(tmp_path, subprocess_env, name):
    _needs_drake()
    path = _bad_file(tmp_path, name)
    res = run_module(["throw", "--params", str(path)], env=subprocess_env)
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    assert "Error:" in res.stderr and "fix:" in res.stderr
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout
    if name == "missing":
        assert str(path) in res.stderr and "does not exist" in res.stderr


@pytest.mark.parametrize("cup", ["99", "-1", "nan", "1.5"])
def test_throw_cup_out_of_range_is_a_clean_error(cup):
    _needs_drake()
    res = runner().invoke(cli, ["throw", "--cup", cup])
    assert res.exit_code == 2, res.output
    assert "Error:" in res.stderr and "outside the scene's range" in res.stderr and "fix:" in res.stderr


def test_throw_cup_out_of_range_subprocess(subprocess_env):
    _needs_drake()
    res = run_module(["throw", "--cup", "99"], env=subprocess_env)
    assert res.returncode == 2
    assert "Error:" in res.stderr and "99" in res.stderr and "between" in res.stderr
    assert "Traceback" not in res.stderr


def test_throw_params_and_init_seed_conflict(param_files):
    res = runner().invoke(cli, ["throw", "--params", str(param_files["json_list"]), "--seed", "1"])
    assert res.exit_code == 2 and "Error:" in res.stderr


def test_throw_unknown_simulator_is_a_clean_error():
    res = runner().invoke(cli, ["throw", "--sim", "bullet"])
    assert res.exit_code == 2
    assert "bullet" in res.stderr and "drake" in res.stderr and "fix:" in res.stderr


def test_throw_human_output():
    _needs_drake()
    res = runner().invoke(cli, ["throw", "--seed", "3", "--cup", "3.0"])
    assert res.exit_code == 0, res.output
    for word in ("release", "bounces", "reward", "success"):
        assert word in res.stdout, word
    assert "paper initialisation, seed 3" in res.stdout
    assert "+3.000" in res.stdout  # the cup position


@pytest.mark.skipif(not BP_SCRIPT.exists(), reason=f"no bp script next to {sys.executable}")
def test_bp_script_throw_trajectory_json(subprocess_env):
    _needs_drake()
    res = subprocess.run([str(BP_SCRIPT), "throw", "--seed", "2", "--trajectory", "--json"], capture_output=True,
                         text=True, env=subprocess_env, timeout=120)
    assert res.returncode == 0, res.stderr
    r = Rollout.from_dict(json.loads(res.stdout))
    assert r.ball_trajectory is not None and r.ball_trajectory.shape[1] == 4
    assert r.ball_trajectory[0, 0] == pytest.approx(r.release_time, abs=1e-6)


@pytest.mark.parametrize("content, words", [
    (b"\xff\xfe\x00\x01", ("not a text file",)),
    (("[" + ",".join(["1" + "0" * 400] * 15) + "]").encode(), ("not numbers",)),
    (b'["1.25", "1.2", "0", 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]', ("not numbers", "'1.25'")),
    (b"[true, 1.2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]", ("not numbers", "True")),
    (b"", ("is empty",)),
    (("[1e308" + ", 0" * 14 + "]").encode(), ("outside the simulator's bounds",)),
])
def test_throw_params_that_are_no_parameters_are_a_clear_error(tmp_path, content, words):
    """Non-UTF-8 bytes and 400-digit integers gave tracebacks, strings and booleans were taken as numbers, an empty
    file was 'missing', 1e308 ran as solver_failed with warnings on the terminal."""
    pytest.importorskip("pydrake")
    path = tmp_path / "theta.json"
    path.write_bytes(content)
    assert_user_error(CliRunner().invoke(cli, ["throw", "--params", str(path)]), "Error:", *words)


def test_a_hyperparameter_given_twice_is_an_error(tmp_path):
    pytest.importorskip("pydrake")
    result = CliRunner().invoke(cli, ["learn", "--plugin", "fd", "--set", "n_samples=2", "--set", "n_samples=5",
                                      "--rollouts", "2", "--out", str(tmp_path / "x.h5")])
    assert_user_error(result, "n_samples is given twice")
    assert not (tmp_path / "x.h5").exists()


def test_warm_start_data_of_another_parameter_count_is_refused_even_with_allow_mixed_sim(tmp_path):
    """--allow-mixed-sim with 18-parameter data printed 'warm start: 15 rollouts' and OSP silently dropped them."""
    pytest.importorskip("pydrake")
    import numpy as np

    from beerpong_core.store import RolloutStore

    data = tmp_path / "other_policy.h5"
    with RolloutStore.create_run(data, learner="x", learner_params={}, scenario="static", scenario_config={},
                                 simulator="other", simulator_config={"n": 18}, seed=0, n_params=18) as run:
        for i in range(15):
            run.append(Rollout(parameters=np.full(18, 0.1 * i), cup_position=np.array([0.0, 2.8, 0.8]), reward=0.1),
                       iteration=i, sample=0)
    result = CliRunner().invoke(cli, ["learn", "--plugin", "osp", "--warm-start", str(data), "--allow-mixed-sim",
                                      "--rollouts", "1", "--out", str(tmp_path / "w.h5")])
    assert_user_error(result, "18 parameters", "has 15")


def test_more_workers_than_cores_are_capped_with_a_warning(tmp_path):
    pytest.importorskip("pydrake")
    import os

    result = CliRunner().invoke(cli, ["learn", "--plugin", "fd", "--workers", "100", "--rollouts", "2", "--quiet",
                                      "--json", "--out", str(tmp_path / "w.h5")])
    assert result.exit_code == 0, result.output
    assert f"--workers 100 on a machine with {os.cpu_count()} cores" in result.output


def test_out_paths_that_cannot_be_a_store_are_a_clear_error(tmp_path):
    """--out under a regular file, or in a directory that cannot be made, gave tracebacks; so did an HDF5 file with
    the store's attributes whose /runs is a dataset (in bp learn and bp store info)."""
    pytest.importorskip("pydrake")
    import h5py

    (tmp_path / "text.txt").write_text("notes\n")
    for out, words in ((tmp_path / "text.txt" / "x.h5", ("which is a file",)),
                       (tmp_path / "text.txt" / "sub" / "x.h5", ("which is a file",)),
                       (Path("/proc/no-such-dir/x.h5"), ("cannot create the directory",))):
        assert_user_error(CliRunner().invoke(cli, ["learn", "--plugin", "fd", "--rollouts", "2", "--out", str(out)]),
                          *words)
    weird = tmp_path / "weird.h5"
    with h5py.File(weird, "w") as f:
        f.attrs["format"] = "beerpong-rollouts"
        f.attrs["schema_version"] = 1
        f["runs"] = [1, 2, 3]
    before = weird.read_bytes()
    for args in (["store", "info", str(weird)], ["learn", "--plugin", "fd", "--rollouts", "2", "--out", str(weird)]):
        assert_user_error(CliRunner().invoke(cli, args), "/runs is a dataset")
    assert weird.read_bytes() == before


# ------------------------------------------------------------------ taking results out
@pytest.mark.drake
@pytest.mark.shipped_data
def test_store_best_prints_what_bp_throw_replays(tmp_path):
    pytest.importorskip("pydrake")
    store = REPO / "datasets" / "run42.h5"
    result = CliRunner().invoke(cli, ["store", "best", str(store), "--run", "2"])
    assert result.exit_code == 0, result.output
    best = json.loads(result.stdout)
    assert len(best["parameters"]) == 15 and best["run"] == "run-0002"
    from beerpong_core.store import open_store

    with open_store(store) as s:
        rollouts = s.rollouts(run="run-0002")
    assert best["reward"] == max(r.reward for r in rollouts) == rollouts[best["row"]].reward
    path = tmp_path / "best.json"
    path.write_text(result.stdout)
    thrown = CliRunner().invoke(cli, ["throw", "--params", str(path), "--json"])  # at the file's cup
    assert thrown.exit_code == 0, thrown.output
    again = json.loads(thrown.stdout)
    assert again["cup_position"][1] == best["cup"] and again["parameters"] == best["parameters"]
    assert_same(rollouts[best["row"]], Rollout.from_dict(again))
    assert_user_error(CliRunner().invoke(cli, ["store", "best", str(store), "--run", "9"]), "has no run '9'")
    assert_user_error(CliRunner().invoke(cli, ["store", "best", str(store), "--cup", "3.123"]), "holds no rollouts")


@pytest.mark.drake
@pytest.mark.shipped_data
@pytest.mark.parametrize("cup", [2.0, 2.8, 3.6])
def test_bp_throw_takes_the_known_good_throws_by_cup(cup):
    pytest.importorskip("pydrake")
    path = REPO / "datasets" / "known_good.json"
    result = CliRunner().invoke(cli, ["throw", "--params", str(path), "--cup", str(cup), "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["success"] is True and record["cup_position"][1] == cup


def test_bp_throw_names_the_cups_a_throws_file_has(tmp_path):
    path = REPO / "datasets" / "known_good.json"
    assert_user_error(CliRunner().invoke(cli, ["throw", "--params", str(path), "--cup", "3.0"]),
                      "has no throw for the cup at 3 m", "2, 2.8, 3.6")


@pytest.mark.drake
def test_learn_json_is_one_document_with_the_progress_bar_on_and_says_why_rewards_are_zero(tmp_path):
    pytest.importorskip("pydrake")
    out = tmp_path / "r.h5"
    proc = subprocess.run([sys.executable, "-m", "beerpong_core.cli", "learn", "--plugin", "fd", "--updates", "1",
                           "--cup", "3.6", "--set", "sigma0=0.0001", "--out", str(out), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)  # the whole of stdout: progress went to stderr
    assert summary["rollouts"] == 20 and len(summary["best_parameters"]) == 15
    assert sum(summary["statuses"].values()) == 20 and sum(summary["bounces"].values()) == 20
    text = CliRunner().invoke(cli, ["learn", "--plugin", "fd", "--updates", "1", "--cup", "3.6", "--set",
                                    "sigma0=0.0001", "--out", str(out), "--quiet"])
    assert text.exit_code == 0, text.output
    assert "every one of the 20 throws scored below 1e-4" in text.output and "best parameters: [" in text.output
    assert "1 update in" in text.output
    one = CliRunner().invoke(cli, ["learn", "--plugin", "fd", "--rollouts", "1", "--out", str(out), "--quiet"])
    assert one.exit_code == 0, one.output
    assert one.output.startswith("1 rollout, 1 update in "), one.output


def test_store_info_has_a_header_the_cups_successes_and_json():
    store = REPO / "datasets" / "run42.h5"
    text = CliRunner().invoke(cli, ["store", "info", str(store)])
    assert text.exit_code == 0, text.output
    lines = text.stdout.splitlines()
    assert lines[0].split()[:6] == ["run", "learner", "scenario", "rollouts", "successes", "best"]
    assert len(lines) == 7 and "2.35" in lines[2]
    data = json.loads(CliRunner().invoke(cli, ["store", "info", str(store), "--json"]).stdout)
    from beerpong_core.store import open_store

    with open_store(store) as s:
        for row, run in zip(data["runs"], s.runs(), strict=True):
            rollouts = s.rollouts(run=run.run_id)
            assert row["rollouts"] == len(rollouts) and row["successes"] == sum(r.success for r in rollouts)
            assert row["best_reward"] == max(r.reward for r in rollouts)
            assert row["cups"] == sorted({round(float(r.cup_position[1]), 4) for r in rollouts})


def test_store_info_columns_fit_long_learner_scenario_and_simulator_names(tmp_path):
    """A plugin's names may be longer than 10 characters: every column is as wide as its longest entry."""
    import numpy as np

    from beerpong_core.store import RolloutStore

    store = tmp_path / "long.h5"
    long_names = ("cmaes-with-restarts", "far-cups-moving-every-5", "mujoco-wam-soft-cup", 3)
    for learner, scenario, simulator, n in (long_names, ("osp", "static", "drake", 12)):
        with RolloutStore.create_run(store, learner=learner, learner_params={}, scenario=scenario, scenario_config={},
                                     simulator=simulator, simulator_config={"name": simulator}, seed=0) as run:
            for i in range(n):
                run.append(Rollout(parameters=np.full(15, 0.01 * i), cup_position=np.array([0.0, 2.8 + 0.5 * (i % 2),
                                                                                            0.8]),
                                   reward=0.1 * (i % 10)), iteration=i, sample=0)
    result = CliRunner().invoke(cli, ["store", "info", str(store)])
    assert result.exit_code == 0, result.output
    header, *rows = result.stdout.splitlines()
    data = json.loads(CliRunner().invoke(cli, ["store", "info", str(store), "--json"]).stdout)["runs"]
    assert len(rows) == len(data) == 2
    for line, run in zip(rows, data, strict=True):
        for name, value in (("run", run["run"]), ("learner", run["learner"]), ("scenario", run["scenario"]),
                            ("cups (m)", ", ".join(f"{c:g}" for c in run["cups"])), ("simulator", run["simulator"]),
                            ("state", run["state"])):
            start = header.index(name)  # left-aligned: each value starts under its heading
            assert line[start:start + len(value)] == value and line[start - 1:start] in ("", " "), (name, line)
        for name, value in (("rollouts", str(run["rollouts"])), ("successes", str(run["successes"])),
                            ("best", f"{run['best_reward']:.3f}")):
            end = header.index(name) + len(name)  # numbers: right-aligned under their heading
            assert line[end - len(value):end] == value and line[end:end + 1] == " ", (name, line)


@pytest.mark.drake
@pytest.mark.shipped_data
def test_bp_throw_from_a_store_replays_a_stored_row_or_the_best_throw():
    pytest.importorskip("pydrake")
    from beerpong_core.store import open_store

    store = REPO / "datasets" / "run42.h5"
    with open_store(store) as s:
        row = s.rollouts(run="run-0002")[45]
        best = max(s.rollouts(), key=lambda r: r.reward)
    for spec, expected in ((f"{store}:2:45", row), (f"{store}:run-0002:45", row), (str(store), best)):
        result = CliRunner().invoke(cli, ["throw", "--from", spec, "--json"])
        assert result.exit_code == 0, result.output
        record = json.loads(result.stdout)
        assert record["parameters"] == expected.parameters.tolist()
        assert_same(expected, Rollout.from_dict(record))  # recorded on another machine: within the tolerance
    assert_user_error(CliRunner().invoke(cli, ["throw", "--from", f"{store}:2:999"]), "row '999'", "rows 0-49")
    assert_user_error(CliRunner().invoke(cli, ["throw", "--from", "nope.h5:1"]), "no store at 'nope.h5'")
    assert_user_error(CliRunner().invoke(cli, ["throw", "--from", str(store), "--seed", "1"]), "--from goes without")


@pytest.mark.drake
def test_store_best_at_one_cup_of_a_shifting_run_gives_the_row_within_the_run(tmp_path):
    """With --cup, the row was counted among that cup's rollouts, not within the run: --from RUN:ROW missed it."""
    pytest.importorskip("pydrake")
    out = tmp_path / "shift.h5"
    learned = CliRunner().invoke(cli, ["learn", "--plugin", "power", "--set", "n_samples=2", "--scenario", "shifting",
                                       "--scenario-set", "every=2", "--rollouts", "8", "--out", str(out), "--quiet"])
    assert learned.exit_code == 0, learned.output
    from beerpong_core.store import open_store

    with open_store(out) as s:
        rollouts = s.rollouts()
    last_cup = float(rollouts[-1].cup_position[1])
    result = CliRunner().invoke(cli, ["store", "best", str(out), "--cup", str(last_cup)])
    assert result.exit_code == 0, result.output
    best = json.loads(result.stdout)
    assert best["row"] in (6, 7)  # the last block of two, by its row within the run
    assert rollouts[best["row"]].reward == best["reward"] and rollouts[best["row"]].cup_position[1] == last_cup
    replay = CliRunner().invoke(cli, ["throw", "--from", f"{out}:{best['run']}:{best['row']}", "--json"])
    assert json.loads(replay.stdout)["reward"] == best["reward"]


def test_throw_seed_is_the_initial_policy_bp_learn_starts_from(tmp_path):
    """bp throw --seed S throws OSP's first rollout of bp learn --seed S; a negative seed is one line."""
    out = tmp_path / "one.h5"
    learn = runner().invoke(cli, ["learn", "--plugin", "osp", "--seed", "4", "--rollouts", "1", "-o", str(out), "-q"])
    assert learn.exit_code == 0, learn.output
    throw = runner().invoke(cli, ["throw", "--seed", "4", "--json"])
    from beerpong_core.store import open_store

    with open_store(out) as store:
        first = store.rollouts()[0]
    assert json.loads(throw.stdout)["parameters"] == first.parameters.tolist()
    assert_user_error(runner().invoke(cli, ["throw", "--seed", "-1"]), "--seed", "-1")


@pytest.mark.drake
def test_learn_names_the_learned_policy_and_bp_throw_takes_its_summary(tmp_path):
    """bp learn's summary gives the learner's own policy (theta_, thrown without exploration) beside the best
    stored throw; its --json summary is a file bp throw --params takes (the policy at the run's cup)."""
    out = tmp_path / "p.h5"
    result = runner().invoke(cli, ["learn", "--plugin", "power", "--cup", "2.9", "--updates", "2", "--set",
                                   "n_samples=4", "--out", str(out), "--json", "--quiet"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    policy, best = summary["policy_parameters"], summary["best_parameters"]
    assert len(policy) == 15 and policy != best  # PoWER's mean after its last update is no sample of it
    (tmp_path / "summary.json").write_text(result.stdout)
    thrown = runner().invoke(cli, ["throw", "--params", str(tmp_path / "summary.json"), "--json"])
    assert thrown.exit_code == 0, thrown.output
    record = json.loads(thrown.stdout)
    assert record["parameters"] == policy and record["cup_position"][1] == 2.9
    text = runner().invoke(cli, ["learn", "--plugin", "power", "--cup", "2.9", "--updates", "1", "--out",
                                 str(tmp_path / "q.h5"), "--quiet"])
    assert "policy parameters: [" in text.output and "best parameters: [" in text.output
