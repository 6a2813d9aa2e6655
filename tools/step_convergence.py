"""Does the outcome of a throw converge with the control step?  d2 and success at 1, 0.5 and 0.25 ms.

Usage::

    python tools/step_convergence.py --store datasets/run42.h5 --successes 40
    python tools/step_convergence.py --seeds 60            # the paper's initial throws instead

The arm phase integrates the DMP, the controller and the release rule at the control step; the
ball phase is error-controlled and does not depend on it.  For each throw (the first
``--successes`` successful rollouts of a store, or the initial throws of ``--seeds`` seeds at the
2.8 m cup) it simulates again at each step and reports, against the finest step, the median and
90th percentile of the shift of the second bounce and of the release time, and how many
successes stop being successes.  The table in docs/scene.md ("Control step") was made with it.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default=None, help="take the throws from the successes of this store")
    ap.add_argument("--successes", type=int, default=40)
    ap.add_argument("--seeds", type=int, default=60, help="without --store: the paper's initial throws")
    ap.add_argument("--steps", type=float, nargs="+", default=[0.001, 0.0005, 0.00025])
    args = ap.parse_args(argv)
    from beerpong_core.store import open_store
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    if args.store:
        with open_store(args.store) as store:
            throws = [(r.parameters, r.cup_position) for r in store.rollouts() if r.success][: args.successes]
    else:
        sim = DrakeWamSimulator()
        cup = sim.cup_position(2.8)
        throws = [(sim.initial_parameters(np.random.default_rng(s)), cup) for s in range(args.seeds)]
    finest = min(args.steps)
    results = {}
    for step in sorted(args.steps, reverse=True):
        sim = DrakeWamSimulator(control_step=step)
        results[step] = [sim.simulate(p, c) for p, c in throws]
    ref = results[finest]
    out = {"throws": len(throws), "source": args.store or f"initial throws, seeds 0-{args.seeds - 1}",
           "reference_step": finest, "rows": []}
    for step, rolls in results.items():
        if step == finest:
            continue
        d2 = np.array([abs(a.d2 - b.d2) for a, b in zip(rolls, ref, strict=True)
                       if np.isfinite(a.d2) and np.isfinite(b.d2)])
        rel = np.array([abs(a.release_time - b.release_time) for a, b in zip(rolls, ref, strict=True)
                        if a.released and b.released])
        flips = sum(a.success != b.success for a, b in zip(rolls, ref, strict=True))
        out["rows"].append({
            "step_ms": step * 1e3, "d2_shift_median_cm": round(float(np.median(d2)) * 100, 2) if d2.size else None,
            "d2_shift_p90_cm": round(float(np.percentile(d2, 90)) * 100, 2) if d2.size else None,
            "release_shift_median_ms": round(float(np.median(rel)) * 1e3, 2) if rel.size else None,
            "success_flips": int(flips), "successes": int(sum(r.success for r in rolls)),
            "reference_successes": int(sum(r.success for r in ref)),
        })
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
