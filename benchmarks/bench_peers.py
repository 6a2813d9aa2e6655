"""General-purpose optimisers on the same cases as the paper's learners: CMA-ES and Optuna's TPE.

Usage::

    pip install cma optuna        # or: pip install -e '.[bench]'
    python benchmarks/bench_peers.py --method cmaes --seeds 10 --cups 2.2 2.8 3.4 --budget 200 \\
        --out benchmarks/results/peers_cmaes.json
    python benchmarks/bench_peers.py --method tpe --seeds 10 --budget 200 --out benchmarks/results/peers_tpe.json

Each (seed, cup) starts at the paper's initialisation with that seed (the same start as
``bench_learners.py``), minimises minus the paper's reward, and stops at the first *safe*
successful rollout (``Rollout.safe``) or after ``--budget`` rollouts.  CMA-ES (the ``cma``
package): mean at the initialisation, step size ``sigma0`` = 0.15 of each parameter's range (the
simulator's bounds).  TPE (``optuna``, seeded): the initialisation is its first trial, the search
space the box of +-0.15 of each range around it, within the bounds.  This is the comparison the
scene issue asks PoWER to match; a benchmark, not a learner plugin.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import sys
import time

import numpy as np
from report import machine, save


def one_run(seed: int, cup: float, budget: int, sigma_fraction: float, method: str = "cmaes") -> dict:
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    sim = DrakeWamSimulator().build()
    low, high = sim.parameter_bounds()
    x0 = sim.initial_parameters(np.random.default_rng(seed))
    cup_position = sim.cup_position(cup)
    if method == "tpe":
        return _tpe_run(sim, x0, cup_position, seed, cup, budget, sigma_fraction)
    import cma

    es = cma.CMAEvolutionStrategy(x0, sigma_fraction, {
        "CMA_stds": high - low, "bounds": [list(low), list(high)], "seed": seed + 1, "verbose": -9})
    done, first, clipped, t0 = 0, None, 0, time.perf_counter()
    while done < budget and first is None:
        xs = es.ask()
        rolls = [sim.simulate(np.asarray(x), cup_position) for x in xs]
        for r in rolls:
            done += 1
            clipped += r.status == "joint_limit"
            if first is None and r.success and r.safe:
                first = done
        es.tell(xs, [-r.reward for r in rolls])
    return {"learner": "cmaes", "seed": seed, "cup": cup, "first_success": first, "rollouts": done,
            "clipped": clipped, "seconds": round(time.perf_counter() - t0, 2)}


def _tpe_run(sim, x0, cup_position, seed, cup, budget, fraction) -> dict:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    low, high = sim.parameter_bounds()
    half = fraction * (high - low)
    lo, hi = np.maximum(low, x0 - half), np.minimum(high, x0 + half)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=seed + 1))
    study.enqueue_trial({f"p{i}": float(x) for i, x in enumerate(x0)})
    state = {"done": 0, "first": None, "clipped": 0}
    t0 = time.perf_counter()

    def objective(trial):
        x = np.array([trial.suggest_float(f"p{i}", lo[i], hi[i]) for i in range(len(x0))])
        r = sim.simulate(x, cup_position)
        state["done"] += 1
        state["clipped"] += r.status == "joint_limit"
        if state["first"] is None and r.success and r.safe:
            state["first"] = state["done"]
            trial.study.stop()
        return -r.reward

    study.optimize(objective, n_trials=budget)
    return {"learner": "tpe", "seed": seed, "cup": cup, "first_success": state["first"], "rollouts": state["done"],
            "clipped": state["clipped"], "seconds": round(time.perf_counter() - t0, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", choices=["cmaes", "tpe"], default="cmaes")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--cups", type=float, nargs="+", default=[2.2, 2.8, 3.4])
    ap.add_argument("--budget", type=int, default=200)
    ap.add_argument("--sigma", type=float, default=0.15, help="step size as a fraction of each parameter's range")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    jobs = [(s, c) for s in range(args.first_seed, args.first_seed + args.seeds) for c in args.cups]
    rows, t0 = [], time.perf_counter()
    with cf.ProcessPoolExecutor(args.jobs) as pool:
        for fut in cf.as_completed([pool.submit(one_run, s, c, args.budget, args.sigma, args.method) for s, c in jobs]):
            rows.append(fut.result())
            print(json.dumps(rows[-1]), flush=True)
    firsts = [r["first_success"] for r in rows]
    summary = {"runs": len(rows), "succeeded": sum(f is not None for f in firsts),
               "distribution": sorted(f for f in firsts if f is not None),
               "median_all_runs_counting_failures_as_budget": float(np.median(
                   [f if f is not None else args.budget + 1 for f in firsts])),
               "clipped_share": round(sum(r["clipped"] for r in rows) / max(1, sum(r["rollouts"] for r in rows)), 3)}
    print(json.dumps(summary, indent=1))
    save(args.out, {"machine": machine(), "args": vars(args), "seconds": round(time.perf_counter() - t0, 1),
                    "summary": summary, "runs": sorted(rows, key=lambda r: (r["cup"], r["seed"]))})
    return 0


if __name__ == "__main__":
    sys.exit(main())
