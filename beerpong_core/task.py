"""What a simulator tells a learner about its task: :class:`Task`.

A learner that needs scene facts (how high the cup's rim is, where the table
begins, how long an episode lasts, what each parameter means) reads them
from the :class:`Task` it is given in ``setup(..., task=task)`` instead of
copying one simulator's numbers, so it works unchanged on another simulator
plugin.  A simulator describes itself with ``task()``
(:class:`~beerpong_core.protocols.Simulator`); for a simulator without one,
:func:`task_of` builds the part every simulator knows (parameters, bounds,
cup range) and leaves the scene facts ``None``.

Conventions: metres and seconds, world frame with ``z`` up; the cup stands
on the line ``x = 0`` and its distance from the robot is its ``y``
(:attr:`Task.distance_axis`).

**The robot** (all optional, None where a simulator does not say): what a
real robot's learner knows of itself, so that a model-based learner can
predict a throw from first principles without calling the simulator.

* :attr:`Task.robot`, a :class:`KinematicChain`: the serial chain of
  revolute joints from the mount to the holder, each joint's frame in its
  parent's and its axis, the held joints' angles, the mount pose of the base
  in the world, the holder's frame on the last link (its origin is the held
  ball's centre), and the limits of the active joints' desired motion.
* :attr:`Task.holder`, a :class:`Holder`: the direction a loose ball leaves
  the holder through, and the release rule with its threshold.
* :attr:`Task.policy`, the :class:`~beerpong_core.dmp.DMPPolicy` the
  parameters drive (the DMP's constants, the start posture, the joint names):
  ``policy.trajectory(theta, control_step, episode_length)`` is the desired
  joint trajectory of a parameter vector.
* :attr:`Task.gravity` (m/s^2, world frame) and :attr:`Task.control_step`
  (s: the controller's and the release rule's step).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .reward import CupGeometry

if TYPE_CHECKING:  # beerpong_core.dmp imports scipy.linalg: not for every importer of the task
    from .dmp import DMPPolicy

__all__ = ["Task", "task_of", "dmp_parameter_names", "ChainJoint", "KinematicChain", "Holder", "RELEASE_RULES"]

#: The release rules a :class:`Holder` may follow (see there).
RELEASE_RULES = ("directional", "norm")

Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]
_IDENTITY: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _vector(value: Any, name: str, n: int | None = 3) -> tuple[float, ...]:
    out = tuple(float(x) for x in np.asarray(value, dtype=float).ravel())
    if (n is not None and len(out) != n) or not all(np.isfinite(out)):
        raise ValueError(f"{name} must be {n if n is not None else 'some'} finite numbers, got {value!r}")
    return out


def _rotation(value: Any, name: str) -> Matrix3:
    r = np.asarray(value, dtype=float)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)) or not np.allclose(r @ r.T, np.eye(3), atol=1e-8) \
            or not np.linalg.det(r) > 0:
        raise ValueError(f"{name} must be a 3 x 3 rotation matrix, got {value!r}")
    return tuple(tuple(float(x) for x in row) for row in r)  # type: ignore[return-value]


@dataclass(frozen=True)
class ChainJoint:
    """One revolute joint of a :class:`KinematicChain`.

    ``xyz`` and ``rotation`` (row-major 3 x 3) are the joint's frame in its
    parent's: the previous joint's frame after that joint's rotation, or the
    chain's base for the first joint.  The joint turns its frame by its angle
    about ``axis`` (a unit vector in its own frame).  ``held``: the angle
    (rad) a joint the policy does not move is held at; None for an active
    joint (one the policy drives, in chain order).
    """

    name: str
    xyz: Vector3
    rotation: Matrix3 = _IDENTITY
    axis: Vector3 = (0.0, 0.0, 1.0)
    held: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "xyz", _vector(self.xyz, f"joint {self.name}: xyz"))
        object.__setattr__(self, "rotation", _rotation(self.rotation, f"joint {self.name}: rotation"))
        axis = np.asarray(_vector(self.axis, f"joint {self.name}: axis"))
        if not abs(float(np.linalg.norm(axis)) - 1.0) < 1e-9:
            raise ValueError(f"joint {self.name}: axis must be a unit vector, got {self.axis!r}")
        object.__setattr__(self, "axis", tuple(float(x) for x in axis))
        if self.held is not None:
            object.__setattr__(self, "held", float(self.held))

    @property
    def active(self) -> bool:
        return self.held is None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "xyz": list(self.xyz), "rotation": [list(r) for r in self.rotation],
                "axis": list(self.axis), "held": self.held}


@dataclass(frozen=True)
class KinematicChain:
    """The robot's kinematics from its mount to the ball holder (see the module docstring).

    The world pose of the holder frame for active joint angles ``q`` is::

        T_world_base * prod_j (T(joint_j.xyz, joint_j.rotation) * Rot(joint_j.axis, angle_j))
                     * T(tool_xyz, tool_rotation)

    with ``angle_j`` the held angle of a held joint and the next entry of
    ``q`` for an active one.  ``lower``, ``upper`` (n_active,) bound the
    active joints' desired positions (rad) and ``velocity_limits``
    (n_active,) their desired speeds (rad/s): a desired motion outside them
    is not the motion the policy asked for (the simulator clips or flags it).
    """

    joints: tuple[ChainJoint, ...]
    base_xyz: Vector3 = (0.0, 0.0, 0.0)
    base_rotation: Matrix3 = _IDENTITY
    tool_xyz: Vector3 = (0.0, 0.0, 0.0)
    tool_rotation: Matrix3 = _IDENTITY
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    velocity_limits: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", tuple(self.joints))
        if not self.joints or not all(isinstance(j, ChainJoint) for j in self.joints):
            raise ValueError("a kinematic chain needs at least one ChainJoint")
        if not any(j.active for j in self.joints):
            raise ValueError("a kinematic chain needs at least one active joint (held=None)")
        for name in ("base_xyz", "tool_xyz"):
            object.__setattr__(self, name, _vector(getattr(self, name), name))
        for name in ("base_rotation", "tool_rotation"):
            object.__setattr__(self, name, _rotation(getattr(self, name), name))
        n = self.n_active
        for name in ("lower", "upper", "velocity_limits"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _vector(value, name, n))
        if self.lower is not None and self.upper is not None and np.any(np.array(self.lower) > np.array(self.upper)):
            raise ValueError(f"lower {self.lower} above upper {self.upper}")

    @property
    def active_names(self) -> tuple[str, ...]:
        """The active joints' names, in chain order (the policy's joints)."""
        return tuple(j.name for j in self.joints if j.active)

    @property
    def n_active(self) -> int:
        return sum(j.active for j in self.joints)

    def to_dict(self) -> dict[str, Any]:
        lists = {k: None if getattr(self, k) is None else list(getattr(self, k))
                 for k in ("lower", "upper", "velocity_limits")}
        return {"joints": [j.to_dict() for j in self.joints], "base_xyz": list(self.base_xyz),
                "base_rotation": [list(r) for r in self.base_rotation], "tool_xyz": list(self.tool_xyz),
                "tool_rotation": [list(r) for r in self.tool_rotation], **lists}


@dataclass(frozen=True)
class Holder:
    """The ball holder on the robot's last link, and when it lets the ball go.

    ``opening`` (unit vector in the holder frame of :class:`KinematicChain`):
    the direction a loose ball leaves the holder through.  The release rule
    (the paper's ``||x''_ball - x''_rack|| >= f_release / m_ball``, with
    ``x''_ball = g``, the acceleration of the ball were it free) on the
    holder's acceleration ``a``, estimated at every control step by the
    second difference of the holder's positions (the robot at rest before
    ``t = 0``):

    * ``"directional"``: the release margin is ``(g - a) . n``, ``n`` the
      opening in the world: the holder pushes the ball as hard as it must
      but holds it back against leaving through its opening with at most
      ``f_release``;
    * ``"norm"``: the margin is ``||g - a||`` (the formula as printed).

    The ball leaves at the first control step where the margin reaches
    ``release_threshold`` (m/s^2, ``f_release / m_ball``), with the holder's
    position, velocity and angular velocity at that step.
    """

    opening: Vector3
    release_rule: str = "directional"
    release_threshold: float = 3.0

    def __post_init__(self) -> None:
        opening = np.asarray(_vector(self.opening, "holder opening"))
        if not abs(float(np.linalg.norm(opening)) - 1.0) < 1e-9:
            raise ValueError(f"the holder's opening must be a unit vector, got {self.opening!r}")
        object.__setattr__(self, "opening", tuple(float(x) for x in opening))
        if self.release_rule not in RELEASE_RULES:
            raise ValueError(f"unknown release rule {self.release_rule!r}; expected one of {RELEASE_RULES}")
        if not (np.isfinite(self.release_threshold) and self.release_threshold > 0):
            raise ValueError(f"release_threshold must be a positive acceleration, got {self.release_threshold!r}")
        object.__setattr__(self, "release_threshold", float(self.release_threshold))

    def to_dict(self) -> dict[str, Any]:
        return {"opening": list(self.opening), "release_rule": self.release_rule,
                "release_threshold": self.release_threshold}


def _policy_dict(policy: DMPPolicy) -> dict[str, Any]:
    import dataclasses

    return {"start": list(policy.start), "joint_names": list(policy.joint_names),
            "config": dataclasses.asdict(policy.config)}


@dataclass(frozen=True)
class Task:
    """The task a simulator poses, as learners need it.

    Attributes
    ----------
    n_params:
        Length of the parameter vector.
    parameter_names:
        (n_params,) names, in vector order (for the DMP: ``goal.<joint>``, then
        ``w<i>.<joint>``); plots and model reports label axes with them.
    bounds:
        ``(low, high)``, (n_params,) each: the box a learner must stay in.
    cup_range, default_cup:
        The cup distances (m along ``y``) the scene supports, and the default.
    cup:
        The cup's inner geometry (radii at bottom and rim, height), or None.
    ball_radius:
        m, or None.
    table_y:
        ``(near, far)``: the table's extent along the distance axis (m), or None.
    table_height:
        Height of the table's surface (m), or None.
    episode_length:
        Seconds after which a rollout ends (the paper: 2 s); a ball not in the
        cup by then scores nothing.  None if the simulator does not say.
    distance_axis:
        Index of the world axis along which the cup distance is measured (1: ``y``).
    robot:
        The robot's :class:`KinematicChain` (mount, joints, holder frame, limits), or None.
    holder:
        The :class:`Holder`: its opening and the release rule, or None.
    policy:
        The :class:`~beerpong_core.dmp.DMPPolicy` the parameters drive (its
        joints are the chain's active joints, in order), or None.
    gravity:
        (3,) m/s^2 in the world frame, or None.
    control_step:
        The controller's step (s): the DMP is integrated and the release rule
        evaluated at it.  None if the simulator does not say.
    """

    n_params: int
    parameter_names: tuple[str, ...]
    bounds: tuple[np.ndarray, np.ndarray]
    cup_range: tuple[float, float]
    default_cup: float
    cup: CupGeometry | None = None
    ball_radius: float | None = None
    table_y: tuple[float, float] | None = None
    table_height: float | None = None
    episode_length: float | None = None
    distance_axis: int = 1
    extra: dict[str, Any] = field(default_factory=dict)  # simulator-specific facts, JSON-serialisable
    robot: KinematicChain | None = None
    holder: Holder | None = None
    policy: DMPPolicy | None = None
    gravity: Vector3 | None = None
    control_step: float | None = None

    def __post_init__(self) -> None:
        if len(self.parameter_names) != self.n_params:
            raise ValueError(f"{len(self.parameter_names)} parameter names for {self.n_params} parameters")
        if self.gravity is not None:
            object.__setattr__(self, "gravity", _vector(self.gravity, "gravity"))
        if self.control_step is not None:
            if not (np.isfinite(self.control_step) and self.control_step > 0):
                raise ValueError(f"control_step must be a positive time, got {self.control_step!r}")
            object.__setattr__(self, "control_step", float(self.control_step))
        if self.policy is not None and self.policy.n_params != self.n_params:
            raise ValueError(f"the policy has {self.policy.n_params} parameters, the task {self.n_params}")
        if self.robot is not None and self.policy is not None and self.robot.n_active != self.policy.n_joints:
            raise ValueError(f"the robot has {self.robot.n_active} active joints, the policy drives "
                             f"{self.policy.n_joints}")

    @property
    def knows_robot(self) -> bool:
        """Whether the task carries everything needed to predict a throw from the robot's side: the kinematic
        chain, the holder, the policy, gravity and the control step."""
        return all(x is not None for x in (self.robot, self.holder, self.policy, self.gravity, self.control_step))

    @property
    def rim_height(self) -> float | None:
        """Height of the cup's rim above the cup position (m), or None."""
        return None if self.cup is None else float(self.cup.height)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable copy (for run metadata and ``bp plugins --json``)."""
        return {
            "n_params": self.n_params, "parameter_names": list(self.parameter_names),
            "bounds": [np.asarray(b, dtype=float).tolist() for b in self.bounds],
            "cup_range": list(self.cup_range), "default_cup": self.default_cup,
            "cup": None if self.cup is None else {"bottom_radius": self.cup.bottom_radius,
                                                  "top_radius": self.cup.top_radius, "height": self.cup.height},
            "ball_radius": self.ball_radius, "table_y": None if self.table_y is None else list(self.table_y),
            "table_height": self.table_height, "episode_length": self.episode_length,
            "distance_axis": self.distance_axis, "extra": dict(self.extra),
            "robot": None if self.robot is None else self.robot.to_dict(),
            "holder": None if self.holder is None else self.holder.to_dict(),
            "policy": None if self.policy is None else _policy_dict(self.policy),
            "gravity": None if self.gravity is None else list(self.gravity), "control_step": self.control_step,
        }


def dmp_parameter_names(joint_names: tuple[str, ...], n_basis: int) -> tuple[str, ...]:
    """``goal.<joint>`` for each joint, then ``w<i>.<joint>`` (the :mod:`beerpong_core.dmp` layout)."""
    return tuple([f"goal.{j}" for j in joint_names] + [f"w{i}.{j}" for j in joint_names for i in range(n_basis)])


def task_of(simulator: Any) -> Task:
    """The simulator's :class:`Task`: its own ``task()`` if it has one, else what every simulator tells."""
    own = getattr(simulator, "task", None)
    if callable(own):
        task = own()
        if not isinstance(task, Task):
            from .errors import PluginError

            raise PluginError(f"simulator {getattr(simulator, 'name', simulator)!r}: task() returned "
                              f"{type(task).__name__}, not a beerpong_core.task.Task",
                              "return beerpong_core.task.Task(...) from task(), or remove the method")
        return task
    n = int(simulator.n_params)
    low, high = (np.asarray(b, dtype=float) for b in simulator.parameter_bounds())
    return Task(n_params=n, parameter_names=tuple(f"p{i}" for i in range(n)), bounds=(low, high),
                cup_range=(float(simulator.cup_range[0]), float(simulator.cup_range[1])),
                default_cup=float(simulator.default_cup))
