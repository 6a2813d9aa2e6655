"""Warm start: rollouts to the first success at cups the warm-start data never saw, warm vs cold.

Usage::

    python benchmarks/bench_warm_start.py --data datasets/run42.h5 --cups 2.15 2.5 2.9 3.25 3.55 \\
        --seeds 2 --budget 40 --out benchmarks/results/warm_start.json

For each (cup, seed): the learner (``--learner``, OSP by default) warm-started
with every rollout of ``--data`` and cold, both from the paper's initialisation
with that seed (FD and PoWER warm-start from one stored throw:
``beerpong_core.learner.nearest_stored_throw``), stopped at
the first success or after ``--budget`` rollouts (``--jobs`` runs at a
time, each in its own process).  Also reported: the first throw into the
cup's opening (``metrics.entered_cup``; the ball may bounce out again) and
the time to the first rollout, which holds the warm-start model fits.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import sys
import time

import numpy as np
from report import machine, save


def run(cup: float, seed: int, budget: int, data: str | None, settings: dict, learner: str = "osp") -> dict:
    from beerpong_core.experiment import Experiment
    from metrics import entered_cup

    exp = Experiment(learner=learner, cup=cup, seed=seed, learner_settings=settings, rollouts=budget,
                     warm_start=(data,) if data else ()).build()
    state = {"first": None, "entry": None, "entries": 0, "first_ask": None}

    def on_rollout(k, r):
        if state["first_ask"] is None:
            state["first_ask"] = time.perf_counter() - t0  # the warm-start fits happen in the first ask
        if entered_cup(r):
            state["entries"] += 1
            state["entry"] = state["entry"] or k + 1
        if r.success and r.safe and state["first"] is None:
            state["first"] = k + 1

    t0 = time.perf_counter()
    res = exp.run(on_rollout=on_rollout, until=lambda _: state["first"] is not None)
    return {"cup": cup, "seed": seed, "warm": bool(data), "first_success": state["first"],
            "first_entry": state["entry"], "entries": state["entries"], "rollouts": len(res.rollouts),
            "first_rollout_seconds": round(state["first_ask"], 2), "seconds": round(time.perf_counter() - t0, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="datasets/run42.h5")
    ap.add_argument("--cups", type=float, nargs="+", default=[2.15, 2.5, 2.9, 3.25, 3.55])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--budget", type=int, default=40)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                    help="an OSP hyperparameter for every run, as `bp learn --set` takes it (e.g. --set kappa=2.0)")
    ap.add_argument("--no-cold", action="store_true", help="only the warm-started runs")
    ap.add_argument("--learner", default="osp", help="a registered learner that declares the warm_start capability")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from beerpong_core.experiment import Experiment
    from beerpong_core.settings import parse_settings

    settings = parse_settings(args.settings, Experiment.learner_class(args.learner).hyperparameters, args.learner)
    from beerpong_core.store import open_store

    with open_store(args.data) as store:
        n_prior = len(store.rollouts())
    kinds = (args.data,) if args.no_cold else (args.data, None)
    jobs = [(cup, seed, data) for cup in args.cups for seed in range(args.seeds) for data in kinds]
    rows = []
    with cf.ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(run, cup, seed, args.budget, data, settings, args.learner) for cup, seed, data in jobs]
        for fut in cf.as_completed(futures):
            row = fut.result()
            rows.append(row)
            print(json.dumps(row), flush=True)
    rows.sort(key=lambda r: (not r["warm"], r["cup"], r["seed"]))
    summary = {}
    for warm in (True, False):
        mine = [r for r in rows if r["warm"] == warm]
        if not mine:
            continue
        ok = [r["first_success"] for r in mine if r["first_success"] is not None]
        summary["warm" if warm else "cold"] = {
            "runs": len(mine), "succeeded": len(ok), "median": float(np.median(ok)) if ok else None,
            "distribution": sorted(ok), "within_5": int(sum(k <= 5 for k in ok)),
            "median_all_runs_counting_failures_as_budget": float(np.median(
                [r["first_success"] or args.budget + 1 for r in mine])),
            "first_entry_distribution": sorted(r["first_entry"] for r in mine if r["first_entry"] is not None),
            "entries": int(sum(r["entries"] for r in mine)),
            "median_first_rollout_seconds": float(np.median([r["first_rollout_seconds"] for r in mine])),
        }
    print(json.dumps(summary, indent=1))
    save(args.out, {"machine": machine(), "args": vars(args), "n_prior": n_prior, "summary": summary, "runs": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
