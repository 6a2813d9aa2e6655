"""One Step PILCO with a physics-informed forward model: the learner ``osp-physics``.

OSP (:class:`~.osp.OneStepPilco`) plans on a GP that knows nothing until it
has seen throws; this learner plans the same way (the expected saturating
reward plus its variance bonus, times the probabilities of the game's other
conditions, by SLSQP within the safe bounds: :func:`~.osp_objective.plan`)
on a model that is right before the first rollout
(:class:`~.osp_physics_model.PhysicsForwardModel`): the robot's kinematics,
its DMP, its release rule, the ball's ballistic flight and a bounce whose two
coefficients it fits on its own rollouts, plus a GP on what that nominal
model misses.

**What it knows**, and from where: everything from the simulator's
:class:`~beerpong_core.task.Task` (the policy, the kinematic chain, the
holder and its release rule, gravity, the control step, the table, the cup,
the episode length), never by importing a simulator; of the ball, that it is
a thin shell (``inertia_factor`` = 2/3, a ping-pong ball) and a prior on its
bounce on a table (``restitution_prior`` 0.9, the middle of the 0.89-0.92
published for a ping-pong ball; ``friction_prior`` 0.2), which its rollouts
correct.  It never calls the simulator, or a model of the scene's dynamics,
to evaluate a candidate.

**Without the robot** (a task that does not carry the chain, the holder, the
policy, gravity and the control step: :attr:`~beerpong_core.task.Task.knows_robot`,
e.g. :class:`~beerpong_core.testing.LineSimulator`'s) it is OSP with these
settings, and says so in its :meth:`summary`.

**One round** (an ``ask``), with the robot:

1. Fit: the bounce coefficients on every observed first bounce, the
   residual GP on every rollout (:mod:`.osp_physics_model`).
2. Starts: the current policy ``theta_`` (the initial guess before the first
   rollout), the ``n_seeds`` observed throws the model rates best for the cup
   (objective and constraints), and perturbations ``N(0, start_var I)`` of
   the best of them, ``n_starts`` in all; each plans within a box of
   half-width ``trust_region`` around it.
3. Each start: SLSQP on ``log J + sum log P`` (:mod:`.osp_physics_constraints`:
   first bounce on the table in front of the cup, second bounce before the
   episode's end, a release clear of a graze, the joint limits), the residual's
   std at most ``max_sd``.  The plan is the best candidate; a plan within
   ``min_step`` of an observed throw is nudged by ``N(0, min_step^2 I)`` (a
   deterministic simulator would repeat it).

No initial design: the first rollout is already a plan.  Warm-start rollouts
(and a model file's) are observed like the learner's own: they refit the
bounce and the residual.  ``residual=False`` plans on the nominal model
alone (its bounce coefficients still refitted).

OSP's hyperparameters that only its GP or its data rules use (``target``,
``d2_data``, ``late_bounce``, ``n_initial``, ``initial_std``, ``noise_*``,
``refit_every`` aside, ``release_window``, ``branch_models``,
``length_scale_prior``, ``n_restarts``, ``max_distance``, ``max_replans``)
act only without the robot: with it, the target is always the rim crossing
and the planner keeps no distance rule (the model is not a model of the
data; the trust region bounds each step).  ``refit_every`` schedules the
residual GP's hyperparameter refits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .osp import OneStepPilco
from .osp_constraints import Aim, Constraint, log_factor
from .osp_objective import Candidate, best_candidate, plan
from .osp_physics_constraints import ClearRelease, FirstBounceOnTable, SecondBounceInTime, WithinLimits
from .osp_physics_model import PhysicsForwardModel, Residual
from .physics_flight import BounceCoefficients

__all__ = ["PhysicsPilco"]


@dataclass(eq=False, repr=False)
class PhysicsPilco(OneStepPilco):
    """One Step PILCO on the physics-informed forward model (see the module docstring)."""

    name: ClassVar[str] = "osp-physics"

    # OSP's settings, with other defaults here (a global model: bolder steps, fewer repeats)
    trust_region: float = 0.5
    min_step: float = 0.002
    # the ball and its bounce (priors; refitted on the rollouts)
    restitution_prior: float = 0.9
    restitution_prior_sd: float = 0.05
    friction_prior: float = 0.2
    friction_prior_sd: float = 0.1
    inertia_factor: float = 2.0 / 3.0
    bounce_noise: float = 0.01
    # the nominal model
    release_delay: float = 0.0
    # the residual GP
    residual: bool = True
    residual_sd: float = 0.01
    residual_length: float = 0.5
    residual_noise: float = 0.003
    residual_refit_min: int = 8
    # the constraints' spreads and margins
    first_bounce_sd: float = 0.02
    deadline_sd: float = 0.01
    release_slope_min: float = 20.0
    release_clearance: float = 0.3

    def __post_init__(self) -> None:
        super().__post_init__()
        from beerpong_core.errors import ConfigError

        if not 0.0 < self.restitution_prior <= 1.0:
            raise ConfigError(f"osp-physics: restitution_prior must lie in (0, 1], got {self.restitution_prior!r}",
                              "use --set restitution_prior=0.9")
        if not (math.isfinite(self.release_delay) and -1.0 <= self.release_delay <= 1.0):
            raise ConfigError(f"osp-physics: release_delay must be in [-1, 1] control steps, "
                              f"got {self.release_delay!r}",
                              "use --set release_delay=0")
        self._check_non_negative(friction_prior=self.friction_prior, release_slope_min=self.release_slope_min,
                                 release_clearance=self.release_clearance)
        self._check_positive(restitution_prior_sd=self.restitution_prior_sd, friction_prior_sd=self.friction_prior_sd,
                             inertia_factor=self.inertia_factor, bounce_noise=self.bounce_noise,
                             residual_sd=self.residual_sd, residual_length=self.residual_length,
                             residual_noise=self.residual_noise, residual_refit_min=self.residual_refit_min,
                             first_bounce_sd=self.first_bounce_sd, deadline_sd=self.deadline_sd)

    # ------------------------------------------------------------------ state
    def _setup(self) -> None:
        task = self.task_
        gravity = None if task is None else task.gravity
        self.physics_ = bool(task is not None and task.knows_robot and task.ball_radius is not None
                             and task.table_height is not None and gravity is not None and gravity[2] < 0
                             and np.allclose(gravity[:2], 0.0))
        super()._setup()
        #: the physics-informed forward model (also ``model_``); None without the robot
        self.physics_model_: PhysicsForwardModel | None = None
        if not self.physics_:
            return
        residual = (Residual(self.residual_sd, self.residual_length, self.residual_noise, self.residual_refit_min)
                    if self.residual else None)
        self.physics_model_ = PhysicsForwardModel(
            task, prior=BounceCoefficients(self.restitution_prior, self.friction_prior),
            prior_std=(self.restitution_prior_sd, self.friction_prior_sd), bounce_noise=self.bounce_noise,
            release_delay=self.release_delay, inertia_factor=self.inertia_factor, residual=residual,
            rim_height=self.rim_height_)
        self.model_ = self.physics_model_
        self.constraints_ = self._physics_constraints()

    @property
    def _physics(self) -> PhysicsForwardModel:
        if self.physics_model_ is None:
            raise RuntimeError("osp-physics: no physics-informed model (the task does not describe the robot)")
        return self.physics_model_

    def _physics_constraints(self) -> list[Constraint]:
        model = self._physics
        out: list[Constraint] = []
        if self.first_bounce_margin > 0:
            out.append(FirstBounceOnTable(model, margin=self.first_bounce_margin, low=self.first_bounce_min_,
                                          sd=self.first_bounce_sd))
        if self.deadline_ > 0:
            out.append(SecondBounceInTime(model, deadline=self.deadline_, sd=self.deadline_sd))
        if self.release_slope_min > 0 or self.release_clearance > 0:
            out.append(ClearRelease(model, slope_min=self.release_slope_min, clearance_min=self.release_clearance))
        out.append(WithinLimits(model))
        return out

    def summary(self) -> str:
        own = super().summary()
        if not hasattr(self, "physics_"):  # not set up yet
            return own
        if not self.physics_:
            mine = ("osp-physics: the simulator's task does not describe the robot (kinematic chain, holder, policy, "
                    "gravity along -z, control step) and the table: planning on OSP's GP instead")
        else:
            mine = f"osp-physics: nominal model from the task's robot; {self._physics.describe()}"
        return "; ".join(p for p in (own, mine) if p)

    # --------------------------------------------------------------- planning
    def _plan_next(self, cup_position: np.ndarray) -> np.ndarray:
        if not self.physics_:
            return super()._plan_next(cup_position)
        target = float(cup_position[1])
        model = self._physics
        model.aim(float(cup_position[2]) + self.rim_height_)
        self._fit()
        aim = Aim(target)
        factor = log_factor(self.constraints_, aim)
        candidates: list[Candidate] = []
        for start in self._physics_starts(target):
            low, high = self.low_, self.high_
            if self.trust_region > 0:
                low = np.maximum(low, start - self.trust_region)
                high = np.minimum(high, start + self.trust_region)
            candidates += plan(model, target, self.b, self.kappa, start[None, :], (low, high), max_distance=None,
                               log_scale=self.log_scale, log_factor=factor,
                               max_var=self.max_sd**2 if self.max_sd > 0 else None,
                               max_iter=self.sqp_max_iter).candidates
        result = best_candidate(candidates)
        self.last_plan_ = result
        if result.theta is None:  # no finite candidate: a small step from the policy
            return self.clip(self.theta_ + self.min_step * self.rng_.standard_normal(self.n_params_))[None, :]
        theta = np.asarray(result.theta)
        if len(model.X_) and np.min(np.linalg.norm(model.X_ - theta, axis=1)) < self.min_step:
            theta = self.clip(theta + self.min_step * self.rng_.standard_normal(self.n_params_))
        self.theta_ = theta
        return self.theta_[None, :]

    def _physics_starts(self, target: float) -> list[np.ndarray]:
        """Where SLSQP starts (see the module docstring): the policy, the best-rated observed throws, perturbations."""
        starts = [self.theta_]
        X = self._physics.X_
        if len(X):
            score = self.score_points(X, target)
            order = np.argsort(-score, kind="stable")[: max(0, int(self.n_seeds))]
            starts += [X[i] for i in order]
            here = self.score_points(self.theta_[None, :], target)[0]
            best = X[order[0]] if score[order[0]] >= here else self.theta_
        else:
            best = self.theta_
        std = math.sqrt(self.start_var)
        while len(starts) < max(int(self.n_starts), 1):
            starts.append(self.clip(best + std * self.rng_.standard_normal(self.n_params_)))
        unique: list[np.ndarray] = []
        for s in starts:
            if not any(np.array_equal(s, u) for u in unique):
                unique.append(np.asarray(s, dtype=float))
        return unique
