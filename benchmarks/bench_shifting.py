"""The paper's shifting cup (its figure 6): OSP with the cup moved every 10 rollouts.

Usage::

    python benchmarks/bench_shifting.py --seeds 5 --rollouts 100 --every 10 \\
        --out benchmarks/results/shifting.json

Reports, over seeds, the reward and success of the first throw after each
move, separately for the first and the second half of the run (the paper:
in the first half the reward dips for two or three rollouts after a move,
in the second half the first throw already succeeds).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from report import machine, save


def one_seed(seed: int, rollouts: int, every: int, warm_start: str | None) -> dict:
    from beerpong_core.experiment import Experiment
    from beerpong_core.scenarios import ShiftingScenario
    from beerpong_sim_drake.config import DrakeSimConfig
    from metrics import entered_cup

    # the first block's cup is drawn too (bp learn --scenario shifting starts at --cup instead)
    scenario = ShiftingScenario(cup_range=DrakeSimConfig().cup_range, every=every, seed=seed)
    exp = Experiment(learner="osp", scenario=scenario, seed=seed, warm_start=(warm_start,) if warm_start else ())
    res = exp.run(n_rollouts=rollouts)
    return {"seed": seed, "reward": [r.reward for r in res.rollouts], "success": [bool(r.success and r.safe) for r in res.rollouts],
            "entered": [entered_cup(r) for r in res.rollouts], "cups": [scenario.cup_distance(k) for k in range(rollouts)]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--rollouts", type=int, default=100)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--warm-start", default=None, help="optional store to warm-start from")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    import concurrent.futures as cf

    with cf.ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(one_seed, seed, args.rollouts, args.every, args.warm_start) for seed in range(args.seeds)]
        runs = [f.result() for f in futures]
    for run in runs:
        print(json.dumps({"seed": run["seed"], "successes": int(sum(run["success"])),
                          "entries": int(sum(run["entered"]))}), flush=True)
    n_blocks = args.rollouts // args.every
    half = n_blocks // 2
    summary = {}
    for name, blocks in (("first_half", range(1, half)), ("second_half", range(half, n_blocks))):
        firsts = [(run["success"][b * args.every], run["reward"][b * args.every]) for run in runs for b in blocks]
        within3 = [any(run["success"][b * args.every: b * args.every + 3]) for run in runs for b in blocks]
        summary[name] = {"moves": len(firsts), "first_throw_success_rate": float(np.mean([s for s, _ in firsts])),
                         "first_throw_mean_reward": float(np.mean([r for _, r in firsts])),
                         "success_within_3_throws": float(np.mean(within3)),
                         "first_throw_entered_rate": float(np.mean([run["entered"][b * args.every]
                                                                    for run in runs for b in blocks])),
                         "entered_rate_all_throws": float(np.mean([e for run in runs for b in blocks
                                                                   for e in run["entered"][b * args.every:(b + 1) * args.every]])),
                         "success_rate_all_throws": float(np.mean([s for run in runs for b in blocks
                                                                   for s in run["success"][b * args.every:(b + 1) * args.every]]))}
    print(json.dumps(summary, indent=1))
    save(args.out, {"machine": machine(), "args": vars(args), "summary": summary, "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
