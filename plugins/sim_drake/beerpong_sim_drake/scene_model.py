"""The ball, table, floor and cup as Drake bodies and geometry, for the ball phase and for replays.

:func:`add_scene` adds them to a ``MultibodyPlant`` registered with a
``SceneGraph``: visual geometry always, collision geometry through the
``register`` callback when one is given (the ball phase's, which also records
each surface's material).  The ball phase and ``replay.py`` both build their
scene here, so a replay shows exactly the surfaces the ball bounced on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydrake.geometry import Box, Cylinder, ProximityProperties, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.tree import FixedOffsetFrame, PrismaticJoint, SpatialInertia, UnitInertia, default_model_instance

from .config import DrakeSimConfig

__all__ = ["SceneBodies", "add_scene"]

BALL_COLOUR = np.array([1.0, 0.55, 0.1, 1.0])
TABLE_COLOUR = np.array([0.55, 0.35, 0.2, 1.0])
CUP_COLOUR = np.array([0.85, 0.1, 0.1, 1.0])
LIQUID_COLOUR = np.array([0.95, 0.75, 0.2, 0.8])

#: ``register(body, pose, shape, name, surface, kind)`` registers a surface's collision geometry.
Register = Callable[[Any, RigidTransform, Any, str, Any, str], Any]


@dataclass
class SceneBodies:
    ball: Any  # RigidBody, free
    ball_geometry: Any  # GeometryId of the ball's collision sphere (None without collision geometry)
    cup_body: Any  # RigidBody on cup_joint
    cup_joint: Any  # PrismaticJoint along y: the cup's distance from the robot


def add_scene(plant, config: DrakeSimConfig, register: Register | None = None,
              model_instance=None) -> SceneBodies:
    """Add the ball, table, floor and cup to ``plant`` (before ``Finalize``); see the module docstring.

    ``model_instance``: where the ball and cup bodies go (default: the plant's default model instance).
    """
    instance = default_model_instance() if model_instance is None else model_instance
    ball, ball_geometry = _add_ball(plant, config, register is not None, instance)
    _add_table_and_floor(plant, config, register)
    cup_body, cup_joint = _add_cup(plant, config, register, instance)
    return SceneBodies(ball, ball_geometry, cup_body, cup_joint)


def _add_ball(plant, cfg: DrakeSimConfig, collision: bool, instance):
    inertia = SpatialInertia(cfg.ball_mass, np.zeros(3), UnitInertia.HollowSphere(cfg.ball_radius))
    ball = plant.AddRigidBody("ball", instance, inertia)
    gid = None
    if collision:
        gid = plant.RegisterCollisionGeometry(ball, RigidTransform(), Sphere(cfg.ball_radius), "ball",
                                              ProximityProperties())
    plant.RegisterVisualGeometry(ball, RigidTransform(), Sphere(cfg.ball_radius), "ball_visual", BALL_COLOUR)
    return ball, gid


def _add_table_and_floor(plant, cfg: DrakeSimConfig, register: Register | None) -> None:
    world = plant.world_body()
    sx, sy = cfg.table_size
    box = Box(sx, sy, cfg.table_thickness)
    pose = RigidTransform([0.0, cfg.table_center_y, cfg.table_top - cfg.table_thickness / 2])
    if register:
        register(world, pose, box, "table", cfg.table, "table")
        register(world, RigidTransform([0.0, 0.0, -0.5]), Box(20.0, 20.0, 1.0), "floor", cfg.floor, "floor")
    plant.RegisterVisualGeometry(world, pose, box, "table_visual", TABLE_COLOUR)


def _add_cup(plant, cfg: DrakeSimConfig, register: Register | None, instance):
    cup_body = plant.AddRigidBody("cup", instance, SpatialInertia(1000.0, np.zeros(3), UnitInertia.SolidSphere(0.05)))
    # cup frame: origin at the centre of the inner bottom surface
    base = RigidTransform([0.0, 0.0, cfg.table_top + cfg.cup_bottom_thickness])
    base_frame = plant.AddFrame(FixedOffsetFrame("cup_base", plant.world_frame(), base, instance))
    cup_joint = plant.AddJoint(PrismaticJoint("cup_slider", base_frame, cup_body.body_frame(), [0.0, 1.0, 0.0]))

    def surface(pose, shape, name, material, kind, colour) -> None:
        if register:
            register(cup_body, pose, shape, name, material, kind)
        plant.RegisterVisualGeometry(cup_body, pose, shape, f"{name}_visual", colour)

    bottom = Cylinder(cfg.cup_bottom_radius + cfg.cup_wall_thickness, cfg.cup_bottom_thickness)
    surface(RigidTransform([0.0, 0.0, -cfg.cup_bottom_thickness / 2]), bottom, "cup_bottom", cfg.cup, "cup_bottom",
            CUP_COLOUR)
    rb, rt, h, t = cfg.cup_bottom_radius, cfg.cup_top_radius, cfg.cup_height, cfg.cup_wall_thickness
    n = cfg.cup_segments
    tilt = math.atan2(rt - rb, h)
    slant = math.hypot(h, rt - rb)
    r_mid = 0.5 * (rb + rt)
    width = 2.0 * math.pi * (r_mid + t) / n * 1.05
    panel = Box(t, width, slant)
    for k in range(n):
        phi = 2.0 * math.pi * k / n
        # panel frame: x radial (outward), y tangential, z along the slant
        rot = RotationMatrix.MakeZRotation(phi) @ RotationMatrix.MakeYRotation(tilt)
        centre = np.array([math.cos(phi), math.sin(phi), 0.0]) * (r_mid + t / 2 / math.cos(tilt)) + [0, 0, h / 2]
        surface(RigidTransform(rot, centre), panel, f"cup_wall_{k}", cfg.cup, "cup_wall", CUP_COLOUR)
    if cfg.cup_liquid_depth > 0.0:
        # The liquid: a cylinder filling the cup to cup_liquid_depth, whose top is the surface.  A contact
        # surface, not a fluid (docs/scene.md, "Liquid").  The cup's bottom radius: a cylinder as wide as the
        # wall at the surface would poke out through the cone's wall below it; the ring left at the surface
        # (6 mm at 4 cm depth) is far narrower than the ball.
        depth = cfg.cup_liquid_depth
        surface(RigidTransform([0.0, 0.0, depth / 2]), Cylinder(cfg.cup_bottom_radius, depth), "cup_liquid",
                cfg.liquid, "cup_liquid", LIQUID_COLOUR)
    return cup_body, cup_joint
