"""The ball's contact law: a linear spring-dashpot, whose restitution does not depend on impact speed.

Normal force on the ball, with penetration ``x`` and its rate ``x'``::

    f = max(0, k x + c x'),     c = 2 zeta sqrt(k m)

(``k`` stiffness, ``m`` the ball's mass, ``zeta`` the damping ratio).  The
equation is linear in ``x``, so an impact at speed ``v`` is the impact at
speed 1 scaled by ``v``: the coefficient of restitution is a function of
``zeta`` alone, the same at 1 m/s and at 8 m/s.  With the scaled time
``s = t sqrt(k / m)`` the contact ends when the force reaches zero (the ball
then leaves while still slightly pressed in, moving outward), which gives the
closed forms of :func:`restitution_of` (underdamped, critically damped and
overdamped; Schwager and Poeschel, Phys. Rev. E 2008, derive the underdamped
one).  :func:`damping_ratio_for` inverts it with scipy's ``brentq``.

Why not Drake's own point contact: it is Hunt-Crossley, ``f = k x (1 + d
x')``, whose restitution is a function of ``d v``: a surface configured to
0.88 at 4 m/s gave 0.95 at 1.5 m/s and 0.81 at 7 m/s.  A ping-pong ball's
restitution on a table varies far less over that range, and a learner's data
should not depend on a contact-model artefact.  The law is three lines; the
force element that applies it (``contact_force.py``) uses Drake's SceneGraph
for the geometry and Drake's integrator for the motion.
"""

from __future__ import annotations

import math

from scipy.optimize import brentq

__all__ = ["restitution_of", "damping_ratio_for", "damping_for"]


def restitution_of(zeta: float) -> float:
    """The restitution of a linear spring-dashpot impact with damping ratio ``zeta >= 0``."""
    z = float(zeta)
    if not z >= 0.0:
        raise ValueError(f"damping ratio must be >= 0, got {zeta}")
    if z == 0.0:
        return 1.0
    if z < 1.0:  # force = exp(-z s) [2 z cos(w s) + (1 - 2 z^2) sin(w s) / w]: its first zero
        w = math.sqrt(1.0 - z * z)
        s = (0.5 * math.pi + math.atan2((1.0 - 2.0 * z * z) / w, 2.0 * z)) / w
        return -math.exp(-z * s) * (math.cos(w * s) - z / w * math.sin(w * s))
    if z == 1.0:  # force = (2 - s) exp(-s)
        return math.exp(-2.0)
    w = math.sqrt(z * z - 1.0)  # overdamped: tanh(w s) = 2 z w / (2 z^2 - 1)
    s = math.atanh(2.0 * z * w / (2.0 * z * z - 1.0)) / w
    return -math.exp(-z * s) * (math.cosh(w * s) - z / w * math.sinh(w * s))


def damping_ratio_for(restitution: float) -> float:
    """The damping ratio whose impacts have the given restitution, 0 < e <= 1 (at every speed)."""
    e = float(restitution)
    if not 0.0 < e <= 1.0:
        raise ValueError(f"restitution must be in (0, 1], got {restitution}")
    if e == 1.0:
        return 0.0
    hi = 1.0
    while restitution_of(hi) > e:  # restitution falls monotonically with zeta, towards 0
        hi *= 2.0
    return brentq(lambda z: restitution_of(z) - e, 0.0, hi, xtol=1e-14, rtol=1e-13)


def damping_for(restitution: float, stiffness: float, mass: float) -> float:
    """The dashpot constant ``c`` (N s/m) that gives a ball of ``mass`` the restitution on a surface of
    ``stiffness``."""
    if not (stiffness > 0.0 and mass > 0.0):
        raise ValueError(f"stiffness and mass must be positive, got {stiffness}, {mass}")
    return 2.0 * damping_ratio_for(restitution) * math.sqrt(stiffness * mass)
