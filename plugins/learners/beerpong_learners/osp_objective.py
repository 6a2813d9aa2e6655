"""The One Step PILCO objective and its planner (the paper's 2.4 and 3.1.3).

Reward of a throw whose second bounce lands at ``d2`` for a cup at ``t``::

    r(d2) = exp(-(d2 - t)^2 / (2 b))

For a Gaussian prediction ``d2 ~ N(mu, var)`` (the GP forward model), with
``m = mu - t``, the moments follow from the Gaussian integral
``E[exp(-(d2 - t)^2 / (2 c))] = (1 + var/c)^(-1/2) exp(-m^2 / (2 (var + c)))``:

    F     = E[r]   = (1 + var/b)^(-1/2)   exp(-m^2 / (2 (var + b)))      (c = b)
    E[r^2]         = (1 + 2 var/b)^(-1/2) exp(-m^2 / (2 var + b))        (c = b/2)
    V[r]           = E[r^2] - F^2
    J(theta)       = F + kappa^2 V[r]       at mu(theta), var(theta)

Gradients (``G`` is the integral above, any ``c``)::

    dG/dmu  = -G m / (var + c)
    dG/dvar =  G (m^2 - (var + c)) / (2 (var + c)^2)

Notes on the printed formulas:

* The paper prints ``dF/dsigma^2 = F / (2 (sigma^2 + b)^2) ((mu - d)^2 - 1)``;
  differentiating its own ``F`` gives ``(mu - t)^2 - (sigma^2 + b)`` in the
  bracket (they agree only if ``sigma^2 + b = 1``).  We use the derivative.
* ``E[r^2]`` has ``exp(-m^2 / (2 var + b)) = exp(-m^2 / (2 (var + b/2)))``
  (``r^2`` is the reward with ``b/2``); a form ``exp(-m^2 / (var + b/2))``
  would be off by a factor 2 in the exponent.  Tests check both moments
  against quadrature.

Planning (:func:`plan`) maximises ``J`` with SLSQP within box bounds from
several starts (optionally via ``log J``, see :func:`plan`).  Safety filter
("discarded NLP solutions when too distant", 3.1.3): a solution is
*discarded* if its plain Euclidean distance, in the original parameter units
of ``theta``, to the nearest data point exceeds ``max_distance``.
Parameter space rather than the GP's normalised space was chosen because the
safety radius is about the robot, must not move when the GP's normalisation
statistics change with new data, and matches the paper's isotropic initial
perturbation ``N(0, 0.035 I)`` in parameter space.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import Bounds, minimize
from scipy.spatial.distance import cdist

__all__ = [
    "Predictor",
    "ForwardModel",
    "Candidate",
    "PlanResult",
    "expected_reward",
    "expected_reward_and_grad",
    "reward_second_moment_and_grad",
    "reward_variance_and_grad",
    "objective_mu_var_and_grad",
    "log_objective_mu_var_and_grad",
    "objective_and_grad",
    "plan",
    "best_candidate",
]

FloatOrArray = float | NDArray[np.float64]


class Predictor(Protocol):
    """What the objective and the planner need from a model at one point (e.g. ``GaussianProcess``).

    The learner's forward model (:class:`.osp_forward_model.ForwardModel`) gives one per SQP start.
    """

    X_: NDArray[np.float64]

    def predict_with_grad(
        self, x: ArrayLike
    ) -> tuple[float, float, NDArray[np.float64], NDArray[np.float64]]:
        """Mean, variance and their gradients at one point ``x`` (d,)."""
        ...


#: The name :class:`Predictor` had before the learner's forward model became a component of its own.
ForwardModel = Predictor


# ----------------------------------------------------------------------
# Moments of the reward for a Gaussian d2, as functions of (mu, var)
# ----------------------------------------------------------------------
def _log_gaussian_rbf_moment(
    mu: ArrayLike, var: ArrayLike, target: float, c: float
) -> tuple[FloatOrArray, FloatOrArray, FloatOrArray]:
    """``log E[exp(-(d2 - t)^2 / (2 c))]`` for ``d2 ~ N(mu, var)`` and its gradient."""
    m = np.asarray(mu, dtype=float) - target
    total = np.asarray(var, dtype=float) + c
    log_value = 0.5 * np.log(c / total) - 0.5 * m**2 / total
    return log_value, -m / total, (m**2 - total) / (2.0 * total**2)


def _gaussian_rbf_moment(
    mu: ArrayLike, var: ArrayLike, target: float, c: float
) -> tuple[FloatOrArray, FloatOrArray, FloatOrArray]:
    """``E[exp(-(d2 - t)^2 / (2 c))]`` for ``d2 ~ N(mu, var)`` and its gradient."""
    log_value, dlog_mu, dlog_var = _log_gaussian_rbf_moment(mu, var, target, c)
    value = np.exp(log_value)
    return value, value * dlog_mu, value * dlog_var


def expected_reward(mu: ArrayLike, var: ArrayLike, target: float, b: float) -> FloatOrArray:
    """``F(mu, var) = E[r]`` (broadcasts over arrays)."""
    return _gaussian_rbf_moment(mu, var, target, b)[0]


def expected_reward_and_grad(
    mu: ArrayLike, var: ArrayLike, target: float, b: float
) -> tuple[FloatOrArray, FloatOrArray, FloatOrArray]:
    """``F``, ``dF/dmu``, ``dF/dvar``."""
    return _gaussian_rbf_moment(mu, var, target, b)


def reward_second_moment_and_grad(
    mu: ArrayLike, var: ArrayLike, target: float, b: float
) -> tuple[FloatOrArray, FloatOrArray, FloatOrArray]:
    """``E[r^2] = (1 + 2 var/b)^(-1/2) exp(-(mu - t)^2 / (2 var + b))`` and gradient."""
    return _gaussian_rbf_moment(mu, var, target, 0.5 * b)


def reward_variance_and_grad(
    mu: ArrayLike, var: ArrayLike, target: float, b: float
) -> tuple[FloatOrArray, FloatOrArray, FloatOrArray]:
    """``V[r] = E[r^2] - F^2``, ``dV/dmu``, ``dV/dvar``."""
    first, first_mu, first_var = _gaussian_rbf_moment(mu, var, target, b)
    second, second_mu, second_var = _gaussian_rbf_moment(mu, var, target, 0.5 * b)
    value = second - first**2
    return value, second_mu - 2.0 * first * first_mu, second_var - 2.0 * first * first_var


def objective_mu_var_and_grad(
    mu: ArrayLike, var: ArrayLike, target: float, b: float, kappa: float
) -> tuple[FloatOrArray, FloatOrArray, FloatOrArray]:
    """``J = F + kappa^2 V[r]``, ``dJ/dmu``, ``dJ/dvar``."""
    f, f_mu, f_var = expected_reward_and_grad(mu, var, target, b)
    v, v_mu, v_var = reward_variance_and_grad(mu, var, target, b)
    k2 = kappa**2
    return f + k2 * v, f_mu + k2 * v_mu, f_var + k2 * v_var


def log_objective_mu_var_and_grad(
    mu: ArrayLike, var: ArrayLike, target: float, b: float, kappa: float
) -> tuple[FloatOrArray, FloatOrArray, FloatOrArray]:
    """``log J``, ``dlogJ/dmu``, ``dlogJ/dvar``, without underflow.

    Uses ``J / F = 1 + kappa^2 (E[r^2] / F - F)`` with ``E[r^2] / F`` from
    the log moments, so far from the target (where ``F`` underflows and the
    gradient of ``J`` vanishes) ``log J`` keeps a useful slope.
    """
    log_f, lf_mu, lf_var = _log_gaussian_rbf_moment(mu, var, target, b)
    log_s, ls_mu, ls_var = _log_gaussian_rbf_moment(mu, var, target, 0.5 * b)
    f = np.exp(log_f)
    ratio = np.exp(log_s - log_f)  # E[r^2] / F <= 1
    k2 = kappa**2
    j_over_f = 1.0 + k2 * (ratio - f)
    # dJ/F = dlogF + kappa^2 (ratio dlogE[r^2] - 2 F dlogF)
    dj_mu = lf_mu + k2 * (ratio * ls_mu - 2.0 * f * lf_mu)
    dj_var = lf_var + k2 * (ratio * ls_var - 2.0 * f * lf_var)
    return log_f + np.log(j_over_f), dj_mu / j_over_f, dj_var / j_over_f


def objective_and_grad(
    gp: Predictor, theta: ArrayLike, target: float, b: float, kappa: float,
    log_scale: bool = False,
) -> tuple[float, NDArray[np.float64]]:
    """``J(theta)`` and ``dJ/dtheta`` (d,) through the model's mean and variance.

    ``dJ/dtheta = dJ/dmu * dmu/dtheta + dJ/dvar * dvar/dtheta``, with the
    latent (noise-free) predictive variance.  With ``log_scale`` returns
    ``log J`` and its gradient instead.
    """
    mu, var, dmu, dvar = gp.predict_with_grad(theta)
    terms = log_objective_mu_var_and_grad if log_scale else objective_mu_var_and_grad
    value, d_mu, d_var = terms(mu, var, target, b, kappa)
    return float(value), float(d_mu) * dmu + float(d_var) * dvar


# ----------------------------------------------------------------------
# Planning
# ----------------------------------------------------------------------
@dataclass(frozen=True)
class Candidate:
    """One SLSQP solution.

    Attributes
    ----------
    theta : ndarray, shape (d,)
        Solution, clipped to the bounds.
    value, mu, var : float
        ``J``, predictive mean and latent variance at ``theta``.
    distance : float
        Euclidean distance (parameter units) to the nearest data point;
        ``inf`` without data.
    discarded : bool
        ``distance > max_distance``.
    success : bool
        SLSQP reported convergence.
    message : str
        SLSQP's message.
    score : float
        The objective SLSQP maximised (``log J`` with ``log_scale``, times
        or plus the ``log_factor``); candidates are ranked by it.
    feasible : bool
        Meets the ``max_var`` constraint (to 1 %); a plan prefers feasible
        candidates, and without any takes the least uncertain.
    """

    theta: NDArray[np.float64]
    value: float
    mu: float
    var: float
    distance: float
    discarded: bool
    success: bool
    message: str
    score: float = np.nan
    feasible: bool = True


@dataclass(frozen=True)
class PlanResult:
    """Result of :func:`plan`.

    Attributes
    ----------
    theta : ndarray, shape (d,), or None
        Best (largest ``J``) solution that was not discarded; ``None`` if
        every solution was discarded.
    value, mu, var : float
        ``J``, mean and latent variance at ``theta`` (NaN if ``theta`` is None).
    candidates : tuple of Candidate
        All solutions, in the order of the starts.
    """

    theta: NDArray[np.float64] | None
    value: float
    mu: float
    var: float
    candidates: tuple[Candidate, ...]

    @property
    def discarded(self) -> list[Candidate]:
        """Solutions rejected by the distance filter."""
        return [c for c in self.candidates if c.discarded]

    @property
    def all_discarded(self) -> bool:
        """Whether no admissible solution was found."""
        return self.theta is None


def plan(
    gp: Predictor,
    target: float,
    b: float,
    kappa: float,
    starts: ArrayLike,
    bounds: tuple[ArrayLike, ArrayLike],
    max_distance: float | None = None,
    data: ArrayLike | None = None,
    max_iter: int = 100,
    ftol: float = 1e-9,
    log_scale: bool = False,
    log_factor: Callable[[NDArray[np.float64]], tuple[float, NDArray[np.float64]]] | None = None,
    max_var: float | None = None,
) -> PlanResult:
    """Maximise ``J(theta) = F + kappa^2 V[r]`` from several starts.

    Parameters
    ----------
    gp : Predictor
        Fitted model, e.g. :class:`beerpong_learners.gp.GaussianProcess`.
    target, b, kappa : float
        Cup position ``t``, reward width ``b`` (a variance) and the weight of
        the exploration bonus ``kappa^2 V[r]``.
    starts : array_like, shape (n_starts, d)
        Start points; clipped into the bounds.
    bounds : (low, high)
        Box bounds, each a scalar or shape (d,).
    max_distance : float, optional
        Discard solutions farther than this from every data point (Euclidean
        distance in parameter units).  ``None`` keeps all.
    data : array_like, shape (n, d), optional
        Points for the distance filter; default ``gp.X_``.
    max_iter, ftol : int, float
        SLSQP options.
    log_scale : bool
        Minimise ``-log J`` instead of ``-J`` (same maximiser).  ``J``
        saturates: where ``|mu - t| >> sqrt(var + b)`` its value and gradient
        underflow and SLSQP stops at the start after one iteration; ``log J``
        keeps a slope there.  Values reported are ``J`` either way.
    log_factor : callable, optional
        ``theta -> (log g, dlog g / dtheta)`` of a positive factor ``g``
        multiplying the objective (``J g``; with ``log_scale``,
        ``log J + log g``): a soft constraint, such as the probability that the
        first bounce lands in front of the cup.  Candidates are ranked by the
        objective actually optimised.
    max_var : float, optional
        Keep the model's latent variance at the solution at most this
        (m^2): an SLSQP inequality constraint ``max_var - var(theta) >= 0``
        with its analytic gradient.  The step then goes as far as the model
        is confident, which adapts to its length-scales; the paper's distance
        rule (``max_distance``) is the blunt version of this.  ``None``: no
        such constraint.

    Returns
    -------
    PlanResult
    """
    starts = np.atleast_2d(np.asarray(starts, dtype=float))  # (n_starts, d)
    d = starts.shape[1]
    gp = _LastPointCache(gp)  # SLSQP asks the objective and the constraint at the same point
    low = np.broadcast_to(np.asarray(bounds[0], dtype=float), (d,))
    high = np.broadcast_to(np.asarray(bounds[1], dtype=float), (d,))
    points = np.asarray(gp.X_ if data is None else data, dtype=float).reshape(-1, d)

    def score(theta: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        value, grad = objective_and_grad(gp, theta, target, b, kappa, log_scale)
        if log_factor is not None:
            lg, dlg = log_factor(theta)
            if log_scale:
                value, grad = value + lg, grad + dlg
            else:
                g = float(np.exp(lg))
                value, grad = value * g, grad * g + value * g * dlg
        return float(value), grad

    def negative_objective(theta: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        value, grad = score(theta)
        return -value, -grad

    constraints = []
    if max_var is not None:
        def var_margin(theta: NDArray[np.float64]) -> float:
            return float(max_var - gp.predict_with_grad(theta)[1])

        def var_margin_grad(theta: NDArray[np.float64]) -> NDArray[np.float64]:
            return -np.asarray(gp.predict_with_grad(theta)[3])

        constraints.append({"type": "ineq", "fun": var_margin, "jac": var_margin_grad})

    candidates = []
    for start in np.clip(starts, low, high):
        result = minimize(negative_objective, start, jac=True, method="SLSQP",
                          bounds=Bounds(low, high), constraints=constraints,
                          options={"maxiter": max_iter, "ftol": ftol})
        theta = np.clip(result.x, low, high)
        candidates.append(_candidate(gp, theta, target, b, kappa, points, max_distance,
                                     bool(result.success), str(result.message), score(theta)[0], max_var))
    return _best(candidates)


class _LastPointCache:
    """A forward model whose ``predict_with_grad`` remembers its last point and answer.

    SLSQP evaluates the objective, the variance constraint and its gradient
    at the same point; each needs the forward model's prediction there.  The
    answer is the model's own (bit-identical), so plans do not change.
    """

    def __init__(self, model: Predictor) -> None:
        self._model = model
        self.X_ = model.X_
        self._key: bytes | None = None
        self._value: tuple[float, float, np.ndarray, np.ndarray] | None = None

    def predict_with_grad(self, x):
        key = np.asarray(x, dtype=float).tobytes()
        if key != self._key:
            self._key, self._value = key, self._model.predict_with_grad(x)
        return self._value


def _candidate(
    gp: Predictor, theta: NDArray[np.float64], target: float, b: float, kappa: float,
    points: NDArray[np.float64], max_distance: float | None, success: bool, message: str,
    score: float = np.nan, max_var: float | None = None,
) -> Candidate:
    mu, var, _, _ = gp.predict_with_grad(theta)
    value = float(objective_mu_var_and_grad(mu, var, target, b, kappa)[0])
    distance = float(cdist(theta[None, :], points).min()) if len(points) else np.inf
    discarded = max_distance is not None and distance > max_distance
    feasible = max_var is None or float(var) <= 1.01 * max_var
    return Candidate(theta, value, float(mu), float(var), distance, discarded, success, message,
                     value if np.isnan(score) else score, feasible)


def best_candidate(candidates: list[Candidate]) -> PlanResult:
    """The plan among ``candidates`` (e.g. of several :func:`plan` calls): feasible first, then by score."""
    return _best(list(candidates))


def _best(candidates: list[Candidate]) -> PlanResult:
    kept = [c for c in candidates if not c.discarded and np.isfinite(c.value)]
    if not kept:
        return PlanResult(None, np.nan, np.nan, np.nan, tuple(candidates))
    feasible = [c for c in kept if c.feasible]
    best = max(feasible, key=lambda c: c.score) if feasible else min(kept, key=lambda c: c.var)
    return PlanResult(best.theta, best.value, best.mu, best.var, tuple(candidates))
