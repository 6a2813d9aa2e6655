"""Outcome measures the benchmarks report beside the game's success.

``entered_cup``: the ball came down into the cup's opening after exactly one
table bounce, whether or not it stayed in.  The game (and
:func:`beerpong_core.reward.is_success`) counts only a ball that stays; in
the scene before 2026-12-14 (an empty cup whose bottom really had a
restitution of 0.58, docs/scene.md) most balls that came down into the cup
bounced out again, so the benchmarks report both: how often a learner *aims*
into the cup, and how often the ball stays.  With the filled cup the two
counts nearly agree (a ball can still bounce out off the inner wall, and a
success can come off the rim).
"""

from __future__ import annotations

import math

from beerpong_core.rollout import Rollout
from beerpong_learners.osp import rim_crossing

CUP_HEIGHT = 0.12  # m, the scene's cup (DrakeSimConfig.cup_height)
OPENING = 0.0475 - 0.020  # m, rim radius less the ball's radius: the centre must pass within this


def entered_cup(r: Rollout) -> bool:
    """One table bounce, then down through the cup's rim plane within its opening, the next contact the cup."""
    if r.n_bounces < 2 or r.bounces[0].body != "table" or not r.bounces[1].body.startswith("cup"):
        return False
    y = rim_crossing(r, CUP_HEIGHT)
    return math.isfinite(y) and abs(y - float(r.cup_position[1])) <= OPENING
