"""Tests of the real Drake simulator (beerpong_sim_drake): physics, release rule, bounces, reward, determinism.

One simulator is built per session (``drake_sim`` in conftest.py); every
rollout resets all its state, so these tests may run in any order.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pydrake")

import numpy as np

from beerpong_core.comparison import assert_same
from beerpong_core.errors import ConfigError
from beerpong_core.protocols import Simulator
from beerpong_core.reward import paper_reward
from beerpong_core.rollout import N_PARAMS, Rollout

REPO = Path(__file__).resolve().parents[3]
KNOWN_GOOD = Path(os.environ.get("BEERPONG_KNOWN_GOOD", REPO / "datasets" / "known_good.json"))
G = 9.81
CUP = 2.8


def init(sim, seed: int) -> np.ndarray:
    return sim.initial_parameters(np.random.default_rng(seed))


def grid_times(traj: np.ndarray, step: float) -> np.ndarray:
    """The float64 sample times of a recorded (float32) trajectory: multiples of the sample step."""
    return np.rint(traj[:, 0].astype(np.float64) / step) * step


def drop(sim, position, velocity, cup_position, duration):
    return sim.ball.run(0.0, np.asarray(position, float), np.asarray(velocity, float), np.zeros(3),
                        np.asarray(cup_position, float), duration)


# ------------------------------------------------------------------ protocol
def test_protocol_conformance_and_rollout_shape(drake_sim):
    sim = drake_sim
    assert isinstance(sim, Simulator)
    assert sim.name == "drake" and sim.n_params == N_PARAMS
    lo, hi = sim.cup_range
    assert lo < sim.default_cup < hi
    r = sim.simulate(init(sim, 0), sim.cup_position(sim.default_cup))
    assert isinstance(r, Rollout)
    assert r.parameters.shape == (15,) and r.cup_position.shape == (3,)
    assert r.status in ("ok", "joint_limit") and 0.0 <= r.reward <= 1.0
    assert r.ball_trajectory is None  # only recorded when asked
    cfg = sim.config()
    assert json.loads(json.dumps(cfg)) == json.loads(json.dumps(type(sim.sim_config).from_dict(cfg).to_dict()))
    blo, bhi = sim.parameter_bounds()
    assert blo.shape == bhi.shape == (15,) and np.all(blo < bhi)
    draws = np.array([init(sim, s) for s in range(50)])
    assert np.all((draws >= blo) & (draws <= bhi))


def test_registered_factory_builds_the_drake_simulator():
    from beerpong_core.plugins import get_registry
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    entry = get_registry().simulators["drake"]
    assert entry.distribution.replace("_", "-") == "beerpong-sim-drake"
    sim = entry.factory(default_cup=3.0)  # lazy: builds no diagram
    assert isinstance(sim, DrakeWamSimulator) and sim.default_cup == 3.0


# --------------------------------------------------------------- determinism
def test_deterministic_in_process(drake_sim):
    sim = drake_sim
    cup = sim.cup_position(CUP)
    p = init(sim, 3)
    a = sim.simulate(p, cup, record_trajectory=True)
    # other work in between must leave no state behind
    sim.simulate(init(sim, 4), sim.cup_position(3.3))
    drop(sim, [0.0, 2.0, 1.2], [0.0, 0.0, -1.0], cup, 0.3)
    b = sim.simulate(p.copy(), cup.copy(), record_trajectory=True)
    assert a == b
    assert a.to_dict() == b.to_dict()


SUBPROCESS_ROLLOUT = """
import json, sys
import numpy as np
from beerpong_sim_drake.simulator import DrakeWamSimulator
sim = DrakeWamSimulator()
p = sim.initial_parameters(np.random.default_rng(int(sys.argv[1])))
r = sim.simulate(p, sim.cup_position(float(sys.argv[2])), record_trajectory=True)
print(json.dumps(r.to_dict()))
"""


def test_deterministic_across_processes(drake_sim, subprocess_env):
    sim = drake_sim
    here = sim.simulate(init(sim, 3), sim.cup_position(CUP), record_trajectory=True)
    out = subprocess.run([sys.executable, "-c", SUBPROCESS_ROLLOUT, "3", str(CUP)], capture_output=True, text=True,
                         env=subprocess_env, timeout=120)
    assert out.returncode == 0, out.stderr
    there = json.loads(out.stdout)
    assert there == json.loads(json.dumps(here.to_dict()))  # bit-identical floats survive JSON
    assert Rollout.from_dict(there) == here


# ------------------------------------------------------------------- flight
SEEDS = range(32)


@pytest.fixture(scope="module")
def init_rollouts(drake_sim):
    """Rollouts (with trajectories) of the paper's initialisation, seeds 0..31, at the 2.8 m cup.

    Tests pick the throws they need from these by outcome rather than by a hard-coded seed, so a change of
    the scene (the table moved, say) does not silently turn a test of a miss into a test of nothing."""
    cup = drake_sim.cup_position(CUP)
    return {s: drake_sim.simulate(init(drake_sim, s), cup, record_trajectory=True) for s in SEEDS}


def test_ball_is_a_projectile_between_release_and_first_bounce(drake_sim, init_rollouts):
    sim = drake_sim
    candidates = [r for r in init_rollouts.values()
                  if r.released and r.n_bounces >= 1 and r.bounces[0].time - r.release_time > 0.15]
    assert candidates, "no initial throw flies 0.15 s before its first bounce"
    for r in candidates[:3]:
        t1 = r.bounces[0].time
        traj = r.ball_trajectory
        t = grid_times(traj, sim.sim_config.sample_step)
        assert t[0] == pytest.approx(r.release_time, abs=1e-9)  # the record starts at release
        np.testing.assert_allclose(traj[0, 1:], r.release_position, atol=1e-6)
        sel = (t >= r.release_time) & (t <= t1 - 0.005)
        assert sel.sum() > 100
        ts, pos = t[sel], traj[sel, 1:].astype(np.float64)
        cz = np.polyfit(ts - ts[0], pos[:, 2], 2)
        assert 2 * cz[0] == pytest.approx(-G, abs=0.05)
        assert cz[1] == pytest.approx(r.release_velocity[2], abs=0.01)
        cy = np.polyfit(ts - ts[0], pos[:, 1], 2)
        assert abs(2 * cy[0]) < 0.05  # no horizontal acceleration: y is linear in t
        line = np.polyfit(ts, pos[:, 1], 1)
        assert np.abs(np.polyval(line, ts) - pos[:, 1]).max() < 1e-4
        assert line[0] == pytest.approx(r.release_velocity[1], abs=0.01)
        assert np.ptp(pos[:, 0]) < 1e-4
        # and it is the release state's parabola (closed form, float32 record)
        dt = ts - r.release_time
        exact = r.release_position + dt[:, None] * r.release_velocity + 0.5 * dt[:, None] ** 2 * np.array([0, 0, -G])
        assert np.abs(exact - pos).max() < 1e-4


# ------------------------------------------------------------------ release
def _state_log(arm):
    """The arm diagram's logged plant states: ``ArmResult`` exposes no states or opening axes, so we read
    Drake's VectorLogSink of the plant state (public Drake API) from the arm's context."""
    from pydrake.systems.primitives import VectorLogSink

    n = arm.plant.num_positions()
    sinks = [s for s in arm.diagram.GetSystems()
             if isinstance(s, VectorLogSink) and s.get_input_port().size() == 2 * n]
    assert len(sinks) == 1, "expected exactly one logger of the arm plant's state"
    log = sinks[0].FindLog(arm.context)
    return log.sample_times(), log.data()


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_release_happens_by_the_criterion(drake_sim, seed):
    sim = drake_sim
    arm = sim.arm
    cfg = sim.sim_config
    h = cfg.control_step
    thr = cfg.release_acceleration
    assert cfg.release_rule == "directional"
    t, q_d, v_d, a_d, flags = sim.desired_trajectory(init(sim, seed))
    res = arm.run(t, q_d, v_d, a_d, t_stop=sim.settle_time(t, v_d, a_d))
    assert res.released
    k = res.release_index
    assert res.release_time == pytest.approx(k * h, abs=1e-12)
    assert res.rack_acceleration.shape == (k + 1, 3)
    times, data = _state_log(arm)
    n = arm.plant.num_positions()
    assert times[0] == pytest.approx(h) and data.shape[1] >= k + 1  # the log holds t = h, 2h, ... (>= k + 1)
    # holder poses of the *simulated* motion: the start posture at k = 0, then the logged states
    q = np.vstack([q_d[:1], data[:n].T])
    pos, axes = arm.holder_poses(q)
    np.testing.assert_allclose(np.linalg.norm(axes, axis=1), 1.0, atol=1e-12)
    padded = np.vstack([pos[:1], pos])
    acc = (padded[2:] - 2.0 * padded[1:-1] + padded[:-2]) / h**2
    np.testing.assert_allclose(res.rack_acceleration, acc[: k + 1], rtol=0, atol=1e-9)
    margin = arm.release_margin(res.rack_acceleration, axes[: k + 1])
    # the directional reading: the free ball's acceleration relative to the rack, along the opening
    np.testing.assert_allclose(margin, np.einsum("ij,ij->i", np.array([0, 0, -G]) - res.rack_acceleration,
                                                 axes[: k + 1]), atol=1e-12)
    assert margin[k] >= thr
    assert np.all(margin[:k] < thr)
    # the ball starts free with the holder's state at step k
    np.testing.assert_allclose(res.position, pos[k], atol=1e-12)
    np.testing.assert_allclose(res.velocity, (pos[k + 1] - pos[k - 1]) / (2 * h), atol=0.05)
    # and simulate() uses exactly this release
    r = sim.simulate(init(sim, seed), sim.cup_position(CUP))
    assert r.release_time == res.release_time
    np.testing.assert_array_equal(r.release_position, res.position)
    np.testing.assert_array_equal(r.release_velocity, res.velocity)


def test_the_desired_trajectory_is_not_the_simulated_one(drake_sim):
    """Why the release test needs the logged states: the tracked motion lags the DMP."""
    sim = drake_sim
    t, q_d, v_d, a_d, _ = sim.desired_trajectory(init(sim, 3))
    res = sim.arm.run(t, q_d, v_d, a_d, t_stop=sim.settle_time(t, v_d, a_d))
    k = res.release_index
    _, data = _state_log(sim.arm)
    q_sim = data[:3, :k].T
    assert np.abs(q_sim - q_d[1:k + 1]).max() > 1e-4


def test_norm_release_rule_releases_at_first_step_above_threshold():
    pytest.importorskip("pydrake")
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    sim = DrakeWamSimulator(release_rule="norm", release_acceleration=12.0)
    arm = sim.arm
    t, q_d, v_d, a_d, _ = sim.desired_trajectory(init(sim, 3))
    res = arm.run(t, q_d, v_d, a_d, t_stop=sim.settle_time(t, v_d, a_d))
    assert res.released
    k = res.release_index
    _, data = _state_log(arm)
    _, axes = arm.holder_poses(np.vstack([q_d[:1], data[:3].T]))
    margin = arm.release_margin(res.rack_acceleration, axes[: k + 1])
    np.testing.assert_allclose(margin, np.linalg.norm(np.array([0, 0, -G]) - res.rack_acceleration, axis=1))
    assert margin[k] >= 12.0 and np.all(margin[:k] < 12.0)
    assert margin[0] == pytest.approx(G, abs=1e-6)  # at rest: |g|


def test_arm_at_rest_never_releases(drake_sim):
    sim = drake_sim
    p = np.concatenate([sim.sim_config.start_posture, np.zeros(12)])
    r = sim.simulate(p, sim.cup_position(CUP))
    assert r.status == "no_release" and r.reward == 0.0 and not r.released and not r.success


# ------------------------------------------------------------------ contact
def rebound_restitution(ball, contact_z: float, v_in: float) -> float:
    """The restitution of a ball's first bounce, from the apex of its rebound (or, on a bouncy surface, a
    parabola fit)."""
    b = ball.bounces[0]
    end = ball.bounces[1].time if len(ball.bounces) > 1 else np.inf
    rise = ball.positions[(ball.times > b.time) & (ball.times < end), 2].max() - contact_z
    return math.sqrt(2 * G * max(rise, 0.0)) / v_in


SPEEDS = (1.0, 2.0, 4.0, 6.0, 8.0)  # m/s, normal impact speeds of the scene's throws span about 1-8


@pytest.mark.parametrize("speed", SPEEDS)
def test_restitution_of_a_vertical_drop_on_the_table(drake_sim, speed):
    sim = drake_sim
    cfg = sim.sim_config
    z_contact = cfg.table_top + cfg.ball_radius
    height = 0.02
    v0 = math.sqrt(speed**2 - 2 * G * height)  # reaches the table at exactly `speed`
    ball = drop(sim, [1.0, 2.0, z_contact + height], [0.0, 0.0, -v0], sim.cup_position(cfg.cup_range[1]), 2.0)
    assert not ball.solver_failed
    b = ball.bounces[0]
    assert b.body == "table"
    assert b.time == pytest.approx(height / speed * 2 / (1 + v0 / speed), abs=2e-3)  # (v0 + speed) / 2 * t = h
    assert b.position[2] == pytest.approx(z_contact, abs=2e-3)
    # the rebound: a parabola from 2 ms after contact until the next bounce
    end = ball.bounces[1].time if len(ball.bounces) > 1 else b.time + 0.3
    sel = (ball.times > b.time + 0.002) & (ball.times < end - 0.002)
    ts, zs = ball.times[sel], ball.positions[sel, 2]
    c = np.polyfit(ts, zs, 2)
    assert 2 * c[0] == pytest.approx(-G, abs=0.05)
    vz, z = 2 * c[0] * ts[0] + c[1], np.polyval(c, ts[0])
    e = math.sqrt(vz**2 + 2 * G * (z - z_contact)) / speed  # speed when leaving the contact height
    assert e == pytest.approx(cfg.table.restitution, abs=0.005), f"restitution {e:.4f} at {speed} m/s"
    assert np.ptp(ball.positions[:, :2], axis=0).max() < 1e-6  # a vertical drop stays vertical


@pytest.mark.parametrize("speed", SPEEDS)
@pytest.mark.parametrize("surface", ["table", "floor", "cup", "liquid"])
def test_every_surface_has_its_configured_restitution_at_every_speed(drake_sim, empty_cup_sim, surface, speed):
    """A vertical impact at 1-8 m/s: the rebound's apex gives the restitution, the configured one at every speed."""
    sim = empty_cup_sim if surface == "cup" else drake_sim
    cfg = sim.sim_config
    cup = sim.cup_position(CUP)
    contact_z = {"table": cfg.table_top, "floor": 0.0, "cup": cup[2],
                 "liquid": cup[2] + cfg.cup_liquid_depth}[surface] + cfg.ball_radius
    xy = {"table": [1.0, 2.0], "floor": [cfg.table_size[0] / 2 + 0.5, 2.0]}.get(surface, cup[:2])
    start = np.array([*xy, contact_z + 0.001])
    ball = drop(sim, start, [0.0, 0.0, -math.sqrt(speed**2 - 2 * G * 0.001)], cup, 2.0)
    assert ball.bounces[0].body == {"cup": "cup_bottom", "liquid": "cup_liquid"}.get(surface, surface)
    e = rebound_restitution(ball, contact_z, speed)
    expected = getattr(cfg, surface).restitution
    assert e == pytest.approx(expected, abs=0.01), \
        f"{surface}: restitution {e:.3f} at {speed} m/s, configured {expected}"


@pytest.mark.parametrize("surface", ["table", "floor", "cup", "liquid"])
def test_every_surface_has_its_configured_friction(drake_sim, empty_cup_sim, surface):
    """A ball sliding into a surface: the tangential/normal force ratio is the surface's own mu."""
    sim = empty_cup_sim if surface == "cup" else drake_sim
    cfg = sim.sim_config
    ball_phase = sim.ball
    body = {"cup": "cup_bottom", "liquid": "cup_liquid"}.get(surface, surface)
    material = next(m for gid, m in ball_phase._materials.items() if ball_phase._geometry_body[gid] == body)
    assert material.friction == getattr(cfg, surface).friction
    # the force element itself: a ball pressed 0.1 mm into a flat surface, sliding at 1 m/s without spin
    cup = sim.cup_position(CUP)
    top = {"table": cfg.table_top, "floor": 0.0, "cup": cup[2], "liquid": cup[2] + cfg.cup_liquid_depth}[surface]
    xy = {"table": [1.0, 2.0], "floor": [cfg.table_size[0] / 2 + 0.5, 2.0],
          "cup": [0.0, CUP - 0.01]}.get(surface, [0.0, CUP])
    plant, qctx = ball_phase.plant, ball_phase._query_context
    ball_phase.cup_joint.set_translation(qctx, CUP)
    p = np.array([*xy, top + cfg.ball_radius - 1e-4])
    from pydrake.math import RigidTransform

    plant.SetFreeBodyPose(qctx, ball_phase.ball, RigidTransform(p))
    query = ball_phase._query_port.Eval(qctx)
    force, _ = ball_phase.contact.contact_forces(p, np.array([0.0, 1.0, -0.5]), np.zeros(3), query)
    assert force[2] > 0
    assert -force[1] / force[2] == pytest.approx(getattr(cfg, surface).friction, rel=1e-9)


def test_drop_on_table_logs_a_table_bounce(drake_sim):
    sim = drake_sim
    ball = drop(sim, [0.5, 2.0, 1.2], [0.0, 0.0, 0.0], sim.cup_position(3.7), 0.6)
    assert ball.bounces and ball.bounces[0].body == "table"
    assert ball.bounces[0].time == pytest.approx(math.sqrt(2 * (1.2 - 0.82) / G), abs=2e-3)
    assert all(b.body == "table" for b in ball.bounces)
    assert not ball.in_cup


@pytest.fixture(scope="module")
def empty_cup_sim():
    """The scene before the liquid: ``cup_liquid_depth = 0``."""
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    return DrakeWamSimulator(cup_liquid_depth=0.0)


def test_drop_into_an_empty_cup_lands_on_the_cup_bottom(empty_cup_sim):
    sim = empty_cup_sim
    cfg = sim.sim_config
    cup = sim.cup_position(CUP)
    ball = drop(sim, cup + [0.0, 0.0, 0.3], [0.0, 0.0, -1.0], cup, 1.0)
    assert ball.bounces[0].body == "cup_bottom"
    np.testing.assert_allclose(ball.bounces[0].position, cup + [0, 0, cfg.ball_radius], atol=2e-3)
    # the analytic time to fall 0.3 - r at 1 m/s start
    d = 0.3 - cfg.ball_radius
    t_hit = (-1.0 + math.sqrt(1.0 + 2 * G * d)) / G
    assert ball.bounces[0].time == pytest.approx(t_hit, abs=2e-3)
    assert {b.body for b in ball.bounces} <= {"cup_bottom", "cup_wall"}
    assert ball.in_cup
    assert ball.end_time < 1.0  # stops once the ball can no longer leave the cup


def test_drop_into_the_filled_cup_lands_on_the_liquid(drake_sim):
    sim = drake_sim
    cfg = sim.sim_config
    assert cfg.cup_liquid_depth > 0.0  # the default scene's cup holds liquid
    cup = sim.cup_position(CUP)
    surface = cfg.cup_liquid_depth + cfg.ball_radius  # ball centre height on the surface, above the cup base
    ball = drop(sim, cup + [0.0, 0.0, 0.3], [0.0, 0.0, -1.0], cup, 1.0)
    assert [b.body for b in ball.bounces] == ["cup_liquid"]  # it stays where it landed: one bounce
    np.testing.assert_allclose(ball.bounces[0].position, cup + [0, 0, surface], atol=2e-3)
    d = 0.3 - surface
    assert ball.bounces[0].time == pytest.approx((-1.0 + math.sqrt(1.0 + 2 * G * d)) / G, abs=2e-3)
    assert ball.in_cup and ball.end_time < 1.0


@pytest.mark.parametrize("speed", [1.0, 4.0, 7.0])
@pytest.mark.parametrize("sideways", [0.0, 2.0])
def test_the_liquid_stops_the_ball(drake_sim, speed, sideways):
    """A ball hitting the liquid at 1-7 m/s barely rebounds (restitution 0.05: < 7 mm at 7 m/s) and stays in the cup."""
    sim = drake_sim
    cfg = sim.sim_config
    cup = sim.cup_position(CUP)
    surface = cfg.cup_liquid_depth + cfg.ball_radius
    ball = drop(sim, cup + [0.0, -0.01, surface + 0.002], [0.0, sideways, -speed], cup, 0.5)
    assert ball.bounces[0].body == "cup_liquid"
    assert {b.body for b in ball.bounces} <= {"cup_liquid", "cup_wall"}
    after = ball.times >= ball.bounces[0].time
    first_wall = next((b.time for b in ball.bounces if b.body == "cup_wall"), np.inf)
    rebound = ball.positions[after & (ball.times < first_wall), 2] - cup[2] - surface
    assert rebound.max() < (0.06 * speed) ** 2 / (2 * G), f"rebound {rebound.max() * 1000:.1f} mm"
    assert ball.in_cup


def test_the_same_impact_bounces_off_the_empty_cup_bottom(empty_cup_sim):
    """What the liquid is for: at 4 m/s the empty cup's bottom (restitution 0.3) throws the ball back up.

    (Before the dissipation came from the exact Hunt-Crossley law, contact.py, this
    bottom's 0.3 was really 0.58 and the ball rose 0.27 m, out of the 12 cm cup.)"""
    sim = empty_cup_sim
    cfg = sim.sim_config
    cup = sim.cup_position(CUP)
    ball = drop(sim, cup + [0.0, 0.0, cfg.ball_radius + 0.002], [0.0, 0.0, -4.0], cup, 0.5)
    assert ball.bounces[0].body == "cup_bottom"
    rise = ball.positions[:, 2].max() - cup[2] - cfg.ball_radius
    assert rise == pytest.approx((cfg.cup.restitution * 4.0) ** 2 / (2 * G), rel=0.3)


@pytest.mark.parametrize("height", [0.016, 0.025, 0.035])  # 0.016: resting on the table
def test_the_liquid_stays_inside_the_cup_wall(drake_sim, height):
    """A ball touching the cup from outside, low on its wall, touches the wall, never the liquid."""
    sim = drake_sim
    cfg = sim.sim_config
    cup = sim.cup_position(CUP)
    outer = sim.cup.radius_at(np.asarray(height)).item() + cfg.cup_wall_thickness
    ball = cup + [0.0, -(outer + cfg.ball_radius - 0.0005), height]  # 0.5 mm into the wall's outer face
    assert set(sim.ball.touching(ball, cup)) == {"cup_wall"}  # (neighbouring panels overlap)
    inside = cup + [0.0, 0.0, cfg.cup_liquid_depth + cfg.ball_radius - 0.0005]
    assert sim.ball.touching(inside, cup)[0] == "cup_liquid"


@pytest.mark.parametrize("depth", [-0.01, 0.09])
def test_liquid_that_does_not_fit_the_cup_is_a_config_error(depth):
    from beerpong_sim_drake.config import DrakeSimConfig

    with pytest.raises(ConfigError, match="cup_liquid_depth"):
        DrakeSimConfig(cup_liquid_depth=depth)


def test_drop_beside_the_table_lands_on_the_floor(drake_sim):
    sim = drake_sim
    cfg = sim.sim_config
    x = cfg.table_size[0] / 2 + 0.5
    ball = drop(sim, [x, 2.8, 0.5], [0.0, 0.0, 0.0], sim.cup_position(CUP), 1.0)
    assert ball.bounces and ball.bounces[0].body == "floor"
    assert ball.bounces[0].position[2] == pytest.approx(cfg.ball_radius, abs=2e-3)
    assert ball.bounces[0].time == pytest.approx(math.sqrt(2 * (0.5 - cfg.ball_radius) / G), abs=2e-3)


# ------------------------------------------------------------------- reward
def test_reward_of_a_miss_follows_the_paper_formula(drake_sim, init_rollouts):
    sim = drake_sim
    cup = sim.cup_position(CUP)
    misses = [r for r in init_rollouts.values() if r.n_bounces >= 2 and not r.success and r.bounces[0].body == "table"]
    assert len(misses) >= 2, "expected several initial throws to miss with two or more bounces"
    for r in misses:
        assert r.status in ("ok", "joint_limit")
        traj = r.ball_trajectory
        terms = paper_reward(grid_times(traj, sim.sim_config.sample_step), traj[:, 1:].astype(np.float64),
                             r.bounces, cup, sim.cup)
        assert r.reward == pytest.approx(terms.reward, rel=1e-5, abs=1e-12)
        assert r.delta == pytest.approx(terms.delta, rel=1e-5)
        assert (r.dist2_bottom, r.dist2_mid, r.dist2_top) == pytest.approx(
            (terms.dist2_bottom, terms.dist2_mid, terms.dist2_top), rel=1e-5)
        assert r.reward == pytest.approx(math.exp(-10 * r.delta))
        assert r.d2 == r.bounces[1].position[1]
        # the episode ran past the reward window of the second bounce (or to its end)
        assert r.end_time >= min(r.bounces[1].time + 0.004, sim.sim_config.episode_duration)
    # and throws with fewer than two bounces score 0 with NaN terms
    for r in init_rollouts.values():
        if r.n_bounces < 2:
            assert r.reward == 0.0 and math.isnan(r.delta)


def test_reward_is_the_same_with_and_without_the_recorded_trajectory(drake_sim):
    sim = drake_sim
    cup = sim.cup_position(CUP)
    a = sim.simulate(init(sim, 6), cup)
    b = sim.simulate(init(sim, 6), cup, record_trajectory=True)
    assert a == b.replace(ball_trajectory=None)


# ----------------------------------------------------------- invalid inputs
@pytest.mark.parametrize("params", [
    pytest.param(np.r_[np.nan, np.zeros(14)], id="nan"),
    pytest.param(np.r_[np.zeros(14), np.inf], id="inf"),
    pytest.param(np.zeros(14), id="short"),
    pytest.param(np.zeros((3, 5)), id="2d"),
    pytest.param(["a"] * 15, id="strings"),
    pytest.param(None, id="none"),
])
def test_invalid_parameters_give_an_invalid_rollout(drake_sim, params):
    sim = drake_sim
    r = sim.simulate(params, sim.cup_position(CUP))
    assert r.status == "invalid_parameters"
    assert r.reward == 0.0 and not r.success and r.n_bounces == 0 and not r.released
    assert r.parameters.shape == (15,)
    assert Rollout.from_dict(json.loads(json.dumps(r.to_dict()))) == r


@pytest.mark.parametrize("distance", [math.nan, math.inf, -math.inf, 99.0, -1.0, 1.99, 3.71])
def test_cup_distance_out_of_range_is_a_config_error(drake_sim, distance):
    with pytest.raises(ConfigError) as info:
        drake_sim.cup_position(distance)
    assert info.value.fix and "between" in info.value.fix


def test_cup_range_ends_are_accepted(drake_sim):
    lo, hi = drake_sim.cup_range
    for d in (lo, hi):
        pos = drake_sim.cup_position(d)
        assert pos.shape == (3,) and pos[1] == d


@pytest.mark.parametrize("cup", [[0.0, np.nan, 0.8], [0.0, 2.8], [0.0, 2.8, np.inf]])
def test_simulate_rejects_bad_cup_position(drake_sim, cup):
    with pytest.raises(ConfigError):
        drake_sim.simulate(init(drake_sim, 0), np.array(cup))


@pytest.mark.parametrize("goals", [[3.0, 3.5, 2.0], [-3.0, -3.5, -2.0], [1.25, 1.2, 5.0]])
def test_goals_beyond_joint_limits_are_clipped_not_fatal(drake_sim, goals):
    sim = drake_sim
    p = np.r_[goals, np.zeros(12)]
    t, q, v, a, flags = sim.desired_trajectory(p)
    lo, hi = sim.parameter_bounds()
    assert "position_clipped" in flags
    assert np.all(q >= lo[:3] - 1e-12) and np.all(q <= hi[:3] + 1e-12)
    r = sim.simulate(p, sim.cup_position(CUP))
    assert r.status == "joint_limit"
    assert "position_clipped" in r.flags
    assert set(r.flags) <= {"position_clipped", "velocity_exceeded", "torque_saturated"}
    assert math.isfinite(r.reward) and 0.0 <= r.reward <= 1.0


# --------------------------------------------------------------- known good
def _known_good():
    if not KNOWN_GOOD.is_file():
        return None
    return json.loads(KNOWN_GOOD.read_text())


def _known_good_params():
    data = _known_good()
    reason = f"{KNOWN_GOOD} does not exist (make it with: python tools/find_throws.py --out {KNOWN_GOOD})"
    if data is None:
        return [pytest.param(None, marks=pytest.mark.skip(reason=reason), id="absent")]
    throws = data.get("throws", [])
    if not throws:
        return [pytest.param(None, marks=pytest.mark.skip(reason=f"{KNOWN_GOOD} holds no throws"), id="empty")]
    return [pytest.param(th, id=f"cup{th['cup_distance']:.2f}") for th in throws]


def test_known_good_file_matches_the_simulator_config(drake_sim):
    data = _known_good()
    if data is None:
        pytest.skip(f"{KNOWN_GOOD} does not exist")
    stored = data["simulator_config"]
    current = json.loads(json.dumps(drake_sim.config()))
    changed = sorted(k for k in set(stored) | set(current) if stored.get(k) != current.get(k))
    assert not changed, (f"{KNOWN_GOOD} was made with a different simulator config (fields {changed}); "
                         "regenerate it with tools/find_throws.py")


@pytest.mark.shipped_data
@pytest.mark.parametrize("throw", _known_good_params())
def test_known_good_throw_succeeds(drake_sim, throw):
    sim = drake_sim
    params = np.asarray(throw["parameters"], dtype=float)
    assert params.shape == (15,)
    r = sim.simulate(params, sim.cup_position(throw["cup_distance"]))
    assert r.status in ("ok", "joint_limit")
    assert r.success, f"known-good throw at {throw['cup_distance']} m missed: {r.summary()}"
    assert r.reward > 0.9, f"known-good throw at {throw['cup_distance']} m: reward {r.reward:.4f}"


@pytest.fixture(scope="module")
def drake_only_sim():
    """Every contact integrated by Drake with the compliant law: air drag on, made negligible."""
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    return DrakeWamSimulator(air_drag=True, drag_coefficient=1e-12)


@pytest.mark.parametrize("v_in, w_in", [([0.0, 2.0, -5.0], [0.0, 0.0, 0.0]),  # slides, then rolls off
                                        ([0.0, 3.0, -2.0], [-40.0, 0.0, 0.0]),  # backspin: slides all through
                                        ([1.0, 1.0, -7.0], [0.0, 30.0, 10.0])])
def test_closed_form_table_impact_equals_drakes_compliant_contact(drake_sim, drake_only_sim, v_in, w_in):
    """The table's closed-form impact is the short-contact limit of the compliant law Drake integrates."""
    cfg = drake_sim.sim_config
    start = np.array([0.0, 2.0, cfg.table_top + cfg.ball_radius + 0.002])
    v_in, w_in = np.array(v_in), np.array(w_in)
    analytic, _ = drake_sim.ball.impact(v_in, w_in, cfg.table)
    ball = drake_only_sim.ball.run(0.0, start, v_in, w_in, drake_sim.cup_position(CUP), 0.05)
    assert ball.bounces[0].body == "table"
    after = (ball.times > ball.bounces[0].time + 0.003) & (ball.times < ball.bounces[0].time + 0.02)
    t, p = ball.times[after], ball.positions[after]
    v_out = np.polyfit(t, p, 2)[1] + 2 * np.polyfit(t, p, 2)[0] * t[0]  # (3,) velocity at t[0]
    np.testing.assert_allclose(v_out[:2], analytic[:2], atol=0.03 * np.linalg.norm(v_in))
    expected_vz = analytic[2] - G * (t[0] - ball.bounces[0].time)
    assert v_out[2] == pytest.approx(expected_vz, abs=0.03 * abs(v_in[2]))


def test_a_bounce_is_named_where_the_ball_touches_not_at_the_middle_of_its_run(drake_sim):
    """A ball settling on the liquid makes micrometre hops that merge into one contact run; its middle step may be
    in the air, and the bounce was then named 'other' (a table-then-cup throw scored as a failure)."""
    sim = drake_sim
    cfg = sim.sim_config
    cup = sim.cup_position(CUP)
    touching = cup + [0.0, 0.0, cfg.cup_liquid_depth + cfg.ball_radius - 1e-5]
    in_air = touching + [0.0, 0.0, 2e-4]
    assert sim.ball._body_of_contact(np.array([touching, in_air, in_air]), cup) == "cup_liquid"
    assert sim.ball._body_of_contact(np.array([in_air, in_air]), cup) == "other"


@pytest.fixture(scope="module")
def drag_sim():
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    return DrakeWamSimulator(air_drag=True)


def test_air_drag_decelerates_the_ball_as_configured(drake_sim, drag_sim):
    """-1/2 rho C_d pi r^2 |v| v: at 4.3 m/s a quarter of g for the 2.7 g, 40 mm ball; off by default."""
    cfg = drag_sim.sim_config
    assert drake_sim.sim_config.air_drag is False
    start, v0 = np.array([0.0, 0.0, 2.5]), np.array([0.0, 4.3, 0.0])
    ball = drag_sim.ball.run(0.0, start, v0, np.zeros(3), drag_sim.cup_position(CUP), 0.05)
    t, y = ball.times, ball.positions[:, 1]
    expected = 0.5 * cfg.air_density * cfg.drag_coefficient * math.pi * cfg.ball_radius**2 * 4.3**2 / cfg.ball_mass
    assert expected / G == pytest.approx(0.25, abs=0.01)
    decel = -2 * np.polyfit(t[t < 0.02], y[t < 0.02], 2)[0]
    assert decel == pytest.approx(expected, rel=0.03)
    free = drake_sim.ball.run(0.0, start, v0, np.zeros(3), drake_sim.cup_position(CUP), 0.05)
    assert free.positions[-1, 1] == pytest.approx(4.3 * free.times[-1], abs=1e-9)  # no drag: a parabola


def test_with_air_drag_a_flight_is_no_contact_and_a_throw_scores(drake_sim, drag_sim):
    """Drag above ~2.8 m/s decelerates the ball by more than the contact detector's 1 m/s^2: a fast flight was read as a
    contact at the release instant and every throw scored 0.  The detector subtracts the drag it knows."""
    start, v0 = np.array([0.0, 0.0, 2.5]), np.array([0.0, 8.0, 2.0])  # drag ~0.9 g: well above the threshold
    ball = drag_sim.ball.run(0.0, start, v0, np.zeros(3), drag_sim.cup_position(CUP), 0.3)
    assert not ball.bounces  # 0.3 s of free flight, 2.5 m above anything
    cup = drag_sim.cup_position(CUP)
    rollouts = [drag_sim.simulate(drag_sim.initial_parameters(np.random.default_rng(s)), cup) for s in range(4)]
    for r in rollouts:
        assert r.status == "ok" and len(r.bounces) >= 2 and r.bounces[0].body == "table"
        assert r.bounces[0].time > r.release_time + 0.3  # the first contact is the table's, not the release
        assert r.reward > 0
    # drag slows the ball: each first bounce comes earlier and nearer than without it
    for s, r in enumerate(rollouts):
        free = drake_sim.simulate(drake_sim.initial_parameters(np.random.default_rng(s)), cup)
        assert r.bounces[0].time < free.bounces[0].time and r.bounces[0].position[1] < free.bounces[0].position[1]


@pytest.mark.slow
def test_a_learning_run_with_air_drag_succeeds():
    from beerpong_core.experiment import Experiment

    exp = Experiment(learner="osp", scenario="static", cup=2.8, seed=0, rollouts=30,
                     simulator_settings={"air_drag": True}).build()
    result = exp.run(until=lambda res: any(r.success and r.safe for r in res.rollouts))  # stop at the first
    assert any(r.success and r.safe for r in result.rollouts)  # rollout 13 here (docs/results.md)


def test_the_arm_has_the_documented_lengths(drake_sim):
    """Shoulder axis 0.346 m below the (hanging) base, then 0.55 + 0.3 + 0.0609 m (DH d3, d5, d7) to the palm."""
    arm = drake_sim.arm
    plant = arm.plant
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, np.zeros(plant.num_positions()))
    base = drake_sim.sim_config.base_height
    z = {name: plant.GetFrameByName(name).CalcPoseInWorld(ctx).translation()[2]
         for name in ("shoulder_pitch_link", "palm_link")}
    assert base - z["shoulder_pitch_link"] == pytest.approx(0.346, abs=1e-9)
    assert z["shoulder_pitch_link"] - z["palm_link"] == pytest.approx(0.55 + 0.3 + 0.0609, abs=1e-9)


def test_torque_use_is_measured_and_fail_mode_stops_a_saturated_throw(drake_sim, init_rollouts):
    """Every rollout says how hard the motors were driven; torque_limit_mode='fail' makes a clipped throw a fault."""
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    for r in init_rollouts.values():
        assert r.peak_torque_ratio > 0 and 0.0 <= r.saturated_time <= r.release_time + 1e-9 or not r.released
        assert ("torque_saturated" in r.flags) == (r.peak_torque_ratio > 1.0)
        assert (r.saturated_time > 0) == (r.peak_torque_ratio > 1.0)
    sim = drake_sim
    strong = np.concatenate([[1.8, 1.2, 0.0], np.full(12, 1.5)])  # a fast, wide swing: the shoulder saturates
    clipped = sim.simulate(strong, sim.cup_position(CUP))
    assert clipped.peak_torque_ratio > 1.0 and clipped.saturated
    failing = DrakeWamSimulator(torque_limit_mode="fail").simulate(strong, sim.cup_position(CUP))
    assert failing.status == "joint_limit" and failing.reward == 0.0 and not failing.success and not failing.bounces
    assert failing.peak_torque_ratio == clipped.peak_torque_ratio and not failing.safe


def test_successive_table_bounces_follow_the_restitution_in_closed_form(drake_sim):
    """A ball dropped on the table's face bounces with heights falling by e^2 each time, in closed form.

    (A ball just bounced starts on the plane, within rounding: a rounding error below it once made the next
    landing pass through the table into a Drake zone that launched the ball.)"""
    sim = drake_sim
    cfg = sim.sim_config
    h = 0.3
    z0 = cfg.table_top + cfg.ball_radius
    ball = drop(sim, [0.5, 2.0, z0 + h], [0.0, 0.0, 0.0], sim.cup_position(3.7), 1.5)
    e = cfg.table.restitution
    v1 = math.sqrt(2 * G * h)
    expected = [v1 / G]
    for k in range(1, 3):
        expected.append(expected[-1] + 2 * e**k * v1 / G)
    # the run stops at the third: the outcome is decided once two table bounces have happened
    times = [b.time for b in ball.bounces]
    assert [b.body for b in ball.bounces] == ["table"] * 3
    np.testing.assert_allclose(times, expected, atol=1e-9)
    assert ball.positions[:, 2].max() <= z0 + h + 1e-9 and ball.positions[:, 2].min() >= z0 - 1e-9


def test_a_ball_a_rounding_error_below_the_table_after_a_bounce_still_lands_on_it(drake_sim):
    cfg = drake_sim.sim_config
    z = cfg.table_top + cfg.ball_radius - 1e-12
    t, plane = drake_sim.ball._next_plane_hit(0.5, np.array([0.0, 2.0, z]), np.array([0.0, 1.0, 3.0]), 2.0)
    assert plane == "table" and t == pytest.approx(0.5 + 2 * 3.0 / G, abs=1e-9)


def test_a_throw_over_a_joint_limit_is_no_success_even_when_the_ball_lands_in_the_cup(drake_sim, monkeypatch):
    """The success rule says what a safe throw is: the game's rule on a throw the arm can make as asked."""
    import beerpong_sim_drake.simulator as simulator_module

    sim = drake_sim
    good = json.loads((REPO / "datasets" / "known_good.json").read_text())["throws"][0]
    p, cup = np.array(good["parameters"]), sim.cup_position(good["cup_distance"])
    ok = sim.simulate(p, cup)
    assert ok.success and ok.safe and ok.status == "ok"
    # a velocity limit below the throw's speeds flags the same motion (it is not clipped): the ball's path is the
    # same, in the cup, but the arm could not have made it
    monkeypatch.setattr(simulator_module, "VELOCITY_LIMITS", np.full(7, 0.5))
    flagged = sim.simulate(p, cup)
    assert flagged.status == "joint_limit" and "velocity_exceeded" in flagged.flags
    assert flagged.bounces == ok.bounces and flagged.final_position.tolist() == ok.final_position.tolist()
    assert not flagged.success and not flagged.safe and flagged.reward == ok.reward


@pytest.mark.shipped_data
def test_the_bounce_search_s_caches_change_no_rollout(drake_sim, monkeypatch):
    """The bounce search runs every 10 ms chunk; it evaluates only the dense output's new steps and names a contact
    run once.  On run42's throws with the most bounces (rolls along the rim, into the cup and out), every field
    equals the one computed with nothing cached, bit for bit, and the stored one (recorded on another machine:
    within the tolerance, the outcome identical)."""
    from beerpong_core.store import open_store

    with open_store(REPO / "datasets" / "run42.h5") as store:
        stored = sorted(store.rollouts(), key=lambda r: -r.n_bounces)[:3]
    assert min(r.n_bounces for r in stored) >= 4
    cached = [drake_sim.simulate(r.parameters, r.cup_position) for r in stored]
    ball = drake_sim.ball

    def full_values(dense):
        return np.asarray(dense.get_segment_times()), dense.vector_values(np.asarray(dense.get_segment_times()))

    monkeypatch.setattr(ball, "_step_values", full_values)
    monkeypatch.setattr(ball, "_body_of_contact", ball._name_contact)
    uncached = [drake_sim.simulate(r.parameters, r.cup_position) for r in stored]
    for r, a, b in zip(stored, cached, uncached, strict=True):
        assert a.differences(b) == []
        assert_same(r, a)
        assert a.bounces == b.bounces and a.end_time == b.end_time
    assert any(r.success for r in cached) and any(r.bounces[1].body == "cup_rim" for r in cached)


def test_a_ball_in_flight_feels_no_force_and_one_pressed_in_does(drake_sim):
    """The force element skips the ball's own sphere (always in the distance query's answer) and every surface
    farther than a radius: in flight inside the cup the force is exactly zero."""
    from pydrake.math import RigidTransform

    ball_phase, cfg = drake_sim.ball, drake_sim.sim_config
    cup = drake_sim.cup_position(CUP)
    plant, qctx = ball_phase.plant, ball_phase._query_context
    ball_phase.cup_joint.set_translation(qctx, CUP)
    for height, pressed in ((0.06, False), (cfg.cup_liquid_depth + cfg.ball_radius - 1e-4, True)):
        p = cup + [0.0, 0.0, height]
        plant.SetFreeBodyPose(qctx, ball_phase.ball, RigidTransform(p))
        query = ball_phase._query_port.Eval(qctx)
        assert any(h.distance < 0 for h in query.ComputeSignedDistanceToPoint(p, cfg.ball_radius))  # its own sphere
        force, torque = ball_phase.contact.contact_forces(p, np.array([0.0, 0.5, -1.0]), np.zeros(3), query)
        assert (force[2] > 0) == pressed
        if not pressed:
            assert force.tolist() == [0.0, 0.0, 0.0] and torque.tolist() == [0.0, 0.0, 0.0]
