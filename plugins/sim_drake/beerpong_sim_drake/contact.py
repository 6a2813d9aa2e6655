"""Hunt-Crossley point contact: the dissipation that gives a chosen coefficient of restitution.

Drake's point contact pushes with ``f = k x (1 + d x')`` while that is
positive (``x`` penetration, ``x'`` its rate, ``k`` stiffness, ``d``
dissipation).  For a ball of mass ``m`` hitting at speed ``v`` the scaled
motion ``X'' = -X (1 + alpha X')`` depends only on ``alpha = d v``, so the
restitution is a function ``e(alpha)`` alone.  With ``V = X'``, the equation
reads ``X dX = -V dV / (1 + alpha V)``; integrating it over the approach
(``V: 1 -> 0``) and the rebound (``V: 0 -> -e``), both between ``X = 0`` and
the deepest penetration, gives the closed form::

    g(alpha) = g(-alpha e),   g(u) = u - ln(1 + u),

which this module solves with scipy's ``brentq``.  The first-order rule
``e ~ 1 - 2/3 alpha`` that the scene used before 2026-12-14 holds only for
small ``alpha``: for the cup's 0.3 at 4 m/s it gave ``alpha = 1.05``, whose
true restitution is 0.58 (``tests/test_contact.py`` checks the closed form
against a direct integration; ``tests/test_sim_drake.py`` measures every
surface's rebound in the simulator).  Restitution rises at slower impacts
(``alpha`` is proportional to ``v``) and reaches 0 only as ``alpha`` grows
without bound, so 0 is not a reachable value.

Written here rather than taken from a library: Drake exposes the force law
but not its inverse, and the closed form is three lines.
"""

from __future__ import annotations

import math

from scipy.optimize import brentq

__all__ = ["dissipation_for", "restitution_of"]


def _g(u: float) -> float:
    return u - math.log1p(u)


# The rebound's side of the equation in s = -ln(1 - alpha e) > 0: g(-alpha e) = s - (1 - exp(-s)).
# Solving for s rather than e keeps the root resolvable when alpha e is within rounding of 1 (e << 1).
def _rebound(s: float) -> float:
    return s + math.expm1(-s)


def restitution_of(alpha: float) -> float:
    """The restitution of a Hunt-Crossley impact with ``alpha = d v >= 0``."""
    if not alpha >= 0.0:
        raise ValueError(f"alpha = d v must be >= 0, got {alpha}")
    if alpha == 0.0:
        return 1.0
    target = _g(alpha)
    # _rebound rises from 0 to infinity, and _rebound(target + 1) > target
    s = brentq(lambda s: _rebound(s) - target, 0.0, target + 1.0, xtol=1e-15, rtol=1e-14)
    return -math.expm1(-s) / alpha


def dissipation_for(restitution: float, speed: float) -> float:
    """Dissipation ``d`` (s/m) whose impact at ``speed`` (m/s) has the given restitution, 0 < e <= 1."""
    e = float(restitution)
    if not 0.0 < e <= 1.0:
        raise ValueError(f"restitution must be in (0, 1], got {restitution}")
    if not speed > 0.0:
        raise ValueError(f"speed must be positive, got {speed}")
    if e == 1.0:
        return 0.0

    def h(s: float) -> float:  # > 0 for small s (e < 1), < 0 beyond 1/e + 1 (g(alpha) < alpha <= 1/e)
        return _g(-math.expm1(-s) / e) - _rebound(s)

    lo, hi = 1e-8, 1.0 / e + 2.0
    if h(lo) <= 0.0:  # e so close to 1 that alpha < ~1e-8: the first-order rule is exact there
        return 1.5 * (1.0 - e) / speed
    s = brentq(h, lo, hi, xtol=1e-15, rtol=1e-14)
    return -math.expm1(-s) / e / speed
