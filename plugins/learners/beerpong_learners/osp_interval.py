"""``log P(low < y < high)`` for a Gaussian ``y``: what every OSP constraint multiplies the objective by.

The value is written once (:func:`_log_mass`, on standardised bounds).  Two
thin entry points call it:

* :func:`log_interval`: elementwise over arrays of means and stds, without a
  gradient (scoring many points at once: where SQP starts);
* :func:`interval_log_prob`: one point of a GP's prediction, with the
  gradient in ``theta`` (inside SLSQP).

They differ only in the ``log`` and ``expm1`` they hand to :func:`_log_mass`:
numpy's for arrays, :mod:`math`'s for a point.  Where numpy computes these
with SIMD kernels of its own rather than the C library's (its AVX-512 code,
for one), the two differ in the last bit for some inputs, and inside SLSQP
such a bit changes the plans; so each entry point keeps the arithmetic it
always had, and the plans and the start ranking stay bit for bit what they
were on every machine, not only where the two agree.

Computed in logs on the side where it does not cancel (the difference of the
two smaller tails), so a constraint far from being met keeps a slope instead
of underflowing; where even that underflows the value is :data:`UNDERFLOW`
with no slope.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.special import log_ndtr

__all__ = ["UNDERFLOW", "log_interval", "interval_log_prob"]

#: ``log P`` reported where a two-sided interval's probability underflows (about log of the smallest double).
UNDERFLOW = -745.0


def _log_phi(z: float) -> float:
    """Log of the standard normal density."""
    return -0.5 * z * z - 0.5 * math.log(2.0 * math.pi)


def _log_mass(z_lo: Any, z_hi: Any, log: Callable, expm1: Callable) -> tuple[Any, Any]:
    """``(log P(z_lo < Z < z_hi), usable)`` for a standard normal ``Z``, elementwise; None leaves a side open.

    ``usable`` is False where a two-sided probability underflows (the value is then :data:`UNDERFLOW`).
    At least one side must be given.
    """
    if z_lo is None:  # P(Z < z_hi)
        return log_ndtr(z_hi), True
    if z_hi is None:  # P(Z > z_lo) = Phi(-z_lo)
        return log_ndtr(-z_lo), True
    # Phi(z_hi) - Phi(z_lo) = Phi(-z_lo) - Phi(-z_hi): difference the two smaller tails (no cancellation)
    upper = z_lo > 0
    a = np.where(upper, log_ndtr(-z_lo), log_ndtr(z_hi))
    b = np.where(upper, log_ndtr(-z_hi), log_ndtr(z_lo))
    gap = -expm1(b - a)  # 1 - Phi(.)/Phi(.), accurate when they are close
    usable = gap > 0
    return np.where(usable, a + log(np.where(usable, gap, 1.0)), UNDERFLOW), usable


def log_interval(mu: np.ndarray, sd: np.ndarray, low: float | None, high: float | None) -> np.ndarray:
    """``log P(low < y < high)`` for ``y ~ N(mu, sd^2)``, elementwise over ``mu``, ``sd`` (m,) (numpy's arithmetic)."""
    mu, sd = np.asarray(mu, dtype=float), np.asarray(sd, dtype=float)
    if low is None and high is None:
        return np.zeros_like(mu)
    z_lo = None if low is None else (low - mu) / sd
    z_hi = None if high is None else (high - mu) / sd
    return _log_mass(z_lo, z_hi, np.log, np.expm1)[0]


def interval_log_prob(gp: Any, theta: np.ndarray, noise_var: float,
                      low: float | None = None, high: float | None = None) -> tuple[float, np.ndarray]:
    """``log P(low < y < high)`` for the GP's prediction ``y ~ N(mu(theta), var(theta) + noise_var)``, and its gradient.

    ``gp`` has ``predict_with_grad(theta) -> (mu, var, dmu, dvar)``; ``low``
    or ``high`` None leaves that side open.  The value is :func:`log_interval`'s
    (in :mod:`math`'s arithmetic: the module docstring says why).
    """
    mu, var, dmu, dvar = gp.predict_with_grad(theta)
    s2 = float(var) + noise_var
    sd = math.sqrt(s2)
    dmu, dvar = np.asarray(dmu), np.asarray(dvar)
    if low is None and high is None:
        return 0.0, np.zeros_like(dmu)
    z_lo = None if low is None else (low - float(mu)) / sd
    z_hi = None if high is None else (high - float(mu)) / sd
    log_p, usable = _log_mass(z_lo, z_hi, math.log, math.expm1)
    if not usable:  # the interval's probability underflows: no usable slope
        return UNDERFLOW, np.zeros_like(dmu)
    log_p = float(log_p)

    def dz(z: float) -> np.ndarray:  # dz/dtheta for z = (bound - mu) / sqrt(var + noise_var)
        return -dmu / sd - z / (2.0 * s2) * dvar

    # d log P / dz at each end is +-phi(z) / P
    if z_lo is None:
        assert z_hi is not None  # (no bound at all returned above)
        return log_p, math.exp(_log_phi(z_hi) - log_p) * dz(z_hi)
    if z_hi is None:
        return log_p, -math.exp(_log_phi(z_lo) - log_p) * dz(z_lo)
    return log_p, math.exp(_log_phi(z_hi) - log_p) * dz(z_hi) - math.exp(_log_phi(z_lo) - log_p) * dz(z_lo)
