"""The store as a table: ``bp store export --csv``, ``StoreReader.table`` and ``to_dataframe`` on real files."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from beerpong_core.cli import cli
from beerpong_core.rollout import Bounce, Rollout
from beerpong_core.store import RolloutStore, open_store
from beerpong_core.testing import assert_user_error

REPO = Path(__file__).resolve().parents[1]
RUN42 = REPO / "datasets" / "run42.h5"
# how each Rollout field is exported (the trajectory stays in the store)
FIELD_COLUMNS = {"parameters": "theta_", "cup_position": "cup_x", "bounces": "bounce_bodies",
                 "release_position": "release_x", "release_velocity": "release_vx", "final_position": "final_x"}


def bp(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture
def small_store(tmp_path):
    """Two runs written through the store: flags, bounces, NaNs, a never-released throw."""
    path = tmp_path / "small.h5"
    a = Rollout(parameters=np.arange(15) / 10, cup_position=[0, 2.5, 0.8], reward=0.75, success=True,
                delta=0.03, dist2_bottom=0.01, dist2_mid=0.1, dist2_top=0.1,
                bounces=(Bounce(0.5, [0, 1.5, 0.82], "table"), Bounce(0.9, [0, 2.49, 0.85], "cup_liquid")),
                release_time=0.2, release_position=[0, 0.7, 1.3], release_velocity=[0, 2, 2],
                final_position=[0, 2.5, 0.85], end_time=1.2, peak_torque_ratio=0.4, saturated_time=0.0,
                flags=("position_clipped", "torque_saturated"), status="joint_limit")
    b = Rollout(parameters=np.ones(15), cup_position=[0, 3.0, 0.8], reward=0.0, status="no_release", end_time=2.0)
    for cup, rollouts in ((2.5, [a, b]), (3.0, [b])):
        with RolloutStore.create_run(path, learner="power", learner_params={}, scenario="static",
                                     scenario_config={"cup": cup}, simulator="line", simulator_config={},
                                     seed=0, extra={"parameter_names": [f"p{i}" for i in range(15)]}) as run:
            for k, r in enumerate(rollouts):
                run.append(r, iteration=k, sample=0)
    return path, a, b


def test_every_rollout_field_is_a_column(small_store):
    path, a, _ = small_store
    with open_store(path) as store:
        table = store.table()
    for f in dataclasses.fields(Rollout):
        if f.name == "ball_trajectory":
            continue
        column = FIELD_COLUMNS.get(f.name, f.name)
        assert any(c.startswith(column) for c in table), f"Rollout.{f.name} is not exported"
    assert table["theta_p3"][0] == pytest.approx(0.3)
    assert table["bounce_bodies"][0] == "table;cup_liquid" and table["flags"][0] == "position_clipped;torque_saturated"
    assert table["bounce_2_y"][0] == pytest.approx(2.49) and table["d2"][0] == pytest.approx(2.49)
    assert table["safe"][0] is False and table["status"][1] == "no_release" and math.isnan(table["release_time"][1])
    assert table["run"] == ["run-0000", "run-0000", "run-0001"] and table["row"] == [0, 1, 0]


def test_csv_round_trip_and_filters(small_store, tmp_path):
    path, a, b = small_store
    out = tmp_path / "out" / "r.csv"
    result = bp("store", "export", path, "--csv", out)
    assert result.exit_code == 0, result.output
    assert "wrote 3 rollouts" in result.output
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3
    assert float(rows[0]["reward"]) == a.reward and rows[0]["release_time"] == "0.2"
    assert rows[1]["release_time"] == ""  # NaN: an empty field
    assert [float(rows[0][f"theta_p{i}"]) for i in range(15)] == a.parameters.tolist()
    assert bp("store", "export", path, "--csv", out, "--run", 1).exit_code == 0
    with open(out, newline="") as f:
        assert [r["run"] for r in csv.DictReader(f)] == ["run-0001"]
    assert bp("store", "export", path, "--csv", out, "--cup", 2.5).exit_code == 0
    with open(out, newline="") as f:
        assert [(r["cup_y"], r["row"]) for r in csv.DictReader(f)] == [("2.5", "0")]


def test_real_dataset_exports_every_rollout(tmp_path):
    out = tmp_path / "run42.csv"
    assert bp("store", "export", RUN42, "--csv", out).exit_code == 0
    with open_store(RUN42) as store:
        arrays = store.arrays()
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(arrays["reward"])
    assert [float(r["reward"]) for r in rows] == arrays["reward"].tolist()
    assert [int(r["n_bounces"]) for r in rows] == arrays["n_bounces"].tolist()


def test_to_dataframe_matches_the_table(small_store):
    pd = pytest.importorskip("pandas")
    path, a, _ = small_store
    with open_store(path) as store:
        frame = store.to_dataframe()
        table = store.table(run=0)
    assert isinstance(frame, pd.DataFrame) and len(frame) == 3
    assert list(frame.columns) == list(table)
    assert frame["reward"].tolist() == [0.75, 0.0, 0.0]
    assert str(frame["status"].dtype) == "category"


def test_arrays_carry_the_per_rollout_numbers(small_store):
    path, a, _ = small_store
    with open_store(path) as store:
        arr = store.arrays(run=0)
        empty = store.arrays(cup=9.0)
    assert arr["release_time"][0] == 0.2 and arr["n_bounces"].tolist() == [2, 0]
    assert arr["release_velocity"].shape == (2, 3) and arr["delta"][0] == 0.03
    assert empty["release_position"].shape == (0, 3) and empty["n_bounces"].shape == (0,)


def test_export_user_errors(small_store, not_stores, tmp_path):
    path, _, _ = small_store
    assert_user_error(bp("store", "export", path, "--csv", path), "names the store itself")
    assert_user_error(bp("store", "export", path, "--csv", tmp_path / "x.csv", "--run", 7), "no run '7'")
    for bad, fragment in not_stores.values():
        assert_user_error(bp("store", "export", bad, "--csv", tmp_path / "x.csv"), fragment)
    assert not (tmp_path / "x.csv").exists()


def test_export_onto_a_full_disk_is_one_line_and_leaves_no_file(tmp_path, subprocess_env):
    """Before: a traceback and a 0-byte x.csv.part left behind.  ``ulimit -f`` (1 KiB blocks) makes the disk full
    for this process only: the CSV of run42.h5 (hundreds of KB) cannot be written."""
    import subprocess
    import sys

    out = tmp_path / "x.csv"
    cmd = f"ulimit -f 16; '{sys.executable}' -m beerpong_core.cli store export '{RUN42}' --csv '{out}'"
    proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, env=subprocess_env, timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert len(lines) == 2 and lines[0].startswith("Error: the file reached the size limit") and "x.csv" in lines[0]
    assert lines[1].startswith("  fix: ")
    assert list(tmp_path.iterdir()) == []
