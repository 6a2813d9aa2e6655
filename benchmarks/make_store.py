"""A large store for timing what reads stores (warm starts, the dashboard): a dataset's rollouts written again.

    python benchmarks/make_store.py OUT.h5 --runs 100 --per-run 1000      # 100,000 rollouts
    python benchmarks/make_store.py OUT.h5 --runs 40 --per-run 500        # 20,000

Every run holds ``--per-run`` rollouts of ``--source`` (default ``datasets/run42.h5``), taken in turn from a
different start, under the source's simulator configuration (so a warm start accepts them); the learners'
names cycle through osp, power, fd and osp-physics.  The rollouts are copies: such a store measures speed,
not what a larger store is worth in rollouts.
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

from beerpong_core.store import RolloutStore, open_store


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out")
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--per-run", type=int, default=1000)
    parser.add_argument("--source", default=str(Path(__file__).resolve().parents[1] / "datasets" / "run42.h5"))
    args = parser.parse_args()
    with open_store(args.source) as store:
        metadata, rollouts = store.runs()[0].metadata, store.rollouts()
    config = metadata["simulator_config"]
    config = ast.literal_eval(config) if isinstance(config, str) else config
    for i in range(args.runs):
        with RolloutStore.create_run(args.out, learner=("osp", "power", "fd", "osp-physics")[i % 4],
                                     learner_params={}, scenario="static", scenario_config=metadata["scenario_config"],
                                     simulator=metadata["simulator"], simulator_config=config, seed=i) as writer:
            rows = [rollouts[(i * 7 + k) % len(rollouts)] for k in range(args.per_run)]
            for start in range(0, args.per_run, 50):
                writer.append_many(rows[start:start + 50], iteration=start // 50)
    print(f"{args.out}: {args.runs} runs of {args.per_run} rollouts")


if __name__ == "__main__":
    main()
