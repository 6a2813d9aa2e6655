"""How fast 2 workers could run FD's batches at best: the barrier bound from the throws' own costs.

Usage::

    python benchmarks/bench_fd_balance.py --out benchmarks/results/fd_balance.json

FD's update needs its whole batch, so every batch ends when its slowest
worker does.  This times each of the 400 throws of ``bp learn --plugin fd
--rollouts 400`` (seed 0) serially, in this process, and computes the
speed-up 2 workers would reach with no overhead at all under each way of
handing out a batch:

* ``contiguous_4``: 4 equal chunks (what the executor did before guided chunks);
* ``guided``: :func:`beerpong_core.executors.chunk_bounds` (5, 4, 3, 2, 2, 1, 1, 1, 1);
* ``single``: one rollout a task, to whichever worker is free first;
* ``clairvoyant``: the longest first (LPT), which needs the costs in advance;
* ``cost_model``: one rollout a task, in the order of a cost model fitted on
  the batches before (``bench_self_scheduling.cost_order``: the predicted
  longest first);
* ``pull_1ms``: one task per worker taking rollouts one by one from a shared
  queue, each take costing 1 ms (a dask ``Queue.get``, measured);

and how far 2 independent processes scale on this machine (all 400 throws
in each, at once, against one alone): the ceiling of any 2-worker speed-up,
whatever the scheduler.  ``--repeats`` runs of each;
medians reported.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from report import machine, save


def makespan(tasks: list[float], workers: int = 2) -> float:
    """List scheduling: each task, in order, to the worker that is free first."""
    loads = [0.0] * workers
    for cost in tasks:
        loads[int(np.argmin(loads))] += cost
    return max(loads)


def bounds(costs: np.ndarray, iteration: np.ndarray, params: np.ndarray) -> dict[str, float]:
    from beerpong_core.executors import chunk_bounds

    total = float(costs.sum())
    from bench_self_scheduling import cost_order

    spans = {"contiguous_4": 0.0, "guided": 0.0, "single": 0.0, "clairvoyant": 0.0, "cost_model": 0.0, "pull_1ms": 0.0}
    for k in np.unique(iteration):
        c = costs[iteration == k]  # (n_batch,)
        before = np.flatnonzero(iteration < k)
        order = cost_order([(params[i], costs[i]) for i in before], params[iteration == k])
        spans["cost_model"] += makespan(list(c[order]))
        spans["contiguous_4"] += makespan([p.sum() for p in np.array_split(c, 4)])
        spans["guided"] += makespan([c[a:b].sum() for a, b in chunk_bounds(len(c), 2)])
        spans["single"] += makespan(list(c))
        spans["clairvoyant"] += makespan(sorted(c, reverse=True))
        spans["pull_1ms"] += makespan(list(c + 0.001))
    return {k: round(total / v, 3) for k, v in spans.items()}


def fd_loop(tmp: str | Path) -> tuple[Path, dict[str, np.ndarray]]:
    """``bp learn --plugin fd --rollouts 400 --seed 0`` stored in ``tmp``: the store's path and its arrays."""
    from beerpong_core.store import open_store

    store = Path(tmp) / "fd.h5"
    subprocess.run([sys.executable, "-m", "beerpong_core.cli", "learn", "--plugin", "fd", "--rollouts", "400",
                    "--seed", "0", "--quiet", "--out", str(store)], check=True)
    with open_store(store) as s:
        return store, s.arrays()


def throw_costs(store: Path, first: int | None = None) -> np.ndarray:
    """Serial seconds of each stored throw, replayed in this process."""
    from beerpong_core.plugins import get_registry
    from beerpong_core.store import open_store

    with open_store(store) as s:
        a = s.arrays()
    sim = get_registry().get("simulators", "drake").factory()
    params, cups = a["parameters"][:first], a["cup_position"][:first]
    sim.simulate(params[0], cups[0])  # warm
    out = []
    for p, c in zip(params, cups):
        t = time.perf_counter()
        sim.simulate(p, c)
        out.append(time.perf_counter() - t)
    return np.array(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    ap.add_argument("--_costs", nargs=2, help=argparse.SUPPRESS)  # internal: STORE OUT.npy, one process's timing
    args = ap.parse_args()
    if args._costs:
        np.save(args._costs[1], throw_costs(Path(args._costs[0])))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        store, a = fd_loop(tmp)
        iteration, params = a["iteration"], a["parameters"]  # (400,), (400, 15)
        runs, pairs = [], []
        for rep in range(args.repeats):
            costs = throw_costs(store)
            by_batch = np.array([costs[iteration == k] for k in np.unique(iteration)])  # (20, 20): FD's batches
            runs.append({"serial_seconds": round(float(costs.sum()), 2),
                         "median_ms": round(1e3 * float(np.median(costs)), 1),
                         "p90_ms": round(1e3 * float(np.percentile(costs, 90)), 1),
                         "max_ms": round(1e3 * float(costs.max()), 1),
                         # a sample's cost against the same sample's in the batch before: can costs be foreseen?
                         "correlation_with_previous_batch": round(float(np.corrcoef(by_batch[:-1].ravel(),
                                                                                    by_batch[1:].ravel())[0, 1]), 3),
                         "speedup_bound": bounds(costs, iteration, params)})
            print(json.dumps(runs[-1]), flush=True)
            me = [sys.executable, __file__, "--_costs", str(store)]
            alone = Path(tmp) / "alone.npy"
            subprocess.run([*me, str(alone)], check=True)
            both = [subprocess.Popen([*me, str(Path(tmp) / f"both{i}.npy")]) for i in range(2)]
            for p in both:
                p.wait()
            one = float(np.load(alone).sum())
            two = max(float(np.load(Path(tmp) / f"both{i}.npy").sum()) for i in range(2))
            pairs.append({"one_process_seconds": round(one, 2), "two_at_once_seconds": round(two, 2),
                          "scaling": round(2 * one / two, 3)})
            print(json.dumps(pairs[-1]), flush=True)
    summary = {k: float(np.median([r["speedup_bound"][k] for r in runs])) for k in runs[0]["speedup_bound"]}
    summary["two_processes"] = float(np.median([p["scaling"] for p in pairs]))
    print(json.dumps(summary, indent=1))
    save(args.out, {"machine": machine(), "args": {"repeats": args.repeats}, "summary": summary, "runs": runs,
                    "two_processes": pairs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
