"""Phase 2: the free ball flies, bounces on the table and lands in (or misses) the cup.

A *continuous* ``MultibodyPlant`` (``time_step = 0``) with ``SceneGraph``
holds the ball (a free sphere), the table, the cup and the floor, with point
contact and Hunt-Crossley dissipation, integrated by Drake's error-controlled
RK3.  A continuous plant gives textbook Hunt-Crossley bounces, so the
dissipation from ``contact.dissipation_for(e, v_ref)`` gives the configured
restitution ``e`` at the impact speed ``v_ref`` (a discrete plant at a 1 ms
step loses most of the bounce energy whatever the solver).

The cup stands on a prismatic joint along ``y`` whose position is set per
rollout, so one diagram serves every cup position; it has a mass of 1000 kg,
so a 2.7 g ball moves it by less than 2e-5 m/s (no measurable effect).

**Event-driven integration.**  Every derivative evaluation of the plant costs
~20 us (the contact queries), and the error-controlled integrator needs a
step of at most ``max_step`` in flight so as not to step through the 3 mm cup
wall; a 2 s flight would cost ~50 ms.  Far from every surface the ball is a
projectile (no drag is modelled), whose exact solution is a parabola, which
RK3 would reproduce to rounding error.  So the flight is advanced in closed
form until the ball comes within ``zone_margin`` (1 cm) of a surface's
bounding shape (table box, floor, cup cylinder), found by sampling the
parabola every 0.5 ms (the ball moves < 5 mm per sample, less than the
margin), and Drake integrates from there until the ball is out of every zone
again.  All contact physics is Drake's; what is skipped is integrating
``x'' = g`` numerically.

Bounce events come from the integrator's own steps inside the zones: the
dense output (a cubic Hermite spline through every step) is evaluated at the
step times; in flight the only acceleration is gravity, which RK3 integrates
exactly, so a step whose velocity change differs from ``g dt`` by more than
1 m/s^2 dt (and 1e-4 m/s) is in contact.  Each run of contact steps that
follows at least 2 ms of flight is one bounce, timed and placed at its first
contact step, and named by a SceneGraph penetration query in its middle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import AddContactMaterial, CollisionFilterDeclaration, GeometrySet, Box, Cylinder, ProximityProperties, Sphere
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, ContactModel, CoulombFriction
from pydrake.multibody.tree import FixedOffsetFrame, PrismaticJoint, SpatialInertia, UnitInertia
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator as DrakeSimulator
from pydrake.systems.framework import DiagramBuilder

from beerpong_core.reward import CupGeometry, success_possible
from beerpong_core.rollout import Bounce

from .arm_phase import GRAVITY
from .config import DrakeSimConfig, SurfaceConfig
from .contact import dissipation_for

__all__ = ["BallPhase", "BallResult"]

CONTACT_ACCEL = 1.0  # m/s^2: a step with non-gravitational acceleration above this is in contact
CONTACT_DV = 1e-4  # m/s: ... and a non-gravitational velocity change above this
SCAN_STEP = 0.0005  # s, sampling of the closed-form flight when looking for the next zone
MIN_FLIGHT = 0.002  # s of flight that separates two bounces
REWARD_WINDOW_AFTER = 0.004  # s the reward looks past the second bounce (beerpong_core.reward)


@dataclass
class BallResult:
    times: np.ndarray  # (n,) sample times, s
    positions: np.ndarray  # (n, 3) ball centre, m
    bounces: tuple[Bounce, ...]
    final_position: np.ndarray  # (3,)
    end_time: float
    in_cup: bool
    solver_failed: bool = False


class BallPhase:
    """Builds the ball-and-scene diagram once; :meth:`run` simulates one flight."""

    def __init__(self, config: DrakeSimConfig, chunk: float = 0.01, zone_margin: float = 0.01) -> None:
        self.config = config
        self.chunk = chunk
        self.zone_margin = zone_margin
        self.cup = CupGeometry(config.cup_bottom_radius, config.cup_top_radius, config.cup_height)
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        plant.set_contact_model(ContactModel.kPoint)
        plant.set_stiction_tolerance(config.stiction_tolerance)
        self.plant, self.scene_graph = plant, scene_graph
        self._geometry_body: dict = {}
        self._add_ball()
        self._add_table_and_floor()
        self._add_cup()
        plant.Finalize()
        # only the ball collides: the cup (a body on its slider) must not touch the table or the floor
        others = [gid for gid, body in self._geometry_body.items()]
        scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeWithin(GeometrySet(others)))
        self.diagram = builder.Build()
        self.simulator = DrakeSimulator(self.diagram)
        self.integrator = ResetIntegratorFromFlags(self.simulator, "runge_kutta3", config.max_step)
        self.context = self.simulator.get_mutable_context()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        self._query_port = plant.get_geometry_query_input_port()
        # a context of its own for naming bounces: queries never touch the simulation's state
        self._query_root = self.diagram.CreateDefaultContext()
        self._query_context = plant.GetMyMutableContextFromRoot(self._query_root)

    # ------------------------------------------------------------------ scene
    def _dissipation(self, surface: SurfaceConfig) -> float:
        """Per-geometry dissipation so that the ball-surface pair has the configured restitution.

        Drake combines two point-contact dissipations weighted by the other
        geometry's stiffness; with equal stiffness the pair's dissipation is
        the mean of both.
        """
        pair = dissipation_for(surface.restitution, self.config.restitution_speed)
        return max(0.0, 2.0 * pair - self._ball_dissipation)

    def _props(self, dissipation: float, friction: float) -> ProximityProperties:
        props = ProximityProperties()
        AddContactMaterial(dissipation=dissipation, point_stiffness=self.config.contact_stiffness,
                           friction=CoulombFriction(friction, friction), properties=props)
        return props

    def _add_ball(self) -> None:
        cfg, plant = self.config, self.plant
        inertia = SpatialInertia(cfg.ball_mass, np.zeros(3), UnitInertia.HollowSphere(cfg.ball_radius))
        self.ball = plant.AddRigidBody("ball", inertia)
        # the ball's own dissipation: the table's pair value, so ball-table gets exactly the table's
        self._ball_dissipation = dissipation_for(cfg.table.restitution, cfg.restitution_speed)
        gid = plant.RegisterCollisionGeometry(self.ball, RigidTransform(), Sphere(cfg.ball_radius), "ball",
                                              self._props(self._ball_dissipation, cfg.table.friction))
        plant.RegisterVisualGeometry(self.ball, RigidTransform(), Sphere(cfg.ball_radius), "ball_visual",
                                     np.array([1.0, 0.55, 0.1, 1.0]))
        self._ball_geometry = gid

    def _add_table_and_floor(self) -> None:
        cfg, plant = self.config, self.plant
        world = plant.world_body()
        sx, sy = cfg.table_size
        box = Box(sx, sy, cfg.table_thickness)
        pose = RigidTransform([0.0, cfg.table_center_y, cfg.table_top - cfg.table_thickness / 2])
        gid = plant.RegisterCollisionGeometry(world, pose, box, "table",
                                              self._props(self._dissipation(cfg.table), cfg.table.friction))
        plant.RegisterVisualGeometry(world, pose, box, "table_visual", np.array([0.55, 0.35, 0.2, 1.0]))
        self._geometry_body[gid] = "table"
        floor = Box(20.0, 20.0, 1.0)
        gid = plant.RegisterCollisionGeometry(world, RigidTransform([0.0, 0.0, -0.5]), floor, "floor",
                                              self._props(self._dissipation(cfg.floor), cfg.floor.friction))
        self._geometry_body[gid] = "floor"

    def _add_cup(self) -> None:
        cfg, plant = self.config, self.plant
        cup_body = plant.AddRigidBody("cup", SpatialInertia(1000.0, np.zeros(3), UnitInertia.SolidSphere(0.05)))
        self.cup_body = cup_body
        # cup frame: origin at the centre of the inner bottom surface
        base = RigidTransform([0.0, 0.0, cfg.table_top + cfg.cup_bottom_thickness])
        base_frame = plant.AddFrame(FixedOffsetFrame("cup_base", plant.world_frame(), base))
        self.cup_joint = plant.AddJoint(PrismaticJoint("cup_slider", base_frame, cup_body.body_frame(), [0.0, 1.0, 0.0]))
        props = self._props(self._dissipation(cfg.cup), cfg.cup.friction)
        colour = np.array([0.85, 0.1, 0.1, 1.0])
        bottom = Cylinder(cfg.cup_bottom_radius + cfg.cup_wall_thickness, cfg.cup_bottom_thickness)
        pose = RigidTransform([0.0, 0.0, -cfg.cup_bottom_thickness / 2])
        gid = plant.RegisterCollisionGeometry(cup_body, pose, bottom, "cup_bottom", props)
        plant.RegisterVisualGeometry(cup_body, pose, bottom, "cup_bottom_visual", colour)
        self._geometry_body[gid] = "cup_bottom"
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
            pose = RigidTransform(rot, centre)
            gid = plant.RegisterCollisionGeometry(cup_body, pose, panel, f"cup_wall_{k}", props)
            plant.RegisterVisualGeometry(cup_body, pose, panel, f"cup_wall_visual_{k}", colour)
            self._geometry_body[gid] = "cup_wall"
        if cfg.cup_liquid_depth > 0.0:
            self._add_liquid(cup_body)

    def _add_liquid(self, cup_body) -> None:
        """The liquid: a cylinder filling the cup to ``cup_liquid_depth``, whose top is the surface.

        A contact surface, not a fluid: a ball hitting it keeps a few per cent
        of its normal speed (``config.liquid``) and its friction stops the
        ball sliding.  See docs/scene.md ("Liquid") for why and what it leaves
        out.
        """
        cfg, plant = self.config, self.plant
        depth = cfg.cup_liquid_depth
        # the cup's bottom radius: a cylinder as wide as the wall at the surface would poke out through the
        # cone's wall below it; the ring left at the surface (6 mm at 4 cm depth) is far narrower than the ball
        pose = RigidTransform([0.0, 0.0, depth / 2])
        shape = Cylinder(cfg.cup_bottom_radius, depth)
        props = self._props(self._dissipation(cfg.liquid), cfg.liquid.friction)
        gid = plant.RegisterCollisionGeometry(cup_body, pose, shape, "cup_liquid", props)
        plant.RegisterVisualGeometry(cup_body, pose, shape, "cup_liquid_visual", np.array([0.95, 0.75, 0.2, 0.8]))
        self._geometry_body[gid] = "cup_liquid"

    # ------------------------------------------------------------------ zones
    def _in_zone(self, p: np.ndarray, cup_position: np.ndarray) -> np.ndarray:
        """(n,) whether ball centres ``p`` (n, 3) are within ``zone_margin`` of a surface's bounding shape."""
        cfg = self.config
        reach = cfg.ball_radius + self.zone_margin
        sx, sy = cfg.table_size
        table = ((np.abs(p[:, 0]) <= sx / 2 + reach) & (np.abs(p[:, 1] - cfg.table_center_y) <= sy / 2 + reach)
                 & (p[:, 2] <= cfg.table_top + reach) & (p[:, 2] >= cfg.table_top - cfg.table_thickness - reach))
        floor = p[:, 2] <= reach
        rel = p - cup_position
        cup_r = cfg.cup_top_radius + 2 * cfg.cup_wall_thickness + reach
        cup = (np.hypot(rel[:, 0], rel[:, 1]) <= cup_r) & (rel[:, 2] <= cfg.cup_height + reach)
        return table | floor | cup

    def _next_zone_entry(self, t: float, p: np.ndarray, v: np.ndarray, cup_position: np.ndarray,
                         t_end: float) -> float:
        """The first sample time >= ``t`` at which the closed-form flight is in a zone (``t_end`` if none)."""
        n = int(math.ceil((t_end - t) / SCAN_STEP)) + 1
        dt = np.minimum(np.arange(n) * SCAN_STEP, t_end - t)  # (n,)
        pts = p + dt[:, None] * v + 0.5 * dt[:, None] ** 2 * GRAVITY  # (n, 3)
        hit = np.flatnonzero(self._in_zone(pts, cup_position))
        return t + float(dt[hit[0]]) if hit.size else t_end

    # ------------------------------------------------------------------ run
    def _settled(self, p: np.ndarray, v: np.ndarray, cup_position: np.ndarray) -> bool:
        """Whether the ball can no longer enter or leave the cup (from its state alone)."""
        cfg = self.config
        speed = float(np.linalg.norm(v))
        if self.cup.contains(p, cup_position, cfg.ball_radius):
            # inside, and too slow to climb over the rim
            return speed**2 / (2 * 9.81) < (cfg.cup_height - (p[2] - cup_position[2]))
        if p[2] < cfg.table_top - 0.05:
            return True  # fell off the table; it cannot reach the cup any more
        # outside the cup and moving away from its axis: only friction acts sideways, so it never comes back
        rel = p[:2] - cup_position[:2]
        outside = float(np.hypot(*rel)) > cfg.cup_top_radius + 2 * cfg.cup_wall_thickness + cfg.ball_radius
        return outside and float(rel @ v[:2]) >= 0.0

    def _set_ball(self, t: float, p: np.ndarray, rot: RotationMatrix, v: np.ndarray, w: np.ndarray) -> None:
        self.context.SetTime(t)
        self.plant.SetFreeBodyPose(self.plant_context, self.ball, RigidTransform(rot, p))
        self.plant.SetFreeBodySpatialVelocity(self.plant_context, self.ball, SpatialVelocity(w, v))

    def _ball_state(self) -> tuple[np.ndarray, RotationMatrix, np.ndarray, np.ndarray]:
        pose = self.plant.EvalBodyPoseInWorld(self.plant_context, self.ball)
        vel = self.plant.EvalBodySpatialVelocityInWorld(self.plant_context, self.ball)
        return (np.array(pose.translation()), RotationMatrix(pose.rotation()), np.array(vel.translational()),
                np.array(vel.rotational()))

    def run(self, t0: float, position: np.ndarray, velocity: np.ndarray, angular_velocity: np.ndarray,
            cup_position: np.ndarray, t_end: float) -> BallResult:
        self.cup_joint.set_translation(self.plant_context, float(cup_position[1]))
        self.cup_joint.set_translation_rate(self.plant_context, 0.0)
        t, p, v, w = float(t0), np.array(position, float), np.array(velocity, float), np.array(angular_velocity, float)
        rot = RotationMatrix()
        flights: list[tuple[float, float, np.ndarray, np.ndarray]] = []  # closed-form pieces (t_a, t_b, p_a, v_a)
        denses: list = []  # Drake's dense outputs inside zones
        bounces: list[Bounce] = []
        failed = False
        while t < t_end - 1e-12:
            t_hit = self._next_zone_entry(t, p, v, cup_position, t_end)
            if t_hit > t:
                dt = t_hit - t
                flights.append((t, t_hit, p.copy(), v.copy()))
                p = p + dt * v + 0.5 * dt**2 * GRAVITY
                v = v + dt * GRAVITY
                angle = float(np.linalg.norm(w)) * dt  # a free sphere spins at constant angular velocity
                if angle > 0.0:
                    rot = RotationMatrix(AngleAxis(angle, w / np.linalg.norm(w))) @ rot
                t = t_hit
                if t >= t_end - 1e-12:
                    break
            try:
                t, p, rot, v, w, dense = self._integrate_zone(t, p, rot, v, w, cup_position, t_end, denses)
            except RuntimeError:
                failed = True
                break
            denses.append(dense)
            if self._decided(denses, t, p, v, cup_position):
                break
        bounces = self._bounces(denses, cup_position)
        return self._result(t0, t, p, flights, denses, bounces, cup_position, failed)

    def _decided(self, denses: list, t: float, p: np.ndarray, v: np.ndarray, cup_position: np.ndarray) -> bool:
        """Whether nothing the rollout's record depends on can change any more.

        The reward is fixed once the window after the second bounce has
        passed.  Success is still open only while the first bounce was on the
        table and every later one on the cup
        (:func:`beerpong_core.reward.success_possible`); then the run goes on
        until the ball has settled (in the cup, or out of reach).  With fewer than two
        bounces, only a ball at rest ends the run early.
        """
        bounces = self._bounces(denses, cup_position)
        if len(bounces) < 2 or t < bounces[1].time + REWARD_WINDOW_AFTER:
            return len(bounces) < 2 and self._settled(p, v, cup_position) and float(np.linalg.norm(v)) < 0.05
        return not success_possible(bounces) or self._settled(p, v, cup_position)

    def _integrate_zone(self, t, p, rot, v, w, cup_position, t_end, previous):
        """Drake integration from inside a zone until the ball leaves every zone, settles, or the episode ends."""
        cfg = self.config
        self._set_ball(t, p, rot, v, w)
        integrator = self.integrator
        # Reset() forgets the last step size (bit-identical reruns) but also the settings, so apply them after it
        integrator.Reset()
        integrator.set_target_accuracy(cfg.integrator_accuracy)
        integrator.set_maximum_step_size(cfg.max_step)
        self.simulator.Initialize()
        integrator.StartDenseIntegration()
        try:
            while self.context.get_time() < t_end - 1e-12:
                self.simulator.AdvanceTo(min(self.context.get_time() + self.chunk, t_end))
                p, rot, v, w = self._ball_state()
                if not self._in_zone(p[None, :], cup_position)[0]:
                    break
                if self._decided(previous + [integrator.get_dense_output()], self.context.get_time(), p, v,
                                 cup_position):
                    break
        finally:
            dense = integrator.StopDenseIntegration()
        return self.context.get_time(), p, rot, v, w, dense

    # ------------------------------------------------------- post-processing
    def _ball_rows(self) -> tuple[slice, slice]:
        """Rows of the ball's position and velocity in the plant's state vector."""
        nq = self.plant.num_positions()
        pos = self.ball.floating_positions_start()
        vel = nq + self.ball.floating_velocities_start_in_v()
        return slice(pos + 4, pos + 7), slice(vel + 3, vel + 6)

    def _contact_runs(self, dense) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
        """Step times (m,), ball positions (m, 3) and the (first, last) step index of each contact run."""
        times = np.asarray(dense.get_segment_times())  # (m,)
        pos_rows, vel_rows = self._ball_rows()
        states = dense.vector_values(times)  # (n_state, m)
        p = states[pos_rows].T  # (m, 3)
        v = states[vel_rows].T
        dt = np.diff(times)
        residual = np.linalg.norm(np.diff(v, axis=0) - dt[:, None] * GRAVITY, axis=1)  # (m - 1,)
        contact = (residual > CONTACT_DV) & (residual > CONTACT_ACCEL * dt)
        runs: list[tuple[int, int]] = []
        for k in np.flatnonzero(contact):
            if runs and times[k] - times[runs[-1][1] + 1] < MIN_FLIGHT:
                runs[-1] = (runs[-1][0], int(k))
            else:
                runs.append((int(k), int(k)))
        return times, p, runs

    def _bounces(self, denses: list, cup_position: np.ndarray) -> list[Bounce]:
        """All bounces in the dense outputs so far, in order."""
        events: list[tuple[float, np.ndarray, np.ndarray]] = []  # (time, first position, middle position)
        last_end = -np.inf
        for dense in denses:
            if dense is None or dense.get_number_of_segments() < 1:
                continue
            times, p, runs = self._contact_runs(dense)
            for a, b in runs:
                if events and times[a] - last_end < MIN_FLIGHT:
                    last_end = times[b + 1]
                    continue  # the same contact, continued across two zone integrations
                events.append((float(times[a]), p[a], p[(a + b + 1) // 2]))
                last_end = times[b + 1]
        return [Bounce(time=tm, position=pa, body=self._body_of_contact(pm, cup_position)) for tm, pa, pm in events]

    def _body_of_contact(self, p_ball: np.ndarray, cup_position: np.ndarray) -> str:
        """Name the body the ball touches at position ``p_ball`` with a SceneGraph query."""
        plant, qctx = self.plant, self._query_context
        plant.SetFreeBodyPose(qctx, self.ball, RigidTransform(p_ball))
        self.cup_joint.set_translation(qctx, float(cup_position[1]))
        query = self._query_port.Eval(qctx)
        best, depth = "other", -1.0
        for pen in query.ComputePointPairPenetration():
            other = pen.id_B if pen.id_A == self._ball_geometry else pen.id_A
            if pen.depth > depth and other in self._geometry_body:
                best, depth = self._geometry_body[other], pen.depth
        if best == "cup_wall" and p_ball[2] - cup_position[2] > self.config.cup_height - 0.5 * self.config.ball_radius:
            best = "cup_rim"
        return best

    def _result(self, t0, t_stop, p_final, flights, denses, bounces, cup_position, failed) -> BallResult:
        cfg = self.config
        step = cfg.sample_step
        k0 = math.ceil(t0 / step - 1e-9)
        grid = np.arange(k0, math.floor(t_stop / step + 1e-9) + 1) * step  # (n,)
        samples = np.full((grid.size, 3), np.nan)
        for t_a, t_b, p_a, v_a in flights:
            sel = (grid >= t_a) & (grid <= t_b)
            dt = grid[sel] - t_a
            samples[sel] = p_a + dt[:, None] * v_a + 0.5 * dt[:, None] ** 2 * GRAVITY
        pos_rows, _ = self._ball_rows()
        for dense in denses:
            if dense.get_number_of_segments() < 1:
                continue
            sel = (grid >= dense.start_time()) & (grid <= dense.end_time())
            if sel.any():
                samples[sel] = dense.vector_values(grid[sel])[pos_rows].T
        keep = ~np.isnan(samples[:, 0])
        in_cup = self.cup.contains(p_final, cup_position, cfg.ball_radius)
        return BallResult(grid[keep], samples[keep], tuple(bounces), np.array(p_final), float(t_stop), in_cup, failed)
