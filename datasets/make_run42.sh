#!/usr/bin/env bash
# Regenerates datasets/run42.h5: real rollouts of this project's Drake simulator and OSP learner at
# six cup positions spread over the scene's range, for warm-starting OSP at a cup it has not seen
# (bp learn --plugin osp --warm-start datasets/run42.h5 --cup 3.1).  One run per cup, 50 rollouts
# each, OSP with its default settings, seeds 42..47.  Deterministic: the same command gives the same
# rollouts (timestamps and host aside).
# The committed datasets/run42.h5 was recorded by this script at the commit that last changed this
# line (git log -1 -- datasets/make_run42.sh); a later OSP records a different, equally real dataset.
# To reproduce the committed file, run the script in a checkout of that commit:
#   git worktree add /tmp/bp-run42 COMMIT && cd /tmp/bp-run42 && pip install -e . \
#     -e plugins/sim_drake -e plugins/learners && datasets/make_run42.sh
set -euo pipefail
cd "$(dirname "$0")/.."
rm -f datasets/run42.h5
seed=42
for cup in 2.0 2.35 2.7 3.05 3.4 3.7; do
  bp learn --plugin osp --cup "$cup" --rollouts 50 --seed "$seed" --out datasets/run42.h5 --quiet --json
  seed=$((seed + 1))
done
bp store info datasets/run42.h5
