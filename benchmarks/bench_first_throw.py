"""Time from ``bp learn --plugin osp --warm-start STORE`` to its first throw, as a user meets it.

Usage::

    python benchmarks/bench_first_throw.py --out first_throw.json

Each run is a new process with an empty GP-fit cache of its own (``BEERPONG_CACHE_DIR``), so it
measures a first run on a fresh machine: the imports, building the simulator, loading the store,
OSP's model fits (the shipped ``datasets/run42.gp-fits.json`` answers them for seed 0) and its
first plan.  ``first_throw_s``: from just before the process starts to the moment the simulator is
asked for the first throw; ``wall_s``: the whole command (one rollout, stored).  ``--no-shipped``
hides the shipped fits (a copy of the store without them beside it).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from beerpong_core.bench.results import environment

REPO = Path(__file__).resolve().parents[1]

# runs inside the measured process: notes the time of the first simulate call, then runs bp
PROBE = """
import os, sys, time
t0 = float(os.environ["BP_T0"])
import beerpong_sim_drake.simulator as m
first = []
original = m.DrakeWamSimulator._simulate
def probe(self, *a, **k):
    if not first:
        first.append(time.time() - t0)
    return original(self, *a, **k)
m.DrakeWamSimulator._simulate = probe
from beerpong_core.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print("FIRST", first[0], file=sys.stderr)
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default=str(REPO / "datasets" / "run42.h5"))
    ap.add_argument("--cups", type=float, nargs="+", default=[2.15, 2.3, 2.8, 3.1, 3.25, 3.5, 2.8])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-shipped", action="store_true", help="without the store's shipped GP fits")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(args.store)
        if args.no_shipped:
            store = Path(tmp) / store.name
            shutil.copy(args.store, store)
        for k, cup in enumerate(args.cups):
            env = {**__import__("os").environ, "BEERPONG_CACHE_DIR": str(Path(tmp) / f"cache{k}"),
                   "BP_T0": repr(time.time())}
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-c", PROBE, "learn", "--plugin", "osp", "--warm-start", str(store),
                                   "--cup", str(cup), "--seed", str(args.seed), "--rollouts", "1", "-q",
                                   "-o", str(Path(tmp) / f"r{k}.h5")], capture_output=True, text=True, env=env)
            wall = time.perf_counter() - t0
            first = [float(line.split()[1]) for line in proc.stderr.splitlines() if line.startswith("FIRST")]
            if proc.returncode != 0 or not first:
                print(proc.stderr, file=sys.stderr)
                return 1
            rows.append({"cup": cup, "first_throw_s": round(first[0], 2), "wall_s": round(wall, 2)})
            print(json.dumps(rows[-1]), flush=True)
    first = [r["first_throw_s"] for r in rows]
    summary = {"median_first_throw_s": float(np.median(first)), "range_first_throw_s": [min(first), max(first)],
               "median_wall_s": float(np.median([r["wall_s"] for r in rows])),
               "within_3s": sum(f <= 3.0 for f in first), "runs": len(rows)}
    print(json.dumps(summary, indent=1))
    if args.out:
        result = {"benchmark": "first_throw", "store": args.store, "seed": args.seed,
                  "shipped_fits": not args.no_shipped, "environment": environment([sys.executable, *sys.argv]),
                  "runs": rows, "summary": summary}
        Path(args.out).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
