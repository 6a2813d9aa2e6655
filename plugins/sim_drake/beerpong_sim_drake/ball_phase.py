"""Phase 2: the free ball flies, bounces on the table and lands in (or misses) the cup.

A *continuous* ``MultibodyPlant`` (``time_step = 0``) with ``SceneGraph``
holds the ball (a free sphere), the table, the cup and the floor, integrated
by Drake's error-controlled RK3 (a discrete plant at a 1 ms step loses most
of the bounce energy whatever the solver).  The contact forces come from
``contact_force.BallContactForce``: a linear spring-dashpot on SceneGraph's
signed distances, whose restitution is the configured one at every impact
speed (``contact.py`` says why not Drake's Hunt-Crossley point contact), and
Coulomb friction with each surface's own coefficient (Drake's point contact
would combine it with the ball's).

The cup stands on a prismatic joint along ``y`` whose position is set per
rollout, so one diagram serves every cup position; it has a mass of 1000 kg,
so a 2.7 g ball moves it by less than 2e-5 m/s (no measurable effect).

**Event-driven integration.**  Every derivative evaluation of the plant costs
~20 us (the contact queries), and the error-controlled integrator needs a
step of at most ``max_step`` in flight so as not to step through the 3 mm cup
wall; a 2 s flight would cost ~50 ms.  Far from every surface the ball is a
projectile (without ``air_drag``), whose exact solution is a parabola, which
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
contact step, and named by the geometry the ball touches at the first of its
steps where it touches one (a ball settling on the liquid makes hops of a few
micrometres that merge into one run: its middle step may be in the air).
With ``air_drag`` the flight is no parabola, Drake integrates all of it, and
the drag's own deceleration at each step is subtracted before the test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, ProximityProperties
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, ContactModel
from pydrake.systems.analysis import ResetIntegratorFromFlags
from pydrake.systems.analysis import Simulator as DrakeSimulator
from pydrake.systems.framework import DiagramBuilder

from beerpong_core.reward import CupGeometry, success_possible
from beerpong_core.rollout import Bounce

from .arm_phase import GRAVITY
from .config import DrakeSimConfig, SurfaceConfig
from .contact import damping_for
from .contact_force import BallContactForce, Material
from .scene_model import add_scene

__all__ = ["BallPhase", "BallResult"]

CONTACT_ACCEL = 1.0  # m/s^2: a step with non-gravitational acceleration above this is in contact
CONTACT_DV = 1e-4  # m/s: ... and a non-gravitational velocity change above this
SCAN_STEP = 0.0005  # s, sampling of the closed-form flight when looking for the next zone
MIN_FLIGHT = 0.002  # s of flight that separates two bounces
REWARD_WINDOW_AFTER = 0.004  # s the reward looks past the second bounce (beerpong_core.reward)
REST_SPEED = 0.05  # m/s: a ball leaving the table or floor slower than this is taken to rest or roll there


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
        self.plant, self.scene_graph = plant, scene_graph
        self._geometry_body: dict = {}  # GeometryId -> body name of every surface
        self._materials: dict = {}  # GeometryId -> Material
        scene = add_scene(plant, config, self._register)
        self.ball, self._ball_geometry = scene.ball, scene.ball_geometry
        self.cup_body, self.cup_joint = scene.cup_body, scene.cup_joint
        plant.Finalize()
        # Drake computes no contact at all: the force element below applies the ball's (the cup, a body on its
        # slider, must not touch the table or the floor either)
        scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeWithin(GeometrySet([*self._geometry_body, self._ball_geometry])))
        drag = (0.5 * config.air_density * config.drag_coefficient * math.pi * config.ball_radius**2
                if config.air_drag else 0.0)
        self._drag_per_mass = drag / config.ball_mass  # 1/m: the drag's deceleration is this times |v| v
        self.contact = builder.AddSystem(BallContactForce(plant, self.ball, self._materials, config.ball_radius,
                                                          config.stiction_tolerance, drag))
        builder.Connect(plant.get_state_output_port(), self.contact.state_input())
        builder.Connect(scene_graph.get_query_output_port(), self.contact.query_input())
        builder.Connect(self.contact.get_output_port(), plant.get_applied_spatial_force_input_port())
        self.diagram = builder.Build()
        self.simulator = DrakeSimulator(self.diagram)
        self.integrator = ResetIntegratorFromFlags(self.simulator, "runge_kutta3", config.max_step)
        self.context = self.simulator.get_mutable_context()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        self._query_port = plant.get_geometry_query_input_port()
        # a context of its own for naming bounces: queries never touch the simulation's state
        self._query_root = self.diagram.CreateDefaultContext()
        self._query_context = plant.GetMyMutableContextFromRoot(self._query_root)
        # Within one run, what the bounce search (called every chunk) has computed before: the states at a dense
        # output's step times, by its start time, and the body each contact run touches, by its positions.
        self._step_states: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._contact_names: dict[bytes, str] = {}

    # ------------------------------------------------------------------ scene
    def _register(self, body, pose: RigidTransform, shape, name: str, surface: SurfaceConfig, kind: str):
        """Register a surface's collision geometry (for the distance queries) and its material."""
        cfg = self.config
        gid = self.plant.RegisterCollisionGeometry(body, pose, shape, name, ProximityProperties())
        self._geometry_body[gid] = kind
        self._materials[gid] = Material(cfg.contact_stiffness,
                                        damping_for(surface.restitution, cfg.contact_stiffness, cfg.ball_mass),
                                        surface.friction)
        return gid

    # ------------------------------------------------------------------ zones
    def _in_zone(self, p: np.ndarray, cup_position: np.ndarray) -> np.ndarray:
        """(n,) whether ball centres ``p`` (n, 3) are within ``zone_margin`` of a surface's bounding shape.

        With air drag the flight is not a parabola: every point is "in a zone", and Drake integrates it all.
        """
        cfg = self.config
        if cfg.air_drag:
            return np.ones(p.shape[0], dtype=bool)
        reach = cfg.ball_radius + self.zone_margin
        sx, sy = cfg.table_size
        # the table's box, less its face where the ball lands in closed form (see _next_plane_hit); the floor
        # is a plane everywhere: landings on it are closed-form too
        inset = cfg.ball_radius + self.zone_margin
        over_face = (np.abs(p[:, 0]) <= sx / 2 - inset) & (np.abs(p[:, 1] - cfg.table_center_y) <= sy / 2 - inset) \
            & (p[:, 2] >= cfg.table_top)
        table = ((np.abs(p[:, 0]) <= sx / 2 + reach) & (np.abs(p[:, 1] - cfg.table_center_y) <= sy / 2 + reach)
                 & (p[:, 2] <= cfg.table_top + reach) & (p[:, 2] >= cfg.table_top - cfg.table_thickness - reach)
                 & ~over_face)
        floor = np.zeros(p.shape[0], dtype=bool)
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
        self._step_states.clear()
        self._contact_names.clear()
        t, p, v, w = float(t0), np.array(position, float), np.array(velocity, float), np.array(angular_velocity, float)
        rot = RotationMatrix()
        flights: list[tuple[float, float, np.ndarray, np.ndarray]] = []  # closed-form pieces (t_a, t_b, p_a, v_a)
        denses: list = []  # Drake's dense outputs inside zones
        impacts: list[Bounce] = []  # bounces on the table's face and the floor, in closed form
        failed = False
        while t < t_end - 1e-12:
            t_zone = self._next_zone_entry(t, p, v, cup_position, t_end)
            t_plane, plane = self._next_plane_hit(t, p, v, t_zone)
            t_hit = min(t_zone, t_plane)
            if t_hit > t:
                dt = t_hit - t
                flights.append((t, t_hit, p.copy(), v.copy()))
                p = p + dt * v + 0.5 * dt**2 * GRAVITY
                v = v + dt * GRAVITY
                angle = float(np.linalg.norm(w)) * dt  # a free sphere spins at constant angular velocity
                if angle > 0.0:
                    rot = RotationMatrix(AngleAxis(angle, w / np.linalg.norm(w))) @ rot
                t = t_hit
            if plane is not None:
                impacts.append(Bounce(time=t, position=p, body=plane))
                v, w = self.impact(v, w, getattr(self.config, plane))
                if v[2] < REST_SPEED:  # too slow to leave the surface again: at rest or rolling, decided
                    v[2] = 0.0
                    break
                if self._decided(denses, impacts, t, p, v, cup_position):
                    break
                continue
            if t >= t_end - 1e-12:
                break
            try:
                t, p, rot, v, w, dense = self._integrate_zone(t, p, rot, v, w, cup_position, t_end, denses, impacts)
            except RuntimeError:
                failed = True
                break
            denses.append(dense)
            if self._decided(denses, impacts, t, p, v, cup_position):
                break
        bounces = self._bounces(denses, impacts, cup_position)
        return self._result(t0, t, p, flights, denses, bounces, cup_position, failed)

    # ------------------------------------------------------------- impacts
    def _next_plane_hit(self, t: float, p: np.ndarray, v: np.ndarray, t_max: float) -> tuple[float, str | None]:
        """``(time, "table" or "floor")`` of the flight's first landing on the table's face or the floor before
        ``t_max``.

        The table's face counts where the whole ball is over it (its edges
        are a zone, integrated by Drake); the landing is the descending root
        of ``z(t) = top + r``, exact for the parabola.
        """
        cfg = self.config
        r = cfg.ball_radius
        sx, sy = cfg.table_size
        for name, height in (("table", cfg.table_top + r), ("floor", r)):
            gap = p[2] - height
            if gap < -1e-9:
                continue  # below this plane (under the table): it cannot land on it from here
            # (a ball just bounced off the plane starts on it, a rounding error above or below)
            g = -GRAVITY[2]
            disc = max(v[2] ** 2 + 2.0 * g * gap, 0.0)
            dt = (v[2] + math.sqrt(disc)) / g  # z(dt) = height, descending
            if t + dt >= t_max:
                continue
            x, y = p[0] + v[0] * dt, p[1] + v[1] * dt
            if name == "table" and not (abs(x) <= sx / 2 - r - self.zone_margin
                                        and abs(y - cfg.table_center_y) <= sy / 2 - r - self.zone_margin):
                continue
            return t + dt, name
        return math.inf, None

    def impact(self, v: np.ndarray, w: np.ndarray, surface: SurfaceConfig) -> tuple[np.ndarray, np.ndarray]:
        """The ball's velocity and spin (3,) after an impact on a horizontal surface, in closed form.

        Rigid impact with Coulomb friction (the classical sphere-on-plane
        model): the normal impulse gives the surface's restitution exactly;
        the tangential impulse stops the contact point's slip if friction
        can (``|J_t| <= mu J_n``, the ball leaves rolling), else it is
        ``mu J_n`` against the slip.  It is the limit of the compliant law
        of ``contact_force.py`` for a short contact (a test compares the two).
        """
        cfg = self.config
        m, r = cfg.ball_mass, cfg.ball_radius
        inertia = 2.0 / 3.0 * m * r * r  # a hollow sphere, as the Drake body
        n = np.array([0.0, 0.0, 1.0])
        arm = -r * n  # centre -> contact point
        u = v + np.cross(w, arm)  # contact point velocity
        j_n = -(1.0 + surface.restitution) * m * v[2]
        slip = u - u[2] * n
        j_t = -slip / (1.0 / m + r * r / inertia)  # the impulse that stops the slip
        limit = surface.friction * j_n
        size = float(np.linalg.norm(j_t))
        if size > limit:
            j_t *= limit / size
        return v + (j_n * n + j_t) / m, w + np.cross(arm, j_t) / inertia

    def _decided(self, denses: list, impacts: list, t: float, p: np.ndarray, v: np.ndarray,
                 cup_position: np.ndarray) -> bool:
        """Whether nothing the rollout's record depends on can change any more.

        The reward is fixed once the window after the second bounce has
        passed.  Success is still open only while the first bounce was on the
        table and every later one on the cup
        (:func:`beerpong_core.reward.success_possible`); then the run goes on
        until the ball has settled (in the cup, or out of reach).  With fewer than two
        bounces, only a ball at rest ends the run early.
        """
        bounces = self._bounces(denses, impacts, cup_position)
        if len(bounces) < 2 or t < bounces[1].time + REWARD_WINDOW_AFTER:
            return len(bounces) < 2 and self._settled(p, v, cup_position) and float(np.linalg.norm(v)) < 0.05
        return not success_possible(bounces) or self._settled(p, v, cup_position)

    def _integrate_zone(self, t, p, rot, v, w, cup_position, t_end, previous, impacts):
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
                if self._decided(previous + [integrator.get_dense_output()], impacts, self.context.get_time(), p, v,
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

    def _step_values(self, dense) -> tuple[np.ndarray, np.ndarray]:
        """``(times (m,), states (n_state, m))``: the dense output at its step times.

        The bounce search runs every chunk on the growing dense output of the
        zone being integrated; only the steps added since the last call are
        evaluated (and the last one again: it was the output's end and may
        now be an inner breakpoint), the same numbers as evaluating them all.
        """
        times = np.asarray(dense.get_segment_times())  # (m,)
        key = float(dense.start_time())
        known = self._step_states.get(key)
        if known is not None and 0 < known[0].size <= times.size and np.array_equal(known[0], times[:known[0].size]):
            last = known[0].size - 1
            states = np.hstack([known[1][:, :last], dense.vector_values(times[last:])])
        else:
            states = dense.vector_values(times)  # (n_state, m)
        self._step_states[key] = (times, states)
        return times, states

    def _contact_runs(self, dense) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
        """Step times (m,), ball positions (m, 3) and the (first, last) step index of each contact run."""
        times, states = self._step_values(dense)
        pos_rows, vel_rows = self._ball_rows()
        p = states[pos_rows].T  # (m, 3)
        v = states[vel_rows].T
        dt = np.diff(times)
        dv = np.diff(v, axis=0) - dt[:, None] * GRAVITY  # (m - 1, 3): the velocity change gravity does not explain
        if self._drag_per_mass > 0:  # ... nor the air's drag, at the step's mean velocity (its error: O(dt^2))
            v_mean = 0.5 * (v[1:] + v[:-1])
            dv += dt[:, None] * self._drag_per_mass * np.linalg.norm(v_mean, axis=1)[:, None] * v_mean
        residual = np.linalg.norm(dv, axis=1)  # (m - 1,)
        contact = (residual > CONTACT_DV) & (residual > CONTACT_ACCEL * dt)
        runs: list[tuple[int, int]] = []
        for k in np.flatnonzero(contact):
            if runs and times[k] - times[runs[-1][1] + 1] < MIN_FLIGHT:
                runs[-1] = (runs[-1][0], int(k))
            else:
                runs.append((int(k), int(k)))
        return times, p, runs

    def _bounces(self, denses: list, impacts: list, cup_position: np.ndarray) -> list[Bounce]:
        """All bounces so far, in order: those in Drake's dense outputs and the closed-form ``impacts``."""
        events: list[tuple[float, np.ndarray, np.ndarray]] = []  # (time, first position, positions of the run)
        last_end = -np.inf
        for dense in denses:
            if dense is None or dense.get_number_of_segments() < 1:
                continue
            times, p, runs = self._contact_runs(dense)
            for a, b in runs:
                if events and times[a] - last_end < MIN_FLIGHT:
                    last_end = times[b + 1]
                    continue  # the same contact, continued across two zone integrations
                events.append((float(times[a]), p[a], p[a:b + 2]))
                last_end = times[b + 1]
        found = [Bounce(time=tm, position=pa, body=self._body_of_contact(run, cup_position)) for tm, pa, run in events]
        return sorted(found + list(impacts), key=lambda b: b.time)

    def touching(self, p_ball: np.ndarray, cup_position: np.ndarray) -> list[str]:
        """The surfaces a ball centred at ``p_ball`` (3,) touches, nearest first (a SceneGraph distance query)."""
        plant, qctx = self.plant, self._query_context
        self.cup_joint.set_translation(qctx, float(cup_position[1]))
        plant.SetFreeBodyPose(qctx, self.ball, RigidTransform(np.asarray(p_ball, float)))
        r = self.config.ball_radius
        hits = self._query_port.Eval(qctx).ComputeSignedDistanceToPoint(np.asarray(p_ball, float), r)
        return [self._geometry_body[h.id_G] for h in sorted(hits, key=lambda h: h.distance)
                if h.id_G in self._geometry_body and h.distance < r]

    def _body_of_contact(self, positions: np.ndarray, cup_position: np.ndarray) -> str:
        """Name the body the ball touches at the first of ``positions`` (m, 3) where it touches one."""
        key = np.concatenate([np.asarray(positions, float).ravel(), np.asarray(cup_position, float)]).tobytes()
        if key not in self._contact_names:
            self._contact_names[key] = self._name_contact(positions, cup_position)
        return self._contact_names[key]

    def _name_contact(self, positions: np.ndarray, cup_position: np.ndarray) -> str:
        for p_ball in positions:
            touching = self.touching(p_ball, cup_position)
            if touching:
                best = touching[0]
                top = self.config.cup_height - 0.5 * self.config.ball_radius
                return "cup_rim" if best == "cup_wall" and p_ball[2] - cup_position[2] > top else best
        return "other"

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
