"""Fault injection on the real store and CLI: a file-size limit mid-run and the retries after it.

The other faults are tested beside the code they exercise: kills at each step of an append and of run
creation (``test_store.py``), SIGKILL / SIGTERM / SIGHUP / SIGINT of ``bp learn`` and of a worker
(``test_learning.py``), truncated copies, damaged counters and codes (``test_store.py``), random byte
flips and crafted stores read under a time and an address-space limit (``test_damaged_stores.py``), a
full disk under ``bp store export`` (``test_export.py``), a second writer, and ``bp gp fit --out`` onto
every kind of store (``test_gp_cli.py``).  Here: a disk that fills
up, as ``ulimit -f`` (a per-process file-size limit, so no root is needed) makes it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from beerpong_core.store import open_store

pytestmark = [pytest.mark.drake, pytest.mark.slow]
pytest.importorskip("pydrake")

LIMIT_KB = 300  # bash's ulimit -f counts 1024-byte blocks: ~500 rollouts of FD fit, the run asks for 3,000


def _bp_limited(args: list[str], env: dict, limit_kb: int | None) -> subprocess.CompletedProcess:
    cmd = " ".join([f"'{sys.executable}'", "-m", "beerpong_core.cli", *args])
    if limit_kb is not None:
        cmd = f"ulimit -f {limit_kb}; {cmd}"
    return subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, env=env, timeout=300)


def test_a_full_disk_is_one_line_keeps_every_row_and_a_retry_does_no_damage(tmp_path: Path, subprocess_env):
    """Before: ~48 tracebacks and a segfault; the retry while still full damaged the store; repair then said the
    rows 'cannot be recovered' and bp learn said 'truncated... delete it' where they could."""
    out = tmp_path / "full.h5"
    args = ["learn", "--plugin", "fd", "--rollouts", "3000", "--out", str(out), "--quiet"]
    first = _bp_limited(args, subprocess_env, LIMIT_KB)
    assert first.returncode == 2, first.stderr
    lines = [line for line in first.stderr.splitlines() if line.strip()]
    assert lines[0].startswith("Error: the file reached the size limit") and lines[1].startswith("  fix:"), lines
    assert len(lines) == 2 and "Traceback" not in first.stderr and "Segmentation" not in first.stderr
    stored = int(lines[0].split("the ")[-1].split(" rollouts before")[0])
    with open_store(out) as store:  # every row the message promises, readable by bp
        (run,) = store.runs()
        assert run.n_rollouts == stored > 100
        assert len(store.rollouts()) == stored
    before = out.read_bytes()

    again = _bp_limited(["learn", "--plugin", "fd", "--rollouts", "30", "--out", str(out), "--quiet"],
                        subprocess_env, LIMIT_KB)
    assert again.returncode == 2 and "nothing was written" in again.stderr and "Traceback" not in again.stderr
    assert out.read_bytes() == before  # the retry while the limit stands changes not a byte

    room = _bp_limited(["learn", "--plugin", "fd", "--rollouts", "30", "--out", str(out), "--quiet", "--json"],
                       subprocess_env, None)
    assert room.returncode == 0, room.stderr
    assert "recovered" in room.stderr and json.loads(room.stdout.splitlines()[-1])["run"] == "run-0001"
    with open_store(out) as store:
        assert [r.n_rollouts for r in store.runs()] == [stored, 30]
    with h5py.File(out, "r") as f:  # and every HDF5 reader opens it again
        assert int(f["runs/run-0000/n_complete"][0]) == stored


def test_a_limit_that_stops_the_creation_of_a_store_leaves_nothing(tmp_path: Path, subprocess_env):
    out = tmp_path / "never.h5"
    result = _bp_limited(["learn", "--plugin", "fd", "--rollouts", "30", "--out", str(out), "--quiet"],
                         subprocess_env, 12)
    assert result.returncode == 2 and "nothing was written" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists() and not list(tmp_path.glob(".never.h5.creating-*"))


# ------------------------------------------------------------ a kill at each step of an append and of run creation
_STEP_KILLER = """
import os, signal, sys
import h5py
import beerpong_core.store as store

ROLLOUTS = {rollouts!r}
path, step, nth = sys.argv[1], sys.argv[2], int(sys.argv[3])
calls = {{"n": 0}}


def killing(original):
    def wrapper(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == nth:
            os.kill(os.getpid(), signal.SIGKILL)
        return original(*args, **kwargs)
    return wrapper


if step == "rows":  # inside an append: the per-rollout rows written, the flat tables not yet
    store.RunWriter._write_flat = killing(store.RunWriter._write_flat)
elif step == "flush":  # the append's rows flushed, n_complete not yet written (each append flushes the file once)
    h5py.File.flush = killing(h5py.File.flush)
elif step == "counter":  # n_complete written, not yet flushed
    h5py.Dataset.flush = killing(h5py.Dataset.flush)
elif step == "group":  # run creation: the run's group and datasets made, not yet flushed nor SWMR
    original = store.writer._create_run_group  # looked up there by RolloutStore.create_run
    def make_then_die(*args, **kwargs):
        group = original(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGKILL)
    store.writer._create_run_group = make_then_die
elif step == "publish":  # a new store complete and in SWMR mode, not yet given its name
    store.writer._publish = killing(store.writer._publish)
from beerpong_core.rollout import Rollout
import numpy as np
with store.RolloutStore.create_run(path, learner="x", learner_params={{}}, scenario="s", scenario_config={{}},
                                   simulator="toy", simulator_config={{}}, seed=0) as run:
    for i in range(ROLLOUTS):
        run.append(Rollout(parameters=np.full(15, float(i)), cup_position=np.array([0.0, 2.8, 0.8]), reward=0.5),
                   iteration=i, sample=0)
"""


@pytest.mark.parametrize("existing", [False, True], ids=["new store", "existing store"])
@pytest.mark.parametrize("step, nth", [("rows", 7), ("flush", 4), ("counter", 6), ("group", 1), ("publish", 1)])
def test_a_kill_at_each_step_of_writing_loses_at_most_the_append_in_flight(tmp_path: Path, step, nth, existing):
    """SIGKILL at a chosen step of an append or of run creation: every completed append survives, the file is
    readable by bp (recovered where needed, no manual repair), the next writer appends, no hidden file stays."""
    import os
    import signal

    import numpy as np

    from beerpong_core.rollout import Rollout
    from beerpong_core.store import RolloutStore

    if step == "publish" and existing:
        pytest.skip("an existing store is not published again")
    path = tmp_path / "s.h5"
    kw = dict(learner="x", learner_params={}, scenario="s", scenario_config={}, simulator="toy",
              simulator_config={}, seed=0)
    first = [Rollout(parameters=np.full(15, -1.0), cup_position=np.array([0.0, 2.8, 0.8]), reward=0.25)]
    if existing:
        with RolloutStore.create_run(path, **kw) as run:
            run.append(first[0], iteration=0, sample=0)
    code = _STEP_KILLER.format(rollouts=20)
    proc = subprocess.run([sys.executable, "-c", code, str(path), step, str(nth)], capture_output=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    if step in ("group", "publish") and not existing:
        assert not path.exists()  # a store killed while being created never appears half-made
    else:
        with open_store(path) as store:
            store.runs()  # the run list reads too
            rows = store.rollouts()
        if existing:
            assert rows[:1] == first  # the earlier run intact, whatever happened to the new one
        killed = [r for r in rows if r.parameters[0] >= 0]
        if step == "group":
            assert killed == []  # the half-made run is skipped
        else:
            # appends complete before the kill: rows 0 .. k-1, in order, each intact
            assert [int(r.parameters[0]) for r in killed] == list(range(len(killed)))
            assert len(killed) >= {"rows": 1, "flush": 2, "counter": 4}[step] - (1 if existing else 0)
    with RolloutStore.create_run(path, **kw) as run:  # the next writer appends, recovering if it must
        run.append(first[0], iteration=0, sample=0)
    with open_store(path) as store:
        assert store.runs()[-1].n_rollouts == 1
    assert not [p for p in os.listdir(tmp_path) if ".creating-" in p]
