"""The ball's flight and its bounce on the table, in closed form (vectorised over any leading shape).

* **Flight**: a projectile without drag, ``p(t) = p0 + v0 t + g t^2 / 2``.
  :func:`descent_time` is the time at which it comes *down* through a
  horizontal plane (the later root of the quadratic), NaN where it never
  reaches the plane.
* **Bounce** (:func:`bounce`): the rigid impact of a sphere on a horizontal
  plane with Coulomb friction, the classical model of a ball bouncing on a
  table (Garwin 1969; Cross 2005).  The normal impulse reverses the normal
  velocity with the restitution ``e``; the tangential impulse stops the
  contact point's slip if friction can (``|J_t| <= mu J_n``, the ball leaves
  rolling), else it is ``mu J_n`` against the slip.  ``inertia_factor`` is
  ``I / (m r^2)``: 2/3 for a thin shell (a ping-pong ball), 2/5 for a solid
  ball.  Mass cancels: the map is velocities and spin in, velocities and spin
  out.
* :class:`BounceCoefficients`: ``(e, mu)`` estimated from observed bounces
  (incoming velocity and spin, outgoing velocity) by the maximum of a
  Gaussian posterior around a prior: ``e`` in closed form, ``mu`` by a
  bounded scalar search of the tangential velocities' squared error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

__all__ = ["descent_time", "bounce", "BounceCoefficients", "fit_bounce"]


def descent_time(z0: np.ndarray, vz: np.ndarray, height: np.ndarray | float, g: float) -> np.ndarray:
    """Time (...) after which a projectile at height ``z0`` rising at ``vz`` comes down through ``height``.

    ``g`` > 0 is gravity's magnitude.  NaN where the flight's apex stays below ``height``, or where it is below
    the plane and falling already (it came down through it before).
    """
    z0, vz = np.asarray(z0, dtype=float), np.asarray(vz, dtype=float)
    disc = vz**2 + 2.0 * g * (z0 - height)
    t = (vz + np.sqrt(np.maximum(disc, 0.0))) / g
    return np.where((disc >= 0.0) & (t >= -1e-12), np.maximum(t, 0.0), np.nan)  # -1e-12: at the plane, rounding


def bounce(v: np.ndarray, w: np.ndarray, restitution: float, friction: float, radius: float,
           inertia_factor: float = 2.0 / 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and spin (..., 3) after an impact on a horizontal plane (``z`` up), for ``v``, ``w`` (..., 3) before.

    See the module docstring.  ``v[..., 2]`` must be negative (the ball coming down).
    """
    v, w = np.asarray(v, dtype=float), np.asarray(w, dtype=float)
    k = float(inertia_factor)
    # contact point velocity u = v + w x (-r n), n = z: its tangential part is the slip
    slip = np.stack([v[..., 0] - radius * w[..., 1], v[..., 1] + radius * w[..., 0], np.zeros(v.shape[:-1])], axis=-1)
    j_n = -(1.0 + restitution) * v[..., 2]  # normal impulse per unit mass (>= 0 for a ball coming down)
    j_t = -slip * (k / (1.0 + k))  # tangential impulse per unit mass that stops the slip
    size = np.linalg.norm(j_t, axis=-1)
    limit = friction * j_n
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(size > limit, limit / np.where(size > 0, size, 1.0), 1.0)
    j_t = j_t * scale[..., None]
    v_out = v + j_t
    v_out[..., 2] = v[..., 2] + j_n
    # spin change: (-r n) x J_t / I, with I = k m r^2
    dw = np.stack([j_t[..., 1], -j_t[..., 0], np.zeros(v.shape[:-1])], axis=-1) / (k * radius)
    return v_out, w + dw


@dataclass(frozen=True)
class BounceCoefficients:
    """Restitution ``e`` and friction ``mu`` of the table, and how many observed bounces they rest on."""

    restitution: float
    friction: float
    n_observed: int = 0


def fit_bounce(v_in: np.ndarray, w_in: np.ndarray, v_out: np.ndarray, radius: float, prior: BounceCoefficients,
               prior_std: tuple[float, float], noise_std: float, inertia_factor: float = 2.0 / 3.0
               ) -> BounceCoefficients:
    """``(e, mu)`` from observed bounces: velocities and spin (n, 3) before, velocities (n, 3) after.

    Normal: ``vz_out = e (-vz_in) + noise`` with a Gaussian prior on ``e``:
    the posterior mean.  Tangential: the ``mu`` in ``[0, 2]`` that minimises
    ``sum |v_t,out - bounce(...)_t|^2 / noise^2 + (mu - mu_0)^2 / sd_mu^2``
    at that ``e`` (a ball that left rolling bounds ``mu`` from below only:
    the prior decides within that bound).  ``noise_std`` (m/s) is the
    observations' noise.
    """
    v_in, w_in, v_out = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (v_in, w_in, v_out))
    n = len(v_in)
    if n == 0:
        return prior
    sd_e, sd_mu = prior_std
    s2 = noise_std**2
    a = -v_in[:, 2]  # (n,) incoming normal speeds
    precision = 1.0 / sd_e**2 + float(a @ a) / s2
    e = (prior.restitution / sd_e**2 + float(a @ v_out[:, 2]) / s2) / precision

    def loss(mu: float) -> float:
        pred, _ = bounce(v_in, w_in, e, mu, radius, inertia_factor)
        return float(np.sum((pred[:, :2] - v_out[:, :2]) ** 2)) / s2 + (mu - prior.friction) ** 2 / sd_mu**2

    mu = float(minimize_scalar(loss, bounds=(0.0, 2.0), method="bounded", options={"xatol": 1e-6}).x)
    return BounceCoefficients(float(e), mu, n)
