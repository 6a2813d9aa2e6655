"""FD's batches on 2 dask workers: the shipped guided chunks against self-scheduling in a learned cost order.

Usage::

    python benchmarks/bench_self_scheduling.py --repeats 3 --out benchmarks/results/self_scheduling.json

The 400 throws of ``bp learn --plugin fd --rollouts 400`` (seed 0), in its
20 batches of 20, evaluated three ways one after the other in each repeat:

* ``serial``: :class:`beerpong_core.executors.SerialExecutor`, in this process;
* ``guided``: :class:`beerpong_core.executors.DaskExecutor` on 2 workers (what
  ``bp learn --workers 2`` does);
* ``self_scheduling``: an alternative that is not shipped.  One task per
  worker per batch takes the batch's rollouts one at a time from a counter
  held by a scheduler plugin (the next take travels while a rollout
  computes), in the order of a cost model: a ridge regression of each
  throw's log seconds on its parameters over the last 60 throws, the
  predicted longest first (list scheduling, longest first).

Each evaluates the stored parameters (the learner is not run), so the three
see the same throws.  Besides wall times it sums the seconds each throw took
inside the workers: against the serial seconds, that is how much slower a
throw computes with both cores busy.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import time
import uuid

import numpy as np
from distributed.diagnostics.plugin import SchedulerPlugin
from report import machine, save


class RolloutCounter(SchedulerPlugin):
    """A counter per batch on the scheduler: ``bench_take(batch)`` returns 0, 1, 2, ... once each."""

    name = "bench-rollout-counter"

    def __init__(self) -> None:
        self.taken: dict[str, int] = {}

    async def start(self, scheduler) -> None:
        scheduler.handlers["bench_take"] = self.take

    def take(self, batch: str = "") -> int:
        k = self.taken.get(batch, 0)
        self.taken[batch] = k + 1
        return k


def take_and_simulate(spec, batch: str, params: np.ndarray, cups: np.ndarray, order: np.ndarray) -> list:
    """A worker's share of a batch: ``[(index, rollout, seconds)]``, taking rollouts until none is left."""
    from distributed import get_worker

    from beerpong_core.executors import _worker_simulator

    worker = get_worker()
    sim = _worker_simulator(spec)

    def take():
        return asyncio.run_coroutine_threadsafe(worker.scheduler.bench_take(batch=batch), worker.loop.asyncio_loop)

    out, pending = [], take()
    while (k := pending.result()) < len(order):
        pending = take()  # the next take travels while this rollout computes
        i = int(order[k])
        t = time.perf_counter()
        out.append((i, sim.simulate(params[i], cups[i]), time.perf_counter() - t))
    return out


def cost_order(history: list[tuple[np.ndarray, float]], params: np.ndarray) -> np.ndarray:
    """(n,) indices of ``params`` (n, P), the predicted most expensive first (stored order with too little history)."""
    if len(history) < 10:
        return np.arange(len(params))
    x = np.array([h[0] for h in history[-60:]])  # (m, P)
    y = np.log([h[1] for h in history[-60:]])  # (m,)
    mean = x.mean(axis=0)
    design = np.c_[x - mean, np.ones(len(x))]  # (m, P + 1)
    w = np.linalg.solve(design.T @ design + 1e-3 * np.eye(design.shape[1]), design.T @ y)
    return np.argsort(-(np.c_[params - mean, np.ones(len(params))] @ w), kind="stable")


def run_self_scheduling(client, spec, batches) -> tuple[float, float, list]:
    history: list[tuple[np.ndarray, float]] = []
    rollouts, compute = [], 0.0
    t0 = time.perf_counter()
    for params, cups in batches:
        key = uuid.uuid4().hex
        order = cost_order(history, params)
        futures = [client.submit(take_and_simulate, spec, key, params, cups, order, pure=False) for _ in range(2)]
        done = sorted((x for part in client.gather(futures) for x in part), key=lambda x: x[0])
        assert [x[0] for x in done] == list(range(len(params)))
        history += [(params[i], s) for i, _, s in done]
        compute += sum(s for _, _, s in done)
        rollouts += [r for _, r, _ in done]
    return time.perf_counter() - t0, compute, rollouts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from beerpong_core.executors import DaskExecutor, SerialExecutor, SimulatorSpec, _build_on_worker, dask_client
    from bench_fd_balance import fd_loop

    spec = SimulatorSpec("drake")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        _, a = fd_loop(tmp)
        batches = [(a["parameters"][a["iteration"] == k], a["cup_position"][a["iteration"] == k])
                   for k in np.unique(a["iteration"])]  # 20 x ((20, 15), (20, 3))
        serial_sim = spec.build()
        serial = SerialExecutor(serial_sim)
        serial.map(batches[0][0][:1], batches[0][1][:1])  # warm
        for rep in range(args.repeats):
            t0 = time.perf_counter()
            reference = [r for p, c in batches for r in serial.map(p, c)]
            row = {"repeat": rep, "serial_seconds": round(time.perf_counter() - t0, 2)}

            guided = DaskExecutor(spec, 2)
            t0 = time.perf_counter()
            assert [r for p, c in batches for r in guided.map(p, c)] == reference
            row["guided_seconds"] = round(time.perf_counter() - t0, 2)
            guided.close()

            client, cluster = dask_client(2)
            client.register_plugin(RolloutCounter())
            client.run(_build_on_worker, spec)
            wall, compute, rollouts = run_self_scheduling(client, spec, batches)
            assert rollouts == reference
            client.close()
            cluster.close()
            row.update(self_scheduling_seconds=round(wall, 2), self_scheduling_compute_seconds=round(compute, 2))
            row["guided_speedup"] = round(row["serial_seconds"] / row["guided_seconds"], 3)
            row["self_scheduling_speedup"] = round(row["serial_seconds"] / wall, 3)
            row["compute_slowdown"] = round(compute / row["serial_seconds"] - 1.0, 3)
            runs.append(row)
            print(json.dumps(row), flush=True)
    summary = {k: float(np.median([r[k] for r in runs]))
               for k in ("serial_seconds", "guided_seconds", "self_scheduling_seconds", "guided_speedup",
                         "self_scheduling_speedup", "compute_slowdown")}
    print(json.dumps(summary, indent=1))
    save(args.out, {"machine": machine(), "args": {"repeats": args.repeats}, "summary": summary, "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
