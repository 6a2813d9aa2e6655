"""Search for parameters that put the ball in the cup, one cup distance at a time.

Usage::

    python tools/find_throws.py --cups 2.0 2.8 3.6 --out datasets/known_good.json

A cross-entropy search (elite fraction 0.2) started from the paper's
initialisation.  It does not climb the paper's reward, which is nearly as
high for a second bounce on the cup's outside wall as for a ball in the cup
(the discontinuity of the paper's section 1.1); it scores a throw by the
distance of its second bounce from the cup's centre when the first bounce is
on the table, plus 1 + reward for a success; it stops at a success with
reward > 0.9 (a ball that reaches the cup's bottom without touching the rim).  It is a tool for
showing that the scene is solvable across the cup range (and for the tests'
known-good throws), not a learner: it uses far more rollouts than any learner
here should.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def score(r, cup_distance: float) -> float:
    if r.n_bounces < 2 or r.bounces[0].body != "table":
        return -3.0
    return -abs(r.d2 - cup_distance) + (1.0 + r.reward if r.success else 0.0)


def search(sim, cup_distance: float, rng: np.random.Generator, pop: int, iters: int, log) -> dict | None:
    cup = sim.cup_position(cup_distance)
    lo, hi = sim.parameter_bounds()
    mean = sim.initial_parameters(rng)
    std = np.concatenate([np.full(3, 0.3), np.full(sim.n_params - 3, 0.5)])
    best = None
    for it in range(iters):
        thetas = np.clip(mean + std * rng.standard_normal((pop, sim.n_params)), lo, hi)
        rolls = [sim.simulate(th, cup) for th in thetas]
        rewards = np.array([score(r, cup_distance) for r in rolls])
        for r in rolls:
            if r.success and (best is None or r.reward > best.reward):  # strict: table once, then only the cup
                best = r
        elite = thetas[np.argsort(rewards)[-max(2, pop // 5):]]
        mean = elite.mean(axis=0)
        std = np.maximum(elite.std(axis=0), 0.005)
        log(f"cup {cup_distance:.2f} iter {it:2d} best score {rewards.max():.3f} mean {rewards.mean():.3f}"
            f" success {'yes' if best is not None else 'no'}")
        if best is not None and best.reward > 0.9:
            break
    if best is None:
        return None
    return {"cup_distance": cup_distance, "parameters": best.parameters.tolist(), "reward": best.reward,
            "d2": best.d2, "bounces": [b.to_dict() for b in best.bounces]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cups", type=float, nargs="+", default=[2.0, 2.8, 3.6])
    ap.add_argument("--pop", type=int, default=40)
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=JSON",
                    help="simulator option, e.g. --set table_center_y=2.5")
    args = ap.parse_args(argv)
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    sim = DrakeWamSimulator(**{k: json.loads(v) for k, v in (x.split("=", 1) for x in args.settings)})
    rng = np.random.default_rng(args.seed)
    found = []
    t0 = time.perf_counter()
    for cup in args.cups:
        res = search(sim, cup, rng, args.pop, args.iters, lambda m: print(m, flush=True))
        outcome = f"FOUND reward {res['reward']:.3f}" if res else "not found"
        print(f"cup {cup}: {outcome}", flush=True)
        if res:
            found.append(res)
    print(f"{time.perf_counter() - t0:.0f} s")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"simulator_config": sim.config(), "throws": found}, f, indent=1)
    return 0 if len(found) == len(args.cups) else 1


if __name__ == "__main__":
    sys.exit(main())
