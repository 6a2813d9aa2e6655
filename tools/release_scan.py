"""Where do the paper's initial throws go under each reading of the release rule?

Usage::

    python tools/release_scan.py --rule norm --n 10
    python tools/release_scan.py --rule directional --n 10

For a grid of DMP movement times, start postures and release thresholds, it
runs the arm phase of `n` throws drawn from the paper's initialisation and
reports the median release time and speed and where a ballistic ball would
first come down to the table's height.  This is the measurement behind the
default reading of the release rule (docs/scene.md).
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np


def first_landing(p: np.ndarray, v: np.ndarray, z: float) -> float:
    """y where a ballistic ball from (p, v) first comes down to height z (NaN if never)."""
    a, b, c = -0.5 * 9.81, v[2], p[2] - z
    disc = b * b - 4 * a * c
    if disc < 0:
        return float("nan")
    t = (-b - np.sqrt(disc)) / (2 * a)
    return float(p[1] + v[1] * t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rule", choices=["norm", "directional"], default="norm")
    ap.add_argument("--n", type=int, default=10)
    args = ap.parse_args()
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    taus = (0.3, 0.6, 1.0, 1.5)
    starts = ((0.3, 0.5, 0.0), (-0.3, 0.3, 0.0), (-0.3, 0.0, 0.3))
    thresholds = (15.0, 30.0, 60.0) if args.rule == "norm" else (1.0, 3.0, 8.0)
    on_table = total = 0
    for tau, start, thr in itertools.product(taus, starts, thresholds):
        sim = DrakeWamSimulator(release_rule=args.rule, release_acceleration=thr, dmp_tau=tau, start_posture=start)
        cfg = sim.sim_config
        rng = np.random.default_rng(1)
        rows = []
        for _ in range(args.n):
            t, q, v, a, _flags = sim.desired_trajectory(sim.initial_parameters(rng))
            r = sim.arm.run(t, q, v, a, t_stop=sim.settle_time(t, v, a))
            land = first_landing(r.position, r.velocity, cfg.table_top + cfg.ball_radius) if r.released else np.nan
            rows.append((r.release_time, np.linalg.norm(r.velocity), land))
        rows = np.array(rows)
        lands = rows[:, 2]
        hits = int(np.sum((lands >= cfg.table_center_y - cfg.table_size[1] / 2)
                          & (lands <= cfg.table_center_y + cfg.table_size[1] / 2)))
        on_table += hits
        total += args.n
        print(f"tau {tau:.1f} start {start} threshold {thr:5.1f}: "
              f"released {int(np.sum(~np.isnan(rows[:, 0])))}/{args.n}"
              f", median release {np.nanmedian(rows[:, 0]) * 1e3:6.1f} ms at {np.nanmedian(rows[:, 1]):5.2f} m/s,"
              f" first landing on the table {hits}/{args.n}", flush=True)
    print(f"rule {args.rule}: {on_table} of {total} throws come down on the table first")


if __name__ == "__main__":
    main()
