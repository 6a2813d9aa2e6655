"""Time one OSP step as the learner runs it: model refits (all its GPs) plus planning.

OSP is warm-started with the first ``--n`` rollouts of ``--data`` (real
rollouts of this simulator) and asked for a throw once (the cold fits, timed
separately); then each repetition tells it one more real rollout from the
rest of the file and times ``ask()``: on every ``refit_every``-th step the
hyperparameters of the forward, first-contact, deadline and release-time GPs
and of the branch models are re-fitted from their previous values, otherwise
only the data change.  Run on an idle
machine::

    python benchmarks/bench_osp_step.py --n 200 --reps 20
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from beerpong_core.bench.results import environment

BUDGET_S = 0.5


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="datasets/run42.h5")
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--cup", type=float, default=2.9)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from beerpong_core.store import open_store
    from beerpong_learners.osp import OneStepPilco
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    with open_store(args.data) as store:
        rollouts = store.rollouts()
    if len(rollouts) < args.n + args.reps:
        sys.exit(f"{args.data} holds {len(rollouts)} rollouts; need --n + --reps = {args.n + args.reps}")
    order = np.random.default_rng(0).permutation(len(rollouts))
    rollouts = [rollouts[i] for i in order]
    sim = DrakeWamSimulator()
    lr = OneStepPilco()
    lr.setup(sim.n_params, sim.parameter_bounds(), sim.initial_parameters(np.random.default_rng(0)), 0)
    lr.warm_start(rollouts[: args.n])
    cup = sim.cup_position(args.cup)
    t0 = time.perf_counter()
    lr.ask(cup)
    first = time.perf_counter() - t0
    refit, data_only = [], []
    for r in rollouts[args.n: args.n + args.reps]:
        lr.tell([r])
        will_refit = lr._since_refit >= lr.refit_every
        t0 = time.perf_counter()
        lr.ask(cup)
        (refit if will_refit else data_only).append(time.perf_counter() - t0)
    every = refit + data_only
    result = {
        "environment": environment([sys.executable, *sys.argv]),
        "args": vars(args), "first_ask_s": round(first, 3),
        "median_step_s": round(statistics.median(every), 4),
        "median_refit_step_s": round(statistics.median(refit), 4) if refit else None,
        "median_data_only_step_s": round(statistics.median(data_only), 4) if data_only else None,
        "max_step_s": round(max(every), 4), "budget_s": BUDGET_S,
        "within_budget": statistics.median(every) <= BUDGET_S,
    }
    print(json.dumps(result, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
