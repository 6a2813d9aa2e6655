"""The Barrett WAM 7-DOF model, written for this project as URDF from public numbers.

Sources (see ``docs/scene.md``):

* Kinematics: the standard DH parameters of the WAM (dqrobotics ``robot_dh/WAM.h``:
  d = [0, 0, 0.55, 0, 0.3, 0, 0.0609] m, a = [0, 0, 0.045, -0.045, 0, 0, 0] m).
  The link frames below follow the same chain as the MuJoCo model of fancy_gym
  (shoulder axis 0.16 + 0.186 = 0.346 m above the base, upper arm 0.505 +
  0.045 m, forearm 0.3 m); the palm is the DH table's 0.0609 m (fancy_gym
  rounds it to 0.06).  A test checks these lengths on the built plant.
* Masses, centres of mass and inertia tensors (principal axes given as a
  quaternion ``w x y z`` and diagonal inertia) of every link: the WAM manual's
  mass-properties appendix as carried by fancy_gym's MuJoCo model; masses agree
  with SimuRLacra/Pyrado ``wam_base.py``.
* Joint limits: Barrett's values.  Torque limits: Barrett's continuous values.
  Velocity limits: no authoritative value exists; we use 4 pi rad/s for every
  joint (Pyrado's choice) and *flag* trajectories that exceed it.
* Joint damping 0.07 N m s/rad (fancy_gym).

The geometry is simple primitives (capsules along each link) for display only;
the arm has no collision geometry (after release the ball never meets the arm,
see ``simulator.py``).  The ball holder is a small cup welded to the palm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["JOINT_NAMES", "LINKS", "JOINT_LOWER", "JOINT_UPPER", "TORQUE_LIMITS", "VELOCITY_LIMITS", "wam_urdf",
           "joint_frame", "opening_axis"]

JOINT_NAMES = (
    "base_yaw",  # J1, vertical axis
    "shoulder_pitch",  # J2, swings the arm in the vertical y-z plane (the paper's "shoulder")
    "shoulder_yaw",  # J3, upper-arm twist
    "elbow",  # J4 (the paper's "elbow")
    "wrist_yaw",  # J5
    "wrist_pitch",  # J6 (the paper's "wrist flexion")
    "palm_yaw",  # J7
)
JOINT_LOWER = np.array([-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0])  # rad, Barrett
JOINT_UPPER = np.array([2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0])  # rad, Barrett
TORQUE_LIMITS = np.array([150.0, 125.0, 40.0, 60.0, 5.0, 5.0, 2.0])  # N m, Barrett
VELOCITY_LIMITS = np.full(7, 4.0 * math.pi)  # rad/s, our choice (Pyrado's), flagged not enforced by clipping
JOINT_DAMPING = 0.07  # N m s / rad, fancy_gym


@dataclass(frozen=True)
class Link:
    name: str
    origin_xyz: tuple[float, float, float]  # joint origin in the parent link frame, m
    origin_quat: tuple[float, float, float, float]  # joint frame in the parent frame, w x y z
    com: tuple[float, float, float]  # centre of mass in the link frame, m
    inertia_quat: tuple[float, float, float, float]  # principal axes in the link frame, w x y z
    mass: float  # kg
    inertia_diag: tuple[float, float, float]  # principal moments, kg m^2
    length: float  # display capsule length along the link, m (0: a sphere)


_H = 0.707107
#: The base and the 7 moving links, parent first.  ``origin_*`` of link i is
#: the pose of joint i (axis z of its frame) in link i-1.
LINKS = (
    Link("base", (0, 0, 0), (1, 0, 0, 0), (6.93764e-06, 0.0542887, 0.076438),
         (0.496481, 0.503509, -0.503703, 0.496255), 27.5544, (0.432537, 0.318732, 0.219528), 0.0),
    Link("shoulder_yaw_link", (0, 0, 0.16), (_H, 0, 0, -_H), (-0.00443422, -0.00066489, -0.12189),
         (0.999995, 0.000984795, 0.00270132, 0.00136071), 10.7677, (0.507411, 0.462983, 0.113271), 0.0),
    Link("shoulder_pitch_link", (0, 0, 0.186), (_H, -_H, 0, 0), (-0.00236983, -0.0154211, 0.0310561),
         (0.961781, -0.272983, 0.0167269, 0.0133385), 3.87494, (0.0214207, 0.0167101, 0.0126465), 0.0),
    Link("upper_arm_link", (0, -0.505, 0), (_H, _H, 0, 0), (-0.0382586, 3.309e-05, -0.207508),
         (0.705455, 0.0381914, 0.0383402, 0.706686), 1.80228, (0.0665697, 0.0634285, 0.00622701), 0.505),
    Link("forearm_link", (0.045, 0, 0.045), (_H, -_H, 0, 0), (0.00498512, -0.132717, -0.00022942),
         (0.546303, 0.447151, -0.548676, 0.447842), 2.40017, (0.0196896, 0.0152225, 0.00749914), 0.0),
    Link("wrist_yaw_link", (-0.045, 0, 0), (_H, _H, 0, 0), (8.921e-05, 0.00435824, -0.00511217),
         (0.708528, -0.000120667, 0.000107481, 0.705683), 0.12376, (0.0112011, 0.0111887, 7.58188e-05), 0.3),
    Link("wrist_pitch_link", (0, 0, 0.3), (_H, -_H, 0, 0), (-0.00012262, -0.0246834, -0.0170319),
         (0.994687, -0.102891, 0.000824211, -0.00336105), 0.417974, (0.000555166, 0.000463174, 0.00023407), 0.0),
    Link("palm_link", (0, -0.0609, 0), (_H, _H, 0, 0), (-7.974e-05, -0.00323552, -0.00016313),
         (0.594752, 0.382453, 0.382453, 0.594752), 0.0686475, (7.408e-05, 3.81466e-05, 3.76434e-05), 0.0),
)


def _quat_to_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def joint_frame(link: Link) -> tuple[np.ndarray, np.ndarray]:
    """``(xyz (3,), rotation (3, 3))``: the frame of the link's joint in its parent link, as the URDF writes it."""
    return np.asarray(link.origin_xyz, dtype=float), _quat_to_matrix(link.origin_quat)


def opening_axis(tilt: float) -> np.ndarray:
    """(3,) the holder's opening in the holder frame: its x (the palm's swing direction, world +y at q = 0)
    tilted by ``tilt`` towards its -z (away from the palm's tool axis)."""
    return np.array([np.cos(tilt), 0.0, -np.sin(tilt)])


def _rpy(r: np.ndarray) -> str:
    """URDF roll-pitch-yaw (extrinsic x-y-z) of a rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(r[2, 1], r[2, 2])
        yaw = math.atan2(r[1, 0], r[0, 0])
    else:  # gimbal lock
        roll = math.atan2(-r[1, 2], r[1, 1])
        yaw = 0.0
    return f"{roll:.10g} {pitch:.10g} {yaw:.10g}"


def _inertial(link: Link) -> str:
    r = _quat_to_matrix(link.inertia_quat)
    inertia = r @ np.diag(link.inertia_diag) @ r.T  # about the COM, in the link frame
    i = inertia
    return (
        f'<inertial><origin xyz="{link.com[0]:.10g} {link.com[1]:.10g} {link.com[2]:.10g}" rpy="0 0 0"/>'
        f'<mass value="{link.mass}"/>'
        f'<inertia ixx="{i[0, 0]:.10g}" ixy="{i[0, 1]:.10g}" ixz="{i[0, 2]:.10g}" '
        f'iyy="{i[1, 1]:.10g}" iyz="{i[1, 2]:.10g}" izz="{i[2, 2]:.10g}"/></inertial>'
    )


def wam_urdf(holder_offset: float, holder_mass: float, ball_radius: float,
             held: dict[str, float] | None = None) -> str:
    """URDF text of the WAM with a ball holder on the palm.

    ``held`` maps joint names to fixed angles (rad): those joints are written
    as fixed joints at that angle (the paper holds four of the seven joints
    fixed; welding them is exact and makes every simulation step cheaper).

    ``holder_offset`` (m): distance of the held ball's centre from the palm
    frame along the palm's z (tool) axis.  The holder is a link named
    ``holder`` welded to the palm whose origin is the held ball's centre.
    """
    parts = ['<?xml version="1.0"?>', '<robot name="wam">']
    for k, link in enumerate(LINKS):
        visual = ""
        if link.length > 0:
            sign = -1.0 if link.name == "upper_arm_link" else 1.0
            visual = (
                f'<visual><origin xyz="0 0 {sign * link.length / 2:.4f}"/>'
                f'<geometry><cylinder radius="0.045" length="{link.length}"/></geometry>'
                '<material name="arm"><color rgba="0.75 0.75 0.78 1"/></material></visual>'
            )
        else:
            visual = ('<visual><geometry><sphere radius="0.06"/></geometry>'
                      '<material name="joint"><color rgba="0.3 0.3 0.35 1"/></material></visual>')
        parts.append(f'<link name="{link.name}">{_inertial(link)}{visual}</link>')
        if k == 0:
            continue
        j = k - 1
        name = JOINT_NAMES[j]
        rot = joint_frame(link)[1]
        origin = f'<origin xyz="{link.origin_xyz[0]} {link.origin_xyz[1]} {link.origin_xyz[2]}"'
        if held and name in held:
            c, s_ = math.cos(held[name]), math.sin(held[name])
            rot = rot @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
            parts.append(f'<joint name="{name}" type="fixed"><parent link="{LINKS[k - 1].name}"/>'
                         f'<child link="{link.name}"/>{origin} rpy="{_rpy(rot)}"/></joint>')
            continue
        parts.append(
            f'<joint name="{name}" type="revolute">'
            f'<parent link="{LINKS[k - 1].name}"/><child link="{link.name}"/>'
            f'{origin} rpy="{_rpy(rot)}"/>'
            f'<axis xyz="0 0 1"/>'
            f'<limit lower="{JOINT_LOWER[j]}" upper="{JOINT_UPPER[j]}" effort="{TORQUE_LIMITS[j]}" '
            f'velocity="{VELOCITY_LIMITS[j]:.6f}"/>'
            f'<dynamics damping="{JOINT_DAMPING}"/></joint>'
        )
        parts.append(
            f'<transmission name="t{j}"><type>transmission_interface/SimpleTransmission</type>'
            f'<joint name="{JOINT_NAMES[j]}"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>'
            f'<actuator name="{JOINT_NAMES[j]}_motor"/></transmission>'
        )
    # The holder: a shallow cup whose origin is the held ball's centre.
    ri = 2.0 * holder_mass / 5.0 * (ball_radius * 1.5) ** 2
    parts.append(
        f'<link name="holder"><inertial><origin xyz="0 0 {-ball_radius:.4f}"/><mass value="{holder_mass}"/>'
        f'<inertia ixx="{ri:.6g}" ixy="0" ixz="0" iyy="{ri:.6g}" iyz="0" izz="{ri:.6g}"/></inertial>'
        f'<visual><origin xyz="0 0 {-ball_radius - 0.005:.4f}"/>'
        f'<geometry><cylinder radius="{ball_radius * 1.4:.4f}" length="0.01"/></geometry>'
        '<material name="holder"><color rgba="0.2 0.4 0.8 1"/></material></visual></link>'
    )
    parts.append(
        f'<joint name="holder_weld" type="fixed"><parent link="palm_link"/><child link="holder"/>'
        f'<origin xyz="0 0 {holder_offset}" rpy="0 0 0"/></joint>'
    )
    parts.append("</robot>")
    return "\n".join(parts)
