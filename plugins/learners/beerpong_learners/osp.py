"""One Step PILCO (the paper's sections 2.4 and 3.1.3).

A GP forward model ``theta -> d2`` (y of the second bounce), then the next
parameters by SQP (scipy SLSQP) on the analytic expected saturating reward
plus the exploration bonus, ``J = F(mu, var) + kappa^2 V[r]``
(:mod:`beerpong_learners.osp_objective`), within the simulator's safe
bounds, from ``n_starts`` starts around the best observed parameters.

The model is independent of the target: every rollout, at any cup, from any
learner (warm start), is a data point for every other cup.  The target is the
cup's distance (``cup_position[1]``) given before each rollout; under the
shifting scenario the new target is used from the first rollout after the move.

**What d2 is for rollouts without a second bounce** (the model's data,
:func:`model_target`):

* two or more bounces, the first on the table: the second bounce's y,
  wherever it was (table, cup, floor): a real, continuous function of the
  parameters;
* first contact with the cup (a throw straight in, against the game's
  rule; the paper's reward rates it ~1): ``d2 = 0``, like a failure, so the
  model learns to avoid it instead of converging on it;
* first contact with the floor (the ball flew past the table): where it came
  down, which continues the d2 of long throws;
* released, one table bounce, and the episode ended before the second (a
  high lob): ``d2 = 0``, a failure.  (Where that flight would come down is
  known exactly, but learning from it steers OSP to lobs whose second bounce
  falls after the paper's 2 s: measured, it did);
* ``target="rim"``: instead of the second bounce, the y where the flight
  after the first bounce comes down through the cup's rim plane (exact, from
  the same projectile flight).  The cup itself makes d2 jump (a throw a bit
  short hits the front wall, one a bit long clears it), the rim crossing does
  not, and a ball crossing the rim plane at the cup's centre is in the cup.
  A flight that never rises to the rim plane keeps its d2;
* no bounce at all, never released, invalid parameters, solver failure, or a planned solution
  discarded as unsafe: ``d2 = 0`` (the paper's choice for discarded
  solutions), the robot's own position, far from every cup (>= 2 m), so the
  expected reward there is ~0 and OSP does not go back.

**Noise schedule** (section 3.1.3): the GP noise std grows with the data,
``noise_min + (noise_max - noise_min) min(1, n / noise_ramp)``: with one or
two points a large noise would wash them out; with many it keeps the model
from over-fitting the discontinuities (rim hits).
**The first bounce** (our addition): d2 alone cannot tell a throw that
bounces on the table and then drops into the cup from one that flies
straight at the cup (the paper's reward rates both ~1, the game only the
first).  A second GP models the y of the first contact, and the objective is
multiplied by the probability that the first contact lands at least
``first_bounce_margin`` (0.3 m) in front of the cup,
``Phi((t - margin - mu1) / sd1)``, with its analytic gradient
(``first_bounce_margin = 0`` turns it off: the paper's OSP).  With
``first_bounce_min > 0`` the factor is ``P(first_bounce_min < y1 < t - margin)``
(off by default: it did not help, see ``docs/learners.md``).
**Initial design** (``n_initial`` = 8; 1 is the paper's single start):
the first ``n_initial`` rollouts of a cold start are the initial guess and
perturbations of it, ``N(0, initial_std^2 I)``, before planning begins.
**Hyperparameter refits** (the paper's future work): the signal variance and
length-scales are re-fitted by maximum marginal likelihood (log-normal prior
on the length-scales) every ``refit_every`` rollouts, warm-started from the
previous values; between refits only the data change.
**Starts and safety**: ``theta_best`` is the data point whose d2 is closest to
the current target; starts are ``theta_best`` and ``theta_best + N(0,
start_var I)`` (the paper's N(0, 0.035 I), read as a covariance).  SQP works
in the simulator's safe bounds intersected with a box of half-width
``trust_region`` (rad) around ``theta_best`` (our addition: without it the
exploration bonus drives the solver to the far corners of the bounds, where
the model knows nothing, and every solution is then discarded).  A solution
farther than ``max_distance`` from every data point is discarded and, as in
the paper, recorded in the model with ``d2 = 0`` (not executed); if every
start is discarded, planning is repeated (up to ``max_replans``), then the
learner falls back to ``theta_best`` plus a small perturbation.  A planned
point within ``min_step`` of a known one is nudged by ``N(0, min_step^2 I)``:
the simulator is deterministic, so a repeat would teach the model nothing.
"""

from __future__ import annotations

import math
from typing import ClassVar, Sequence

import numpy as np

from beerpong_core.rollout import Rollout

from .base import BaseLearner
from .gp import GaussianProcess
from scipy.special import log_ndtr

from .osp_objective import plan

__all__ = ["OneStepPilco", "model_target"]


GRAVITY = 9.81  # m/s^2


def _flight_after_first_bounce(r: Rollout) -> tuple[float, float, float, float] | None:
    """``(y1, z1, vy, vz)`` of the free flight leaving the first bounce, or None.

    Between the first bounce and the next contact (or the end of the
    episode) the ball is a projectile (no drag), so the first bounce and the
    next known point of the flight fix it exactly.
    """
    if r.n_bounces < 1:
        return None
    b1 = r.bounces[0]
    if r.n_bounces >= 2:
        t2, p2 = r.bounces[1].time, r.bounces[1].position
    else:
        t2, p2 = r.end_time, r.final_position
    dt = t2 - b1.time
    if not (dt > 1e-3 and np.all(np.isfinite(p2))):
        return None
    vy = (p2[1] - b1.position[1]) / dt
    vz = (p2[2] - b1.position[2] + 0.5 * GRAVITY * dt**2) / dt
    return float(b1.position[1]), float(b1.position[2]), float(vy), float(vz)


def descent_crossing(r: Rollout, height: float) -> float:
    """y where the flight after the first bounce comes down through the plane z = ``height`` (NaN if never)."""
    flight = _flight_after_first_bounce(r)
    if flight is None:
        return math.nan
    y1, z1, vy, vz = flight
    disc = vz**2 - 2.0 * GRAVITY * (height - z1)
    if disc < 0:
        return math.nan
    return y1 + vy * (vz + math.sqrt(disc)) / GRAVITY


def rim_crossing(r: Rollout, rim_height: float) -> float:
    """y where the ball, flying on from its first bounce, comes down through the cup's rim plane.

    The plane is ``rim_height`` above the cup's base.  NaN if the flight never reaches it.
    """
    return descent_crossing(r, float(r.cup_position[2]) + rim_height)


def model_target(r: Rollout, target: str = "d2", rim_height: float = 0.12) -> float:
    """What the forward model learns from a rollout (see the module docstring)."""
    if r.status in ("invalid_parameters", "solver_failed", "no_release") or not r.released or r.n_bounces < 1:
        return 0.0
    first = r.bounces[0].body
    if first.startswith("cup"):
        return 0.0  # straight into (or onto) the cup: against the game's rule, steer away like a failure
    if first == "floor":
        return float(r.bounces[0].position[1])  # flew past the table: where it came down
    if r.n_bounces < 2:
        return 0.0  # no second bounce within the episode (a lob too high, or the ball left the scene)
    y = rim_crossing(r, rim_height) if target == "rim" else float(r.d2)
    return y if math.isfinite(y) else float(r.d2)


def first_contact(r: Rollout) -> float:
    """y of the ball's first contact after release (0 without one): the second model's target."""
    if r.status in ("invalid_parameters", "solver_failed", "no_release") or r.n_bounces < 1:
        return 0.0
    return float(r.bounces[0].position[1])


def _log_phi(z: float) -> float:
    """Log of the standard normal density."""
    return -0.5 * z * z - 0.5 * math.log(2.0 * math.pi)


class OneStepPilco(BaseLearner):
    name = "osp"
    hyperparameters: ClassVar = {
        "b": float, "kappa": float, "n_starts": int, "start_var": float, "max_distance": float,
        "noise_min": float, "noise_max": float, "noise_ramp": int, "refit_every": int, "n_restarts": int,
        "max_replans": int, "log_scale": bool, "length_scale_prior": float, "trust_region": float,
        "min_step": float, "target": str, "rim_height": float, "first_bounce_margin": float,
        "n_initial": int, "initial_std": float, "first_bounce_min": float,
    }

    def __init__(self, b: float = 0.01, kappa: float = 1.0, n_starts: int = 6, start_var: float = 0.035,
                 max_distance: float = 1.0, noise_min: float = 0.005, noise_max: float = 0.03,
                 noise_ramp: int = 50, refit_every: int = 5, n_restarts: int = 2, max_replans: int = 3,
                 log_scale: bool = True, length_scale_prior: float = 0.5, trust_region: float = 0.25,
                 min_step: float = 0.01, target: str = "d2", rim_height: float = 0.12,
                 first_bounce_margin: float = 0.3, n_initial: int = 8, initial_std: float = 0.3,
                 first_bounce_min: float = 0.0) -> None:
        self.b = b
        self.kappa = kappa
        self.n_starts = n_starts
        self.start_var = start_var
        self.max_distance = max_distance
        self.noise_min = noise_min
        self.noise_max = noise_max
        self.noise_ramp = noise_ramp
        self.refit_every = refit_every
        self.n_restarts = n_restarts
        self.max_replans = max_replans
        self.log_scale = log_scale
        self.length_scale_prior = length_scale_prior
        self.trust_region = trust_region
        self.min_step = min_step
        self.target = target
        self.first_bounce_margin = first_bounce_margin
        self.n_initial = n_initial
        self.first_bounce_min = first_bounce_min
        self.initial_std = initial_std
        self.rim_height = rim_height
        if target not in ("d2", "rim"):
            from beerpong_core.errors import ConfigError

            raise ConfigError(f"osp: target must be 'd2' or 'rim', got {target!r}", "use --set target=d2 or target=rim")
        self._check_positive(trust_region=trust_region, b=b, n_starts=n_starts, start_var=start_var, max_distance=max_distance,
                             noise_min=noise_min, noise_max=noise_max, noise_ramp=noise_ramp,
                             refit_every=refit_every, length_scale_prior=length_scale_prior)

    batch_size = 1

    # ------------------------------------------------------------------ state
    def _setup(self) -> None:
        self.X_ = np.empty((0, self.n_params_))  # (n, n_params) model inputs
        self.y_ = np.empty(0)  # (n,) model targets (d2, m)
        self.y1_ = np.empty(0)  # (n,) first-contact y (m), the second model's targets
        self.gp1_: GaussianProcess | None = None
        self.discarded_: list[np.ndarray] = []
        self.gp_: GaussianProcess | None = None
        self._since_refit = 0
        self.last_plan_ = None
        self._loaded_gp: GaussianProcess | None = None

    def _add(self, thetas: np.ndarray, targets: np.ndarray, first: np.ndarray | float | None = None) -> None:
        targets = np.atleast_1d(np.asarray(targets, dtype=float))
        self.X_ = np.vstack([self.X_, np.atleast_2d(thetas)])
        self.y_ = np.concatenate([self.y_, targets])
        self.y1_ = np.concatenate([self.y1_, targets if first is None else np.atleast_1d(first)])
        self._since_refit += len(targets)

    def warm_start(self, rollouts: Sequence[Rollout]) -> None:
        super().warm_start(rollouts)
        good = [r for r in rollouts if r.parameters.shape == (self.n_params_,) and np.all(np.isfinite(r.parameters))]
        if good:
            self._add(np.array([r.parameters for r in good]), np.array([self._target(r) for r in good]),
                      np.array([first_contact(r) for r in good]))
            self._since_refit = self.refit_every  # refit on the first proposal

    def load_model(self, path: str) -> None:
        """Start from a GP fitted offline (``bp gp fit --out``): its data and hyperparameters."""
        from beerpong_core.errors import ConfigError

        try:
            gp = GaussianProcess.load(path)
        except (OSError, KeyError, ValueError) as exc:
            raise ConfigError(f"{path!r} is not a beerpong GP model file: {exc}",
                              "create one with `bp gp fit STORE.h5 --out MODEL.h5`") from None
        if gp.X_ is None or gp.X_.shape[1] != self.n_params_:
            raise ConfigError(f"the GP in {path!r} has {None if gp.X_ is None else gp.X_.shape[1]} inputs, "
                              f"this simulator {self.n_params_}", "fit the model on data of this simulator")
        self._add(gp.X_, gp.y_)  # the first-contact model starts from the same targets
        self._loaded_gp = gp

    def _target(self, r: Rollout) -> float:
        return model_target(r, self.target, self.rim_height)

    def noise_std(self) -> float:
        frac = min(1.0, len(self.y_) / float(self.noise_ramp))
        return self.noise_min + (self.noise_max - self.noise_min) * frac

    def _new_gp(self, noise_var: float) -> GaussianProcess:
        """A GP with this learner's settings (log-normal length-scale prior, fixed noise, seeded)."""
        return GaussianProcess(n_restarts=self.n_restarts, fixed_noise=noise_var,
                               length_scale_prior=(math.log(self.length_scale_prior), 1.0),
                               random_state=int(self.rng_.integers(2**31)))

    def _fit_first_contact(self, refit: bool) -> None:
        """The second GP, theta -> y of the first contact, on the same schedule as the first."""
        if self.first_bounce_margin <= 0:
            return
        noise_var = self.noise_std() ** 2
        if self.gp1_ is None:
            self.gp1_ = self._new_gp(noise_var)
            refit = True
        self.gp1_.fixed_noise = noise_var
        if refit and len(self.y1_) >= 3:
            self.gp1_.fit(self.X_, self.y1_, optimize=True, n_restarts=0 if self.gp1_.is_fitted else None)
        elif self.gp1_.is_fitted:
            self.gp1_.set_data(self.X_, self.y1_)
        else:
            self.gp1_.fit(self.X_, self.y1_, optimize=False)

    def _first_bounce_factor(self, target: float):
        """``theta -> (log P(first contact < target - margin), gradient)`` from the second GP, or None."""
        if self.gp1_ is None or self.first_bounce_margin <= 0:
            return None
        gp1, limit = self.gp1_, target - self.first_bounce_margin
        noise = self.noise_std() ** 2

        low = self.first_bounce_min if self.first_bounce_min > 0 else None

        def log_factor(theta: np.ndarray) -> tuple[float, np.ndarray]:
            mu, var, dmu, dvar = gp1.predict_with_grad(theta)
            s2 = float(var) + noise
            sd = math.sqrt(s2)
            dmu, dvar = np.asarray(dmu), np.asarray(dvar)

            def z_and_grad(bound: float) -> tuple[float, np.ndarray]:
                z = (bound - float(mu)) / sd
                return z, -dmu / sd - z / (2.0 * s2) * dvar

            z_hi, dz_hi = z_and_grad(limit)
            if low is None:  # P(y1 < limit)
                log_p = float(log_ndtr(z_hi))
                return log_p, math.exp(_log_phi(z_hi) - log_p) * dz_hi
            # P(low < y1 < limit) = Phi(z_hi) - Phi(z_lo), computed on the side where it does not cancel
            z_lo, dz_lo = z_and_grad(low)
            # (Phi(z_hi) - Phi(z_lo) = Phi(-z_lo) - Phi(-z_hi): take the side away from the tail)
            a, b = (log_ndtr(z_hi), log_ndtr(z_lo)) if z_hi > 0 else (log_ndtr(-z_lo), log_ndtr(-z_hi))
            gap = -math.expm1(float(b) - float(a))  # 1 - Phi(.)/Phi(.), accurate when they are close
            if not gap > 0:  # the interval's probability underflows: no usable slope
                return -745.0, np.zeros_like(dmu)
            log_p = float(a) + math.log(gap)
            grad = math.exp(_log_phi(z_hi) - log_p) * dz_hi - math.exp(_log_phi(z_lo) - log_p) * dz_lo
            return log_p, grad

        return log_factor

    def _fit(self) -> GaussianProcess:
        self._fit_first_contact(refit=self.gp_ is None or self._since_refit >= self.refit_every)
        noise_var = self.noise_std() ** 2
        if self.gp_ is None:
            self.gp_ = self._loaded_gp or self._new_gp(noise_var)
            self.gp_.fixed_noise = noise_var
            self.gp_.fit(self.X_, self.y_, optimize=len(self.y_) >= 3)
            self._since_refit = 0
            return self.gp_
        self.gp_.fixed_noise = noise_var
        if self._since_refit >= self.refit_every and len(self.y_) >= 3:
            self.gp_.fit(self.X_, self.y_, optimize=True, n_restarts=0)
            self._since_refit = 0
        else:
            self.gp_.set_data(self.X_, self.y_)
        return self.gp_

    def best_for(self, target: float) -> np.ndarray:
        """The observed parameters whose d2 came closest to ``target`` (``theta_`` if none)."""
        if not len(self.y_):
            return self.theta_
        return self.X_[int(np.argmin(np.abs(self.y_ - target)))]

    # ----------------------------------------------------------------- ask/tell
    def _propose(self, cup_position: np.ndarray) -> np.ndarray:
        target = float(cup_position[1])
        if len(self.y_) == 0:  # nothing known yet: the initial guess
            return self.theta_[None, :]
        if self._loaded_gp is None and not self.prior_ and 1 <= len(self.history_) < self.n_initial:
            # an initial design around the first guess (no warm start): the model sees more than one family
            return self.clip(self.history_[0].parameters
                             + self.initial_std * self.rng_.standard_normal(self.n_params_))[None, :]
        for _ in range(self.max_replans + 1):
            gp = self._fit()
            best = self.best_for(target)
            std = math.sqrt(self.start_var)
            starts = np.vstack([best, best + std * self.rng_.standard_normal((int(self.n_starts) - 1, self.n_params_))])
            # the SQP box: the safe bounds, intersected with a trust region around theta_best
            low = np.maximum(self.low_, best - self.trust_region)
            high = np.minimum(self.high_, best + self.trust_region)
            result = plan(gp, target, self.b, self.kappa, starts, (low, high),
                          max_distance=self.max_distance, data=self.X_, log_scale=self.log_scale,
                          log_factor=self._first_bounce_factor(target))
            self.last_plan_ = result
            if result.theta is not None:
                theta = np.asarray(result.theta)
                # a repeat of a known point teaches a deterministic simulator nothing: nudge it
                if np.min(np.linalg.norm(self.X_ - theta, axis=1)) < self.min_step:
                    theta = self.clip(theta + self.min_step * self.rng_.standard_normal(self.n_params_))
                self.theta_ = theta
                return self.theta_[None, :]
            # the paper: too-distant solutions are not executed but enter the model with d2 = 0
            for cand in result.candidates:
                self.discarded_.append(np.asarray(cand.theta))
                self._add(np.asarray(cand.theta), 0.0, 0.0)
        best = self.best_for(target)
        return self.clip(best + 0.01 * self.rng_.standard_normal(self.n_params_))[None, :]

    def _update(self, rollouts: list[Rollout]) -> None:
        self._add(np.array([r.parameters for r in rollouts]), np.array([self._target(r) for r in rollouts]),
                  np.array([first_contact(r) for r in rollouts]))
