#!/usr/bin/env bash
# Regenerates datasets/run42.h5: real rollouts of this project's Drake simulator and learners at
# several cup positions, for warm-starting OSP (bp learn --plugin osp --warm-start datasets/run42.h5).
# Two runs in one file: OSP under the shifting cup (a new cup every 25 rollouts), then PoWER under
# the shifting cup (a new cup every 50 rollouts).  Deterministic: the same command gives the same file
# contents (timestamps and host aside).
set -euo pipefail
cd "$(dirname "$0")/.."
rm -f datasets/run42.h5
bp learn --plugin osp --scenario shifting --every 25 --rollouts 200 --seed 42 --out datasets/run42.h5 --quiet --json
bp learn --plugin power --scenario shifting --every 50 --rollouts 200 --seed 43 --out datasets/run42.h5 --quiet --json
bp store info datasets/run42.h5
