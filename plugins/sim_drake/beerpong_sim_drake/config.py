"""Every number of the simulated scene, with where it comes from (see ``docs/scene.md``).

The configuration is a frozen dataclass; :meth:`DrakeSimConfig.to_dict` is
what the rollout store keeps (and hashes) with every run, so two runs with
equal configs are comparable.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from beerpong_core.reward import CupGeometry

__all__ = ["SurfaceConfig", "DrakeSimConfig"]


@dataclass(frozen=True)
class SurfaceConfig:
    """Contact material of one scene surface against the ball.

    ``restitution`` is the coefficient of restitution of a normal impact, the
    same at every impact speed (``contact.py``: a linear spring-dashpot);
    ``friction`` the Coulomb coefficient between the ball and this surface,
    applied as it is (no combination with a coefficient of the ball's).
    """

    restitution: float
    friction: float


@dataclass(frozen=True)
class DrakeSimConfig:
    # Revision of the scene's code: raised whenever the physics changes without a field below changing
    # (a geometry fix, a new contact law), so the stored configuration hash tells such scenes apart.
    # 1: before 2026-12-14 (no field); 2: exact restitution, liquid in the cup; 3: speed-independent restitution
    # (linear spring-dashpot contact), friction as configured, the scene of docs/scene.md "Choosing the scene".
    scene_revision: int = 3

    # --- timing (the paper: 2 s episodes; SL ran at 2 ms, we control at 1 ms)
    episode_duration: float = 2.0  # s
    control_step: float = 0.001  # s, arm plant and controller step, DMP integration step
    sample_step: float = 0.001  # s, ball trajectory sampling for the reward window and the record

    # --- robot mounting: hanging from the ceiling, arm straight down at q = 0
    base_height: float = 2.2  # m, base frame origin above the floor (docs/scene.md, "Choosing the scene")
    # Angles (rad) at which the four unused joints are held (welded): base_yaw, shoulder_yaw, wrist_yaw, palm_yaw.
    held_joints: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    # Start posture of the three active joints (shoulder_pitch, elbow, wrist_pitch), rad; the DMPs' y0.
    start_posture: tuple[float, float, float] = (0.0, 1.2, 0.0)
    # DMP movement duration (s) and the DMP constants (the paper's defaults).
    dmp_tau: float = 1.1
    dmp_alpha_y: float = 25.0
    dmp_beta_y: float = 25.0 / 4.0
    dmp_alpha_x: float = 25.0 / 4.0
    dmp_n_basis: int = 4
    dmp_goal_filter: float | None = 12.5  # alpha_g of the smooth-start DMP (None: as printed), see beerpong_core.dmp

    # --- controller: inverse-dynamics feed-forward + PD feedback (SL/robcom gains on the real WAM)
    kp: tuple[float, ...] = (200.0, 300.0, 100.0, 100.0, 10.0, 10.0, 2.5)  # N m / rad
    kd: tuple[float, ...] = (7.0, 15.0, 5.0, 2.5, 0.3, 0.3, 0.05)  # N m s / rad
    joint_limit_margin: float = math.radians(5.0)  # rad, desired positions are clipped this far inside the limits
    # What a commanded torque beyond a joint's limit means (docs/scene.md, "Torque limits"): "clip" saturates
    # the motor command and goes on (flag torque_saturated); "fail" stops the throw as a real controller's
    # torque fault would (status joint_limit, reward 0, no release).
    torque_limit_mode: str = "clip"

    # --- ball and holder
    ball_radius: float = 0.020  # m, ping-pong ball (40 mm)
    ball_mass: float = 0.0027  # kg (2.7 g)
    holder_offset: float = 0.08  # m, held ball centre from the palm frame along the tool axis
    holder_mass: float = 0.05  # kg
    # Release rule (the paper): released when ||a_ball - a_rack|| >= f_release / m_ball, where
    # a_ball = g is the acceleration the ball would have if free (see arm_phase.py for both readings).
    release_rule: str = "directional"  # "directional" (the loose-ball reading) or "norm" (the formula as printed)
    release_acceleration: float = 3.0  # m/s^2 = f_release / m_ball (8 mN of grip for the 2.7 g ball)
    # The holder's opening axis: along the palm's swing direction (world +y at q = 0), tilted up by this angle;
    # -1.4 rad points it nearly along the forearm, so the swing itself flings the ball out (docs/scene.md).
    holder_opening_tilt: float = -1.4  # rad
    # Quadratic air drag on the free ball, F = -1/2 rho C_d pi r^2 |v| v (off: the paper's SL simulator most
    # likely had none).  On, the whole flight is integrated by Drake (no closed-form parabola): slower.
    air_drag: bool = False
    air_density: float = 1.2  # kg/m^3, air at 20 C
    drag_coefficient: float = 0.47  # a smooth sphere at Reynolds numbers 1e4-1e5 (a 40 mm ball at 4-40 m/s)

    # --- scene: table, cup, floor (wam-facts: fancy_gym's beerpong table and 16 oz cups)
    table_top: float = 0.80  # m, height of the table surface
    # m, the table spans y in [1.0, 4.0] (see docs/scene.md: 2.8 left the 2.0 m cup unreachable)
    table_center_y: float = 2.5
    table_size: tuple[float, float] = (3.0, 3.0)  # m, x by y
    table_thickness: float = 0.05  # m
    # the cup's inner shape: beerpong_core.reward.CupGeometry's (one source for the scene and the reward)
    cup_bottom_radius: float = CupGeometry.bottom_radius  # m, inner radius at the bottom (0.030)
    cup_top_radius: float = CupGeometry.top_radius  # m, inner radius at the rim (0.0475: 9.5 cm across)
    cup_height: float = CupGeometry.height  # m (0.12)
    cup_wall_thickness: float = 0.003  # m
    cup_bottom_thickness: float = 0.004  # m
    cup_segments: int = 16  # the cone wall is this many flat panels
    # Liquid in the cup (a beer-pong cup holds beer): a flat surface this far above the inner bottom that
    # stops the ball (see docs/scene.md, "Liquid").  0 = an empty cup.
    cup_liquid_depth: float = 0.04  # m, a third of the cup
    cup_range: tuple[float, float] = (2.0, 3.7)  # m, cup distances (along y) the scene supports
    default_cup: float = 2.8  # m

    # Which contact is the paper's "second bounce" (beerpong_core.reward): "table_first" (the first contact must
    # be the table, else reward 0) or "every_contact" (the second contact whatever the first; before 0.2).
    bounce_reading: str = "table_first"

    # --- contact (continuous plant, linear spring-dashpot on SceneGraph's signed distances: contact_force.py)
    contact_stiffness: float = 1.0e5  # N/m, normal stiffness of every surface
    table: SurfaceConfig = field(default_factory=lambda: SurfaceConfig(restitution=0.88, friction=0.25))
    cup: SurfaceConfig = field(default_factory=lambda: SurfaceConfig(restitution=0.30, friction=0.4))
    floor: SurfaceConfig = field(default_factory=lambda: SurfaceConfig(restitution=0.70, friction=0.5))
    # the liquid's surface (used when cup_liquid_depth > 0): a ball hitting it keeps 5 % of its
    # normal speed, and friction 1 stands in for the liquid's drag on a sliding ball (docs/scene.md)
    liquid: SurfaceConfig = field(default_factory=lambda: SurfaceConfig(restitution=0.05, friction=1.0))
    stiction_tolerance: float = 0.1  # m/s, slip speed below which Coulomb friction is regularised
    integrator_accuracy: float = 1.0e-3
    max_step: float = 0.001  # s, the ball can move at most a few mm per step: no tunnelling through the 3 mm cup wall

    def __post_init__(self) -> None:
        from beerpong_core.errors import ConfigError

        if self.release_rule not in ("directional", "norm"):
            raise ConfigError(f"unknown release_rule {self.release_rule!r}", "use 'directional' or 'norm'")
        if self.release_rule == "norm" and not self.release_acceleration > 9.81:
            raise ConfigError(
                f"release_acceleration {self.release_acceleration} m/s^2 is at or below g: with the 'norm' rule "
                "the ball would leave the holder at rest", "use a threshold above 9.81 m/s^2")
        from beerpong_core.reward import BOUNCE_READINGS

        if self.bounce_reading not in BOUNCE_READINGS:
            raise ConfigError(f"unknown bounce_reading {self.bounce_reading!r}",
                              f"use one of {', '.join(BOUNCE_READINGS)}")
        if self.torque_limit_mode not in ("clip", "fail"):
            raise ConfigError(f"unknown torque_limit_mode {self.torque_limit_mode!r}", "use 'clip' or 'fail'")
        if not self.release_acceleration > 0:
            raise ConfigError(f"release_acceleration must be positive, got {self.release_acceleration}")
        room = self.cup_height - 2.0 * self.ball_radius
        if not 0.0 <= self.cup_liquid_depth <= room:
            raise ConfigError(f"cup_liquid_depth {self.cup_liquid_depth} m does not fit the cup",
                              f"use 0 (an empty cup) up to {room:.3f} m (a floating ball must stay below the rim)")
        for name in ("table", "cup", "floor", "liquid"):
            surface = getattr(self, name)
            if not 0.0 < surface.restitution <= 1.0 or not surface.friction >= 0.0:
                raise ConfigError(f"{name}: restitution {surface.restitution} and friction {surface.friction} "
                                  "are not a contact material",
                                  "use a restitution in (0, 1] (a dashpot never stops a ball dead) and a friction >= 0")
        for name in ("contact_stiffness", "stiction_tolerance", "air_density", "drag_coefficient", "ball_mass",
                     "ball_radius"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number, got {value!r}", f"set {name} > 0")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DrakeSimConfig:
        kwargs = dict(d)
        for name in ("table", "cup", "floor", "liquid"):
            if isinstance(kwargs.get(name), dict):
                kwargs[name] = SurfaceConfig(**kwargs[name])
        for f in dataclasses.fields(cls):
            if f.name in kwargs and isinstance(kwargs[f.name], list):
                kwargs[f.name] = tuple(kwargs[f.name])
        return cls(**kwargs)
