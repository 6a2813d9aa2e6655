"""How OSP fits its GPs: one :class:`GPFits` per round of fitting, shared by the forward model and the constraints.

Every GP of OSP (the forward model, its release-branch models, the
constraint models) is a :class:`~beerpong_learners.gp.GaussianProcess` with a
fixed noise, a log-normal prior on its length-scales (median
``length_scale_prior`` standard deviations of the data along each parameter,
log-std 1) and restarts seeded from the learner's random stream, in the order
the GPs are first needed.  Its hyperparameters (signal variance,
length-scales) are optimised by maximum marginal likelihood at its first fit
(with ``n_restarts`` restarts) and at every refit (from the previous values,
without restarts), once it has 3 points; between refits only its data change.
Optimised fits go through the learner's fit cache (:mod:`.fit_cache`: the
same results, sooner).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .gp import GaussianProcess

__all__ = ["GPFits"]


@dataclass
class GPFits:
    """One round of fitting: how to make and fit a GP, whether this round refits, and the noise schedule's value."""

    rng: np.random.Generator  # the learner's stream: each new GP draws its restarts' seed from it
    n_restarts: int
    length_scale_prior: float  # median of the log-normal length-scale prior (standard deviations of the data); 0: none
    cache: Any = None  # a FitCache, or None
    refit: bool = False  # this round re-optimises the hyperparameters
    noise_var: float = 0.0  # the learner's noise schedule now (m^2): the forward and first-contact models' noise

    def new(self, noise_var: float) -> GaussianProcess:
        """A GP with the learner's settings (log-normal length-scale prior, fixed noise, seeded)."""
        prior = (math.log(self.length_scale_prior), 1.0) if self.length_scale_prior > 0 else None
        return GaussianProcess(n_restarts=self.n_restarts, fixed_noise=noise_var, length_scale_prior=prior,
                               random_state=int(self.rng.integers(2**31)))

    def fit(self, gp: GaussianProcess | None, X: np.ndarray, y: np.ndarray, noise_var: float,
            refit: bool, first: bool) -> GaussianProcess:
        """Fit ``gp`` (a new one if None) on ``X`` (m, n_params), ``y`` (m,) with the fixed noise ``noise_var``.

        The first fit, and a refit, optimise the hyperparameters (with
        restarts the first time, from the previous values after), once there
        are 3 points; otherwise only the data change.
        """
        if gp is None:
            gp = self.new(noise_var)
        gp.fixed_noise = noise_var
        if (first or refit) and len(y) >= 3:
            gp.fit(X, y, optimize=True, n_restarts=None if first else 0, cache=self.cache)
        elif gp.is_fitted and not first:
            gp.set_data(X, y)
        else:
            gp.fit(X, y, optimize=False)
        return gp
