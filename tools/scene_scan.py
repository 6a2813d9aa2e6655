"""Where do the paper's initial throws go in a scene?  A measured scan of the scene's levers.

Usage::

    python tools/scene_scan.py                                   # the default scene
    python tools/scene_scan.py --grid dmp_tau=0.4,0.5 start_posture=0.3:0.3:0.3,0.6:0.3:0.3 --jobs 2
    python tools/scene_scan.py --set episode_duration=2.5 --seeds 60 --cups 2.2 2.8 3.4

For every combination of the ``--grid`` values (on top of ``--set``), it throws the paper's
initial policies of ``--seeds`` seeds (``Simulator.initial_parameters`` with
``numpy.random.default_rng(seed)``) at each of the ``--cups`` and reports, over all those
throws:

* ``informative``: the share with a reward above 0 (two bounces within the episode, the first
  on the table, the default reading of ``beerpong_core.reward``): the throws from which PoWER
  and FD can learn; ``first_body`` counts what the ball touched first;
* ``d2_in_range``: the share whose second bounce lies within the scene's cup range, and the
  10/25/50/75/90 % quantiles of d2 and the median and latest time of the second bounce over
  the informative throws;
* ``saturated``: the share whose commanded torque exceeded a joint's limit before release, and
  the median peak ratio (commanded / limit, the largest over the joints);
* ``joint_limit``: the share clipped at a joint limit or over the velocity limit;
* the median release time, height and velocity (y, z).

A tuple value is written with ``:`` (``start_posture=0.6:0.3:0.3``).  The table in
``docs/scene.md`` ("Choosing the scene") was made with this tool.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import itertools
import json
import sys
import time

import numpy as np


def parse_value(text: str):
    if ":" in text:
        return tuple(float(x) for x in text.split(":"))
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_grid(items: list[str]) -> dict[str, list]:
    grid: dict[str, list] = {}
    for item in items:
        key, _, values = item.partition("=")
        if not values:
            raise SystemExit(f"--grid {item!r}: write KEY=V1,V2,...")
        grid[key] = [parse_value(v) for v in values.split(",")]
    return grid


def measure(settings: dict, seeds: range, cups: list[float]) -> dict:
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    sim = DrakeWamSimulator(**settings).build()
    low, high = sim.cup_range
    rows = []
    t0 = time.perf_counter()
    for seed in seeds:
        theta = sim.initial_parameters(np.random.default_rng(seed))
        for cup in cups:
            r = sim.simulate(theta, sim.cup_position(cup))
            rows.append({
                "informative": r.reward > 0.0,
                "first_body": r.bounces[0].body if r.n_bounces else "none",
                "d2": r.d2,
                "t2": r.bounces[1].time if r.n_bounces >= 2 else float("nan"),
                "saturated": r.peak_torque_ratio > 1.0,
                "peak_ratio": r.peak_torque_ratio,
                "joint_limit": r.status == "joint_limit",
                "success": r.success,
                "release": [r.release_time, *r.release_position[1:], *r.release_velocity[1:]],
            })
    seconds = time.perf_counter() - t0
    n = len(rows)
    d2 = np.array([x["d2"] for x in rows if x["informative"]])
    t2 = np.array([x["t2"] for x in rows if x["informative"]])
    firsts: dict[str, int] = {}
    for x in rows:
        firsts[x["first_body"]] = firsts.get(x["first_body"], 0) + 1

    def share(key: str) -> float:
        return round(sum(bool(x[key]) for x in rows) / n, 3)

    return {
        "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()},
        "throws": n, "seeds": [seeds.start, seeds.stop - 1], "cups": list(cups),
        "informative": share("informative"), "first_body": firsts,
        "d2_in_range": round(float(np.sum((d2 >= low) & (d2 <= high))) / n, 3),
        "d2_q10_25_50_75_90": ([round(float(q), 2) for q in np.percentile(d2, [10, 25, 50, 75, 90])]
                               if d2.size else None),
        "t2_median_max": [round(float(np.median(t2)), 2), round(float(np.max(t2)), 2)] if t2.size else None,
        "saturated": share("saturated"),
        "peak_torque_ratio_median": round(float(np.nanmedian([x["peak_ratio"] for x in rows])), 2),
        "joint_limit": share("joint_limit"), "successes": int(sum(x["success"] for x in rows)),
        "release_t_y_z_vy_vz_median": [round(float(x), 2) for x in np.nanmedian([x["release"] for x in rows], axis=0)],
        "ms_per_throw": round(1e3 * seconds / n, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", nargs="*", default=[], metavar="KEY=V1,V2")
    ap.add_argument("--set", dest="settings", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--seeds", type=int, default=60)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--cups", type=float, nargs="+", default=[2.2, 2.8, 3.4])
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default=None, help="write every result as JSON lines to this file")
    args = ap.parse_args(argv)
    base = {k: parse_value(v) for k, v in (s.split("=", 1) for s in args.settings)}
    grid = parse_grid(args.grid)
    combos = [dict(base, **dict(zip(grid, values, strict=True)))
              for values in itertools.product(*grid.values())] or [base]
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    out = open(args.out, "a") if args.out else None
    with cf.ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(measure, c, seeds, args.cups) for c in combos]
        for fut in futures:
            res = fut.result()
            line = json.dumps(res)
            print(line, flush=True)
            if out:
                out.write(line + "\n")
                out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
