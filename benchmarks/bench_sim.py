"""Time the Drake simulator: milliseconds per rollout, real-time factor, arm/ball split.

Builds one ``DrakeWamSimulator`` (the build is timed separately), runs one
warm-up rollout, then times ``simulate`` over ``--n`` rollouts of varied
parameters: the paper's initialisation drawn with seeds ``seed, seed + 1,
...``, every other one perturbed (N(0, 0.05) on the goals and N(0, 0.1) on
the weights, clipped to the parameter bounds) so the set mixes hits, misses,
rim bounces and floor bounces.  ``sim.arm.run`` and ``sim.ball.run`` are
wrapped with timers to split each rollout into the arm phase, the ball phase
and the rest (DMP integration, reward, record).

``--successes STORE`` times the first ``--n`` successful rollouts of a store
instead, each at its own cup: throws that end in the cup, whose ball phase
integrates the contacts with the cup and the liquid (the costly part).

Run::

    python benchmarks/bench_sim.py [--n 30] [--cup 2.8] [--seed 0]
    python benchmarks/bench_sim.py --successes datasets/run42.h5 --n 60
"""

from __future__ import annotations

import argparse
import collections
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


class Timed:
    """Wraps a bound method; accumulates the wall time of the calls made since the last ``take()``."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.fn = fn
        self.elapsed = 0.0
        self.calls = 0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.elapsed += time.perf_counter() - t0
            self.calls += 1

    def take(self) -> float:
        e, self.elapsed = self.elapsed, 0.0
        return e


def parameter_set(sim, n: int, seed: int) -> list[np.ndarray]:
    lo, hi = sim.parameter_bounds()
    out = []
    for i in range(n):
        rng = np.random.default_rng(seed + i)
        p = sim.initial_parameters(rng)
        if i % 2 == 1:
            scale = np.concatenate([np.full(3, 0.05), np.full(sim.n_params - 3, 0.1)])
            p = np.clip(p + scale * rng.standard_normal(sim.n_params), lo, hi)
        out.append(p)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30, help="timed rollouts (default 30)")
    ap.add_argument("--cup", type=float, default=None, help="cup distance, m (default: the simulator's)")
    ap.add_argument("--seed", type=int, default=0, help="first seed of the paper initialisation draws")
    ap.add_argument("--successes", default=None, metavar="STORE",
                    help="time the first --n successful rollouts of this store, each at its own cup")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("--n must be >= 1")

    import importlib.metadata

    t0 = time.perf_counter()
    from beerpong_sim_drake.simulator import DrakeWamSimulator  # imports pydrake

    t_import = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim = DrakeWamSimulator()
    sim.build()  # build both diagrams now, not in the first rollout
    t_build = time.perf_counter() - t0
    cup_distance = sim.default_cup if args.cup is None else args.cup
    cup = sim.cup_position(cup_distance)

    arm_timer = Timed(sim.arm.run)
    ball_timer = Timed(sim.ball.run)
    sim.arm.run = arm_timer  # instance attributes shadow the methods simulate() calls
    sim.ball.run = ball_timer

    if args.successes:
        from beerpong_core.store import open_store

        with open_store(args.successes) as store:
            stored = [r for r in store.rollouts() if r.success][: args.n]
        if not stored:
            ap.error(f"{args.successes} holds no successful rollout")
        params = [r.parameters for r in stored]
        cups = [r.cup_position for r in stored]
        args.n = len(stored)
    else:
        params = parameter_set(sim, args.n, args.seed)
        cups = [cup] * args.n
    t0 = time.perf_counter()
    sim.simulate(params[0], cups[0])  # warm-up (first-call costs)
    t_warm = time.perf_counter() - t0
    arm_timer.take(), ball_timer.take()

    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    total, arm, ball = [], [], []
    statuses: collections.Counter[str] = collections.Counter()
    successes, rewards = 0, []
    for p, c in zip(params, cups, strict=True):
        t0 = time.perf_counter()
        r = sim.simulate(p, c)
        total.append(time.perf_counter() - t0)
        arm.append(arm_timer.take())
        ball.append(ball_timer.take())
        statuses[r.status] += 1
        successes += int(r.success)
        rewards.append(r.reward)

    ms = [1e3 * x for x in total]
    med = statistics.median(ms)
    episode = sim.sim_config.episode_duration
    print("bench_sim: DrakeWamSimulator.simulate")
    print(f"machine       {platform.platform()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
          f"drake {importlib.metadata.version('drake')}, numpy {np.__version__}")
    print(f"setup         import (pydrake) {t_import:.2f} s, build diagrams {t_build:.2f} s, "
          f"first rollout {1e3 * t_warm:.1f} ms")
    load_after = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"load          1-min load average {load_before:.2f} before, {load_after:.2f} after timing "
          f"(above ~1 other processes slow the numbers)")
    if args.successes:
        print(f"rollouts      the first {args.n} successes of {args.successes}, each at its own cup")
    else:
        print(f"rollouts      {args.n} at cup {cup_distance:.2f} m, seeds {args.seed}..{args.seed + args.n - 1} "
              f"(odd ones perturbed)")
    print(f"per rollout   median {med:.1f} ms   p10 {percentile(ms, 10):.1f} ms   p90 {percentile(ms, 90):.1f} ms"
          f"   min {min(ms):.1f}   max {max(ms):.1f}")
    print(f"real time     x{episode / (med / 1e3):.1f} ({episode:.1f} s episode / median)")
    s_total, s_arm, s_ball = sum(total), sum(arm), sum(ball)
    rest = s_total - s_arm - s_ball
    print(f"split         arm phase {1e3 * statistics.median(arm):.1f} ms median ({100 * s_arm / s_total:.0f}%),"
          f" ball phase {1e3 * statistics.median(ball):.1f} ms median ({100 * s_ball / s_total:.0f}%),"
          f" rest {100 * rest / s_total:.0f}% (DMP, reward, record)")
    print("statuses      " + ", ".join(f"{k} {v / args.n:.0%}" for k, v in statuses.most_common()))
    print(f"outcomes      {successes}/{args.n} successes, reward median {statistics.median(rewards):.3f}, "
          f"max {max(rewards):.3f}")
    print(f"throughput    {args.n / s_total:.1f} rollouts/s on one core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
