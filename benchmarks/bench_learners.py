"""Sample efficiency: rollouts to the first successful throw, per learner, over seeds and cups.

Usage::

    python benchmarks/bench_learners.py --learners osp power fd --seeds 5 --cups 2.2 2.8 3.4 \\
        --budget 400 --jobs 2 --out benchmarks/results/learners.json

Each (learner, seed, cup) is one independent static-cup run in its own
process (``--jobs`` at a time), stopped once a rollout and the learner's
policy have both succeeded, or after ``--budget`` rollouts.  Two measures, both counting only *safe*
successes (``Rollout.safe``: within every joint and torque limit): the first
successful rollout (for FD and PoWER possibly a lucky exploration sample),
and the first update after which the learner's policy itself (``theta_``,
simulated without exploration noise and not counted as a rollout) succeeds;
for OSP the two agree, its rollouts are its policy.  Runs that never succeed
count as "> budget" and are reported separately, never averaged in.  The
summary gives, per learner, the median and quartiles over the runs that
succeeded, the success count, and the whole distribution.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import sys
import time

import numpy as np
from report import machine, save


def one_run(learner: str, seed: int, cup: float, budget: int, settings: dict) -> dict:
    from beerpong_core.experiment import Experiment
    from metrics import entered_cup

    exp = Experiment(learner=learner, scenario="static", cup=cup, seed=seed, rollouts=budget,
                     learner_settings=settings.get(learner, {})).build()
    sim, lr = exp.simulator_, exp.learner_
    cup_position = sim.cup_position(cup)
    first = {"k": None, "entry": None, "entries": 0, "policy": None}

    def on_rollout(k, r):
        if r.success and r.safe and first["k"] is None:  # only a throw a real arm can make counts
            first["k"] = k + 1
        if entered_cup(r):
            first["entries"] += 1
            if first["entry"] is None:
                first["entry"] = k + 1

    def until(res) -> bool:
        # after every update: does the learner's own policy (theta_, evaluated without exploration noise, not
        # counted as a rollout) succeed, the paper's "successful movement"?  For a sampling learner (FD, PoWER)
        # the first successful rollout may be a lucky exploration sample; go on until both are known.
        if first["policy"] is None:
            last = res.rollouts[-1]
            policy = last if np.array_equal(lr.theta_, last.parameters) else sim.simulate(lr.theta_, cup_position)
            if policy.success and policy.safe:
                first["policy"] = len(res.rollouts)
        return first["policy"] is not None and first["k"] is not None

    t0 = time.perf_counter()
    res = exp.run(on_rollout=on_rollout, until=until)
    return {"learner": learner, "seed": seed, "cup": cup, "first_success": first["k"],
            "first_policy_success": first["policy"], "rollouts": len(res.rollouts),
            "first_entry": first["entry"], "entries": first["entries"], "seconds": round(time.perf_counter() - t0, 2)}


def summarise(rows: list[dict], budget: int) -> dict:
    out = {}
    for learner in sorted({r["learner"] for r in rows}):
        mine = [r for r in rows if r["learner"] == learner]
        ok = np.array([r["first_success"] for r in mine if r["first_success"] is not None])
        out[learner] = {
            "runs": len(mine), "succeeded": int(ok.size), "budget": budget,
            "median": float(np.median(ok)) if ok.size else None,
            "q25": float(np.percentile(ok, 25)) if ok.size else None,
            "q75": float(np.percentile(ok, 75)) if ok.size else None,
            "distribution": sorted(int(x) for x in ok),
            "policy_succeeded": int(sum(r.get("first_policy_success") is not None for r in mine)),
            "policy_distribution": sorted(r["first_policy_success"] for r in mine
                                          if r.get("first_policy_success") is not None),
            "policy_median_all_runs_counting_failures_as_budget": float(np.median(
                [r["first_policy_success"] if r.get("first_policy_success") is not None else budget + 1
                 for r in mine])),
            "median_all_runs_counting_failures_as_budget": float(np.median(
                [r["first_success"] if r["first_success"] is not None else budget + 1 for r in mine])),
            # the first throw into the cup's opening after one table bounce (it may bounce out: metrics.py)
            "first_entry_distribution": sorted(r["first_entry"] for r in mine if r.get("first_entry") is not None),
            "entries": int(sum(r.get("entries", 0) for r in mine)),
            "successes": int(sum(r["first_success"] is not None for r in mine)),
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--learners", nargs="+", default=["osp", "power", "fd"])
    ap.add_argument("--seeds", type=int, default=5, help="how many seeds: --first-seed, --first-seed + 1, ...")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--cups", type=float, nargs="+", default=[2.2, 2.8, 3.4])
    ap.add_argument("--budget", type=int, default=400)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--set", dest="settings", action="append", default=[], metavar="LEARNER.KEY=VALUE")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from beerpong_core.settings import parse_settings
    from beerpong_core.plugins import get_registry, resolve

    by_learner: dict = {}
    for item in args.settings:
        learner, _, assignment = item.partition(".")
        by_learner.setdefault(learner, []).append(assignment)
    settings = {learner: parse_settings(items, resolve(get_registry().get("learners", learner).factory).hyperparameters,
                                        learner)
                for learner, items in by_learner.items()}
    jobs = [(lr, s, c) for lr in args.learners for s in range(args.first_seed, args.first_seed + args.seeds)
            for c in args.cups]
    rows = []
    t0 = time.perf_counter()
    with cf.ProcessPoolExecutor(args.jobs) as pool:
        futures = {pool.submit(one_run, lr, s, c, args.budget, settings): (lr, s, c) for lr, s, c in jobs}
        for fut in cf.as_completed(futures):
            row = fut.result()
            rows.append(row)
            print(json.dumps(row), flush=True)
    summary = summarise(rows, args.budget)
    result = {"machine": machine(), "args": vars(args), "seconds": round(time.perf_counter() - t0, 1),
              "summary": summary, "runs": sorted(rows, key=lambda r: (r["learner"], r["cup"], r["seed"]))}
    print(json.dumps(summary, indent=1))
    save(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
