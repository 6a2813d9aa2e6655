"""Gaussian-process regression with a squared-exponential ARD kernel.

The forward model of One Step PILCO (the paper's section 2.4): a GP maps
policy parameters ``theta`` to the position ``d_2`` of the second bounce.
Standalone numpy/scipy (h5py only for :meth:`GaussianProcess.save`).

Model, in *internal* units (see "Normalisation")::

    k(a, b) = s * exp(-0.5 * sum_i (a_i - b_i)^2 / l_i^2)
    y       = f(x) + eps,   f ~ GP(0, k),   eps ~ N(0, sigma_n^2)

Hyperparameters live in log space as one vector ::

    log_params = [log s, log l_1, ..., log l_d, log sigma_n^2]     # (d + 2,)

Choices made here:

* **Normalisation.**  With ``normalize_inputs`` the inputs are mapped to
  ``(x - x_mean_) / x_scale_`` (per-dimension mean and standard deviation of
  the training inputs; a zero spread counts as 1).  With
  ``standardize_outputs`` the targets are mapped to
  ``(y - y_mean_) / y_scale_``.  ``log_params_``, ``alpha_``, ``L_``, the
  bounds, the priors and ``noise_floor`` are in these internal units;
  :meth:`predict` and :meth:`predict_with_grad` return original units, and
  the properties :attr:`signal_variance_`, :attr:`length_scales_` and
  :attr:`noise_variance_` give the hyperparameters in original units.
* **Changing data keeps the physical hyperparameters.**  :meth:`set_data`
  and a warm-started :meth:`fit` recompute the normalisation from the new
  data and convert the previous hyperparameters so that ``s``, ``l_i`` and
  ``sigma_n^2`` in *original* units are unchanged (then clip to the bounds).
* **Noise floor.**  The noise variance used is
  ``max(exp(log sigma_n^2), noise_floor)``; the optimiser's lower bound on
  the log noise is ``log(noise_floor)`` as well.  ``fixed_noise`` is given in
  *original* output units (variance of ``y``) and is not optimised.
* **Priors.**  Optional Gaussian priors on the log hyperparameters
  (i.e. log-normal priors on ``s``, ``l_i``, ``sigma_n^2``), each given as
  ``(mean_log, std_log)`` in internal units.  :meth:`fit` maximises
  ``log_marginal_likelihood + log_prior``; :meth:`log_marginal_likelihood`
  returns the likelihood alone.
* **Optimisation.**  L-BFGS-B with the analytic gradient, bounded in log
  space, from the start point (``init_params``, else the previous
  hyperparameters if ``warm_start`` and fitted before with the same input
  dimension, else a default) plus ``n_restarts`` random starts; the best
  posterior value wins.  Random starts are drawn uniformly in log space from
  ``s in [0.1, 10]``, ``l_i in [0.1, 10] * sqrt(d)``,
  ``sigma_n^2 in [1e-4, 1e-1]`` (all clipped to the bounds).
* **Robust Cholesky.**  If ``K + sigma_n^2 I`` is not numerically positive
  definite, ``jitter * mean(diag)`` is added with
  ``jitter = 1e-10, 1e-8, ..., 1``; the jitter used is kept in ``jitter_``.
  Duplicated or near-duplicated inputs therefore never raise.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import LinAlgError, cho_solve, lapack, solve_triangular
from scipy.optimize import minimize
from scipy.spatial.distance import cdist
from threadpoolctl import threadpool_limits

__all__ = ["GaussianProcess", "robust_cholesky", "FORMAT_NAME", "FORMAT_VERSION"]

FORMAT_NAME = "beerpong-gp"
FORMAT_VERSION = 2  # 2: model files may carry an /osp group (model_file.py); the GP layout is unchanged

_JITTERS = (1e-10, 1e-8, 1e-6, 1e-4, 1e-2, 1.0)
_LOG_2PI = float(np.log(2.0 * np.pi))

Prior = tuple[float, float] | None
Bounds = tuple[float, float]


def single_blas_thread() -> threadpool_limits:
    """A context in which BLAS and LAPACK (numpy's and scipy's) use one thread.

    The GP's matrices are small (a few hundred points): a threaded Cholesky
    of 300 x 300 saves nothing, and its threads wait on each other whenever
    the core is busy.  Measured on the 2-core machine of docs/performance.md,
    idle: OSP's first proposal after the warm start from ``run42.h5`` (three
    GP fits on 300 points) took 11.4 and 12.9 s with OpenBLAS's default two
    threads, 5.1-5.6 s (six runs) with one.  threadpoolctl limits every loaded BLAS
    for the duration of the ``with`` block only.
    """
    return threadpool_limits(limits=1, user_api="blas")


def robust_cholesky(a: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Lower Cholesky factor of a symmetric matrix, adding jitter if needed.

    Parameters
    ----------
    a : ndarray, shape (n, n)
        Symmetric positive (semi-)definite matrix with finite entries.

    Returns
    -------
    L : ndarray, shape (n, n)
        Lower-triangular factor with ``L @ L.T == a + jitter * I``.
    jitter : float
        The absolute jitter added to the diagonal (0 if none was needed).

    Raises
    ------
    ValueError
        If ``a`` contains non-finite entries.
    numpy.linalg.LinAlgError
        If even ``a + mean(diag(a)) * I`` is not positive definite.
    """
    if not np.all(np.isfinite(a)):
        raise ValueError("kernel matrix has non-finite entries")
    factor, info = lapack.dpotrf(a, lower=1, clean=1)
    if info == 0:
        return factor, 0.0
    scale = max(float(np.mean(np.diag(a))), np.finfo(float).tiny)
    eye = np.eye(a.shape[0])
    for rel in _JITTERS:
        jitter = rel * scale
        factor, info = lapack.dpotrf(a + jitter * eye, lower=1, clean=1)
        if info == 0:
            return factor, jitter
    raise LinAlgError("matrix is not positive definite even with jitter")


def _solve_lower(factor: NDArray[np.float64], b: NDArray[np.float64], transpose: bool = False) -> NDArray[np.float64]:
    """``solve_triangular(factor, b, lower=True, trans=transpose, check_finite=False)``, bit for bit.

    The same LAPACK call (``dtrtrs``, on the same memory layout) without the
    wrapper's per-call checks, which cost more than the solve itself at the
    sizes here: :meth:`GaussianProcess.predict_with_grad` runs thousands of
    times in one plan.
    """
    if factor.flags.f_contiguous:
        x, info = lapack.dtrtrs(factor, b, lower=1, trans=int(transpose))
    else:
        x, info = lapack.dtrtrs(factor.T, b, lower=0, trans=int(not transpose))
    if info != 0:
        raise LinAlgError(f"triangular solve failed (info {info})")
    return x


def _cholesky_inverse(factor: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of ``L @ L.T`` from its lower Cholesky factor ``L``."""
    inv, info = lapack.dpotri(factor, lower=1)  # lower triangle only
    if info != 0:
        return cho_solve((factor, True), np.eye(factor.shape[0]))
    return np.tril(inv) + np.tril(inv, -1).T


def _gaussian_log_prior(
    values: NDArray[np.float64], prior: Prior
) -> tuple[float, NDArray[np.float64]]:
    """Log density (up to a constant) and gradient of N(mean, std^2) priors."""
    if prior is None:
        return 0.0, np.zeros_like(values)
    mean, std = prior
    z = (values - mean) / std
    return float(-0.5 * np.sum(z**2)), -z / std


@dataclass(frozen=True)
class _Normalisation:
    """Affine maps between original and internal units."""

    x_mean: NDArray[np.float64]  # (d,)
    x_scale: NDArray[np.float64]  # (d,)
    y_mean: float
    y_scale: float

    @classmethod
    def from_data(
        cls, X: NDArray[np.float64], y: NDArray[np.float64],
        normalize_inputs: bool, standardize_outputs: bool,
    ) -> _Normalisation:
        d = X.shape[1]
        if normalize_inputs:
            x_mean = X.mean(axis=0)
            x_scale = X.std(axis=0)
            x_scale[x_scale <= 1e-12 * (1.0 + np.abs(x_mean))] = 1.0
        else:
            x_mean, x_scale = np.zeros(d), np.ones(d)
        y_mean, y_scale = 0.0, 1.0
        if standardize_outputs:
            y_mean = float(y.mean())
            spread = float(y.std())
            y_scale = spread if spread > 1e-12 * (1.0 + abs(y_mean)) else 1.0
        return cls(x_mean, x_scale, y_mean, y_scale)

    def log_offsets(self) -> NDArray[np.float64]:
        """Add to internal log params to get log params in original units."""
        two_log_y = 2.0 * np.log(self.y_scale)
        return np.concatenate([[two_log_y], np.log(self.x_scale), [two_log_y]])


class GaussianProcess:
    """GP regression, squared-exponential ARD kernel plus Gaussian noise.

    Parameters
    ----------
    n_restarts : int
        Random restarts of the likelihood optimisation in addition to the
        start point.
    noise_floor : float
        Smallest noise variance used (internal units, > 0).
    normalize_inputs : bool
        Map inputs to zero mean and unit standard deviation per dimension.
    standardize_outputs : bool
        Map targets to zero mean and unit standard deviation.
    signal_variance_bounds, length_scale_bounds : (float, float)
        Bounds of ``s`` and of every ``l_i`` (internal units, not log).
    max_noise_variance : float
        Upper bound of the noise variance (internal units); the lower bound
        is ``noise_floor``.
    signal_variance_prior, length_scale_prior, noise_prior : (float, float) or None
        ``(mean_log, std_log)`` of a Gaussian prior on ``log s``, on each
        ``log l_i`` and on ``log sigma_n^2`` (internal units).
    fixed_noise : float or None
        Fix the noise variance to this value in *original* output units.
    warm_start : bool
        Start :meth:`fit` from the previous hyperparameters when refitting.
    max_iter : int
        Iteration limit of each L-BFGS-B run.
    random_state : int or None
        Seed of the generator for the random restarts (created once per
        instance, so successive fits use different restarts).

    Attributes
    ----------
    X_ : ndarray, shape (n, d)
        Training inputs, original units.
    y_ : ndarray, shape (n,)
        Training targets, original units.
    log_params_ : ndarray, shape (d + 2,)
        ``[log s, log l (d), log sigma_n^2]`` in internal units.
    L_ : ndarray, shape (n, n)
        Lower Cholesky factor of ``K + sigma_n^2 I (+ jitter_ I)``.
    alpha_ : ndarray, shape (n,)
        ``(K + sigma_n^2 I)^-1 y`` with internal-unit ``y``.
    jitter_ : float
        Jitter added to the diagonal in the last factorisation.
    x_mean_, x_scale_ : ndarray, shape (d,)
    y_mean_, y_scale_ : float
        The normalisation (identity maps if disabled).
    """

    def __init__(
        self,
        n_restarts: int = 3,
        noise_floor: float = 1e-6,
        normalize_inputs: bool = True,
        standardize_outputs: bool = True,
        signal_variance_bounds: Bounds = (1e-3, 1e3),
        length_scale_bounds: Bounds = (1e-3, 1e3),
        max_noise_variance: float = 10.0,
        signal_variance_prior: Prior = None,
        length_scale_prior: Prior = None,
        noise_prior: Prior = None,
        fixed_noise: float | None = None,
        warm_start: bool = True,
        max_iter: int = 200,
        random_state: int | None = None,
    ) -> None:
        self.n_restarts = n_restarts
        self.noise_floor = noise_floor
        self.normalize_inputs = normalize_inputs
        self.standardize_outputs = standardize_outputs
        self.signal_variance_bounds = signal_variance_bounds
        self.length_scale_bounds = length_scale_bounds
        self.max_noise_variance = max_noise_variance
        self.signal_variance_prior = signal_variance_prior
        self.length_scale_prior = length_scale_prior
        self.noise_prior = noise_prior
        self.fixed_noise = fixed_noise
        self.warm_start = warm_start
        self.max_iter = max_iter
        self.random_state = random_state
        self._rng: np.random.Generator | None = None

    # ------------------------------------------------------------------
    # sklearn-like parameter access
    # ------------------------------------------------------------------
    _PARAM_NAMES = (
        "n_restarts", "noise_floor", "normalize_inputs", "standardize_outputs",
        "signal_variance_bounds", "length_scale_bounds", "max_noise_variance",
        "signal_variance_prior", "length_scale_prior", "noise_prior",
        "fixed_noise", "warm_start", "max_iter", "random_state",
    )

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments as a dict."""
        return {name: getattr(self, name) for name in self._PARAM_NAMES}

    def set_params(self, **params: Any) -> GaussianProcess:
        """Set constructor arguments; returns ``self``."""
        for name, value in params.items():
            if name not in self._PARAM_NAMES:
                raise ValueError(f"unknown parameter {name!r}")
            setattr(self, name, value)
        return self

    @property
    def is_fitted(self) -> bool:
        """Whether training data and hyperparameters are set."""
        return hasattr(self, "L_")

    # ------------------------------------------------------------------
    # Fitting
    # ------------------------------------------------------------------
    def fit(
        self,
        X: ArrayLike,
        y: ArrayLike,
        optimize: bool = True,
        init_params: ArrayLike | None = None,
        n_restarts: int | None = None,
        cache: Any = None,
    ) -> GaussianProcess:
        """Set the training data and (optionally) fit the hyperparameters.

        Parameters
        ----------
        X : array_like, shape (n, d)
        y : array_like, shape (n,)
        optimize : bool
            Maximise the log marginal likelihood (plus log prior); if False
            only the start point is used.
        init_params : array_like, shape (d + 2,), optional
            Start point in internal units (relative to the normalisation of
            this ``X, y``).  Default: the previous hyperparameters (converted
            to the new normalisation) if ``warm_start`` and fitted before with
            the same ``d``, else :meth:`default_log_params`.
        n_restarts : int, optional
            Overrides ``self.n_restarts`` for this call (e.g. 0 for a cheap
            warm-started refit).
        cache : FitCache, optional
            Look the optimum up, and store it, keyed by everything the fit
            depends on (:mod:`beerpong_learners.fit_cache`); a hit gives the
            same hyperparameters as fitting, bit for bit.

        Returns
        -------
        self
        """
        X, y = self._validate_data(X, y)
        previous = self._physical_log_params_or_none(X.shape[1])
        self._set_training_data(X, y)
        if init_params is not None:
            start = np.asarray(init_params, dtype=float).copy()
            if start.shape != (X.shape[1] + 2,):
                raise ValueError(f"init_params must have shape ({X.shape[1] + 2},)")
        elif previous is not None and self.warm_start:
            start = previous - self._norm.log_offsets()
        else:
            start = self.default_log_params()
        start = self._admissible(start)
        if optimize:
            restarts = self.n_restarts if n_restarts is None else n_restarts
            start = self._cached_optimum(start, restarts, cache)
        self._factorize(start)
        return self

    def _cached_optimum(self, start: NDArray[np.float64], restarts: int, cache: Any) -> NDArray[np.float64]:
        """:meth:`_optimize`, through ``cache`` when one is given and the data are large enough to be worth it."""
        from .fit_cache import MIN_POINTS, FitCache

        key = None
        if cache is not None and self.X_.shape[0] >= MIN_POINTS:
            key = FitCache.key(self.X_, self.y_, _jsonable(self.get_params()), start, restarts)
            hit = cache.get(key)
            if hit is not None and hit.shape == start.shape:
                self._random_starts(restarts)  # the draws a fit makes, so the generator ends where it would
                return hit
        with single_blas_thread():
            optimum = self._optimize(start, restarts)
        if key is not None:
            cache.put(key, optimum)
        return optimum

    def set_data(self, X: ArrayLike, y: ArrayLike) -> GaussianProcess:
        """Replace the training data, keep the hyperparameters.

        The hyperparameters are kept in *original* units (the normalisation is
        recomputed from the new data); only the Cholesky factor is
        recomputed.  On an unfitted model the default hyperparameters are used.

        Returns
        -------
        self
        """
        X, y = self._validate_data(X, y)
        previous = self._physical_log_params_or_none(X.shape[1])
        if self.is_fitted and previous is None:
            raise ValueError(
                f"X has {X.shape[1]} features, the model was fitted with {self.n_features_in_}"
            )
        self._set_training_data(X, y)
        if previous is None:
            start = self.default_log_params()
        else:
            start = previous - self._norm.log_offsets()
        self._factorize(self._admissible(start))
        return self

    def default_log_params(self) -> NDArray[np.float64]:
        """Default start point for the current data (internal units).

        ``s = var(y)``, ``l_i = sqrt(d) * std(x_i)`` and
        ``sigma_n^2 = 1e-2 * s`` in internal units (so ``s = 1``,
        ``l_i = sqrt(d)`` with normalisation on).
        """
        Xn, yn = self._Xn, self._yn
        d = Xn.shape[1]
        signal = max(float(np.mean(yn**2)), 1e-12)
        spread = Xn.std(axis=0)
        spread[spread <= 0.0] = 1.0
        return np.concatenate(
            [[np.log(signal)], np.log(np.sqrt(d) * spread), [np.log(1e-2 * signal)]]
        )

    def log_bounds(self) -> NDArray[np.float64]:
        """Bounds of the log hyperparameters, shape (d + 2, 2), internal units."""
        d = self.n_features_in_
        low_s, high_s = self.signal_variance_bounds
        low_l, high_l = self.length_scale_bounds
        floor = max(self.noise_floor, np.finfo(float).tiny)
        noise = (floor, max(self.max_noise_variance, floor))
        rows = [(low_s, high_s)] + [(low_l, high_l)] * d + [noise]
        return np.log(np.asarray(rows, dtype=float))

    # ------------------------------------------------------------------
    # Likelihood
    # ------------------------------------------------------------------
    def log_marginal_likelihood(
        self, log_params: ArrayLike | None = None, eval_gradient: bool = False
    ) -> float | tuple[float, NDArray[np.float64]]:
        """Log marginal likelihood of the internal-unit training targets.

        Parameters
        ----------
        log_params : array_like, shape (d + 2,), optional
            Internal-unit log hyperparameters; default ``log_params_``.
            The noise floor applies (below it the noise gradient is 0).
        eval_gradient : bool
            Also return the gradient with respect to ``log_params``.

        Returns
        -------
        lml : float
        grad : ndarray, shape (d + 2,)
            Only if ``eval_gradient``.
        """
        self._check_fitted()
        params = self.log_params_ if log_params is None else np.asarray(log_params, float)
        lml, grad = self._lml(params, eval_gradient)
        if not eval_gradient:
            return lml
        assert grad is not None  # _lml computes it when asked to
        return lml, grad

    def _lml(
        self, log_params: NDArray[np.float64], eval_gradient: bool
    ) -> tuple[float, NDArray[np.float64] | None]:
        signal, lengths, noise = self._unpack(log_params)
        Xs = self._Xn / lengths  # (n, d)
        K = signal * np.exp(-0.5 * cdist(Xs, Xs, "sqeuclidean"))  # (n, n)
        n = K.shape[0]
        factor, _ = robust_cholesky(K + noise * np.eye(n))
        alpha = cho_solve((factor, True), self._yn)  # (n,)
        lml = (-0.5 * float(self._yn @ alpha) - float(np.sum(np.log(np.diag(factor))))
               - 0.5 * n * _LOG_2PI)
        if not eval_gradient:
            return lml, None
        W = np.outer(alpha, alpha) - _cholesky_inverse(factor)  # (n, n)
        M = W * K  # (n, n)
        Xc = Xs - Xs.mean(axis=0)  # (n, d); centring reduces cancellation
        grad_lengths = (Xc**2 * M.sum(axis=1)[:, None]).sum(axis=0) - np.sum(Xc * (M @ Xc), axis=0)
        noise_active = np.exp(log_params[-1]) >= self.noise_floor
        grad_noise = 0.5 * noise * np.trace(W) if noise_active else 0.0
        grad = np.concatenate([[0.5 * M.sum()], grad_lengths, [grad_noise]])
        return lml, grad

    def _log_prior(self, log_params: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        value = 0.0
        grad = np.zeros_like(log_params)
        for part, prior in ((slice(0, 1), self.signal_variance_prior),
                            (slice(1, -1), self.length_scale_prior),
                            (slice(-1, None), self.noise_prior)):
            v, g = _gaussian_log_prior(log_params[part], prior)
            value += v
            grad[part] = g
        return value, grad

    def _optimize(self, start: NDArray[np.float64], n_restarts: int) -> NDArray[np.float64]:
        """Maximise LML + log prior from ``start`` and random restarts."""
        free = slice(0, -1) if self.fixed_noise is not None else slice(None)
        bounds = self.log_bounds()[free]

        def negative_posterior(theta: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            full = start.copy()
            full[free] = theta
            lml, grad = self._lml(full, eval_gradient=True)
            assert grad is not None  # asked for
            prior, prior_grad = self._log_prior(full)
            return -(lml + prior), -(grad + prior_grad)[free]

        best_theta, best_value = start[free], np.inf
        for theta0 in [start[free]] + [s[free] for s in self._random_starts(n_restarts)]:
            try:
                result = minimize(negative_posterior, theta0, jac=True, method="L-BFGS-B",
                                  bounds=bounds, options={"maxiter": self.max_iter})
            except (LinAlgError, ValueError):
                continue
            if np.isfinite(result.fun) and result.fun < best_value:
                best_theta, best_value = result.x, float(result.fun)
        optimum = start.copy()
        optimum[free] = best_theta
        return optimum

    def _random_starts(self, count: int) -> list[NDArray[np.float64]]:
        if count <= 0:
            return []
        if self._rng is None:
            self._rng = np.random.default_rng(self.random_state)
        d = self.n_features_in_
        low = np.log(np.concatenate([[0.1], np.full(d, 0.1 * np.sqrt(d)), [1e-4]]))
        high = np.log(np.concatenate([[10.0], np.full(d, 10.0 * np.sqrt(d)), [1e-1]]))
        draws = self._rng.uniform(low, high, size=(count, d + 2))  # (count, d + 2)
        return [self._admissible(row) for row in draws]

    # ------------------------------------------------------------------
    # Prediction
    # ------------------------------------------------------------------
    def predict(
        self, Xq: ArrayLike, return_var: bool = True, include_noise: bool = False
    ) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Predictive mean and variance in original units.

        Parameters
        ----------
        Xq : array_like, shape (m, d) or (d,)
        return_var : bool
            Also return the variance.
        include_noise : bool
            Variance of a new observation ``y`` (adds the noise variance)
            instead of the latent ``f``.

        Returns
        -------
        mean : ndarray, shape (m,)
        var : ndarray, shape (m,)
            Only if ``return_var``.
        """
        self._check_fitted()
        Xq = np.atleast_2d(np.asarray(Xq, dtype=float))  # (m, d)
        self._check_features(Xq.shape[1])
        signal, _, noise = self._unpack(self.log_params_)
        Xqs = (Xq - self.x_mean_) / self.x_scale_ / self._lengths  # (m, d)
        Kq = signal * np.exp(-0.5 * cdist(Xqs, self._Xs, "sqeuclidean"))  # (m, n)
        mean = (Kq @ self.alpha_) * self.y_scale_ + self.y_mean_  # (m,)
        if not return_var:
            return mean
        v = solve_triangular(self.L_, Kq.T, lower=True, check_finite=False)  # (n, m)
        var = np.maximum(signal - np.sum(v**2, axis=0), 0.0)  # (m,)
        if include_noise:
            var = var + noise
        return mean, var * self.y_scale_**2

    def predict_with_grad(
        self, x: ArrayLike
    ) -> tuple[float, float, NDArray[np.float64], NDArray[np.float64]]:
        """Latent mean and variance at one point, with their gradients.

        Parameters
        ----------
        x : array_like, shape (d,)

        Returns
        -------
        mu, var : float
            Original units; ``var`` is the latent variance, clipped at 0
            (where clipped its gradient is 0).
        dmu_dx, dvar_dx : ndarray, shape (d,)
            Derivatives with respect to ``x`` in original units.
        """
        self._check_fitted()
        x = np.asarray(x, dtype=float)
        self._check_features(x.shape[-1])
        signal = self._signal
        inv_l2 = 1.0 / self._lengths**2  # (d,)
        diff = (x - self.x_mean_) / self.x_scale_ - self._Xn  # (n, d)
        k = signal * np.exp(-0.5 * (diff**2) @ inv_l2)  # (n,)
        dk = -(k[:, None] * diff) * inv_l2  # (n, d), d k / d x_normalised
        v = _solve_lower(self.L_, k)  # (n,)
        kinv_k = _solve_lower(self.L_, v, transpose=True)
        var_int = signal - float(v @ v)
        dvar_int = -2.0 * (dk.T @ kinv_k)  # (d,)
        if var_int < 0.0:
            var_int, dvar_int = 0.0, np.zeros_like(dvar_int)
        mu = float(k @ self.alpha_) * self.y_scale_ + self.y_mean_
        dmu = (dk.T @ self.alpha_) * (self.y_scale_ / self.x_scale_)  # (d,)
        var = var_int * self.y_scale_**2
        dvar = dvar_int * (self.y_scale_**2 / self.x_scale_)  # (d,)
        return mu, var, dmu, dvar

    # ------------------------------------------------------------------
    # Hyperparameters in original units
    # ------------------------------------------------------------------
    @property
    def n_features_in_(self) -> int:
        """Input dimension ``d``."""
        return self.X_.shape[1]

    @property
    def signal_variance_(self) -> float:
        """``s`` in original output units (prior variance of ``f``)."""
        return float(np.exp(self.log_params_[0])) * self.y_scale_**2

    @property
    def length_scales_(self) -> NDArray[np.float64]:
        """``l_i`` in original input units, shape (d,)."""
        return np.exp(self.log_params_[1:-1]) * self.x_scale_

    @property
    def noise_variance_(self) -> float:
        """Noise variance used (floor applied) in original output units."""
        return self._unpack(self.log_params_)[2] * self.y_scale_**2

    # ------------------------------------------------------------------
    # Serialisation
    # ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """State as plain numpy arrays and JSON-able scalars.

        Keys: ``format``, ``version``, ``hyperparameters`` (constructor
        arguments, JSON-able) and, if fitted, ``X`` (n, d), ``y`` (n,),
        ``log_params`` (d + 2,).  The normalisation and the Cholesky factor
        are recomputed by :meth:`from_dict`.
        """
        state: dict[str, Any] = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "hyperparameters": _jsonable(self.get_params()),
        }
        if self.is_fitted:
            state.update(X=self.X_.copy(), y=self.y_.copy(), log_params=self.log_params_.copy())
        return state

    @classmethod
    def from_dict(cls, state: dict[str, Any]) -> GaussianProcess:
        """Rebuild a model written by :meth:`to_dict`."""
        if state.get("format") != FORMAT_NAME:
            raise ValueError(f"not a {FORMAT_NAME} state: format={state.get('format')!r}")
        if int(state.get("version", -1)) > FORMAT_VERSION:
            raise ValueError(f"unsupported {FORMAT_NAME} version {state['version']}")
        params = dict(state["hyperparameters"])
        for key in ("signal_variance_bounds", "length_scale_bounds", "signal_variance_prior",
                    "length_scale_prior", "noise_prior"):
            if params.get(key) is not None:
                params[key] = tuple(params[key])
        gp = cls(**params)
        if "X" in state:
            X, y = gp._validate_data(state["X"], state["y"])
            gp._set_training_data(X, y)
            gp._factorize(np.asarray(state["log_params"], dtype=float))
        return gp

    def save(self, path: str | Path) -> None:
        """Write to an HDF5 file (overwritten).

        Layout: root attributes ``format="beerpong-gp"``, ``version`` and
        ``hyperparameters`` (JSON string of the constructor arguments);
        datasets ``X``, ``y``, ``log_params`` if fitted.
        """
        import h5py

        state = self.to_dict()
        with h5py.File(path, "w") as f:
            f.attrs["format"] = state["format"]
            f.attrs["version"] = state["version"]
            f.attrs["hyperparameters"] = json.dumps(state["hyperparameters"])
            for key in ("X", "y", "log_params"):
                if key in state:
                    f.create_dataset(key, data=state[key])

    @classmethod
    def load(cls, path: str | Path) -> GaussianProcess:
        """Read a model written by :meth:`save`.

        Bounded: each dataset is checked before it is read (a float dataset of the file's own rank, no external
        storage or virtual layout, at most :data:`MAX_LOAD_POINTS` points of :data:`MAX_LOAD_DIMS` inputs), and the
        hyperparameters' JSON is at most 100 kB; a file that is none of this is a ``ValueError`` saying what.
        """
        import h5py

        with h5py.File(path, "r") as f:
            text = _as_str(f.attrs.get("hyperparameters", "{}"))
            if len(text) > 100_000:
                raise ValueError("its hyperparameters attribute is over 100 kB: not a model file's")
            try:
                hyperparameters = json.loads(text)
            except RecursionError:
                raise ValueError("its hyperparameters attribute nests JSON too deeply") from None
            state: dict[str, Any] = {
                "format": _as_str(f.attrs.get("format", "")),
                "version": int(f.attrs.get("version", -1)),
                "hyperparameters": hyperparameters,
            }
            for key, rank in (("X", 2), ("y", 1), ("log_params", 1)):
                if key in f:
                    state[key] = _bounded_read(f, key, rank)
        return cls.from_dict(state)

    # ------------------------------------------------------------------
    # Internals
    # ------------------------------------------------------------------
    def _validate_data(
        self, X: ArrayLike, y: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        X = np.asarray(X, dtype=float)
        y = np.asarray(y, dtype=float).ravel()
        if X.ndim != 2:
            raise ValueError(f"X must be 2-D (n, d), got shape {X.shape}")
        if X.shape[0] != y.shape[0] or X.shape[0] == 0:
            raise ValueError(f"need n >= 1 matching rows, got X {X.shape} and y {y.shape}")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(y))):
            raise ValueError("X and y must be finite")
        return X, y

    def _physical_log_params_or_none(self, d: int) -> NDArray[np.float64] | None:
        """Current log params in original units, if fitted with dimension d."""
        if not self.is_fitted or self.n_features_in_ != d:
            return None
        return self.log_params_ + self._norm.log_offsets()

    def _set_training_data(self, X: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        self.X_, self.y_ = X.copy(), y.copy()
        self._norm = _Normalisation.from_data(X, y, self.normalize_inputs,
                                              self.standardize_outputs)
        self.x_mean_, self.x_scale_ = self._norm.x_mean, self._norm.x_scale
        self.y_mean_, self.y_scale_ = self._norm.y_mean, self._norm.y_scale
        self._Xn = (X - self.x_mean_) / self.x_scale_  # (n, d)
        self._yn = (y - self.y_mean_) / self.y_scale_  # (n,)

    def _admissible(self, log_params: NDArray[np.float64]) -> NDArray[np.float64]:
        """Clip to the bounds and apply ``fixed_noise``."""
        bounds = self.log_bounds()
        params = np.clip(log_params, bounds[:, 0], bounds[:, 1])
        if self.fixed_noise is not None:
            params[-1] = np.log(self.fixed_noise) - 2.0 * np.log(self.y_scale_)
        return params

    def _factorize(self, log_params: NDArray[np.float64]) -> None:
        """Cache the Cholesky factor and the weights for ``log_params``."""
        signal, lengths, noise = self._unpack(log_params)
        Xs = self._Xn / lengths  # (n, d)
        K = signal * np.exp(-0.5 * cdist(Xs, Xs, "sqeuclidean"))  # (n, n)
        self.L_, self.jitter_ = robust_cholesky(K + noise * np.eye(K.shape[0]))
        self.alpha_ = cho_solve((self.L_, True), self._yn)  # (n,)
        self.log_params_ = np.array(log_params, dtype=float)
        self._signal, self._lengths, self._Xs = signal, lengths, Xs

    def _unpack(self, log_params: NDArray[np.float64]) -> tuple[float, NDArray[np.float64], float]:
        signal = float(np.exp(log_params[0]))
        lengths = np.exp(log_params[1:-1])  # (d,)
        noise = max(float(np.exp(log_params[-1])), self.noise_floor)
        return signal, lengths, noise

    def _check_fitted(self) -> None:
        if not self.is_fitted:
            raise RuntimeError("GaussianProcess is not fitted; call fit() or set_data() first")

    def _check_features(self, d: int) -> None:
        if d != self.n_features_in_:
            raise ValueError(f"expected {self.n_features_in_} features, got {d}")


def _jsonable(params: dict[str, Any]) -> dict[str, Any]:
    """Constructor arguments with tuples as lists and numpy scalars as Python."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, tuple):
            value = [float(v) for v in value]
        elif isinstance(value, np.generic):
            value = value.item()
        elif key == "random_state" and not (value is None or isinstance(value, int)):
            value = None
        out[key] = value
    return out


#: The largest model :meth:`GaussianProcess.load` reads: points, and inputs per point.
MAX_LOAD_POINTS = 200_000
MAX_LOAD_DIMS = 1_000


def _bounded_read(f: Any, key: str, rank: int) -> NDArray[np.float64]:
    """Dataset ``key`` of an open model file, read only once its kind and size are what a model's is."""
    import h5py

    ds = f.get(key)
    if not isinstance(ds, h5py.Dataset):
        raise ValueError(f"{key} is not a dataset")
    if ds.is_virtual or ds.external:
        raise ValueError(f"{key} keeps its data outside the file (external or virtual storage)")
    if ds.dtype.kind not in "fiu" or len(ds.shape) != rank:
        raise ValueError(f"{key} is a {len(ds.shape)}-D {ds.dtype} dataset, not a {rank}-D float one")
    n = ds.shape[0] if ds.shape else 0
    d = ds.shape[1] if rank == 2 else 1
    if n > MAX_LOAD_POINTS + MAX_LOAD_DIMS + 2 or d > MAX_LOAD_DIMS:
        raise ValueError(f"{key} claims {ds.shape}: more than a model file holds "
                         f"({MAX_LOAD_POINTS} points of {MAX_LOAD_DIMS} inputs at most)")
    return np.asarray(ds[()], dtype=float)


def _as_str(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)
