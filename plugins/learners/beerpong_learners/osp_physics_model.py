"""The physics-informed forward model: the nominal model of a throw plus a GP on what it misses.

A second implementation of :class:`~.osp_forward_model.ForwardModel` (the GP
of :class:`~.osp_forward_model.GPForwardModel` is the first), for the learner
``osp-physics`` (:mod:`.osp_physics`).  Its prediction of where the ball,
flying on from its first bounce, comes down through the rim plane (the
target OSP's GP learns, :func:`~.osp_targets.rim_crossing`) is::

    mu(theta)  = nominal(theta) + m_r(theta)
    var(theta) = v_r(theta)

``nominal`` is :class:`~.physics_model.NominalModel` (the robot's kinematics,
its DMP, the release rule, ballistic flight and the bounce), right before the
first rollout; ``m_r, v_r`` are the mean and latent variance of a GP on the
residual ``rim_crossing(rollout) - nominal(theta)`` of the learner's own
rollouts (:class:`Residual`).  Before any rollout the residual is its prior:
mean 0, variance ``residual_sd^2``.

**Why a residual of the rim crossing, not of the release state.**  The
release state is 9 numbers (position, velocity, spin) and the rollout records
only 6 of them (not the spin); a GP per number would not say how their errors
combine where the ball comes down.  What the nominal model misses comes from
several places (the robot tracks its desired motion within ~0.5 mrad, the
release happens on the control grid, the bounce is a model with two fitted
coefficients); the rim crossing is where they all show, it is exactly what the
planner's objective needs (a scalar with a mean, a variance and their
gradients), and it is measured exactly from every rollout whose first contact
was the table.

**The bounce coefficients** ``(e, mu)`` start from the learner's prior (a
ping-pong ball on a table) and are refitted, at every fit, on every observed
first bounce on the table (:func:`~.physics_flight.fit_bounce`): the incoming
velocity is the recorded release velocity plus gravity until the recorded
first bounce, the spin the holder's at the recorded release time (the
nominal kinematics: a rollout does not record the spin), the outgoing
velocity that of the flight the bounce leaves on
(:func:`~.osp_targets.flight_after_first_bounce`).  When they change, every
residual is recomputed.

A rollout is left out of the residual's data where the nominal model
predicts another release than the robot made (more than
``branch_tolerance`` apart): there the outcome jumped (a graze of the release
threshold), and a smooth GP should not fit a jump.  The planner's release
constraint (:mod:`.osp_physics_constraints`) keeps plans away from grazes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from beerpong_core.rollout import Rollout
from beerpong_core.task import Task

from .gp import GaussianProcess
from .osp_forward_model import Points
from .osp_gp_fits import GPFits
from .osp_targets import flight_after_first_bounce, rim_crossing, table_first_left_out
from .physics_flight import BounceCoefficients, fit_bounce
from .physics_model import OUTPUTS, NominalModel, ThrowPrediction

__all__ = ["PhysicsForwardModel", "Residual", "BounceData"]


@dataclass
class BounceData:
    """Observed first bounces on the table: velocity and spin before, velocity after (n, 3) each."""

    v_in: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    w_in: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    v_out: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))

    def add(self, v_in: np.ndarray, w_in: np.ndarray, v_out: np.ndarray) -> None:
        self.v_in = np.vstack([self.v_in, v_in])
        self.w_in = np.vstack([self.w_in, w_in])
        self.v_out = np.vstack([self.v_out, v_out])

    def __len__(self) -> int:
        return len(self.v_in)


@dataclass(eq=False)
class Residual:
    """A GP on the nominal model's residual, in metres, on the parameters in radians (no normalisation: with one
    point there is no spread to normalise by).

    Its hyperparameters start at ``sd`` (signal std, m), ``length`` (rad, every parameter) and a fixed noise
    ``noise`` (m); from ``refit_min`` points on they are re-optimised at the learner's refits, by maximum marginal
    likelihood with log-normal priors centred on those values (log-std 1).
    """

    sd: float = 0.01
    length: float = 0.5
    noise: float = 0.003
    refit_min: int = 8
    gp_: GaussianProcess | None = None

    def _new(self, d: int, seed: int) -> GaussianProcess:
        return GaussianProcess(n_restarts=0, normalize_inputs=False, standardize_outputs=False,
                               signal_variance_bounds=(1e-10, 1.0), length_scale_bounds=(1e-3, 1e3),
                               signal_variance_prior=(math.log(self.sd**2), 1.0),
                               length_scale_prior=(math.log(self.length), 1.0), fixed_noise=self.noise**2,
                               noise_floor=1e-12, random_state=seed)

    def prior_log_params(self, d: int) -> np.ndarray:
        return np.concatenate([[math.log(self.sd**2)], np.full(d, math.log(self.length)), [math.log(self.noise**2)]])

    def fit(self, X: np.ndarray, r: np.ndarray, fits: GPFits) -> bool:
        """Fit on residuals ``r`` (n,) at ``X`` (n, d); returns whether the hyperparameters were optimised."""
        if len(r) == 0:
            self.gp_ = None
            return False
        d = X.shape[1]
        if self.gp_ is None:
            self.gp_ = self._new(d, int(fits.rng.integers(2**31)))
        optimise = len(r) >= self.refit_min and fits.refit
        if optimise:
            self.gp_.fit(X, r, optimize=True, n_restarts=0, cache=fits.cache)
        elif len(r) < self.refit_min or not self.gp_.is_fitted:
            self.gp_.fit(X, r, optimize=False, init_params=self.prior_log_params(d))
        else:
            self.gp_.set_data(X, r)
        return optimise

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and latent variance (m,) at ``X`` (m, d)."""
        if self.gp_ is None:
            return np.zeros(len(X)), np.full(len(X), self.sd**2)
        return cast(tuple[np.ndarray, np.ndarray], self.gp_.predict(X))

    def predict_with_grad(self, x: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        """Mean, latent variance and their gradients (d,) at ``x`` (d,)."""
        if self.gp_ is None:
            return 0.0, self.sd**2, np.zeros(x.shape[0]), np.zeros(x.shape[0])
        return self.gp_.predict_with_grad(x)


class _Evaluation:
    """The nominal model at one point, with its Jacobian: what SLSQP's objective and constraints share."""

    __slots__ = ("prediction", "jacobian")

    def __init__(self, prediction: ThrowPrediction, jacobian: dict[str, np.ndarray]) -> None:
        self.prediction, self.jacobian = prediction, jacobian

    def value(self, name: str) -> float:
        return float(getattr(self.prediction, name)[0])


@dataclass(eq=False)
class PhysicsForwardModel:
    """The physics-informed :class:`~.osp_forward_model.ForwardModel` (see the module docstring).

    ``rim_height`` (m above the cup position): the rim plane of the target;
    ``rim_z_`` is the plane the next plan aims through (set by the learner
    from the cup position it is asked about).
    """

    task: Task
    prior: BounceCoefficients = BounceCoefficients(0.9, 0.2)
    prior_std: tuple[float, float] = (0.05, 0.1)
    bounce_noise: float = 0.01  # m/s: noise of an observed bounce's velocities
    release_delay: float = 0.0
    inertia_factor: float = 2.0 / 3.0
    residual: Residual | None = field(default_factory=Residual)  # None: the nominal model alone
    rim_height: float = 0.12
    branch_tolerance: float = 0.005  # s
    rim_z_: float = math.nan
    coefficients_: BounceCoefficients = field(init=False)  # the prior until the first fit on bounces
    bounces_: BounceData = field(default_factory=BounceData)
    X_: NDArray[np.float64] = field(init=False)  # (n, n_params) the observed rollouts' parameters
    observed_rim_: np.ndarray = field(default_factory=lambda: np.empty(0))  # (n,) NaN: no rim crossing
    observed_rim_z_: np.ndarray = field(default_factory=lambda: np.empty(0))  # (n,) the rim plane of each
    observed_release_: np.ndarray = field(default_factory=lambda: np.empty(0))  # (n,) s, NaN: never released
    in_residual_: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))  # (n,)
    residuals_: np.ndarray = field(default_factory=lambda: np.empty(0))  # (n,) NaN where not in the residual
    refitted_: bool = False
    _nominal: NominalModel = field(init=False, repr=False)
    _cache: dict[bytes, _Evaluation] = field(default_factory=dict, init=False, repr=False)
    _batch: tuple[tuple[bytes, tuple[int, ...], float], ThrowPrediction] | None = field(default=None, init=False,
                                                                                         repr=False)

    def __post_init__(self) -> None:
        self.coefficients_ = self.prior
        self._nominal = NominalModel(self.task, self.coefficients_, self.release_delay, self.inertia_factor)
        self.X_ = np.empty((0, self.task.n_params))

    @property
    def nominal(self) -> NominalModel:
        return self._nominal

    # ------------------------------------------------------------ ForwardModel
    @property
    def fitted(self) -> bool:
        """Always: the nominal model predicts before any data."""
        return True

    def observe(self, rollouts: Sequence[Rollout]) -> None:
        """Record each rollout: its parameters, rim crossing, release time and (if it bounced first on the table
        after a recorded release) its first bounce."""
        n = self.task.n_params
        grav = self._nominal.gravity
        for r in rollouts:
            if r.parameters.shape != (n,) or not np.all(np.isfinite(r.parameters)):
                continue
            self.X_ = np.vstack([self.X_, r.parameters[None, :]])
            table_first = table_first_left_out(r) is None
            rim = rim_crossing(r, self.rim_height) if table_first else math.nan
            self.observed_rim_ = np.append(self.observed_rim_, rim)
            self.observed_rim_z_ = np.append(self.observed_rim_z_, float(r.cup_position[2]) + self.rim_height)
            self.observed_release_ = np.append(self.observed_release_, r.release_time)
            flight = flight_after_first_bounce(r) if table_first else None
            if flight is None or not (np.all(np.isfinite(r.release_velocity)) and math.isfinite(r.release_time)):
                continue
            t1, _, _, vy, vz = flight
            v_in = np.asarray(r.release_velocity) + (t1 - r.release_time) * grav
            if not v_in[2] < 0:
                continue
            state = self._nominal._state_at(r.parameters[None, :], np.array([r.release_time]))
            spin = self._nominal.kinematics.motion(state[0], state[1]).angular_velocity  # (1, 3)
            self.bounces_.add(v_in[None, :], spin, np.array([[v_in[0], vy, vz]]))

    def fit(self, points: Points, fits: GPFits) -> bool:
        """Refit the bounce coefficients on every observed bounce, recompute the residuals, fit their GP."""
        b = self.bounces_
        coefficients = fit_bounce(b.v_in, b.w_in, b.v_out, self._nominal.radius, self.prior, self.prior_std,
                                  self.bounce_noise, self.inertia_factor) if len(b) else self.prior
        if coefficients != self.coefficients_ or len(self.residuals_) != len(self.observed_rim_):
            self.coefficients_ = coefficients
            self._nominal.coefficients = coefficients
            self._cache.clear()
            self._batch = None
            self.residuals_, self.in_residual_ = self._residuals()
        self.refitted_ = False
        if self.residual is not None:
            mask = self.in_residual_
            self.refitted_ = self.residual.fit(self.X_[mask], self.residuals_[mask], fits)
        self._cache.clear()
        return self.refitted_

    def _residuals(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) each: every observed rollout's residual (NaN where it has none) and whether it is a data point."""
        n = len(self.observed_rim_)
        out = np.full(n, np.nan)
        keep = np.zeros(n, dtype=bool)
        finite = np.flatnonzero(np.isfinite(self.observed_rim_))
        for z in np.unique(self.observed_rim_z_[finite]):  # one batch per rim plane (one in this scene)
            rows = finite[self.observed_rim_z_[finite] == z]
            pred = self._nominal.predict(self.X_[rows], float(z))
            out[rows] = self.observed_rim_[rows] - pred.rim_y
            same_branch = np.abs(pred.release_time - self.observed_release_[rows]) <= self.branch_tolerance
            keep[rows] = same_branch & pred.released & np.isfinite(out[rows])
        return out, keep

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and latent variance (m,) of the rim crossing at the rows of ``X`` (m, n_params), for ``rim_z_``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        pred = self.nominal_batch(X)
        if self.residual is None:
            return pred.rim_y.copy(), np.zeros(len(X))
        m, v = self.residual.predict(X)
        return pred.rim_y + m, v

    def for_start(self, row: int) -> PhysicsForwardModel:
        """Every plan uses the one model (the nominal model has no release branches to choose)."""
        return self

    # -------------------------------------------------------------- Predictor
    def predict_with_grad(self, x: ArrayLike) -> tuple[float, float, NDArray[np.float64], NDArray[np.float64]]:
        """Mean and latent variance of the rim crossing at ``x`` (n_params,), with their gradients (the
        :class:`~.osp_objective.Predictor` SLSQP plans on)."""
        theta = np.asarray(x, dtype=float)
        ev = self.evaluate(theta)
        mu, dmu = ev.value("rim_y"), ev.jacobian["rim_y"]
        if self.residual is None:
            return mu, 0.0, dmu.copy(), np.zeros_like(dmu)
        m, v, dm, dv = self.residual.predict_with_grad(theta)
        return mu + float(m), float(v), dmu + dm, np.asarray(dv)

    # --------------------------------------------------------------- nominal
    def evaluate(self, theta: np.ndarray) -> _Evaluation:
        """The nominal model and its Jacobian at ``theta`` (n_params,), for ``rim_z_`` (cached: SLSQP asks the
        objective and every constraint at the same point)."""
        theta = np.asarray(theta, dtype=float)
        key = theta.tobytes()
        ev = self._cache.get(key)
        if ev is None:
            if len(self._cache) > 64:
                self._cache.clear()
            ev = _Evaluation(*self._nominal.predict_with_jacobian(theta, self.rim_z_))
            self._cache[key] = ev
        return ev

    def nominal_batch(self, X: np.ndarray) -> ThrowPrediction:
        """The nominal prediction at the rows of ``X`` (m, n_params), for ``rim_z_`` (the last batch is kept)."""
        key = (X.tobytes(), X.shape, self.rim_z_)
        if self._batch is None or self._batch[0] != key:
            self._batch = (key, self._nominal.predict(X, self.rim_z_))
        return self._batch[1]

    def aim(self, rim_z: float) -> None:
        """Plan through the rim plane at height ``rim_z`` (m) from now on."""
        if rim_z != self.rim_z_:
            self.rim_z_ = float(rim_z)
            self._cache.clear()
            self._batch = None

    def describe(self) -> str:
        """The bounce coefficients and the residual's data, in words."""
        c = self.coefficients_
        n = int(self.in_residual_.sum())
        res = "no residual" if self.residual is None else f"residual GP on {n} rollouts"
        if n:
            r = self.residuals_[self.in_residual_]
            res += f" (|residual| median {1e3 * float(np.median(np.abs(r))):.1f} mm)"
        return f"table bounce e={c.restitution:.3f}, mu={c.friction:.3f} from {c.n_observed} bounces; {res}"


__all__ += ["OUTPUTS"]
