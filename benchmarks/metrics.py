"""Outcome measures the benchmarks report beside the game's success.

``entered_cup``: the ball came down into the cup's opening after exactly one
table bounce, whether or not it stayed in.  The game (and
:func:`beerpong_core.reward.is_success`) counts only a ball that stays; in
an empty cup most balls that came down into it bounced out again, so the
benchmarks report both: how often a learner *aims* into the cup, and how
often the ball stays.  With the filled cup the two counts nearly agree (a
ball can still bounce out off the inner wall, and a success can come off the
rim).  The cup's geometry is the Drake scene's, read from its
:class:`~beerpong_core.task.Task`.
"""

from __future__ import annotations

import math
from functools import lru_cache

from beerpong_core.rollout import Rollout
from beerpong_core.task import Task
from beerpong_learners.osp_targets import rim_crossing


@lru_cache(maxsize=1)
def drake_task() -> Task:
    """The default Drake scene's task (building the simulator object is cheap; its diagrams are lazy)."""
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    return DrakeWamSimulator().task()


def entered_cup(r: Rollout, task: Task | None = None) -> bool:
    """One table bounce, then down through the cup's rim plane within its opening, the next contact the cup.

    The opening is the rim radius less the ball's radius: the ball's centre must pass within it.
    """
    if r.n_bounces < 2 or r.bounces[0].body != "table" or not r.bounces[1].body.startswith("cup"):
        return False
    task = task or drake_task()
    y = rim_crossing(r, task.rim_height)
    return math.isfinite(y) and abs(y - float(r.cup_position[1])) <= task.cup.top_radius - task.ball_radius
