"""One Step PILCO (the paper's sections 2.4 and 3.1.3), with constraint models.

A GP forward model ``theta -> d2`` (where the ball comes down after its
first bounce), then the next parameters by SQP (scipy SLSQP) on the analytic
expected saturating reward plus the exploration bonus,
``J = F(mu, var) + kappa^2 V[r]`` (:mod:`beerpong_learners.osp_objective`),
times the probabilities that the throw meets the game's other conditions
(constraint GPs, below), within the simulator's safe bounds.

The model is independent of the target: every rollout, at any cup, from any
learner (warm start), is a data point for every other cup.  The target is the
cup's distance (``cup_position[1]``) given before each rollout; under the
shifting scenario the new target is used from the first rollout after the move.

**What the forward model learns** (:func:`model_target`, :func:`in_forward_model`).
With ``d2_data="table"`` (default) it is fitted only on throws whose first
contact was the table, the throws for which "where it comes down next" is a
continuous function of the parameters; every other outcome (no release, a
throw short of the table or straight at the cup, ...) is left to the
constraint models, which know it.  (``d2_data="all"``: every rollout, failures
at ``d2 = 0``, the paper's choice for discarded plans: mixing a jump to 0 into
the data gave the GP short length-scales and a large variance everywhere.)
The value:

* ``target="rim"`` (default): the y where the flight after the first bounce
  comes down through the cup's rim plane (exact: the ball is a projectile
  between two contacts, fixed by the first bounce and the next known point).
  It does not depend on where the cup was: the second bounce does (a throw a
  bit short hits the cup's front wall at the cup, the same throw with the cup
  moved lands 1 m further on), so with data from other cups (warm start,
  shifting cup) d2 would contradict itself and the rim crossing does not.
  A ball crossing the rim plane at the cup's centre drops into the cup.
* ``target="d2"``: the paper's y of the second bounce, wherever it was
  (table, cup, floor).
* A lob whose second bounce would come after the episode's end: the same
  quantity from the same exact flight (``late_bounce="extrapolate"``), so
  the model sees how far it was; the deadline model (below) keeps OSP from
  converging on such throws.  ``late_bounce="zero"``: ``d2 = 0``.
* First contact with the floor (flew past the table): where it came down
  (with ``d2_data="all"``; not a table throw otherwise).

**The first bounce**: the paper's reward rates a throw straight into the
cup ~1, the game not at all.  A second GP models the y of the first contact
(0 without one) and the objective is multiplied by
``P(first_bounce_min < y1 < t - first_bounce_margin)``: the first bounce at
least ``first_bounce_margin`` (0.3 m) in front of the cup and beyond
``first_bounce_min`` (by default the table's near edge from the simulator's
:class:`~beerpong_core.task.Task`, 1.0 m in the Drake scene; 0 drops the lower side; ``first_bounce_margin = 0`` the whole factor: the paper's OSP).
**The deadline**: the paper ends every episode after 2 s, and a ball that
has not come down into the cup by then scores nothing.  In this scene the
throws are lobs whose second bounce falls near 2 s (a known success at 3.6 m
enters the cup at 2.0 s), so the deadline binds.  A third GP models the time
the flight after the first bounce comes back down to the table's plane
(:func:`second_bounce_time`, exact for lobs too; NaN, so not a data point,
without a first bounce on the table), and the objective is multiplied by
``P(t2 < deadline)`` (``deadline``: by default the task's episode length, 2 s; 0 turns it off).
**Release branches** (``release_window`` = 0.02 s): the ball leaves the
holder at the first moment the holder decelerates hard enough, and where
that deceleration only just touches the threshold, a tiny change of the
parameters moves the release to a later moment (in this scene, e.g. from
0.066 s to 0.155 s) and the landing point by a metre.  One GP smooths over
such a jump, and a plan next to it lands on either side with the model sure
of neither.  A fourth GP models the release time (every released throw; it
is continuous inside a branch, and its mean passes through the values in
between where the branches meet), and each SQP start plans with the factor
``P(|release - release of its start throw| < release_window)``: inside the
branch of the throw it starts from, away from the jump.  Starts from
throws of different branches stay in their own (0 turns it off).
**Branch models** (``branch_models``, on): each start also plans on a
forward model of its own branch, a GP fitted on the forward model's points
released within ``release_window`` of its start throw (once there are
``BRANCH_MIN_POINTS``; the global model before).  The one global GP must
fit every jump, and after a warm start with ``run42.h5`` it had a
length-scale of 0.016 rad on the shoulder's goal: its std grew within a few
hundredths of a radian of the data, and the expected reward's variance term
kept each plan that close (at 2.45-2.5 m the plans crept by ~1.4 cm a
rollout).  Inside one branch there is no release jump, and the same data gave
length-scales of 0.25-0.55 rad on that parameter.  The constraint models
stay global: the release model must see the other branches to know where
they begin, and the deadline and first-contact models were left as they
were (branch-wise versions of them are not measured).
All the factors are analytic in ``theta`` with analytic gradients
(:func:`interval_log_prob`), and SLSQP maximises ``log J + sum log P``.

**Confidence bound** (``max_sd``, 0.2 m): SQP keeps the forward model's
latent std at the plan at most ``max_sd`` (an SLSQP inequality constraint
with its analytic gradient).  Without it the exploration bonus sends each
plan where the model knows least (latent std 0.5-1 m), and the outcome is
as good as random; with it a plan goes as far as the model is sure, so the
step adapts to the length-scales.  The paper's distance rule is the blunt
form of this and stays as a safety net (``max_distance``).
**Starts** (``n_seeds`` = 3): SQP starts from the ``n_seeds`` executed
throws the model rates best for the current target (:meth:`score_points`:
the same objective, constraints included), each with its own box of
half-width ``trust_region`` (rad) within the safe bounds, plus ``n_starts -
n_seeds`` starts at ``theta + N(0, start_var I)`` around the best (the
paper's N(0, 0.035 I), read as a covariance), each SLSQP run at most
``sqp_max_iter`` (30) iterations: with SciPy's 100, a third of the starts
ran to the limit and a step took ~1 s; with 30 it takes 0.14 s and the
benchmarks came out about the same (docs/learners.md, docs/performance.md).
The plan is the best candidate that meets the confidence bound (the least
uncertain one if none does).  A solution farther than ``max_distance`` from every data point is
discarded and, as in the paper, recorded (not executed): in the first-contact
model at 0 and, with ``d2_data="all"``, in the forward model with ``d2 = 0``;
if every start is discarded, planning is repeated (up to ``max_replans``),
then the learner falls back to :meth:`best_for` plus a small perturbation.
A planned point within ``min_step`` of a known one is nudged by ``N(0,
min_step^2 I)``: the simulator is deterministic, so a repeat would teach the
model nothing.

**Warm start** (``warm_start_max`` = 400): the stored rollouts become
model data at the first ``ask``, which names the cup; a store of more than
``warm_start_max`` gives :meth:`warm_start_subset`'s share of it (the throws
whose model target lies nearest the cup, and the failures nearest those),
since each GP step costs n^3 (1.3 s at 1,000 points).
**Noise schedule** (section 3.1.3): the forward and first-contact models'
noise std grows with the data,
``noise_min + (noise_max - noise_min) min(1, n / noise_ramp)``: with one or
two points a large noise would wash them out; with many it keeps the model
from over-fitting the discontinuities (rim hits).  The deadline model's is
fixed (``T2_NOISE_STD``).
**Initial design** (``n_initial`` = 8; 1 is the paper's single start):
the first ``n_initial`` rollouts of a cold start are the initial guess and
perturbations of it, ``N(0, initial_std^2 I)``, before planning begins; the
design goes on until at least one throw has come down on the table (until
then the forward model has no data).
**Hyperparameter refits** (the paper's future work): the signal variance and
length-scales of all four GPs are re-fitted by maximum marginal likelihood
(log-normal prior on the length-scales: median ``length_scale_prior`` = 2
standard deviations of the data along each parameter, log-std 1) every
``refit_every`` rollouts, warm-started from the previous values; between
refits only the data change (the branch models: :meth:`_branch_gp`).  The prior's median was 0.5 until 2026-12-14;
2.0 reached the first success within 20 rollouts in 14 of 30 cold benchmark
runs instead of 9, and in 16 of 40 instead of 9 at four other cups
(docs/learners.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Sequence

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import log_ndtr

from beerpong_core.learner import BaseLearner
from beerpong_core.reward import CupGeometry
from beerpong_core.rollout import Rollout

from .fit_cache import FitCache
from .gp import GaussianProcess, single_blas_thread
from .osp_objective import best_candidate, log_objective_mu_var_and_grad, plan

__all__ = ["OneStepPilco", "model_target"]


GRAVITY = 9.81  # m/s^2


def _flight_after_first_bounce(r: Rollout) -> tuple[float, float, float, float, float] | None:
    """``(t1, y1, z1, vy, vz)`` of the free flight leaving the first bounce, or None.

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
    return float(b1.time), float(b1.position[1]), float(b1.position[2]), float(vy), float(vz)


def _descent(r: Rollout, height: float | None) -> tuple[float, float]:
    """``(y, t)`` where and when the flight after the first bounce comes down through z = ``height``.

    ``height=None`` is the first bounce's own height (the table plane). ``(NaN, NaN)`` if never.
    """
    flight = _flight_after_first_bounce(r)
    if flight is None:
        return math.nan, math.nan
    t1, y1, z1, vy, vz = flight
    disc = vz**2 - 2.0 * GRAVITY * ((z1 if height is None else height) - z1)
    if disc < 0:
        return math.nan, math.nan
    dt = (vz + math.sqrt(disc)) / GRAVITY
    return y1 + vy * dt, t1 + dt


def descent_crossing(r: Rollout, height: float) -> float:
    """y where the flight after the first bounce comes down through the plane z = ``height`` (NaN if never)."""
    return _descent(r, height)[0]


def rim_crossing(r: Rollout, rim_height: float) -> float:
    """y where the ball, flying on from its first bounce, comes down through the cup's rim plane.

    The plane is ``rim_height`` above the cup's base.  NaN if the flight never reaches it.
    """
    return descent_crossing(r, float(r.cup_position[2]) + rim_height)


def _table_first(r: Rollout) -> bool:
    return (r.status not in ("invalid_parameters", "solver_failed", "no_release") and r.released
            and r.n_bounces >= 1 and r.bounces[0].body == "table")


def second_bounce_time(r: Rollout) -> float:
    """When the flight after a first bounce on the table comes back down to the table's plane (s).

    The third model's target (the deadline constraint): exact (a projectile
    between two contacts) whether the second bounce came within the episode
    or, for a high lob, would have come after it.  NaN where the first
    contact was not the table or the flight is unknown.
    """
    return _descent(r, None)[1] if _table_first(r) else math.nan


def model_target(r: Rollout, target: str = "d2", rim_height: float = 0.12, late_bounce: str = "extrapolate") -> float:
    """What the forward model learns from a rollout (see the module docstring)."""
    if r.status in ("invalid_parameters", "solver_failed", "no_release") or not r.released or r.n_bounces < 1:
        return 0.0
    first = r.bounces[0].body
    if first.startswith("cup"):
        return 0.0  # straight into (or onto) the cup: against the game's rule, steer away like a failure
    if first == "floor":
        return float(r.bounces[0].position[1])  # flew past the table: where it came down
    late = r.n_bounces < 2  # no second bounce within the episode: a lob too high
    if late and late_bounce == "zero":
        return 0.0
    y = rim_crossing(r, rim_height) if target == "rim" else math.nan
    if math.isfinite(y):
        return y
    if late:  # where it would have come down, had the episode gone on
        y = descent_crossing(r, float(r.bounces[0].position[2]))
        return y if math.isfinite(y) else 0.0
    return float(r.d2)


def in_forward_model(r: Rollout, d2_data: str = "table", target: str = "d2", rim_height: float = 0.12,
                     late_bounce: str = "extrapolate") -> bool:
    """Whether the rollout is a data point of the d2 model (``d2_data="all"``: every rollout, the paper's)."""
    if d2_data == "all":
        return True
    return _table_first(r) and (r.n_bounces >= 2 or late_bounce == "extrapolate") \
        and math.isfinite(model_target(r, target, rim_height, late_bounce))


def first_contact(r: Rollout) -> float:
    """y of the ball's first contact after release (0 without one): the second model's target."""
    if r.status in ("invalid_parameters", "solver_failed", "no_release") or r.n_bounces < 1:
        return 0.0
    return float(r.bounces[0].position[1])


def _log_phi(z: float) -> float:
    """Log of the standard normal density."""
    return -0.5 * z * z - 0.5 * math.log(2.0 * math.pi)


#: ``log P`` reported where a two-sided interval's probability underflows (about log of the smallest double).
_UNDERFLOW = -745.0


def _log_interval(mu: np.ndarray, sd: np.ndarray, low: float | None, high: float | None) -> np.ndarray:
    """``log P(low < y < high)`` for ``y ~ N(mu, sd^2)``, elementwise (see :func:`interval_log_prob`)."""
    mu, sd = np.asarray(mu, dtype=float), np.asarray(sd, dtype=float)
    if low is None and high is None:
        return np.zeros_like(mu)
    if low is None:
        return log_ndtr((high - mu) / sd)
    if high is None:
        return log_ndtr((mu - low) / sd)
    z_lo, z_hi = (low - mu) / sd, (high - mu) / sd
    a = np.where(z_lo > 0, log_ndtr(-z_lo), log_ndtr(z_hi))
    b = np.where(z_lo > 0, log_ndtr(-z_hi), log_ndtr(z_lo))
    gap = -np.expm1(b - a)  # 1 - Phi(.)/Phi(.), accurate when they are close
    return np.where(gap > 0, a + np.log(np.where(gap > 0, gap, 1.0)), _UNDERFLOW)


def interval_log_prob(gp: GaussianProcess, theta: np.ndarray, noise_var: float,
                      low: float | None = None, high: float | None = None) -> tuple[float, np.ndarray]:
    """``log P(low < y < high)`` for the GP's prediction ``y ~ N(mu(theta), var(theta) + noise_var)``, and its gradient.

    ``low`` or ``high`` None leaves that side open.  Computed in logs on the
    side where it does not cancel, so a constraint far from being met keeps a
    slope instead of underflowing.  The same value as :func:`_log_interval`
    (which scores many points at once), in scalar ``math`` arithmetic: numpy's
    ``log`` and ``expm1`` differ from ``math``'s in the last bit for some
    inputs, and inside SLSQP such a bit changes the plans.
    """
    mu, var, dmu, dvar = gp.predict_with_grad(theta)
    s2 = float(var) + noise_var
    sd = math.sqrt(s2)
    dmu, dvar = np.asarray(dmu), np.asarray(dvar)

    def z_and_grad(bound: float) -> tuple[float, np.ndarray]:
        z = (bound - float(mu)) / sd
        return z, -dmu / sd - z / (2.0 * s2) * dvar

    if low is None and high is None:
        return 0.0, np.zeros_like(dmu)
    if low is None:  # P(y < high) = Phi(z_hi)
        z, dz = z_and_grad(high)
        log_p = float(log_ndtr(z))
        return log_p, math.exp(_log_phi(z) - log_p) * dz
    if high is None:  # P(y > low) = Phi(-z_lo)
        z, dz = z_and_grad(low)
        log_p = float(log_ndtr(-z))
        return log_p, -math.exp(_log_phi(z) - log_p) * dz
    z_hi, dz_hi = z_and_grad(high)
    z_lo, dz_lo = z_and_grad(low)
    # Phi(z_hi) - Phi(z_lo) = Phi(-z_lo) - Phi(-z_hi): difference the two smaller tails (no cancellation)
    a, b = (log_ndtr(-z_lo), log_ndtr(-z_hi)) if z_lo > 0 else (log_ndtr(z_hi), log_ndtr(z_lo))
    gap = -math.expm1(float(b) - float(a))  # 1 - Phi(.)/Phi(.), accurate when they are close
    if not gap > 0:  # the interval's probability underflows: no usable slope
        return _UNDERFLOW, np.zeros_like(dmu)
    log_p = float(a) + math.log(gap)
    grad = math.exp(_log_phi(z_hi) - log_p) * dz_hi - math.exp(_log_phi(z_lo) - log_p) * dz_lo
    return log_p, grad


#: Noise std (s) of the second-bounce-time model: the simulator is exact, this only regularises.
T2_NOISE_STD = 0.01
#: Noise std (s) of the release-time model: the release is decided on the 1 ms control grid.
RELEASE_NOISE_STD = 0.002
#: A release branch gets its own forward model once it holds this many of the forward model's points.
BRANCH_MIN_POINTS = 10


@dataclass(eq=False, repr=False)
class OneStepPilco(BaseLearner):
    """One Step PILCO (see the module docstring); every field is a hyperparameter (``bp learn --set``).

    ``rim_height``, ``first_bounce_min`` and ``deadline`` default to None: read
    from the simulator's :class:`~beerpong_core.task.Task` in ``setup`` (the cup's
    height, the table's near edge, the episode length), so OSP works unchanged
    on another simulator; a number overrides the task (0 turns the constraint off).
    """

    name: ClassVar[str] = "osp"
    capabilities: ClassVar[frozenset[str]] = frozenset({"warm_start", "model_file"})
    batch_size: ClassVar[int] = 1

    b: float = 0.01
    kappa: float = 1.0
    n_starts: int = 6
    start_var: float = 0.035
    max_distance: float = 1.0
    noise_min: float = 0.005
    noise_max: float = 0.03
    noise_ramp: int = 50
    refit_every: int = 5
    n_restarts: int = 2
    max_replans: int = 3
    log_scale: bool = True
    length_scale_prior: float = 2.0
    trust_region: float = 0.25
    min_step: float = 0.01
    target: str = "rim"
    rim_height: float | None = None
    first_bounce_margin: float = 0.3
    n_initial: int = 8
    initial_std: float = 0.3
    first_bounce_min: float | None = None
    late_bounce: str = "extrapolate"
    deadline: float | None = None
    d2_data: str = "table"
    max_sd: float = 0.2
    n_seeds: int = 3
    sqp_max_iter: int = 30
    release_window: float = 0.02
    branch_models: bool = True
    warm_start_max: int = 400

    def __post_init__(self) -> None:
        from beerpong_core.errors import ConfigError

        target, late_bounce, d2_data = self.target, self.late_bounce, self.d2_data
        max_sd, release_window = self.max_sd, self.release_window
        if target not in ("d2", "rim"):
            raise ConfigError(f"osp: target must be 'd2' or 'rim', got {target!r}", "use --set target=d2 or target=rim")
        if late_bounce not in ("extrapolate", "zero"):
            raise ConfigError(f"osp: late_bounce must be 'extrapolate' or 'zero', got {late_bounce!r}",
                              "use --set late_bounce=extrapolate or late_bounce=zero")
        if d2_data not in ("table", "all"):
            raise ConfigError(f"osp: d2_data must be 'table' or 'all', got {d2_data!r}",
                              "use --set d2_data=table or d2_data=all")
        if not (math.isfinite(max_sd) and max_sd >= 0):
            raise ConfigError(f"osp: max_sd must be a std in metres >= 0, got {max_sd!r}",
                              "use --set max_sd=0.2 (0 lets plans go wherever the model is unsure)")
        if not (isinstance(release_window, (int, float)) and math.isfinite(release_window) and release_window >= 0):
            raise ConfigError(f"osp: release_window must be a time in seconds >= 0, got {release_window!r}",
                              "use --set release_window=0.02 (0 turns the release-branch constraint off)")
        for key, unit in (("deadline", "a time in seconds"), ("rim_height", "a height in metres"),
                          ("first_bounce_min", "a distance in metres")):
            value = getattr(self, key)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"osp: {key} must be {unit} >= 0 (or none: from the simulator's task), got {value!r}",
                                  f"use --set {key}=none, or a number >= 0")
        if isinstance(self.warm_start_max, bool) or not isinstance(self.warm_start_max, int) or self.warm_start_max < 0:
            raise ConfigError(f"osp: warm_start_max must be an integer >= 0, got {self.warm_start_max!r}",
                              "use --set warm_start_max=400 (0 keeps every stored rollout)")
        self._check_positive(trust_region=self.trust_region, b=self.b, n_starts=self.n_starts,
                             start_var=self.start_var, max_distance=self.max_distance,
                             noise_min=self.noise_min, noise_max=self.noise_max, noise_ramp=self.noise_ramp,
                             refit_every=self.refit_every, length_scale_prior=self.length_scale_prior,
                             n_seeds=self.n_seeds, sqp_max_iter=self.sqp_max_iter)

    def _task_value(self, key: str, from_task, fallback: float) -> float:
        """A hyperparameter's value: as set, else the task's fact, else ``fallback`` (no task, or it does not say)."""
        value = getattr(self, key)
        if value is not None:
            return float(value)
        task = getattr(self, "task_", None)
        fact = from_task(task) if task is not None else None
        return float(fallback if fact is None else fact)

    @property
    def rim_height_(self) -> float:
        """The rim plane's height above the cup position (m): ``rim_height``, else the task's cup height."""
        return self._task_value("rim_height", lambda t: t.rim_height, CupGeometry().height)

    @property
    def first_bounce_min_(self) -> float:
        """The first bounce's lower limit (m): ``first_bounce_min``, else the table's near edge (0 without one)."""
        return self._task_value("first_bounce_min", lambda t: None if t.table_y is None else t.table_y[0], 0.0)

    @property
    def deadline_(self) -> float:
        """The second bounce's deadline (s): ``deadline``, else the task's episode length (the paper's 2 s without one)."""
        return self._task_value("deadline", lambda t: t.episode_length, 2.0)

    # ------------------------------------------------------------------ state
    def _setup(self) -> None:
        self.X_ = np.empty((0, self.n_params_))  # (n, n_params) model inputs
        self.y_ = np.empty(0)  # (n,) model targets (d2, m)
        self.in_model_ = np.empty(0, dtype=bool)  # (n,) which points the d2 model is fitted on
        self.y1_ = np.empty(0)  # (n,) first-contact y (m), the second model's targets
        self.t2_ = np.empty(0)  # (n,) time of the second bounce (s), NaN where undefined: the third model's
        self.release_ = np.empty(0)  # (n,) release time (s), NaN where unknown: the release-branch model's targets
        self.gp3_: GaussianProcess | None = None
        self.branch_gps_: dict[int, GaussianProcess] = {}  # forward models of release branches, by seed row
        self._refitted = False
        self.gp1_: GaussianProcess | None = None
        self.gp2_: GaussianProcess | None = None
        self.discarded_: list[np.ndarray] = []
        self.gp_: GaussianProcess | None = None
        self._since_refit = 0
        self.last_plan_ = None
        self._loaded_gp: GaussianProcess | None = None
        self._pending_prior: list[Rollout] = []  # warm-start rollouts not yet model data (taken at the first ask)
        self.warm_start_kept_ = 0
        self.warm_start_summary_ = ""
        self.model_summary_ = ""
        # fitted hyperparameters by the data they were fitted on (fit_cache.py: the same results, sooner)
        self.fit_cache_ = FitCache.default()

    def _add(self, thetas: np.ndarray, targets: np.ndarray, first: np.ndarray | float | None = None,
             t2: np.ndarray | float | None = None, in_model: np.ndarray | bool = True,
             release: np.ndarray | float | None = None) -> None:
        targets = np.atleast_1d(np.asarray(targets, dtype=float))
        self.in_model_ = np.concatenate([self.in_model_, np.broadcast_to(in_model, targets.shape)])
        self.X_ = np.vstack([self.X_, np.atleast_2d(thetas)])
        self.y_ = np.concatenate([self.y_, targets])
        self.y1_ = np.concatenate([self.y1_, targets if first is None else np.atleast_1d(first)])
        self.t2_ = np.concatenate([self.t2_, np.full(len(targets), np.nan) if t2 is None else np.atleast_1d(t2)])
        self.release_ = np.concatenate([self.release_, np.full(len(targets), np.nan) if release is None
                                        else np.atleast_1d(release)])
        self._since_refit += len(targets)

    def _add_rollouts(self, rollouts: Sequence[Rollout]) -> None:
        self._add(np.array([r.parameters for r in rollouts]), np.array([self.model_value(r) for r in rollouts]),
                  np.array([first_contact(r) for r in rollouts]), np.array([second_bounce_time(r) for r in rollouts]),
                  np.array([self.in_model(r) for r in rollouts], dtype=bool),
                  np.array([r.release_time for r in rollouts]))

    def warm_start(self, rollouts: Sequence[Rollout]) -> None:
        """Take stored rollouts as model data: at the first ``ask`` (which names the cup), at most
        ``warm_start_max`` of them (:meth:`warm_start_subset`); at once, for the last cup, after rollouts of its own."""
        super().warm_start(rollouts)
        self._pending_prior.extend(r for r in rollouts
                                   if r.parameters.shape == (self.n_params_,) and np.all(np.isfinite(r.parameters)))
        if self.history_:
            self._take_prior(self.history_[-1].cup_position)

    def _start_from_prior(self, cup_position: np.ndarray) -> None:
        """The stored rollouts become model data (the first plan starts from the throws rated best)."""
        self._take_prior(cup_position)

    def _take_prior(self, cup_position: np.ndarray) -> None:
        good, self._pending_prior = self._pending_prior, []
        if not good:
            return
        kept = self.warm_start_subset(good, float(cup_position[1]))
        self._add_rollouts(kept)
        self._since_refit = self.refit_every  # refit on the first proposal
        self.warm_start_kept_ = len(kept)
        self.warm_start_summary_ = (f"osp kept {len(kept)} of {len(good)} stored rollouts" + (
            f" (warm_start_max: those whose model target lies nearest the cup at {float(cup_position[1]):.2f} m, "
            "and the failed throws nearest them)" if len(kept) < len(good) else ""))

    def warm_start_subset(self, rollouts: Sequence[Rollout], target: float) -> list[Rollout]:
        """The stored rollouts OSP fits on for a cup at ``target`` (m): all, or ``warm_start_max`` of them.

        A GP costs n^3: a bench store of 10,000 rollouts would take minutes
        per step.  The rule: three quarters of the cap go to the forward
        model's throws whose target (the rim crossing) lies nearest
        ``target``, the rest to the other throws (no first bounce on the
        table, straight into the cup, ...) nearest those in parameter space
        (scaled by the bounds), which tell the constraint models where
        failure begins; either share fills up from the other when it runs
        short.  In file order within equal distances, so the choice is
        deterministic.
        """
        rollouts = list(rollouts)
        cap = int(self.warm_start_max)
        if cap <= 0 or len(rollouts) <= cap:
            return rollouts
        in_model = np.array([self.in_model(r) for r in rollouts], dtype=bool)  # (n,)
        y = np.array([self.model_value(r) for r in rollouts])  # (n,)
        model_rows = np.flatnonzero(in_model)
        other_rows = np.flatnonzero(~in_model)
        n_model = min(len(model_rows), max(cap - len(other_rows), (3 * cap) // 4))
        chosen = model_rows[np.argsort(np.abs(y[model_rows] - target), kind="stable")[:n_model]]
        n_other = min(len(other_rows), cap - n_model)
        if n_other > 0:
            X = np.array([r.parameters for r in rollouts]) / np.maximum(self.high_ - self.low_, 1e-12)  # (n, P)
            anchors = X[chosen] if len(chosen) else X[other_rows[:1]]
            d, _ = cKDTree(anchors).query(X[other_rows])  # (n_other,) distance to the nearest chosen throw
            chosen = np.concatenate([chosen, other_rows[np.argsort(d, kind="stable")[:n_other]]])
        return [rollouts[i] for i in np.sort(chosen)]

    def load_model(self, path: str) -> None:
        """Start from a model file (``bp gp fit --out``): the rollouts it was fitted from, as a warm start takes them.

        A file of format 1 carries only the forward model's points: OSP then
        starts from those and the GP's hyperparameters, its other models empty.
        """
        from beerpong_core.errors import ConfigError

        from .model_file import load_model_file

        try:
            gp, rollouts, info = load_model_file(path)
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise ConfigError(f"{path!r} is not a beerpong GP model file: {exc}",
                              "create one with `bp gp fit STORE.h5 --out MODEL.h5`") from None
        if gp.X_ is None or gp.X_.shape[1] != self.n_params_:
            raise ConfigError(f"the GP in {path!r} has {None if gp.X_ is None else gp.X_.shape[1]} inputs, "
                              f"this simulator {self.n_params_}", "fit the model on data of this simulator")
        if rollouts is not None:
            self.warm_start(rollouts)
            self.model_summary_ = (f"model {path}: the {len(rollouts)} rollouts its {info.get('target', '?')} model "
                                   "was fitted from, taken as a warm start takes them")
            return
        self._add(gp.X_, gp.y_)  # the first-contact model starts from the same targets
        self._loaded_gp = gp
        self.model_summary_ = (f"model {path}: {len(gp.y_)} points of the forward model only (a format-1 file: no "
                               "release times or bounces; refit it with bp gp fit --out for a model as good as a "
                               "warm start)")

    def model_value(self, r: Rollout) -> float:
        """What the forward model learns from ``r`` with this learner's settings (:func:`model_target`)."""
        return model_target(r, self.target, self.rim_height_, self.late_bounce)

    def in_model(self, r: Rollout) -> bool:
        """Whether ``r`` is a data point of the forward model with this learner's settings (:func:`in_forward_model`)."""
        return in_forward_model(r, self.d2_data, self.target, self.rim_height_, self.late_bounce)

    def noise_std(self) -> float:
        frac = min(1.0, len(self.y_) / float(self.noise_ramp))
        return self.noise_min + (self.noise_max - self.noise_min) * frac

    def _new_gp(self, noise_var: float) -> GaussianProcess:
        """A GP with this learner's settings (log-normal length-scale prior, fixed noise, seeded)."""
        return GaussianProcess(n_restarts=self.n_restarts, fixed_noise=noise_var,
                               length_scale_prior=(math.log(self.length_scale_prior), 1.0),
                               random_state=int(self.rng_.integers(2**31)))

    def _fit_gp(self, gp: GaussianProcess | None, X: np.ndarray, y: np.ndarray, noise_var: float,
                refit: bool, first: bool) -> GaussianProcess:
        """Fit ``gp`` (a new one if None) on ``X`` (m, n_params), ``y`` (m,) with the fixed noise ``noise_var``.

        The first fit, and a refit, optimise the hyperparameters (with
        restarts the first time, from the previous values after), once there
        are 3 points; otherwise only the data change.
        """
        if gp is None:
            gp = self._new_gp(noise_var)
        gp.fixed_noise = noise_var
        if (first or refit) and len(y) >= 3:
            gp.fit(X, y, optimize=True, n_restarts=None if first else 0, cache=self.fit_cache_)
        elif gp.is_fitted and not first:
            gp.set_data(X, y)
        else:
            gp.fit(X, y, optimize=False)
        return gp

    def _fit_aux(self, gp: GaussianProcess | None, y: np.ndarray, noise_var: float,
                 refit: bool) -> GaussianProcess | None:
        """Fit a constraint model on the points where its target ``y`` (n,) is defined; None without any."""
        mask = np.isfinite(y)
        if not mask.any():
            return gp
        return self._fit_gp(gp, self.X_[mask], y[mask], noise_var, refit, first=gp is None)

    def _fit_constraints(self, refit: bool) -> None:
        """The first-contact and second-bounce-time models, on the same schedule as the forward model."""
        if self.first_bounce_margin > 0:
            self.gp1_ = self._fit_aux(self.gp1_, self.y1_, self.noise_std() ** 2, refit)
        if self.deadline_ > 0:
            self.gp2_ = self._fit_aux(self.gp2_, self.t2_, T2_NOISE_STD**2, refit)
        if self.release_window > 0:
            self.gp3_ = self._fit_aux(self.gp3_, self.release_, RELEASE_NOISE_STD**2, refit)

    def _first_bounce_spec(self, target: float):
        """``(gp, noise_var, low, high)`` of the first-contact constraint at ``target``, or None when off."""
        if self.gp1_ is None or self.first_bounce_margin <= 0:
            return None
        low = self.first_bounce_min_ if self.first_bounce_min_ > 0 else None
        return self.gp1_, self.noise_std() ** 2, low, target - self.first_bounce_margin

    def _deadline_spec(self):
        """``(gp, noise_var, low, high)`` of the deadline constraint, or None when off."""
        if self.gp2_ is None or self.deadline_ <= 0:
            return None
        return self.gp2_, T2_NOISE_STD**2, None, self.deadline_

    def _constraint_specs(self, target: float) -> list:
        return [c for c in (self._first_bounce_spec(target), self._deadline_spec()) if c is not None]

    @staticmethod
    def _as_factor(spec):
        """``theta -> (log P(constraint), gradient)`` for a spec, or None."""
        if spec is None:
            return None
        gp, noise, low, high = spec
        return lambda theta: interval_log_prob(gp, theta, noise, low, high)

    def _log_factor(self, target: float):
        """The product of the constraint probabilities, in logs, or None without constraints."""
        return self._product(*(self._as_factor(spec) for spec in self._constraint_specs(target)))

    def _fit(self) -> GaussianProcess:
        first = self.gp_ is None
        refit = first or self._since_refit >= self.refit_every
        self._fit_constraints(refit)
        X, y = self.X_[self.in_model_], self.y_[self.in_model_]  # (m, n_params), (m,)
        self.gp_ = self._fit_gp(self.gp_ or self._loaded_gp, X, y, self.noise_std() ** 2, refit, first)
        self._refitted = first or (refit and len(y) >= 3)
        if self._refitted:
            self._since_refit = 0
        return self.gp_

    def _max_var(self) -> float | None:
        """The largest latent variance of d2 (m^2) a plan may have (None: no limit)."""
        return self.max_sd**2 if self.max_sd > 0 else None

    def score_points(self, X: np.ndarray, target: float) -> np.ndarray:
        """What the planner maximises, at the points ``X`` (m, n_params): ``log J`` plus the constraints' log-probabilities (m,)."""
        mu, var = self.gp_.predict(X)
        score = np.asarray(log_objective_mu_var_and_grad(mu, var, target, self.b, self.kappa)[0], dtype=float)
        for gp, noise, low, high in self._constraint_specs(target):
            m, v = gp.predict(X)
            score += _log_interval(m, np.sqrt(v + noise), low, high)
        return score

    def _start_indices(self, target: float) -> np.ndarray:
        """Where SQP starts: rows of ``X_`` of the ``n_seeds`` executed throws the model rates best for ``target``, best first."""
        idx = np.flatnonzero(self.in_model_)
        if not idx.size:
            return np.array([self._best_index(target)])
        score = self.score_points(self.X_[idx], target)
        order = idx[np.argsort(-score, kind="stable")]
        return order[: max(1, min(int(self.n_seeds), int(self.n_starts)))]

    def _branch_factor(self, release_time: float):
        """``theta -> (log P(release within release_window of release_time), gradient)``, or None when off.

        Keeps a plan in the release branch of its start (see the module docstring).
        """
        if self.release_window <= 0 or self.gp3_ is None or not math.isfinite(release_time):
            return None
        return self._as_factor((self.gp3_, RELEASE_NOISE_STD**2, release_time - self.release_window,
                                release_time + self.release_window))

    def _branch_gp(self, row: int, release_time: float) -> GaussianProcess | None:
        """The forward model of the release branch of the throw in row ``row`` of ``X_``, or None (then the global one).

        Fitted on the forward model's points released within ``release_window``
        of ``release_time``, once there are ``BRANCH_MIN_POINTS``; its
        hyperparameters are fitted when it is first needed (from the GP's
        defaults) and at every refit of the global models (from its previous
        values), without restarts; between refits only its data change.
        None with ``branch_models`` off or ``release_window = 0``, and while
        some of the forward model's points have no known release time (those
        of a model loaded with :meth:`load_model`, which stores none; with
        ``d2_data="all"``, throws never released and discarded plans): their
        branch is unknown, and a branch model without them would drop them.
        """
        if not self.branch_models or self.release_window <= 0 or not math.isfinite(release_time):
            return None
        if np.isnan(self.release_[self.in_model_]).any():
            return None
        mask = self.in_model_ & (np.abs(self.release_ - release_time) <= self.release_window)  # NaN: False
        if mask.sum() < BRANCH_MIN_POINTS:
            return None
        # first=False: no restarts, even for a new model (a new one is still optimised, as refit=True)
        gp = self._fit_gp(self.branch_gps_.get(row), self.X_[mask], self.y_[mask], self.noise_std() ** 2,
                          refit=self._refitted or row not in self.branch_gps_, first=False)
        self.branch_gps_[row] = gp
        return gp

    @staticmethod
    def _product(*factors):
        """The product of constraint probabilities (the sum of their logs), or None without any."""
        factors = [f for f in factors if f is not None]
        if not factors:
            return None
        if len(factors) == 1:
            return factors[0]

        def combined(theta: np.ndarray) -> tuple[float, np.ndarray]:
            parts = [f(theta) for f in factors]
            return sum(p[0] for p in parts), sum(p[1] for p in parts)

        return combined

    def best_for(self, target: float) -> np.ndarray:
        """The observed parameters whose d2 came closest to ``target`` (``theta_`` if none).

        Among the throws that met the constraints (second bounce before the
        deadline, first contact in front of the cup) if there are any.
        """
        if not len(self.y_):
            return self.theta_
        return self.X_[self._best_index(target)]

    def _best_index(self, target: float) -> int:
        """The row of ``X_`` that :meth:`best_for` returns (there must be data)."""
        miss = np.abs(self.y_ - target)  # (n,)
        ok = self.in_model_.copy()
        if self.deadline_ > 0:
            ok &= self.t2_ <= self.deadline_  # NaN (undefined) compares False
        if self.first_bounce_margin > 0:
            ok &= self.y1_ < target - self.first_bounce_margin
        if ok.any():
            miss = np.where(ok, miss, np.inf)
        return int(np.argmin(miss))

    # ----------------------------------------------------------------- ask/tell
    def _propose(self, cup_position: np.ndarray) -> np.ndarray:
        with single_blas_thread():  # small matrices: one BLAS thread is faster (gp.single_blas_thread)
            return self._plan_next(cup_position)

    def _plan_next(self, cup_position: np.ndarray) -> np.ndarray:
        target = float(cup_position[1])
        if len(self.y_) == 0:  # nothing known yet: the initial guess
            return self.theta_[None, :]
        design = self._loaded_gp is None and not self.prior_ and 1 <= len(self.history_) < self.n_initial
        if design or not self.in_model_.any():
            # an initial design around the first guess (no warm start): the model sees more than one family;
            # and while no throw has reached the table, the d2 model has no data: go on sampling
            base = self.history_[0].parameters if self.history_ else self.theta_
            return self.clip(base
                             + self.initial_std * self.rng_.standard_normal(self.n_params_))[None, :]
        for _ in range(self.max_replans + 1):
            gp = self._fit()
            log_factor = self._log_factor(target)
            seed_rows = self._start_indices(target)  # (k,) rows of X_, best first
            seeds = self.X_[seed_rows]  # (k, n_params)
            std = math.sqrt(self.start_var)
            n_perturbed = max(0, int(self.n_starts) - len(seeds))
            groups = [np.vstack([seeds[0], seeds[0] + std * self.rng_.standard_normal((n_perturbed, self.n_params_))])]
            groups += [s[None, :] for s in seeds[1:]]
            candidates = []
            for row, starts in zip(seed_rows, groups):
                # each group plans inside the release branch of its seed throw
                release = float(self.release_[row])
                group_factor = self._product(log_factor, self._branch_factor(release))
                group_gp = self._branch_gp(int(row), release) or gp
                # the SQP box: the safe bounds, intersected with a trust region around the start's data point
                low = np.maximum(self.low_, starts[0] - self.trust_region)
                high = np.minimum(self.high_, starts[0] + self.trust_region)
                candidates += plan(group_gp, target, self.b, self.kappa, starts, (low, high),
                                   max_distance=self.max_distance, data=self.X_, log_scale=self.log_scale,
                                   log_factor=group_factor, max_var=self._max_var(),
                                   max_iter=self.sqp_max_iter).candidates
            result = best_candidate(candidates)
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
                self._add(np.asarray(cand.theta), 0.0, 0.0, in_model=self.d2_data == "all")
        best = self.best_for(target)
        return self.clip(best + 0.01 * self.rng_.standard_normal(self.n_params_))[None, :]

    def _update(self, rollouts: list[Rollout]) -> None:
        self._add_rollouts(rollouts)
