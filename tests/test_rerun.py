"""``bp rerun``: every stored run carries its spec, and running it again gives the same rollouts.

Bit for bit on this machine, for each built-in learner, static and shifting, serial and with workers, and for a
third-party plugin; a run recorded on another machine (datasets/run42.h5, before runs carried specs) within the
tolerance, with the largest differences named.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from beerpong_core.cli import cli
from beerpong_core.spec import RunSpec
from beerpong_core.store import open_store
from beerpong_core.testing import assert_user_error

pytestmark = pytest.mark.drake

REPO = Path(__file__).resolve().parents[1]


def bp(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.mark.parametrize("learn", [
    ["--plugin", "osp", "--cup", "2.6", "--seed", "3", "--rollouts", "10"],
    ["--plugin", "power", "--cup", "3.1", "--seed", "1", "--updates", "2", "--set", "n_samples=5"],
    ["--plugin", "fd", "--scenario", "shifting", "--scenario-set", "every=4", "--seed", "2", "--updates", "1"],
    ["--plugin", "osp", "--scenario", "shifting", "--scenario-set", "every=3", "--seed", "6", "--rollouts", "10"],
    ["--plugin", "power", "--scenario", "shifting", "--seed", "7", "--updates", "2", "--set", "n_samples=4"],
    ["--plugin", "fd", "--cup", "2.3", "--seed", "8", "--updates", "1", "--set", "n_samples=6"],
    ["--plugin", "cmaes", "--cup", "2.9", "--seed", "5", "--rollouts", "12"],  # a third-party plugin
], ids=["osp-static", "power-static", "fd-shifting", "osp-shifting", "power-shifting", "fd-static",
        "cmaes-third-party"])
def test_a_stored_run_reruns_bit_for_bit_from_its_spec(tmp_path, learn):
    first, again = tmp_path / "first.h5", tmp_path / "again.h5"
    made = bp("learn", *learn, "--out", first, "--quiet")
    assert made.exit_code == 0, made.output
    with open_store(first) as store:
        (info,) = store.runs()
        spec = RunSpec.from_dict(info.metadata["spec"])
        stored = store.rollouts()
    assert spec.learner == learn[1] and spec.seed == int(learn[learn.index("--seed") + 1])
    result = bp("rerun", first, "--out", again, "--json")
    assert result.exit_code == 0, result.output
    (record,) = json.loads(result.stdout)["reruns"]
    assert record["identical"] and record["spec_stored"] and record["n_compared"] == len(stored)
    with open_store(again) as store:
        assert store.rollouts() == stored  # every field, bit for bit
        assert store.runs()[0].metadata["spec"] == info.metadata["spec"]


@pytest.mark.slow
def test_a_rerun_with_workers_is_the_same_and_the_text_says_so(tmp_path):
    """Serial to 2 workers (FD, static) and 2 workers to serial (PoWER, shifting): the same rollouts."""
    first, again = tmp_path / "first.h5", tmp_path / "again.h5"
    assert bp("learn", "--plugin", "fd", "--cup", "2.4", "--updates", "2", "--out", first, "--quiet").exit_code == 0
    assert bp("learn", "--plugin", "power", "--scenario", "shifting", "--updates", "3", "--workers", "2",
              "--out", first, "--quiet").exit_code == 0
    result = bp("rerun", f"{first}:0", "--out", again, "--workers", "2")
    assert result.exit_code == 0, result.output
    assert f"{first}:run-0000 rerun as {again}:run-0000 from its stored spec, 40 rollouts" in result.output
    assert "all 40 rollouts bit for bit the same as stored" in result.output
    serial = bp("rerun", f"{first}:1", "--out", again, "--workers", "1")
    assert serial.exit_code == 0 and "all 30 rollouts bit for bit the same as stored" in serial.output, serial.output
    with open_store(again) as store:
        specs = [RunSpec.from_dict(r.metadata["spec"]) for r in store.runs()]
    assert [s.workers for s in specs] == [2, 1] and specs[1].scenario == "shifting"


@pytest.mark.shipped_data
def test_run42_recorded_elsewhere_before_specs_reruns_within_the_tolerance(tmp_path):
    """run42.h5 was recorded on another machine: bit for bit there, here within 1e-4 with the outcome the same."""
    again = tmp_path / "again.h5"
    result = bp("rerun", f"{REPO / 'datasets' / 'run42.h5'}:2", "--out", again, "--json")
    assert result.exit_code == 0, result.output
    (record,) = json.loads(result.stdout)["reruns"]
    assert record["spec_stored"] is False and record["same"] and record["outcome_changes"] == []
    assert record["n_compared"] == 50 and record["spec"]["cup"] == 2.7 and record["spec"]["seed"] == 44


def test_rerun_mistakes_are_one_line(tmp_path, not_stores):
    store = tmp_path / "a.h5"
    assert bp("learn", "--plugin", "fd", "--updates", "1", "--out", store, "--quiet").exit_code == 0
    assert_user_error(bp("rerun", store, "--out", store), "--out names the store being rerun")
    assert_user_error(bp("rerun", f"{store}:7", "--out", tmp_path / "b.h5"), "has no run '7'")
    assert_user_error(bp("rerun", f"{store}:0:3", "--out", tmp_path / "b.h5"), "is not STORE[:RUN]")
    assert_user_error(bp("rerun", tmp_path / "nope.h5", "--out", tmp_path / "b.h5"), "no store at")
    for path, fragment in not_stores.values():
        assert_user_error(bp("rerun", path, "--out", tmp_path / "c.h5"), fragment)


def test_store_info_shows_how_a_run_was_made(tmp_path):
    store = tmp_path / "a.h5"
    assert bp("learn", "--plugin", "power", "--cup", "3.0", "--seed", "4", "--updates", "1", "--set", "n_samples=3",
              "--out", store, "--quiet").exit_code == 0
    text = bp("store", "info", store, "--specs")
    assert text.exit_code == 0, text.output
    assert "made by: bp learn --plugin power --set n_samples=3 --cup 3 --seed 4 --updates 1" in text.output
    runs = json.loads(bp("store", "info", store, "--json").stdout)["runs"]
    assert runs[0]["spec"]["learner_settings"] == {"n_samples": 3} and runs[0]["spec_stored"] is True


def test_a_sim_setting_reaches_the_simulator_and_is_stored(tmp_path):
    store = tmp_path / "a.h5"
    result = bp("learn", "--plugin", "fd", "--updates", "1", "--sim-set", "air_drag=true", "--out", store, "--quiet")
    assert result.exit_code == 0, result.output
    with open_store(store) as s:
        m = s.runs()[0].metadata
    assert m["simulator_config"]["air_drag"] is True and m["spec"]["simulator_settings"] == {"air_drag": True}
    assert_user_error(bp("learn", "--plugin", "fd", "--sim-set", "air_drg=true", "--out", tmp_path / "b.h5"),
                      "simulator 'drake' has no setting 'air_drg'", "did you mean 'air_drag'")
    assert_user_error(bp("throw", "--sim-set", "air_drag=maybe"),
                      "--sim-set air_drag=maybe: expected a value of type bool")
    assert_user_error(bp("throw", "--sim-set", "start_posture=[0, 1]"), "start_posture")
    details = bp("plugins", "--details")
    assert "--sim-set air_drag=false  (bool)" in details.output
