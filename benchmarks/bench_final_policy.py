"""A learner's final policy: the trials ``bp bench run`` would run, and after every update the learner's own
policy (``theta_``, thrown once without exploration noise), the last of them the final policy.

    python benchmarks/bench_final_policy.py --learner power --cups 2.03 2.37 2.71 3.07 3.43 3.66 --trials 6 \
        --seed 71 --budget 400 [--set reuse_rule=best ...] --out power-71.jsonl [--workers 2]

``bp bench`` records the policy's first success (``policy.first_success``); this records its every update and
the final one, a JSON line per trial (first success, the policy's first and final success and reward, the
policy's successes over the last 10 updates, every rollout's reward, success and d2).  The trials are
``BenchSpec.trials_list``'s (the same seeds and cups as the bench), on a process pool.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")


def parse_value(v: str):
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    return v


def run_one(trial):
    import numpy as np

    from beerpong_core.experiment import Experiment
    from beerpong_core.learner import policy_parameters

    t0 = time.perf_counter()
    exp = Experiment(trial.spec, reuse_simulator=True)
    trace = []  # per update: (rollouts so far, policy success, policy reward)
    cache = {}

    def probe(result):
        if not result.rollouts:
            return False
        sim = exp.simulator_
        theta = policy_parameters(exp.learner_, sim.n_params)
        last = result.rollouts[-1]
        cup = np.asarray(last.cup_position, dtype=float)
        key = (theta.tobytes(), cup.tobytes())
        if np.array_equal(theta, last.parameters):
            ok, rew, d2 = bool(last.success and last.safe), float(last.reward), float(last.d2)
        elif key in cache:
            ok, rew, d2 = cache[key]
        else:
            p = sim.simulate(np.array(theta, dtype=float), cup.copy())
            ok, rew, d2 = bool(p.success and p.safe), float(p.reward), float(p.d2)
            cache[key] = (ok, rew, d2)
        trace.append((len(result.rollouts), ok, round(rew, 5), round(d2, 4)))
        return False

    res = exp.run(writer=None, until=probe)
    rollouts = res.rollouts
    succ = [bool(r.success and r.safe) for r in rollouts]
    first = next((k + 1 for k, s in enumerate(succ) if s), None)
    first_policy = next((t[0] for t in trace if t[1]), None)
    # final policy: after the last update (trace's last entry is after the last tell)
    final_ok, final_r = (trace[-1][1], trace[-1][2]) if trace else (None, None)
    last10 = [t[1] for t in trace[-10:]]
    return {"learner": trial.spec.learner, "index": trial.index, "seed": trial.spec.seed, "cup": trial.spec.cup,
            "settings": dict(trial.spec.learner_settings), "rollouts": len(rollouts), "first_success": first,
            "successes": int(sum(succ)), "first_policy_success": first_policy, "final_policy_success": final_ok,
            "final_policy_reward": final_r, "policy_success_last10_updates": sum(last10),
            "final_mean_reward": float(np.mean([r.reward for r in rollouts[-10:]])),
            "seconds": round(time.perf_counter() - t0, 1), "trace": trace,
            "samples": [(round(float(r.reward), 4), bool(r.success and r.safe), round(float(r.d2), 4))
                        for r in rollouts]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--learner", required=True)
    ap.add_argument("--cups", nargs="+", type=float, required=True)
    ap.add_argument("--trials", type=int, required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--budget", type=int, required=True)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    from beerpong_core.bench.spec import BenchSpec

    settings = {k: parse_value(v) for k, v in (s.split("=", 1) for s in a.set)}
    spec = BenchSpec(learners=(a.learner,), trials=a.trials, cups=tuple(a.cups), seed=a.seed,
                     budgets={a.learner: {"rollouts": a.budget}},
                     learner_settings={a.learner: settings} if settings else {})
    trials = spec.trials_list()
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    t0 = time.perf_counter()
    with open(a.out, "w") as f, ctx.Pool(a.workers, maxtasksperchild=None) as pool:
        for row in pool.imap_unordered(run_one, trials):
            f.write(json.dumps(row) + "\n")
            f.flush()
            print(f"{row['learner']} #{row['index']} seed {row['seed']} cup {row['cup']}: first {row['first_success']} "
                  f"policy-first {row['first_policy_success']} FINAL {row['final_policy_success']} "
                  f"r={row['final_policy_reward']} last10 {row['policy_success_last10_updates']} ({row['seconds']} s)",
                  flush=True)
    rows = [json.loads(line) for line in open(a.out)]
    n_ok = sum(bool(r["final_policy_success"]) for r in rows)
    import statistics
    fs = [r["first_success"] for r in rows if r["first_success"] is not None]
    fps = [r["first_policy_success"] for r in rows if r["first_policy_success"] is not None]
    print(f"SUMMARY {a.learner} {settings} seed {a.seed} cups {a.cups} budget {a.budget}: "
          f"final policy {n_ok}/{len(rows)}; "
          f"first success {len(fs)}/{len(rows)} median {statistics.median(fs) if fs else None}; "
          f"first policy success {len(fps)}/{len(rows)} median {statistics.median(fps) if fps else None}; "
          f"{time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    sys.exit(main())
