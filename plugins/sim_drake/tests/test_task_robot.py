"""The Drake simulator's Task carries the robot as the plant is built: the kinematic chain, the holder and its
release rule, the policy, gravity and the control step, read from the configuration (not copies of its numbers).

Forward kinematics from the Task alone (a product of the chain's transforms, written out here) must give Drake's
holder pose and opening, also with held joints away from zero, another mounting and another holder.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.drake
pytest.importorskip("pydrake")

from beerpong_core.task import Task  # noqa: E402
from beerpong_core.testing import _check_task_robot, check_simulator_task  # noqa: E402
from beerpong_sim_drake.arm_phase import ArmPhase  # noqa: E402
from beerpong_sim_drake.config import DrakeSimConfig  # noqa: E402
from beerpong_sim_drake.simulator import DrakeWamSimulator  # noqa: E402


def holder_pose(task: Task, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The held ball's centre and the holder's opening in the world, from the task's chain only."""
    def frame(xyz, rotation):
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = rotation, xyz
        return t

    def turn(axis, angle):
        a = np.asarray(axis)
        k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        t = np.eye(4)
        t[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
        return t

    chain = task.robot
    x = frame(chain.base_xyz, chain.base_rotation)
    active = iter(q)
    for joint in chain.joints:
        x = x @ frame(joint.xyz, joint.rotation) @ turn(joint.axis, next(active) if joint.active else joint.held)
    x = x @ frame(chain.tool_xyz, chain.tool_rotation)
    return x[:3, 3], x[:3, :3] @ np.asarray(task.holder.opening)


def test_the_task_describes_the_robot_of_the_configuration(drake_sim):
    task = drake_sim.task()
    c = drake_sim.sim_config
    assert task.knows_robot and task.policy == drake_sim.policy and task.control_step == c.control_step
    assert task.robot.active_names == drake_sim.policy.joint_names
    assert [j.held for j in task.robot.joints if not j.active] == list(c.held_joints)
    assert task.holder.release_rule == c.release_rule and task.holder.release_threshold == c.release_acceleration
    assert task.robot.tool_xyz == (0.0, 0.0, c.holder_offset) and task.robot.base_xyz[2] == c.base_height
    assert np.allclose(task.gravity, (0.0, 0.0, -9.81))
    # the chain's limits are those the simulator clips the desired motion at
    _, q, _, _, flags = drake_sim.desired_trajectory(np.concatenate([np.array(task.robot.upper) + 0.5, np.zeros(12)]))
    assert "position_clipped" in flags and np.allclose(q.max(axis=0), task.robot.upper)
    json.dumps(task.to_dict())
    check_simulator_task(drake_sim)


@pytest.mark.parametrize("settings", [
    {},
    {"held_joints": (0.2, -0.3, 0.4, 0.5), "holder_opening_tilt": -0.9, "base_height": 2.5, "holder_offset": 0.1,
     "start_posture": (0.1, 1.0, 0.2), "release_rule": "norm", "release_acceleration": 12.0},
])
def test_forward_kinematics_from_the_task_match_the_drake_arm(settings):
    sim = DrakeWamSimulator(DrakeSimConfig(**settings))
    task = sim.task()
    arm = ArmPhase(sim.sim_config)
    q = np.random.default_rng(1).uniform(-1.5, 1.5, (5, 3))
    position, opening = arm.holder_poses(q)
    for i in range(len(q)):
        p, n = holder_pose(task, q[i])
        assert np.allclose(p, position[i], atol=1e-8) and np.allclose(n, opening[i], atol=1e-8)
    assert task.policy.start == tuple(sim.sim_config.start_posture)
    assert task.holder.release_rule == sim.sim_config.release_rule


def test_the_kits_task_check_catches_an_inconsistent_robot(drake_sim):
    import dataclasses

    task = drake_sim.task()
    outside = dataclasses.replace(task.policy, start=(5.0, 1.2, 0.0))
    with pytest.raises(AssertionError, match="above the chain's upper limits"):
        _check_task_robot(dataclasses.replace(task, policy=outside), drake_sim)
