"""Copies a rollout store row by row into a new file written by this store's writer (so with its checksums).

Not a re-simulation: every run's stored rollouts, iterations and samples are appended, in order, to a new run
of ``OUT`` with the same learner, scenario, simulator, configurations, seed, extra, spec and parameter count;
then the attributes the writer sets itself (start time, host, writer pid, version) are given their stored
values and each run is closed as the original was.  Finally the copy is checked: every rollout (``==``, the
trajectories included), every column of ``arrays()``, every run's metadata and state are the original's.

Run::

    python datasets/copy_store.py datasets/run42.h5 /tmp/run42.h5 && mv /tmp/run42.h5 datasets/run42.h5
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np

from beerpong_core.store import RolloutStore, open_store
from beerpong_core.store.layout import text_attr

# Set by the writer from its own process and clock: restored from the original after the copy.
_WRITER_ATTRS = ("start_time", "host", "writer_pid", "beerpong_version")


def copy_store(source: Path, out: Path) -> None:
    if out.exists():
        sys.exit(f"{out} exists: give a new file")
    with open_store(source) as store:
        runs = store.runs()
        content = [(info, store.rollouts(run=info.run_id, with_trajectories=True), store.arrays(run=info.run_id))
                   for info in runs]
    for info, rollouts, arrays in content:
        m = info.metadata
        writer = RolloutStore.create_run(
            out, learner=m["learner"], learner_params=m["learner_params"], scenario=m["scenario"],
            scenario_config=m["scenario_config"], simulator=m["simulator"], simulator_config=m["simulator_config"],
            seed=m.get("seed"), extra=m["extra"], n_params=m["n_params"], spec=m.get("spec"))
        for r, iteration, sample in zip(rollouts, arrays["iteration"], arrays["sample"], strict=True):
            writer.append(r, iteration=int(iteration), sample=int(sample))
        assert writer.run_id == info.run_id, (writer.run_id, info.run_id)
        writer.close(error=info.error)
        with h5py.File(out, "r+") as f:
            group = f["runs"][info.run_id]
            for key in _WRITER_ATTRS:
                if key in m:
                    group.attrs[key] = np.int64(m[key]) if isinstance(m[key], int) else text_attr(m[key])
            if not info.closed and info.error is None:  # a run its writer never closed (killed) stays so
                group["closed"][0] = 0
    check_copy(source, out)


def check_copy(source: Path, out: Path) -> None:
    with open_store(source) as a, open_store(out) as b:
        ra, rb = a.runs(), b.runs()
        assert [(r.run_id, r.n_rollouts, r.closed, r.error, r.metadata) for r in ra] == \
               [(r.run_id, r.n_rollouts, r.closed, r.error, r.metadata) for r in rb], "runs differ"
        assert all(r.checksums for r in rb), "the copy lacks checksums"
        for info in ra:
            assert a.rollouts(run=info.run_id, with_trajectories=True) == \
                   b.rollouts(run=info.run_id, with_trajectories=True), f"rollouts of {info.run_id} differ"
        xa, xb = a.arrays(), b.arrays()
        assert set(xa) == set(xb)
        for key, value in xa.items():
            assert value.dtype == xb[key].dtype, key
            assert np.array_equal(value, xb[key], equal_nan=value.dtype.kind == "f"), key
        print(f"{out}: {len(ra)} runs, {len(xa['reward'])} rollouts, each equal to {source}'s; checksums on every "
              f"dataset ({source.stat().st_size:,} -> {out.stat().st_size:,} bytes)")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path)
    parser.add_argument("out", type=Path)
    args = parser.parse_args(argv)
    copy_store(args.source, args.out)


if __name__ == "__main__":
    main()
