"""Time the store's writer: milliseconds per stored rollout and bytes per file.

Reads the rollouts of a store (default ``datasets/run42.h5``: 300 real rollouts with bounces and
flags), then writes them ``--reps`` times to a new store in a temporary directory, one run of all of
them per repetition, as ``bp learn`` writes them: one ``append`` per rollout (OSP's batches of one),
or ``append_many`` in batches of ``--batch`` (FD's batches).  Prints the median, min and max over
the repetitions of the time per rollout (the file creation included) and the size of the file.

Uses only the public API, so the same script measures any checkout of the store
(``PYTHONPATH=/path/to/other/checkout python benchmarks/bench_store_write.py``).

Run::

    python benchmarks/bench_store_write.py [--data datasets/run42.h5] [--reps 7] [--batch 1]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=HERE.parent / "datasets" / "run42.h5")
    parser.add_argument("--reps", type=int, default=7)
    parser.add_argument("--batch", type=int, default=1, help="rollouts per append_many (1: append each)")
    args = parser.parse_args(argv)

    import beerpong_core.store as store

    with store.open_store(args.data) as source:
        rollouts = source.rollouts(with_trajectories=True)
    kw = dict(learner="bench", learner_params={}, scenario="static", scenario_config={}, simulator="drake",
              simulator_config={}, seed=0)
    per_rollout, sizes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.reps):
            path = Path(tmp) / f"w{rep}.h5"
            t0 = time.perf_counter()
            with store.RolloutStore.create_run(path, **kw) as run:
                if args.batch == 1:
                    for i, r in enumerate(rollouts):
                        run.append(r, iteration=i, sample=0)
                else:
                    for k in range(0, len(rollouts), args.batch):
                        run.append_many(rollouts[k:k + args.batch], iteration=k // args.batch)
            per_rollout.append((time.perf_counter() - t0) / len(rollouts) * 1e3)
            sizes.append(path.stat().st_size)
    print(json.dumps({
        "store_module": store.__file__, "rollouts": len(rollouts), "batch": args.batch, "reps": args.reps,
        "ms_per_rollout_median": round(statistics.median(per_rollout), 4),
        "ms_per_rollout_min": round(min(per_rollout), 4), "ms_per_rollout_max": round(max(per_rollout), 4),
        "file_bytes": statistics.median(sizes), "machine": platform.processor() or platform.machine(),
        "python": sys.version.split()[0],
    }))


if __name__ == "__main__":
    main()
