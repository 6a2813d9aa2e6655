"""A throw as a self-contained HTML animation: Drake's Meshcat recording of the whole scene.

:func:`record_html` draws the WAM (the arm phase's URDF, visuals only), the
holder, the ball, the table and the cup (``scene_model.add_scene``, the
surfaces the ball phase bounces the ball on) in one visual-only plant, poses
it at every frame and records the frames with ``MeshcatVisualizer``;
``Meshcat.StaticHtml`` returns the page, which embeds the Meshcat viewer and
the animation and opens offline.  Meshcat serves on a local port only while
the page is made.

The ball sits in the holder until release (the holder's origin is the held
ball's centre), then follows the rollout's recorded trajectory; its path is
drawn as a line, its bounces as small spheres.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from beerpong_core.rollout import Rollout

from .arm_phase import HELD, mount_pose
from .config import DrakeSimConfig
from .scene_model import add_scene
from .wam_model import JOINT_NAMES, wam_urdf

__all__ = ["record_html"]

PATH_COLOUR = Rgba(1.0, 0.55, 0.1, 1.0)
BOUNCE_COLOUR = Rgba(0.1, 0.3, 0.9, 1.0)


def record_html(config: DrakeSimConfig, rollout: Rollout, motion, *, fps: float = 50.0) -> str:
    """The HTML page of ``rollout``'s throw; ``motion`` is the simulator's ``Motion`` of the same throw."""
    if motion is None:
        raise ValueError("this rollout was not simulated (invalid parameters or a solver failure): nothing to draw")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    held = {JOINT_NAMES[j]: angle for j, angle in zip(HELD, config.held_joints, strict=True)}
    Parser(plant).AddModelsFromString(
        wam_urdf(config.holder_offset, config.holder_mass + config.ball_mass, config.ball_radius, held), "urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"), mount_pose(config))
    scene = add_scene(plant, config, model_instance=plant.AddModelInstance("scene"))
    plant.Finalize()
    meshcat = Meshcat(MeshcatParams(host="localhost"))
    try:
        visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                                    MeshcatVisualizerParams(publish_period=1.0 / fps))
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        plant_context = plant.GetMyMutableContextFromRoot(context)
        holder = plant.GetBodyByName("holder")
        scene.cup_joint.set_translation(plant_context, float(rollout.cup_position[1]))
        arm_q = _arm_angles(motion)  # (n, 3) on motion.t
        traj = rollout.ball_trajectory  # (m, 4) after release, or None
        release = rollout.release_time if np.isfinite(rollout.release_time) else np.inf
        t_end = float(rollout.end_time) if np.isfinite(rollout.end_time) else float(motion.t[-1])
        visualizer.StartRecording(set_transforms_while_recording=False)
        for t in np.arange(0.0, t_end + 0.5 / fps, 1.0 / fps):
            context.SetTime(float(t))
            q = np.array([np.interp(t, motion.t, arm_q[:, j]) for j in range(3)])
            plant.SetPositions(plant_context, plant.GetModelInstanceByName("wam"), q)
            if t < release or traj is None or len(traj) == 0:
                pose = holder.EvalPoseInWorld(plant_context)
                plant.SetFreeBodyPose(plant_context, scene.ball, RigidTransform(pose.translation()))
            else:
                p = [np.interp(t, traj[:, 0], traj[:, k]) for k in (1, 2, 3)]
                plant.SetFreeBodyPose(plant_context, scene.ball, RigidTransform(p))
            diagram.ForcedPublish(context)
        visualizer.StopRecording()
        visualizer.PublishRecording()
        if traj is not None and len(traj) > 1:
            meshcat.SetLine("/path", np.asarray(traj[:, 1:4], dtype=float).T, 2.0, PATH_COLOUR)
        for i, b in enumerate(rollout.bounces):
            meshcat.SetObject(f"/bounces/{i}", Sphere(0.012), BOUNCE_COLOUR)
            meshcat.SetTransform(f"/bounces/{i}", RigidTransform(b.position))
        cup_y = float(rollout.cup_position[1])
        meshcat.SetCameraPose(camera_in_world=[3.2, 0.45 * cup_y, 1.9],
                              target_in_world=[0.0, 0.45 * cup_y, 1.1])
        return meshcat.StaticHtml()
    finally:
        del meshcat


def _arm_angles(motion) -> np.ndarray:
    """(n, 3) the arm's angles on ``motion.t``: simulated while there are samples, desired after."""
    q = np.array(motion.q_desired, dtype=float)
    sim = motion.q_simulated
    if sim is not None and len(sim):
        q[: len(sim)] = sim
    return q
