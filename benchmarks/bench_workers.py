"""Speed-up of ``bp learn --workers N`` (batches on dask.distributed) and of ``bp bench static --quick``.

Usage::

    python benchmarks/bench_workers.py --repeats 3 --out benchmarks/results/workers.json

``bp learn --plugin fd --rollouts 400`` (20 batches of 20) with 1 and 2
workers: the learning loop's time (the summary's ``seconds``: evaluation,
storing, the learner; the cluster's start and each worker's simulator build
come before it) and the command's wall time.  Then ``bp bench static
--quick`` with 1 and 2 workers, wall time.  Median of ``--repeats`` runs
each, run one after the other on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from report import machine, save


def timed(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, proc.stdout


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rollouts", type=int, default=400)
    ap.add_argument("--no-bench", action="store_true", help="skip bp bench static --quick")
    ap.add_argument("--no-learn", action="store_true", help="skip bp learn")
    ap.add_argument("--seed", type=int, default=0, help="the seed of both commands (their cups and initialisations)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    bp = [sys.executable, "-m", "beerpong_core.cli"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for workers in () if args.no_learn else (1, 2):
                wall, out = timed([*bp, "learn", "--plugin", "fd", "--rollouts", str(args.rollouts), "--quiet", "--json",
                                   "--seed", str(args.seed), "--workers", str(workers),
                                   "--out", str(Path(tmp) / f"fd{rep}-{workers}.h5")])
                loop = json.loads(out)["seconds"]
                rows.append({"what": "learn", "workers": workers, "repeat": rep, "loop_seconds": loop,
                             "wall_seconds": round(wall, 2)})
                print(json.dumps(rows[-1]), flush=True)
            if not args.no_bench:
                for workers in (1, 2):
                    wall, _ = timed([*bp, "bench", "static", "--quick", "--quiet", "--seed", str(args.seed),
                                     "--workers", str(workers),
                                     "--out", str(Path(tmp) / f"bench{rep}-{workers}")])
                    rows.append({"what": "bench_quick", "workers": workers, "repeat": rep, "wall_seconds": round(wall, 2)})
                    print(json.dumps(rows[-1]), flush=True)
    summary = {}
    for what, key in (("learn", "loop_seconds"), ("learn", "wall_seconds"), ("bench_quick", "wall_seconds")):
        med = {w: float(np.median([r[key] for r in rows if r["what"] == what and r["workers"] == w]))
               for w in (1, 2) if any(r["what"] == what and r["workers"] == w for r in rows)}
        if len(med) == 2:
            summary[f"{what}_{key}"] = {"1": med[1], "2": med[2], "speedup": round(med[1] / med[2], 2)}
    print(json.dumps(summary, indent=1))
    save(args.out, {"machine": machine(), "args": vars(args), "summary": summary, "runs": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
