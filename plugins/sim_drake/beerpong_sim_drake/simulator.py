"""The Drake WAM beerpong simulator: DMP -> arm phase -> ball phase -> reward.

How the two-phase design stays faithful to one simulation of everything:

* The ball's 2.7 g is lumped into the holder while it is held, so the arm
  moves exactly as it would carrying it.
* The release time comes from the arm's *simulated* motion (tracked by the
  controller, torque-saturated), with the paper's criterion, at the 1 ms
  control step; the free ball starts with the holder's exact position and
  spatial velocity at that step.
* After release the ball never touches the arm again: the holder moves away
  with the arm and the ball flies forward (a one-plant prototype had the
  holder's collision geometry hitting the ball ~20 ms after release, an
  artefact we exclude by design).  The arm's motion after release cannot
  change the outcome, so it is not simulated.
* The ball phase is a continuous plant (error-controlled RK3, max step
  1 ms) with the project's own linear spring-dashpot contact law, whose
  restitution is the configured one at every impact speed (``ball_phase``
  and ``contact.py``: not Drake's Hunt-Crossley point contact), and the
  flights and the table's and floor's impacts in closed form; a discrete
  plant at 1 ms loses most of the bounce energy.  It stops once the outcome is decided (ball resting in the cup,
  at rest on the table, or fallen off the table) and only after the reward
  window of the second bounce has passed, so the reward equals the reward of
  the full 2 s run.

Determinism: the diagrams are built once per simulator object and every
rollout resets all state (including the integrator's step size), so equal
inputs give bit-identical rollouts, in one process or across processes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from beerpong_core.dmp import DMPConfig, DMPPolicy, paper_initial_parameters
from beerpong_core.errors import ConfigError
from beerpong_core.reward import CupGeometry, is_success, paper_reward
from beerpong_core.rollout import Rollout
from beerpong_core.task import ChainJoint, Holder, KinematicChain, Task, dmp_parameter_names

from .arm_phase import ACTIVE, GRAVITY, HELD, ArmPhase, mount_pose
from .ball_phase import BallPhase
from .config import DrakeSimConfig
from .wam_model import JOINT_LOWER, JOINT_NAMES, JOINT_UPPER, LINKS, VELOCITY_LIMITS, joint_frame, opening_axis

__all__ = ["DrakeWamSimulator", "Motion"]


@dataclass(frozen=True)
class Motion:
    """What a replay draws besides the rollout: the desired and the simulated arm motion."""

    t: np.ndarray  # (n,) control times, s
    q_desired: np.ndarray  # (n, 3) desired active joint angles (clipped to the limits), rad
    q_simulated: np.ndarray | None  # (k, 3) simulated active joint angles at t[:k], up to release (or the arm's stop)


class DrakeWamSimulator:
    """Simulates the paper's beerpong throw with the Barrett WAM in Drake.

    Parameters: the 15-vector of :class:`beerpong_core.dmp.DMPPolicy`, goals
    and weights of shoulder_pitch, elbow and wrist_pitch, in this model's joint
    convention (0 = arm hanging straight down, positive = swinging towards the
    table, which is the paper's convention for its initialisation).
    """

    name = "drake"

    def __init__(self, config: DrakeSimConfig | None = None, **overrides: Any) -> None:
        if config is None:
            config = DrakeSimConfig(**overrides)
        elif overrides:
            config = DrakeSimConfig.from_dict({**config.to_dict(), **overrides})
        self._config = config
        self.policy = DMPPolicy(
            start=tuple(config.start_posture),
            joint_names=("shoulder_pitch", "elbow", "wrist_pitch"),
            config=DMPConfig(n_basis=config.dmp_n_basis, alpha_y=config.dmp_alpha_y, beta_y=config.dmp_beta_y,
                             alpha_x=config.dmp_alpha_x, tau=config.dmp_tau, goal_filter=config.dmp_goal_filter),
        )
        self.n_params = self.policy.n_params
        self.cup_range: tuple[float, float] = (float(config.cup_range[0]), float(config.cup_range[1]))
        self.default_cup = config.default_cup
        self.cup = CupGeometry(config.cup_bottom_radius, config.cup_top_radius, config.cup_height)
        self._arm: ArmPhase | None = None
        self._ball: BallPhase | None = None

    # ----------------------------------------------------------- protocol
    def config(self) -> Mapping[str, Any]:
        return self._config.to_dict()

    @property
    def sim_config(self) -> DrakeSimConfig:
        return self._config

    def cup_position(self, distance: float) -> np.ndarray:
        c = self._config
        d = float(distance)
        low, high = c.cup_range
        if not math.isfinite(d) or not (low - 1e-9 <= d <= high + 1e-9):
            raise ConfigError(f"cup distance {distance!r} m is outside the scene's range [{low}, {high}] m",
                              f"choose a cup distance between {low} and {high} m")
        return np.array([0.0, d, c.table_top + c.cup_bottom_thickness])

    def initial_parameters(self, rng: np.random.Generator) -> np.ndarray:
        """The paper's initialisation; this model uses the paper's joint convention as is."""
        return paper_initial_parameters(rng, self._config.dmp_n_basis)

    def task(self) -> Task:
        """The scene's facts for learners (:class:`beerpong_core.task.Task`), read from this configuration."""
        c = self._config
        half = 0.5 * float(c.table_size[1])
        return Task(n_params=self.n_params,
                    parameter_names=dmp_parameter_names(self.policy.joint_names, c.dmp_n_basis),
                    bounds=self.parameter_bounds(), cup_range=self.cup_range, default_cup=self.default_cup,
                    cup=self.cup, ball_radius=c.ball_radius,
                    table_y=(c.table_center_y - half, c.table_center_y + half), table_height=c.table_top,
                    episode_length=c.episode_duration, robot=self.kinematic_chain(), holder=self.holder(),
                    policy=self.policy, gravity=_vector3(GRAVITY), control_step=c.control_step)

    def kinematic_chain(self) -> KinematicChain:
        """The arm as the plant is built from it (``wam_model``, ``arm_phase.mount_pose``): the 7 joints with the
        held ones at their angles, the holder frame on the palm, the limits of the active joints' desired motion."""
        c = self._config
        held = dict(zip(HELD, c.held_joints, strict=False))  # as the arm phase welds them
        joints = []
        for j, name in enumerate(JOINT_NAMES):
            xyz, rotation = joint_frame(LINKS[j + 1])
            joints.append(ChainJoint(name=name, xyz=_vector3(xyz), rotation=_matrix3(rotation), axis=(0.0, 0.0, 1.0),
                                     held=held.get(j)))
        mount = mount_pose(c)
        active = list(ACTIVE)
        return KinematicChain(joints=tuple(joints), base_xyz=_vector3(mount.translation()),
                              base_rotation=_matrix3(mount.rotation().matrix()), tool_xyz=(0.0, 0.0, c.holder_offset),
                              lower=tuple(float(x) for x in JOINT_LOWER[active] + c.joint_limit_margin),
                              upper=tuple(float(x) for x in JOINT_UPPER[active] - c.joint_limit_margin),
                              velocity_limits=tuple(float(x) for x in VELOCITY_LIMITS[active]))

    def holder(self) -> Holder:
        """The holder's opening (in the holder frame) and the release rule, as ``arm_phase`` applies them."""
        c = self._config
        return Holder(opening=_vector3(opening_axis(c.holder_opening_tilt)), release_rule=c.release_rule,
                      release_threshold=c.release_acceleration)

    def parameter_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Goals within the joint limits (less the margin), weights within +-2 rad."""
        nb = self._config.dmp_n_basis
        m = self._config.joint_limit_margin
        lo = np.concatenate([JOINT_LOWER[list(ACTIVE)] + m, np.full(3 * nb, -2.0)])
        hi = np.concatenate([JOINT_UPPER[list(ACTIVE)] - m, np.full(3 * nb, 2.0)])
        return lo, hi

    # ------------------------------------------------------------ phases
    def build(self) -> DrakeWamSimulator:
        """Build both Drake diagrams now (they are otherwise built on first use); returns self."""
        _ = self.arm, self.ball
        return self

    @property
    def arm(self) -> ArmPhase:
        if self._arm is None:
            self._arm = ArmPhase(self._config)
        return self._arm

    @property
    def ball(self) -> BallPhase:
        if self._ball is None:
            self._ball = BallPhase(self._config)
        return self._ball

    def desired_trajectory(self, params: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
        """``(t, q_d, v_d, a_d, flags)``: the active joints' desired trajectory (n, 3), clipped to the limits.

        Desired positions beyond the limits (less the margin) are clipped, with
        zero desired velocity and acceleration there (flag
        ``position_clipped``); desired speeds above the velocity limits are
        flagged ``velocity_exceeded`` (the controller tracks what the torque
        limits allow).  Either flag gives the rollout status ``joint_limit``.
        """
        c = self._config
        t, q, v, a = self.policy.trajectory(params, c.control_step, c.episode_duration)  # (n, 3) each
        active = list(ACTIVE)
        lo, hi = JOINT_LOWER[active] + c.joint_limit_margin, JOINT_UPPER[active] - c.joint_limit_margin
        flags = []
        outside = (q < lo) | (q > hi)
        if outside.any():
            flags.append("position_clipped")
            q = np.clip(q, lo, hi)
            v[outside] = 0.0
            a[outside] = 0.0
        if np.any(np.abs(v) > VELOCITY_LIMITS[active]):
            flags.append("velocity_exceeded")
        return t, q, v, a, tuple(flags)

    def settle_time(self, t: np.ndarray, v: np.ndarray, a: np.ndarray) -> float:
        """The time after which the desired motion is negligible (< 1e-3 rad/s, < 1e-2 rad/s^2), plus 0.1 s.

        From then on the arm rests at its goal and the release condition is
        constant, so the arm phase stops there if the ball is still held.
        """
        moving = np.flatnonzero((np.abs(v) > 1e-3).any(axis=1) | (np.abs(a) > 1e-2).any(axis=1))
        last = t[moving[-1]] if moving.size else 0.0
        return float(last) + 0.1

    def simulate(self, params: np.ndarray, cup_position: np.ndarray, *, record_trajectory: bool = False) -> Rollout:
        return self._simulate(params, cup_position, record_trajectory)[0]

    def animation_html(self, params: np.ndarray, cup_position: np.ndarray, *, fps: float = 50.0) -> tuple[Rollout, str]:
        """``(rollout, html)``: the throw simulated (with its ball trajectory) and a self-contained HTML page.

        The page is Drake's Meshcat recording of the arm, holder, ball, table
        and cup (``Meshcat.StaticHtml``); it plays offline in a browser.  The
        arm is drawn as simulated up to release and on its desired trajectory
        after it (the arm phase stops at release: nothing after it acts on
        the ball).
        """
        from .replay import record_html

        rollout, motion = self._simulate(params, cup_position, True)
        return rollout, record_html(self._config, rollout, motion, fps=fps)

    def _simulate(self, params: Any, cup_position: Any, record_trajectory: bool) -> tuple[Rollout, Motion | None]:
        """The rollout and, for a throw that was simulated, its :class:`Motion`."""
        cup_position = np.asarray(cup_position, dtype=float)
        if cup_position.shape != (3,) or not np.all(np.isfinite(cup_position)):
            raise ConfigError(f"cup_position must be 3 finite numbers, got {cup_position!r}",
                              "use Simulator.cup_position(distance)")
        try:
            p = self.policy.validate(params)
        except ConfigError:
            return Rollout(parameters=_as_stored_parameters(params, self.n_params), cup_position=cup_position,
                           reward=0.0, status="invalid_parameters"), None
        c = self._config
        t, q_d, v_d, a_d, flags = self.desired_trajectory(p)
        status = "joint_limit" if flags else "ok"
        try:
            arm = self.arm.run(t, q_d, v_d, a_d, t_stop=self.settle_time(t, v_d, a_d))
        except RuntimeError:
            return Rollout(parameters=p, cup_position=cup_position, reward=0.0, status="solver_failed",
                           flags=flags), None
        motion = Motion(t, q_d, arm.joint_positions)
        peak, saturated = float(np.max(arm.torque_ratio)), arm.saturated_time
        if arm.torque_saturated:
            flags = flags + ("torque_saturated",)
            if c.torque_limit_mode == "fail":  # a real controller faults: the throw stops, nothing is released
                return Rollout(parameters=p, cup_position=cup_position, reward=0.0, status="joint_limit",
                               flags=flags, end_time=c.episode_duration, peak_torque_ratio=peak,
                               saturated_time=saturated), motion
        if not arm.released:
            return Rollout(parameters=p, cup_position=cup_position, reward=0.0,
                           status="no_release" if status == "ok" else status, flags=flags,
                           end_time=c.episode_duration, peak_torque_ratio=peak, saturated_time=saturated), motion
        ball = self.ball.run(arm.release_time, arm.position, arm.velocity, arm.angular_velocity,
                             cup_position, c.episode_duration)
        if ball.solver_failed:
            status = "solver_failed"
        terms = paper_reward(ball.times, ball.positions, ball.bounces, cup_position, self.cup,
                             bounce_reading=c.bounce_reading)
        # a success is the game's rule on a throw the arm can make as asked: clipped at a joint limit or beyond a
        # torque limit, the ball's path is not the policy's (docs/scene.md, "Reward and success")
        success = is_success(ball.bounces, ball.in_cup) and status == "ok" and not arm.torque_saturated
        traj = None
        if record_trajectory:
            traj = np.column_stack([ball.times, ball.positions]).astype(np.float32)
        return Rollout(
            parameters=p, cup_position=cup_position,
            reward=terms.reward if status != "solver_failed" else 0.0,
            status=status, success=success, delta=terms.delta, dist2_bottom=terms.dist2_bottom,
            dist2_mid=terms.dist2_mid, dist2_top=terms.dist2_top, bounces=ball.bounces,
            release_time=arm.release_time, release_position=arm.position, release_velocity=arm.velocity,
            final_position=ball.final_position, end_time=ball.end_time, flags=flags, ball_trajectory=traj,
            peak_torque_ratio=peak, saturated_time=saturated,
        ), motion


def _vector3(x: Any) -> tuple[float, float, float]:
    v = np.asarray(x, dtype=float)
    return float(v[0]), float(v[1]), float(v[2])


def _matrix3(r: Any) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
    m = np.asarray(r, dtype=float)
    return _vector3(m[0]), _vector3(m[1]), _vector3(m[2])


def _as_stored_parameters(params: Any, n: int) -> np.ndarray:
    """What an ``invalid_parameters`` rollout records: the values if they are n numbers, else NaN."""
    try:
        arr = np.asarray(params, dtype=float)
    except (TypeError, ValueError):
        return np.full(n, np.nan)
    return arr if arr.shape == (n,) else np.full(n, np.nan)
