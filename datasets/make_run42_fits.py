"""Writes datasets/run42.gp-fits.json: the GP fits OSP's first throw from a warm start on run42.h5 needs.

``bp learn --plugin osp --warm-start datasets/run42.h5`` fits its models on the 300 stored rollouts
before its first throw (seconds).  The fits depend only on the data, OSP's settings and its seed
(beerpong_learners/fit_cache.py), so the ones of the first throw at every cup for the seeds below
are computed once here and shipped; Experiment reads them for a warm start from run42.h5.  A fit not
in the file (another seed, other settings) is computed as usual and cached in the user's cache.

    python datasets/make_run42_fits.py            # seed 0 (bp learn's default), cups 2.0 .. 3.7 m
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from beerpong_core.experiment import Experiment
from beerpong_learners.fit_cache import FitCache

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--step", type=float, default=0.05, help="cup spacing (m)")
    parser.add_argument("--out", type=Path, default=HERE / "run42.gp-fits.json")
    args = parser.parse_args()
    shared = FitCache(None)  # in memory only: what is exported is exactly what these first throws fitted
    cups = np.round(np.arange(2.0, 3.7 + 1e-9, args.step), 4)
    for seed in args.seeds:
        for cup in cups:
            exp = Experiment(learner="osp", cup=float(cup), seed=seed, warm_start=[str(HERE / "run42.h5")])
            exp.build()
            exp.learner_.fit_cache_ = shared
            exp.learner_.ask(exp.simulator_.cup_position(float(cup)))
            print(f"seed {seed} cup {cup:.2f}: {len(shared.seen)} fits so far", flush=True)
    n = shared.export(args.out)
    print(f"wrote {n} fits to {args.out}")


if __name__ == "__main__":
    main()
