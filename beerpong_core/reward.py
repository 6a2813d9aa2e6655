"""The paper's reward (section 1.2) and the game's success rule, for any simulator.

``reward(...)`` needs the sampled ball trajectory and the list of bounces;
it does not care how they were produced.

Which bounces count (``bounces``).  The paper stores "the positions of all
bounces on the table" and scores the second; a ball that lands in the cup
after one table bounce meets the cup's bottom at the table's height, so its
second "bounce" is in the cup.  Our reading, the default ``"table_first"``:
the first contact must be the table (the game's rule: the ball bounces once
on the table before the cup), and the second contact, on whatever body
(table, cup bottom, wall, rim, the liquid, floor), is the second bounce.  A
throw whose first contact is anything else (straight into the cup, the cup's
outside wall first, the floor) breaks the rule and gets reward 0.
``"every_contact"`` (the reading before beerpong 0.2) counts the second
contact whatever the first was, so a throw straight into the cup scores
0.95-0.96, as high as a success.

How the formula applies to each case:

* **No bounce, one bounce**: reward 0 (the paper: "if only one bounce
  occurred, the reward is set to 0"); ``delta`` and the distances are NaN.
* **First contact not the table** (``"table_first"``): reward 0, ``delta``
  and the distances NaN.
* **Two or more bounces**: the ball positions from ``window_before`` (20 ms,
  the paper's 10 SL steps of 2 ms) before to ``window_after`` (4 ms, 2 steps)
  after the second bounce are searched for the nearest approach to the cup's
  bottom, middle and top centre points; ``delta = d_b^2 + 0.1 d_m^2 + 0.1
  d_t^2`` and ``reward = exp(-10 delta)``.
* **A throw straight into the cup**: reward 0 by default (first contact not
  the table); with ``"every_contact"``, into an empty cup it bounces first on
  the bottom or inner wall and the second bounce is inside the cup too, so
  the reward is high.  Never a *success* (the game needs exactly one table
  bounce first).
* **Second bounce on the cup rim or the outside wall**: the distances are
  those of the ball near the rim, so the reward is moderate (delta of the
  order of the cup's half-height squared); this is the discontinuity the
  paper's section 1.1 describes.
* **Second bounce on the floor** (the ball left the table after one bounce):
  the distances are large and the reward is close to 0.

Success (the game's rule): exactly one bounce on the table, then the cup:
the first contact is the table, every later contact is with the cup (rim,
wall, bottom or the liquid in it: a ball may hit the rim and drop in), and the ball is inside
the cup when the episode ends.  A ball that comes back to the table or the
floor after touching the cup is no success, even if it ends in the cup.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .rollout import Bounce

__all__ = ["CupGeometry", "RewardTerms", "paper_reward", "is_success", "success_possible", "BOUNCE_READINGS"]

#: The readings of "the second bounce" that :func:`paper_reward` implements (see the module docstring).
BOUNCE_READINGS = ("table_first", "every_contact")


@dataclass(frozen=True)
class CupGeometry:
    """A truncated-cone cup standing on the table.

    ``position`` (3,) is the centre of the cup's inner bottom; radii and
    height in metres.
    """

    bottom_radius: float = 0.030
    top_radius: float = 0.0475
    height: float = 0.12

    def points(self, position: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The (3,) centre points ``c_bottom, c_mid, c_top`` (the paper's figure 4)."""
        p = np.asarray(position, dtype=float)
        up = np.array([0.0, 0.0, 1.0])
        return p, p + 0.5 * self.height * up, p + self.height * up

    def radius_at(self, z_rel: np.ndarray) -> np.ndarray:
        return self.bottom_radius + (self.top_radius - self.bottom_radius) * np.clip(z_rel / self.height, 0.0, 1.0)

    def contains(self, ball: np.ndarray, position: np.ndarray, ball_radius: float) -> bool:
        """Whether a ball centred at ``ball`` (3,) is inside the cup (below the rim, within the wall)."""
        rel = np.asarray(ball, float) - np.asarray(position, float)
        z = rel[2]
        if not (-1e-3 <= z <= self.height):
            return False
        return bool(math.hypot(rel[0], rel[1]) <= self.radius_at(np.asarray(z)) - 0.5 * ball_radius)


@dataclass(frozen=True)
class RewardTerms:
    reward: float
    delta: float
    dist2_bottom: float
    dist2_mid: float
    dist2_top: float


def paper_reward(
    times: np.ndarray,
    positions: np.ndarray,
    bounces: Sequence[Bounce],
    cup_position: np.ndarray,
    cup: CupGeometry,
    window_before: float = 0.020,
    window_after: float = 0.004,
    bounce_reading: str = "table_first",
) -> RewardTerms:
    """The paper's reward from a sampled ball trajectory.

    ``times`` (n,) s and ``positions`` (n, 3) m: the ball centre, sampled at
    least every millisecond around the second bounce.  ``bounce_reading``:
    one of :data:`BOUNCE_READINGS`.
    """
    if bounce_reading not in BOUNCE_READINGS:
        raise ValueError(f"unknown bounce_reading {bounce_reading!r}; expected one of {BOUNCE_READINGS}")
    if len(bounces) < 2 or (bounce_reading == "table_first" and bounces[0].body != "table"):
        return RewardTerms(0.0, math.nan, math.nan, math.nan, math.nan)
    t2 = bounces[1].time
    times = np.asarray(times, dtype=float)
    sel = (times >= t2 - window_before - 1e-9) & (times <= t2 + window_after + 1e-9)
    window = np.asarray(positions, dtype=float)[sel]  # (m, 3)
    window = np.vstack([window, bounces[1].position[None, :]])  # the bounce itself always counts
    c_bottom, c_mid, c_top = cup.points(cup_position)
    d2 = [float(np.min(np.sum((window - c) ** 2, axis=1))) for c in (c_bottom, c_mid, c_top)]
    delta = d2[0] + 0.1 * d2[1] + 0.1 * d2[2]
    return RewardTerms(math.exp(-10.0 * delta), delta, d2[0], d2[1], d2[2])


def success_possible(bounces: Sequence[Bounce]) -> bool:
    """Whether the bounces so far still allow a success (table first, only the cup after)."""
    if not bounces:
        return True
    return bounces[0].body == "table" and all(b.body.startswith("cup") for b in bounces[1:])


def is_success(bounces: Sequence[Bounce], in_cup_at_end: bool) -> bool:
    """The game's rule: one table bounce, then only the cup, and the ball inside it at the end."""
    return in_cup_at_end and len(bounces) >= 2 and success_possible(bounces)
