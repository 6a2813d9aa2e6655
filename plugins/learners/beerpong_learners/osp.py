"""One Step PILCO (the paper's sections 2.4 and 3.1.3), with constraint models: the learner ``osp``.

A forward model ``theta -> N(mu, var)`` of where the ball comes down after
its first bounce, then the next parameters by SQP (scipy SLSQP) on the
analytic expected saturating reward plus the exploration bonus,
``J = F(mu, var) + kappa^2 V[r]``, times the probabilities that the throw
meets the game's other conditions, within the simulator's safe bounds.  The
model does not depend on the target: every rollout, at any cup, from any
learner (a warm start), is a data point for every other cup; the target is
the cup's distance (``cup_position[1]``) given before each rollout, so under
the shifting scenario the new cup counts from the first rollout after a move.

The parts, one module each:

* :mod:`.osp_targets`: what a rollout teaches each model (the rim crossing or
  d2, the first contact, the second-bounce time, the release time), and the
  reason a rollout is left out, stated by the rule that leaves it out.
* :mod:`.osp_forward_model`: the :class:`~.osp_forward_model.ForwardModel`
  interface and its GP implementation, with a GP per release branch
  (``branch_models``).
* :mod:`.osp_constraints`: the :class:`~.osp_constraints.Constraint`
  protocol and its implementations, the first bounce
  (``first_bounce_margin``, ``first_bounce_min``), the deadline
  (``deadline``) and the release branch (``release_window``).
* :mod:`.osp_interval`: ``log P(low < y < high)`` of a Gaussian, the
  constraints' factor, with its gradient.
* :mod:`.osp_objective`: the objective ``J`` and its gradients, and the
  multi-start SLSQP planner with the confidence bound (``max_sd``) and the
  paper's distance rule (``max_distance``).
* :mod:`.osp_design`: the initial design (``n_initial``, ``initial_std``).
* :mod:`.osp_warm_start`: which stored rollouts a warm start fits on
  (``warm_start_max``).
* :mod:`.osp_gp_fits`: how every GP is made and fitted (``n_restarts``,
  ``length_scale_prior``, the refit schedule, the fit cache).
* this module: :class:`OneStepPilco`, which holds a forward model and a list
  of constraints, the points they are fitted on, and one round of planning.

**One round** (an ``ask``):

1. Without any data the initial guess; then the initial design while it
   wants more (:class:`~.osp_design.InitialDesign`).
2. Fit the constraints, in order, then the forward model, on every point
   (each model on the points where its target is defined).  Every
   ``refit_every`` new points the GPs' hyperparameters are re-optimised (by
   maximum marginal likelihood, log-normal prior on the length-scales);
   between refits only their data change.  The forward and first-contact
   models' noise std grows with the data (the paper's 3.1.3),
   ``noise_min + (noise_max - noise_min) min(1, n / noise_ramp)``: with one
   or two points a large noise would wash them out, with many it keeps the
   model from over-fitting the discontinuities (rim hits).
3. Starts (:meth:`OneStepPilco.score_points`): the ``n_seeds`` executed
   throws the model rates best for the cup (the planner's objective, the
   constraints that need no start included), each with its own box of
   half-width ``trust_region`` (rad) within the safe bounds, plus
   ``n_starts - n_seeds`` starts at ``theta + N(0, start_var I)`` around the
   best (the paper's ``N(0, 0.035 I)``, read as a covariance).
4. Each start plans on the forward model for that start (its release
   branch's) with the constraints at its :class:`~.osp_constraints.Aim`
   (the cup, the start throw's release), at most ``sqp_max_iter`` SLSQP
   iterations, the latent std at the plan at most ``max_sd`` (0: no bound).
5. The plan is the best candidate that meets the confidence bound (the least
   uncertain one if none does).  A plan within ``min_step`` of a known point
   is nudged by ``N(0, min_step^2 I)``: the simulator is deterministic, so a
   repeat would teach nothing.  A solution farther than ``max_distance`` from
   every data point is discarded and, as in the paper, recorded, not
   executed: in the first-contact model at 0 and, with ``d2_data="all"``, in
   the forward model at ``d2 = 0``; if every start is discarded, planning is
   repeated (up to ``max_replans``), then the learner falls back to
   :meth:`OneStepPilco.best_for` plus a small perturbation.

**Warm start and model files**: stored rollouts become model data at the
first ``ask``, which names the cup (:mod:`.osp_warm_start` chooses at most
``warm_start_max`` of them); a model file of ``bp gp fit --out`` gives the
rollouts it was fitted from, taken the same way (a format-1 file only the
forward model's points and its GP's hyperparameters).  Either way there is no
initial design.

**Scene facts**: ``rim_height``, ``first_bounce_min`` and ``deadline``
default to None, read from the simulator's :class:`~beerpong_core.task.Task`
(the cup's height, the table's near edge, the episode length), so OSP works
unchanged on another simulator; a number overrides the task, 0 turns the
constraint off (``first_bounce_margin = 0`` and ``release_window = 0`` too).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from beerpong_core.learner import BaseLearner
from beerpong_core.reward import CupGeometry
from beerpong_core.rollout import Rollout, safe_columns
from beerpong_core.store.stored_rollouts import StoredRollouts, concat_rollouts

from . import osp_warm_start
from .fit_cache import FitCache
from .gp import single_blas_thread
from .osp_constraints import (
    RELEASE_NOISE_STD,
    T2_NOISE_STD,
    Aim,
    Constraint,
    Deadline,
    FirstBounce,
    ReleaseBranch,
    log_factor,
    log_prob_many,
)
from .osp_design import InitialDesign
from .osp_forward_model import BRANCH_MIN_POINTS, ForwardModel, GPForwardModel, Points
from .osp_gp_fits import GPFits
from .osp_interval import interval_log_prob, log_interval
from .osp_objective import Candidate, PlanResult, best_candidate, log_objective_mu_var_and_grad, plan
from .osp_targets import (
    Flights,
    ForwardTarget,
    descent_crossing,
    first_contact,
    in_forward_model,
    model_target,
    release_time,
    rim_crossing,
    second_bounce_time,
)

# model_target ... BRANCH_MIN_POINTS: re-exported for the code that imported them from here before the split
__all__ = ["OneStepPilco", "model_target", "in_forward_model", "rim_crossing", "descent_crossing", "first_contact",
           "second_bounce_time", "interval_log_prob", "log_interval", "T2_NOISE_STD", "RELEASE_NOISE_STD",
           "BRANCH_MIN_POINTS"]


def fit_file_of(store: str) -> Path:
    """Where a store's shipped GP fits lie: ``NAME.gp-fits.json`` beside ``NAME.h5``
    (``datasets/make_run42_fits.py``)."""
    p = Path(store)
    return p.with_name(p.stem + ".gp-fits.json")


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
    exploit: bool = False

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
        # 0 turns these off
        self._check_non_negative(trust_region=self.trust_region, length_scale_prior=self.length_scale_prior,
                                 min_step=self.min_step)
        self._check_positive(b=self.b, n_starts=self.n_starts,
                             start_var=self.start_var, max_distance=self.max_distance,
                             noise_min=self.noise_min, noise_max=self.noise_max, noise_ramp=self.noise_ramp,
                             refit_every=self.refit_every, n_seeds=self.n_seeds, sqp_max_iter=self.sqp_max_iter)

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
        """The second bounce's deadline (s): ``deadline``, else the task's episode length (the paper's 2 s without
        one)."""
        return self._task_value("deadline", lambda t: t.episode_length, 2.0)

    @property
    def forward_target(self) -> ForwardTarget:
        """What the forward model learns from a rollout, with this learner's settings (:mod:`.osp_targets`)."""
        return ForwardTarget(self.target, self.rim_height_, self.late_bounce, self.d2_data)

    def model_value(self, r: Rollout) -> float:
        """What the forward model learns from ``r`` with this learner's settings (:func:`.osp_targets.model_target`)."""
        return model_target(r, self.target, self.rim_height_, self.late_bounce)

    def in_model(self, r: Rollout) -> bool:
        """Whether ``r`` is a data point of the forward model with this learner's settings."""
        return self.forward_target.includes(r)

    # ------------------------------------------------------------------ state
    def _setup(self) -> None:
        # the points every model is fitted on, one row each: the told rollouts, warm-start rollouts, a model
        # file's points and the discarded plans
        self.X_ = np.empty((0, self.n_params_))  # (n, n_params) model inputs
        self.y_ = np.empty(0)  # (n,) forward-model targets (m)
        self.in_model_ = np.empty(0, dtype=bool)  # (n,) which points the forward model is fitted on
        self.release_ = np.empty(0)  # (n,) release time (s), NaN where unknown: the branch of each point
        self.model_: ForwardModel = GPForwardModel(branch_window=self.release_window if self.branch_models else 0.0)
        self.constraints_: list[Constraint] = self._constraints()
        self.design_ = InitialDesign(self.n_initial, self.initial_std)
        self.discarded_: list[np.ndarray] = []
        self._since_refit = 0  # points added since the last refit of the hyperparameters
        self.last_plan_: PlanResult | None = None
        self._from_model_file = False  # started from a format-1 model file's points
        self._pending_prior: Sequence[Rollout] = []  # warm-start rollouts not yet model data (taken at the first ask)
        self.warm_start_kept_ = 0
        self.warm_start_summary_ = ""
        self.model_summary_ = ""
        # fitted hyperparameters by the data they were fitted on (fit_cache.py: the same results, sooner)
        self.fit_cache_ = FitCache.default()

    def _constraints(self) -> list[Constraint]:
        """The constraints these settings turn on, in the order their models are fitted and their logs summed."""
        out: list[Constraint] = []
        if self.first_bounce_margin > 0:
            out.append(FirstBounce(margin=self.first_bounce_margin, low=self.first_bounce_min_))
        if self.deadline_ > 0:
            out.append(Deadline(deadline=self.deadline_))
        if self.release_window > 0:
            out.append(ReleaseBranch(window=self.release_window))
        return out

    def _add(self, thetas: np.ndarray, targets: np.ndarray | float, in_model: np.ndarray | bool = True,
             release: np.ndarray | None = None, observed: dict[str, np.ndarray] | None = None) -> None:
        """Append points: parameters (m, n_params), forward-model targets (m,), whether the forward model is
        fitted on them, release times (m,; None: unknown) and each constraint's targets by its name (None: points
        without a rollout, :meth:`Constraint.unobserved`)."""
        targets = np.atleast_1d(np.asarray(targets, dtype=float))
        self.in_model_ = np.concatenate([self.in_model_, np.broadcast_to(in_model, targets.shape)])
        self.X_ = np.vstack([self.X_, np.atleast_2d(thetas)])
        self.y_ = np.concatenate([self.y_, targets])
        self.release_ = np.concatenate([self.release_, np.full(len(targets), np.nan) if release is None
                                        else np.atleast_1d(release)])
        for c in self.constraints_:
            c.record(c.unobserved(targets) if observed is None else observed[c.name])
        self._since_refit += len(targets)

    def _add_rollouts(self, rollouts: Sequence[Rollout]) -> None:
        self.model_.observe(rollouts)
        rule = self.forward_target
        flights = Flights.of(rollouts)
        self._add(np.array([r.parameters for r in rollouts]), rule.values(flights), rule.included(flights),
                  np.array([release_time(r) for r in rollouts]),
                  {c.name: np.array([c.target(r) for r in rollouts]) for c in self.constraints_})

    def warm_start(self, rollouts: Sequence[Rollout], sources: Sequence[str] = ()) -> None:
        """Take stored rollouts as model data: at the first ``ask`` (which names the cup), at most
        ``warm_start_max`` of them (:meth:`warm_start_subset`); at once, for the last cup, after rollouts of its own.

        ``sources``: the stores they came from; the GP fits shipped beside a store (``NAME.gp-fits.json`` next to
        ``NAME.h5``, :func:`fit_file_of`) are read into the fit cache, so the first plan needs no fitting.
        """
        super().warm_start(rollouts, sources)
        for path in sources:
            self.fit_cache_.add_source(fit_file_of(path))
        self._pending_prior = concat_rollouts(self._pending_prior, rollouts)  # stored ones stay columns
        if self.history_:
            self._take_prior(self.history_[-1].cup_position)

    def summary(self) -> str:
        """What OSP has to say of its start: a model file it loaded, and how many stored rollouts it fits on (before
        the first throw: that it will fit its models on them first)."""
        parts = [self.model_summary_] if self.model_summary_ else []
        if self.warm_start_summary_:
            parts.append(self.warm_start_summary_)
        elif self._pending_prior:
            parts.append(f"osp fits its models on the {len(self._pending_prior)} stored rollouts before the first "
                         "throw (seconds, unless the fits are cached or shipped beside the store)")
        return "; ".join(parts)

    def _start_from_prior(self, cup_position: np.ndarray) -> None:
        """The stored rollouts become model data (the first plan starts from the throws rated best)."""
        self._take_prior(cup_position)

    def _take_prior(self, cup_position: np.ndarray) -> None:
        pending, self._pending_prior = self._pending_prior, []
        if not len(pending):
            return
        X, flights, usable = self._prior_columns(pending)
        rows = np.flatnonzero(usable)  # (n_usable,) the rollouts of pending with parameters of this policy
        chosen = self._subset_rows(flights, X, rows, float(cup_position[1]))
        kept = [pending[int(i)] for i in chosen]  # built here: only what is fitted on
        self._add_rollouts(kept)
        self._since_refit = self.refit_every  # refit on the first proposal
        self.warm_start_kept_ = len(kept)
        self.warm_start_summary_ = (f"{self.name} kept {len(kept)} of {len(rows)} stored rollouts" + (
            f" (warm_start_max: those whose model target lies nearest the cup at {float(cup_position[1]):.2f} m, "
            "and the failed throws nearest them)" if len(kept) < len(rows) else ""))

    def _prior_columns(self, rollouts: Sequence[Rollout]) -> tuple[np.ndarray, Flights, np.ndarray]:
        """``(X (n, n_params), flights, usable (n,))`` of warm-start rollouts: their parameters (NaN where a
        rollout's have another length), their flights, and which have finite parameters of this policy's length;
        from a stored sequence's columns without building its rollouts."""
        if isinstance(rollouts, StoredRollouts):
            X = rollouts.arrays()["parameters"]  # (n, P)
            if X.ndim != 2 or X.shape[1] != self.n_params_:
                X = np.full((len(rollouts), self.n_params_), np.nan)
        else:
            X = np.array([r.parameters if r.parameters.shape == (self.n_params_,) else np.full(self.n_params_, np.nan)
                          for r in rollouts], dtype=float).reshape(len(rollouts), self.n_params_)
        return X, Flights.of(rollouts), np.all(np.isfinite(X), axis=1)

    def _subset_rows(self, flights: Flights, X: np.ndarray, rows: np.ndarray, target: float) -> np.ndarray:
        """The rows (of ``rows``, in order) OSP fits on for a cup at ``target``: all, or ``warm_start_max``
        (:func:`.osp_warm_start.warm_start_rows`)."""
        cap = int(self.warm_start_max)
        if cap <= 0 or len(rows) <= cap:
            return rows
        rule = self.forward_target
        chosen = osp_warm_start.warm_start_rows(target, cap, rule.included(flights)[rows], rule.values(flights)[rows],
                                                X[rows], np.maximum(self.high_ - self.low_, 1e-12))
        return rows[chosen]

    def warm_start_subset(self, rollouts: Sequence[Rollout], target: float) -> list[Rollout]:
        """The stored rollouts OSP fits on for a cup at ``target`` (m): all, or ``warm_start_max`` of them
        (:func:`.osp_warm_start.warm_start_rows`); rollouts whose parameters are not this policy's are left out."""
        X, flights, usable = self._prior_columns(rollouts)
        return [rollouts[int(i)] for i in self._subset_rows(flights, X, np.flatnonzero(usable), target)]

    def load_model(self, path: str) -> None:
        """Start from a model file (``bp gp fit --out``): the rollouts it was fitted from, as a warm start takes them.

        A file of format 1 carries only the forward model's points: OSP then
        starts from those and the GP's hyperparameters, the first-contact model
        from the same targets, the other constraint models empty.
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
        self._add(gp.X_, gp.y_)
        if isinstance(self.model_, GPForwardModel):
            self.model_.loaded_gp_ = gp  # the first fit starts from its hyperparameters
        self._from_model_file = True
        self.model_summary_ = (f"model {path}: {len(gp.y_)} points of the forward model only (a format-1 file: no "
                               "release times or bounces; refit it with bp gp fit --out for a model as good as a "
                               "warm start)")

    # ---------------------------------------------------------------- fitting
    def noise_std(self) -> float:
        """The forward and first-contact models' noise std now (m): the paper's schedule, growing with the data."""
        frac = min(1.0, len(self.y_) / float(self.noise_ramp))
        return self.noise_min + (self.noise_max - self.noise_min) * frac

    def _fit(self) -> ForwardModel:
        """Fit the constraints (in order), then the forward model; re-optimise hyperparameters when a refit is due."""
        first = not self.model_.fitted
        refit = first or self._since_refit >= self.refit_every
        fits = GPFits(self.rng_, self.n_restarts, self.length_scale_prior, cache=self.fit_cache_, refit=refit,
                      noise_var=self.noise_std() ** 2)
        for c in self.constraints_:
            c.fit(self.X_, fits)
        if self.model_.fit(Points(self.X_, self.y_, self.in_model_, self.release_), fits):
            self._since_refit = 0
        return self.model_

    # --------------------------------------------------------------- planning
    def score_points(self, X: np.ndarray, target: float) -> np.ndarray:
        """What the planner maximises, at the points ``X`` (m, n_params): ``log J`` plus the log-probabilities of
        the constraints that need no start (m,)."""
        mu, var = self.model_.predict(X)
        score = np.asarray(log_objective_mu_var_and_grad(mu, var, target, self.b, self.kappa)[0], dtype=float)
        return log_prob_many(self.constraints_, X, Aim(target), score)

    def _start_indices(self, target: float) -> np.ndarray:
        """Where SQP starts: rows of ``X_`` of the ``n_seeds`` executed throws the model rates best for ``target``,
        best first."""
        idx = np.flatnonzero(self.in_model_)
        if not idx.size:
            return np.array([self._best_index(target)])
        score = self.score_points(self.X_[idx], target)
        order = idx[np.argsort(-score, kind="stable")]
        return order[: max(1, min(int(self.n_seeds), int(self.n_starts)))]

    def best_for(self, target: float) -> np.ndarray:
        """The observed parameters whose model target came closest to ``target`` (``theta_`` if none).

        Among the throws that met the constraints (by their observed targets:
        second bounce before the deadline, first contact in front of the cup)
        if there are any.
        """
        if not len(self.y_):
            return self.theta_
        return self.X_[self._best_index(target)]

    def exploited(self, target: float) -> np.ndarray | None:
        """What ``exploit`` throws at the cup ``target``: of the safe successes there (the learner's own and a warm
        start's), the one whose model target came nearest the cup's centre; None before any."""
        rule = self.forward_target
        wins = [r for r in (*self._stored_wins(target), *self.history_)
                if r.success and r.safe and abs(float(r.cup_position[1]) - target) < 1e-9]
        if not wins:
            return None
        miss = [abs(rule.value(r) - target) if rule.includes(r) else math.inf for r in wins]
        return np.array(wins[int(np.argmin(miss))].parameters, dtype=float)

    def _stored_wins(self, target: float) -> Sequence[Rollout]:
        """The warm start's safe successes at the cup ``target`` (from a stored sequence's columns: only those
        built), or every warm-start rollout (a list: :meth:`exploited` filters it)."""
        if not isinstance(self.prior_, StoredRollouts):
            return self.prior_
        a = self.prior_.arrays()
        safe = safe_columns(a["status"], a["peak_torque_ratio"])  # (n,)
        hits = a["success"] & safe & (np.abs(a["cup_position"][:, 1] - target) < 1e-9)  # (n,)
        return self.prior_.take(np.flatnonzero(hits))

    def _best_index(self, target: float) -> int:
        """The row of ``X_`` that :meth:`best_for` returns (there must be data)."""
        miss = np.abs(self.y_ - target)  # (n,)
        ok = self.in_model_.copy()
        for c in self.constraints_:
            met = c.met(Aim(target))
            if met is not None:
                ok &= met
        if ok.any():
            miss = np.where(ok, miss, np.inf)
        return int(np.argmin(miss))

    # ----------------------------------------------------------------- ask/tell
    def _propose(self, cup_position: np.ndarray) -> np.ndarray:
        kept = self.exploited(float(cup_position[1])) if self.exploit else None
        if kept is not None:  # exploit: a success at this cup again, no planning
            self.theta_ = kept
            return self.theta_[None, :]
        with single_blas_thread():  # small matrices: one BLAS thread is faster (gp.single_blas_thread)
            return self._plan_next(cup_position)

    def _plan_next(self, cup_position: np.ndarray) -> np.ndarray:
        target = float(cup_position[1])
        if len(self.y_) == 0:  # nothing known yet: the initial guess
            return self.theta_[None, :]
        warm = self._from_model_file or bool(self.prior_)
        if self.design_.wants(len(self.history_), warm, bool(self.in_model_.any())):
            base = self.history_[0].parameters if self.history_ else self.theta_
            return self.clip(self.design_.point(base, self.rng_))[None, :]
        for _ in range(self.max_replans + 1):
            model = self._fit()
            seed_rows = self._start_indices(target)  # (k,) rows of X_, best first
            seeds = self.X_[seed_rows]  # (k, n_params)
            std = math.sqrt(self.start_var)
            n_perturbed = max(0, int(self.n_starts) - len(seeds))
            groups = [np.vstack([seeds[0], seeds[0] + std * self.rng_.standard_normal((n_perturbed, self.n_params_))])]
            groups += [s[None, :] for s in seeds[1:]]
            candidates: list[Candidate] = []
            for row, starts in zip(seed_rows, groups, strict=True):
                # each group plans inside the release branch of its seed throw, on that branch's model
                aim = Aim(target, float(self.release_[row]))
                group_factor = log_factor(self.constraints_, aim)
                group_model = model.for_start(int(row))
                # the SQP box: the safe bounds, intersected with a trust region around the start's data point
                low, high = self.low_, self.high_
                if self.trust_region > 0:
                    low = np.maximum(low, starts[0] - self.trust_region)
                    high = np.minimum(high, starts[0] + self.trust_region)
                candidates += plan(group_model, target, self.b, self.kappa, starts, (low, high),
                                   max_distance=self.max_distance, data=self.X_, log_scale=self.log_scale,
                                   log_factor=group_factor, max_var=self.max_sd**2 if self.max_sd > 0 else None,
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
                self._add(np.asarray(cand.theta), 0.0, in_model=self.d2_data == "all")
        best = self.best_for(target)
        return self.clip(best + 0.01 * self.rng_.standard_normal(self.n_params_))[None, :]

    def _update(self, rollouts: list[Rollout]) -> None:
        self._add_rollouts(rollouts)
