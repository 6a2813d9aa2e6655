"""Time one OSP iteration's model work: warm-started GP refit plus one plan().

Scenario (defaults: 200 points in 15-D): a GP is cold-fitted on ``n - 1``
points; each repetition adds a fresh ``n``-th point, refits from the previous
hyperparameters without restarts, and runs :func:`plan` (SLSQP from
``--starts`` starts near the data).  The cold fit with restarts is timed
separately.  Data are synthetic and smooth.

Run::

    python benchmarks/bench_gp.py [--reps 20]
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics
import time

import numpy as np

from beerpong_learners.gp import GaussianProcess
from beerpong_learners.osp_objective import plan

BUDGET_S = 0.5


def synthetic_data(n: int, d: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Smooth target on a box, with small observation noise."""
    X = rng.uniform(-1.0, 1.0, (n, d))  # (n, d)
    weights = rng.normal(size=d) / np.sqrt(d)  # (d,)
    y = 2.5 + np.sin(2.0 * X @ weights) + 0.2 * X[:, 0] ** 2 + 0.01 * rng.normal(size=n)
    return X, y


def time_cold_fit(
    X: np.ndarray, y: np.ndarray, n_restarts: int, seed: int
) -> tuple[float, GaussianProcess]:
    """Seconds for a fit from the default start plus ``n_restarts`` restarts."""
    gp = GaussianProcess(n_restarts=n_restarts, random_state=seed)
    start = time.perf_counter()
    gp.fit(X, y)
    return time.perf_counter() - start, gp


def time_iteration(
    base: GaussianProcess, X: np.ndarray, y: np.ndarray, n_starts: int,
    rng: np.random.Generator, log_scale: bool,
) -> tuple[float, float, float]:
    """Seconds for (refit + plan, refit, plan) on a copy of ``base``."""
    gp = copy.deepcopy(base)
    picks = rng.choice(len(X), n_starts, replace=False)
    starts = X[picks] + rng.normal(0.0, 0.035, (n_starts, X.shape[1]))  # (n_starts, d)
    target = float(np.median(y))
    t0 = time.perf_counter()
    gp.fit(X, y, n_restarts=0)
    t1 = time.perf_counter()
    plan(gp, target, b=0.01, kappa=1.0, starts=starts, bounds=(-1.0, 1.0), max_distance=1.0,
         log_scale=log_scale)
    t2 = time.perf_counter()
    return t2 - t0, t1 - t0, t2 - t1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200, help="data points")
    parser.add_argument("--d", type=int, default=15, help="input dimension")
    parser.add_argument("--reps", type=int, default=20, help="repetitions (>= 10)")
    parser.add_argument("--starts", type=int, default=5, help="SLSQP starts per plan()")
    parser.add_argument("--restarts", type=int, default=3, help="restarts of the cold fit")
    parser.add_argument("--log-scale", action="store_true", help="plan() on log J")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.reps < 10:
        parser.error("--reps must be >= 10")

    rng = np.random.default_rng(args.seed)
    X, y = synthetic_data(args.n + args.reps, args.d, rng)
    base_X, base_y = X[: args.n - 1], y[: args.n - 1]

    cpu = platform.processor() or platform.machine()
    print(f"machine: {platform.platform()} | {cpu} | cpu_count={os.cpu_count()} "
          f"| python {platform.python_version()} | numpy {np.__version__}")
    print(f"problem: n={args.n}, d={args.d}, plan starts={args.starts}, reps={args.reps}, "
          f"log_scale={args.log_scale}")

    cold, base = time_cold_fit(base_X, base_y, args.restarts, args.seed)
    print(f"cold fit ({args.restarts} restarts, n={args.n - 1}): {cold:.3f} s")

    totals, refits, plans = [], [], []
    for rep in range(args.reps):
        new = args.n - 1 + rep  # a different n-th point each repetition
        Xr = np.vstack([base_X, X[new]])
        yr = np.append(base_y, y[new])
        total, refit, planning = time_iteration(base, Xr, yr, args.starts, rng,
                                                 args.log_scale)
        totals.append(total)
        refits.append(refit)
        plans.append(planning)

    median = statistics.median(totals)
    print(f"warm refit + plan: median {median:.3f} s "
          f"(min {min(totals):.3f}, max {max(totals):.3f})")
    print(f"  warm refit median {statistics.median(refits):.3f} s, "
          f"plan median {statistics.median(plans):.3f} s")
    verdict = "OK" if median <= BUDGET_S else "OVER BUDGET"
    print(f"budget {BUDGET_S:.1f} s: {verdict}")
    return 0 if median <= BUDGET_S else 1


if __name__ == "__main__":
    raise SystemExit(main())
