"""Fault injection on the real store and CLI: a file-size limit mid-run and the retries after it.

The other faults are tested beside the code they exercise: kills at each step of an append and of run
creation (``test_store.py``), SIGKILL / SIGTERM / SIGHUP / SIGINT of ``bp learn`` and of a worker
(``test_learning.py``), truncated copies, damaged counters and codes (``test_store.py``), a second
writer, and ``bp gp fit --out`` onto every kind of store (``test_gp_cli.py``).  Here: a disk that fills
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

pytestmark = pytest.mark.drake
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
