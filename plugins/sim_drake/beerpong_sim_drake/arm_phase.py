"""Phase 1: the arm tracks the DMP trajectory until the ball leaves the holder.

A discrete ``MultibodyPlant`` (one step = the control step, 1 ms) holds the
7-DOF WAM hanging from the ceiling; the held ball's mass is lumped into the
holder link.  The controller is model-based with PD feedback, as in the
paper's SL setup::

    tau = M(q) qdd_d + C(q, v) v - tau_g(q) + Kp (q_d - q) + Kd (v_d - v)

(Drake's ``InverseDynamics`` for the feed-forward on the measured state,
``PidController`` for the feedback), saturated at the WAM's torque limits
before it reaches the plant.  The four joints the paper does not use are
held fixed exactly: they are welded at their configured angles, which leaves
a 3-DOF plant (and halves the cost of a step).

Release (the paper's rule, ``||x''_ball - x''_rack|| >= f_release / m_ball``).
``x''_ball`` is read as the acceleration the ball would have if it were free,
``g``, so ``m_ball (x''_rack - g)`` is the force the holder must exert to keep
the ball with it.  Two readings of what the holder can exert are implemented
(``DrakeSimConfig.release_rule``):

* ``"norm"``, the formula as printed: the holder holds with at most
  ``f_release`` in any direction; release at the first step where
  ``||g - a_rack|| >= f_release / m_ball``.  At rest the left side is ``|g|``,
  so the threshold must exceed 9.81 m/s^2.  Measured with the paper's
  initialisation (``tools/release_scan.py --rule norm``, 360 throws over 36
  settings): median releases 1-55 ms into the movement at <= 0.84 m/s,
  because a DMP's acceleration peaks as it starts; 1 of 360 throws comes
  down on the table (131 of 360 with the directional reading).
* ``"directional"`` (default), "the ball lies loosely in the end-effector":
  the holder is a cup that can *push* the ball as hard as needed but can
  hold it back against leaving through its opening with at most
  ``f_release``.  Release at the first step where the component of
  ``g - a_rack`` along the opening axis ``n`` reaches the threshold,
  ``(g - a_rack) . n >= f_release / m_ball``, i.e. when the holder decelerates
  away from the ball.  This is the same criterion applied to the only
  direction in which a loose ball can leave.

The rack acceleration is the second difference of the logged holder
positions at the control step (the discrete plant's own resolution); the
ball then starts free with the holder's exact position and spatial velocity
at that step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator as DrakeSimulator
from pydrake.systems.controllers import InverseDynamics, PidController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput, Saturation, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from .config import DrakeSimConfig
from .wam_model import JOINT_NAMES, TORQUE_LIMITS, opening_axis, wam_urdf

__all__ = ["ArmPhase", "ArmResult", "GRAVITY", "mount_pose"]

GRAVITY = np.array([0.0, 0.0, -9.81])  # m/s^2, Drake's default gravity
ACTIVE = (1, 3, 5)  # shoulder_pitch, elbow, wrist_pitch in the 7-joint vector
HELD = (0, 2, 4, 6)  # base_yaw, shoulder_yaw, wrist_yaw, palm_yaw: welded


def mount_pose(config: DrakeSimConfig) -> RigidTransform:
    """The base frame in the world: hanging upside down (rotated pi about x) at ``base_height``."""
    return RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0.0, 0.0, config.base_height])


@dataclass
class ArmResult:
    released: bool
    release_index: int  # control step of release (-1: none)
    release_time: float  # s (NaN: none)
    position: np.ndarray  # (3,) ball centre at release
    velocity: np.ndarray  # (3,) m/s
    angular_velocity: np.ndarray  # (3,) rad/s
    rack_acceleration: np.ndarray  # (n_steps, 3) holder acceleration up to and including release
    torque_ratio: np.ndarray  # (3,) peak |commanded torque| / limit of each active joint, up to release
    saturated_time: float  # s during which any active joint's commanded torque exceeded its limit
    joint_positions: np.ndarray | None = None  # (n_steps, 3) simulated active joint angles at t = k h, to release

    @property
    def torque_saturated(self) -> bool:
        return bool(np.max(self.torque_ratio) > 1.0)


class ArmPhase:
    """Builds the arm diagram once; :meth:`run` simulates one desired trajectory."""

    def __init__(self, config: DrakeSimConfig, chunk: float = 0.05, knot_stride: int = 10) -> None:
        self.config = config
        self.chunk = chunk
        self.knot_stride = knot_stride
        h = config.control_step
        builder = DiagramBuilder()
        plant = builder.AddSystem(MultibodyPlant(time_step=h))
        held = {JOINT_NAMES[j]: angle for j, angle in zip(HELD, config.held_joints, strict=False)}
        Parser(plant).AddModelsFromString(
            wam_urdf(config.holder_offset, config.holder_mass + config.ball_mass, config.ball_radius, held), "urdf")
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"), mount_pose(config))
        plant.Finalize()
        self.plant = plant
        n = plant.num_positions()
        zeros = np.zeros((2 * n, 2))
        self._state_source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold([0.0, 1.0], zeros)))
        self._accel_source = builder.AddSystem(
            TrajectorySource(PiecewisePolynomial.FirstOrderHold([0.0, 1.0], zeros[:n])))
        inv_dyn = builder.AddSystem(InverseDynamics(plant))
        active = list(ACTIVE)
        pid = builder.AddSystem(PidController(np.array(config.kp)[active], np.zeros(n), np.array(config.kd)[active]))
        adder = builder.AddSystem(Adder(2, n))
        self.torque_limits = TORQUE_LIMITS[active]
        self._saturation = builder.AddSystem(Saturation(-self.torque_limits, self.torque_limits))
        builder.Connect(plant.get_state_output_port(), inv_dyn.get_input_port_estimated_state())
        builder.Connect(self._accel_source.get_output_port(), inv_dyn.get_input_port_desired_acceleration())
        builder.Connect(plant.get_state_output_port(), pid.get_input_port_estimated_state())
        builder.Connect(self._state_source.get_output_port(), pid.get_input_port_desired_state())
        builder.Connect(inv_dyn.get_output_port_generalized_force(), adder.get_input_port(0))
        builder.Connect(pid.get_output_port_control(), adder.get_input_port(1))
        builder.Connect(adder.get_output_port(), self._saturation.get_input_port())
        builder.Connect(self._saturation.get_output_port(), plant.get_actuation_input_port())
        # sampled once per control step, at t = k h (the discrete plant's own state times)
        self._state_log = LogVectorOutput(plant.get_state_output_port(), builder, publish_period=h)
        self._torque_log = LogVectorOutput(adder.get_output_port(), builder, publish_period=h)
        self.diagram = builder.Build()
        self.simulator = DrakeSimulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        self._kin_context = plant.CreateDefaultContext()
        self._holder = plant.GetBodyByName("holder")
        self._holder_frame = self._holder.body_frame()
        # opening axis in the holder frame: the holder's x is the swing direction (world +y at q = 0),
        # its -z points away from the palm's tool axis; tilt rotates x towards -z
        self._opening = opening_axis(config.holder_opening_tilt)

    def holder_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World positions of the held ball's centre (n, 3) and the holder's opening axes (n, 3) for ``q`` (n, 3)."""
        pos = np.empty((q.shape[0], 3))
        axis = np.empty((q.shape[0], 3))
        ctx, plant, frame = self._kin_context, self.plant, self._holder_frame
        for i, qi in enumerate(q):
            plant.SetPositions(ctx, qi)
            pose = frame.CalcPoseInWorld(ctx)
            pos[i] = pose.translation()
            axis[i] = pose.rotation().multiply(self._opening)
        return pos, axis

    def release_margin(self, acc: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """(n,) the left side of the release rule for rack accelerations (n, 3) and opening axes (n, 3)."""
        rel = GRAVITY - acc  # the free ball's acceleration relative to the rack
        if self.config.release_rule == "norm":
            return np.linalg.norm(rel, axis=1)
        return np.einsum("ij,ij->i", rel, axis)

    def run(self, t: np.ndarray, q_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray,
            t_stop: float | None = None) -> ArmResult:
        """Simulate the desired trajectory (``t`` (n,), ``q_d, v_d, a_d`` (n, 3)) until release or ``t_stop``.

        ``t_stop`` defaults to the end of ``t``; past it the arm is at rest at
        the DMP's goal and the release condition can no longer change.
        """
        cfg = self.config
        h = cfg.control_step
        # Knots every `knot_stride` control steps: cubic Hermite (exact values and slopes at the knots)
        # for the desired state; the DMP is smooth, so between knots the error is < 1e-6 rad.
        n_knots = t.size
        idx = np.unique(np.append(np.arange(0, n_knots, self.knot_stride), n_knots - 1))
        jerk = np.gradient(a_d, t, axis=0)
        self._state_source.UpdateTrajectory(PiecewisePolynomial.CubicHermite(
            t[idx], np.hstack([q_d, v_d])[idx].T, np.hstack([v_d, a_d])[idx].T))
        self._accel_source.UpdateTrajectory(PiecewisePolynomial.CubicHermite(t[idx], a_d[idx].T, jerk[idx].T))
        ctx = self.context
        ctx.SetTime(0.0)
        n = self.plant.num_velocities()
        self.plant.SetPositionsAndVelocities(self.plant_context, np.concatenate([q_d[0], np.zeros(n)]))
        self.simulator.Initialize()
        state_log = self._state_log.FindMutableLog(ctx)
        torque_log = self._torque_log.FindMutableLog(ctx)
        state_log.Clear()
        torque_log.Clear()
        thr = cfg.release_acceleration
        t_end = float(t[-1]) if t_stop is None else min(float(t[-1]), t_stop)
        # holder positions at t = k h; the log holds k >= 1, the initial state (k = 0) is known
        x0 = np.concatenate([q_d[0], np.zeros(n)])
        positions, axes = self.holder_poses(q_d[:1])  # (k, 3) each
        while True:
            t_next = min(ctx.get_time() + self.chunk, t_end)
            self.simulator.AdvanceTo(t_next)
            data = state_log.data()  # (2 n, m) view into the log: copy what we use
            new = np.array(data[:n, positions.shape[0] - 1:].T)
            if new.shape[0]:
                p_new, a_new = self.holder_poses(new)
                positions, axes = np.vstack([positions, p_new]), np.vstack([axes, a_new])
            # acceleration at step k from positions k-1, k, k+1 (the arm is at rest before t = 0)
            padded = np.vstack([positions[:1], positions])
            acc = (padded[2:] - 2.0 * padded[1:-1] + padded[:-2]) / h**2  # (n_known - 1, 3)
            hit = np.flatnonzero(self.release_margin(acc, axes[: len(acc)]) >= thr)
            if hit.size:
                k = int(hit[0])
                x = x0 if k == 0 else np.array(data[:, k - 1])
                result = self._released(k, k * h, x, acc[: k + 1], torque_log)
                result.joint_positions = np.vstack([q_d[:1], data[:n, :k].T])
                return result
            if t_next >= t_end - 1e-12:
                nan3 = np.full(3, np.nan)
                return ArmResult(False, -1, float("nan"), nan3, nan3, nan3, acc,
                                 *self._torque_use(torque_log, len(acc)),
                                 joint_positions=np.vstack([q_d[:1], data[:n].T]))

    def _torque_use(self, torque_log, n: int) -> tuple[np.ndarray, float]:
        """``(peak ratio (3,), saturated time)`` of the commanded torques of the first ``n`` control steps."""
        ratio = np.abs(torque_log.data()[:, :n]) / self.torque_limits[:, None]  # (3, n)
        if ratio.shape[1] == 0:
            return np.zeros(len(self.torque_limits)), 0.0
        return ratio.max(axis=1), float(np.count_nonzero((ratio > 1.0).any(axis=0)) * self.config.control_step)

    def _released(self, k: int, t: float, x: np.ndarray, acc: np.ndarray, torque_log) -> ArmResult:
        plant, ctx = self.plant, self._kin_context
        plant.SetPositionsAndVelocities(ctx, x)
        pose = self._holder.EvalPoseInWorld(ctx)
        spatial_v = self._holder.EvalSpatialVelocityInWorld(ctx)
        return ArmResult(True, k, t, np.array(pose.translation()), np.array(spatial_v.translational()),
                         np.array(spatial_v.rotational()), acc, *self._torque_use(torque_log, k + 1))
