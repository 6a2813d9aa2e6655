"""Forward kinematics of the robot a :class:`~beerpong_core.task.Task` describes: joint angles -> the holder's motion.

:class:`HolderKinematics` compiles the task's :class:`~beerpong_core.task.KinematicChain`
once: the held joints are folded into the fixed transforms between the
active ones, so the pose of the holder frame is::

    T = A_0 Rot(a_1, q_1) A_1 Rot(a_2, q_2) ... Rot(a_k, q_k) A_k

(``A_j`` fixed 4 x 4 transforms, ``a_j`` the active joints' axes in their own
frames).  Every function is vectorised over any leading shape of the joint
angles (a batch of parameter vectors times the control steps of a
trajectory).  Velocities are exact (the geometric Jacobian: the axis of every
active joint in the world, ``omega = sum_j a_j qd_j``, ``v = sum_j a_j x (p
- o_j) qd_j``); the release rule's acceleration is, as on the robot's
controller, the second difference of the holder's positions at the control
step (:mod:`.physics_model`).

Nothing here imports the simulator: the numbers are the task's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from beerpong_core.task import Holder, KinematicChain

__all__ = ["HolderKinematics", "HolderMotion", "rotation_about"]


def rotation_about(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations by ``angle`` (...) about the unit ``axis`` (3,) (Rodrigues' formula)."""
    a = np.asarray(axis, dtype=float)
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _transform(xyz, rotation) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = np.asarray(rotation, dtype=float)
    t[:3, 3] = np.asarray(xyz, dtype=float)
    return t


@dataclass(frozen=True)
class HolderMotion:
    """The holder frame's motion at joint angles (..., k) and joint velocities (..., k)."""

    position: np.ndarray  # (..., 3) the held ball's centre, world
    rotation: np.ndarray  # (..., 3, 3) the holder frame in the world
    opening: np.ndarray  # (..., 3) the holder's opening in the world
    velocity: np.ndarray  # (..., 3) m/s (zeros without joint velocities)
    angular_velocity: np.ndarray  # (..., 3) rad/s


class HolderKinematics:
    """The holder's pose and velocity as functions of the active joint angles (see the module docstring)."""

    def __init__(self, chain: KinematicChain, holder: Holder) -> None:
        self.chain, self.holder = chain, holder
        fixed = _transform(chain.base_xyz, chain.base_rotation)  # (4, 4): everything before the next active joint
        self._fixed: list[np.ndarray] = []  # A_0 .. A_{k-1}: the transform before each active joint
        self._axes: list[np.ndarray] = []
        for joint in chain.joints:
            fixed = fixed @ _transform(joint.xyz, joint.rotation)
            if joint.active:
                self._fixed.append(fixed)
                self._axes.append(np.asarray(joint.axis, dtype=float))
                fixed = np.eye(4)
            else:
                rot = np.eye(4)
                rot[:3, :3] = rotation_about(np.asarray(joint.axis), np.asarray(joint.held))
                fixed = fixed @ rot
        self._tool = fixed @ _transform(chain.tool_xyz, chain.tool_rotation)  # A_k
        self.opening_local = np.asarray(holder.opening, dtype=float)  # (3,) in the holder frame
        self.n_active = len(self._axes)

    def motion(self, q: np.ndarray, qd: np.ndarray | None = None) -> HolderMotion:
        """The holder's :class:`HolderMotion` at joint angles ``q`` (..., k) and velocities ``qd`` (..., k) (None: at
        rest, zero velocities without computing them)."""
        q = np.asarray(q, dtype=float)
        shape = q.shape[:-1]
        rot = np.broadcast_to(np.eye(3), shape + (3, 3))
        pos = np.zeros(shape + (3,))
        axes, origins = [], []
        for j, (fixed, axis) in enumerate(zip(self._fixed, self._axes, strict=True)):
            pos = pos + rot @ fixed[:3, 3]
            rot = rot @ fixed[:3, :3]
            axes.append(rot @ axis)  # (..., 3) the joint's axis in the world
            origins.append(pos)
            rot = rot @ rotation_about(axis, q[..., j])
        pos = pos + rot @ self._tool[:3, 3]
        rot = rot @ self._tool[:3, :3]
        opening = rot @ self.opening_local
        if qd is None:
            return HolderMotion(pos, rot, opening, np.zeros(shape + (3,)), np.zeros(shape + (3,)))
        qd = np.asarray(qd, dtype=float)
        omega = np.zeros(shape + (3,))
        vel = np.zeros(shape + (3,))
        for j, (axis, origin) in enumerate(zip(axes, origins, strict=True)):
            rate = qd[..., j, None]
            omega = omega + axis * rate
            vel = vel + np.cross(axis, pos - origin) * rate
        return HolderMotion(pos, rot, opening, vel, omega)
