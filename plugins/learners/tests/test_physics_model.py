"""Unit tests of osp-physics' physics, without a simulator: the Task's robot facts, the kinematics, the flight and
the bounce in closed form, the bounce coefficients' fit, the residual GP.

The kinematics against the Drake arm, the nominal model against real rollouts and every gradient of the model
are in ``test_osp_physics.py`` (they need the real task) and ``plugins/sim_drake/tests/test_task_robot.py``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beerpong_core.dmp import DMPConfig, DMPPolicy
from beerpong_core.task import ChainJoint, Holder, KinematicChain, Task
from beerpong_learners.osp_gp_fits import GPFits
from beerpong_learners.osp_physics_model import Residual
from beerpong_learners.physics_flight import BounceCoefficients, bounce, descent_time, fit_bounce
from beerpong_learners.physics_kinematics import HolderKinematics, rotation_about

G = 9.81


def planar_chain(lengths=(0.5, 0.3), tool=0.1, held=0.0) -> KinematicChain:
    """A planar arm hanging from (0, 0, 2) swinging about x: joint 1 at the mount, then links of ``lengths``, a
    held twist joint in between, the holder ``tool`` beyond the last joint."""
    down = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))  # rotated pi about x: z points down
    joints = (ChainJoint("a", (0.0, 0.0, 0.0), axis=(1.0, 0.0, 0.0)),
              ChainJoint("twist", (0.0, 0.0, lengths[0]), axis=(0.0, 0.0, 1.0), held=held),
              ChainJoint("b", (0.0, 0.0, 0.0), axis=(1.0, 0.0, 0.0)),
              ChainJoint("c", (0.0, 0.0, lengths[1]), axis=(1.0, 0.0, 0.0)))
    return KinematicChain(joints, base_xyz=(0.0, 0.0, 2.0), base_rotation=down, tool_xyz=(0.0, 0.0, tool),
                          lower=(-2.0, -2.0, -2.0), upper=(2.0, 2.0, 2.0), velocity_limits=(10.0, 10.0, 10.0))


def planar_position(q, lengths=(0.5, 0.3), tool=0.1) -> np.ndarray:
    """The closed form of :func:`planar_chain`'s holder (held twist 0): a planar 3-link arm pointing down at 0."""
    a1, a2, a3 = q[0], q[0] + q[1], q[0] + q[1] + q[2]
    # rotating the downward arm about +x by a moves it towards -y... : in the base frame z points down and y is
    # flipped, a rotation by a about x turns (0, 0, l) into (0, -l sin a, l cos a), i.e. world (0, l sin a, -l cos a)
    y = lengths[0] * math.sin(a1) + lengths[1] * math.sin(a2) + tool * math.sin(a3)
    z = 2.0 - lengths[0] * math.cos(a1) - lengths[1] * math.cos(a2) - tool * math.cos(a3)
    return np.array([0.0, y, z])


angles = st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3)


# ----------------------------------------------------------------- the task
def test_task_carries_the_robot_and_serialises():
    chain = planar_chain()
    policy = DMPPolicy(start=(0.0, 0.5, 0.0), joint_names=("a", "b", "c"), config=DMPConfig(tau=1.0))
    task = Task(n_params=15, parameter_names=tuple(f"p{i}" for i in range(15)),
                bounds=(np.full(15, -1.0), np.full(15, 1.0)), cup_range=(2.0, 3.0), default_cup=2.5,
                robot=chain, holder=Holder(opening=(0.0, 1.0, 0.0)), policy=policy, gravity=(0, 0, -G),
                control_step=0.001)
    assert task.knows_robot and chain.active_names == ("a", "b", "c") and chain.n_active == 3
    d = json.loads(json.dumps(task.to_dict()))
    assert d["robot"]["joints"][1]["held"] == 0.0 and d["holder"]["release_rule"] == "directional"
    assert d["policy"]["start"] == [0.0, 0.5, 0.0] and d["gravity"] == [0.0, 0.0, -G]
    plain = Task(n_params=2, parameter_names=("x", "y"), bounds=(np.zeros(2), np.ones(2)), cup_range=(2.0, 3.0),
                 default_cup=2.5)
    assert not plain.knows_robot and plain.to_dict()["robot"] is None


@pytest.mark.parametrize("make, fragment", [
    (lambda: ChainJoint("j", (0, 0, 0), axis=(1.0, 1.0, 0.0)), "unit vector"),
    (lambda: ChainJoint("j", (0, 0, 0), rotation=np.eye(3) * 2), "rotation matrix"),
    (lambda: KinematicChain((ChainJoint("j", (0, 0, 0), held=0.0),)), "active joint"),
    (lambda: KinematicChain((ChainJoint("j", (0, 0, 0)),), lower=(1.0,), upper=(0.0,)), "above upper"),
    (lambda: Holder(opening=(1.0, 0.0, 0.0), release_rule="grip"), "release rule"),
    (lambda: Holder(opening=(1.0, 0.0, 0.0), release_threshold=0.0), "positive"),
    (lambda: Task(n_params=15, parameter_names=tuple(map(str, range(15))), bounds=(np.zeros(15), np.ones(15)),
                  cup_range=(2, 3), default_cup=2.5, policy=DMPPolicy(start=(0.0, 0.0), joint_names=("a", "b"))),
     "policy has 10 parameters"),
])
def test_task_rejects_inconsistent_robot_facts(make, fragment):
    with pytest.raises(Exception, match=fragment):
        make()


# --------------------------------------------------------------- kinematics
@settings(max_examples=40, deadline=None)
@given(angles)
def test_kinematics_of_a_planar_chain_match_the_closed_form(q):
    kin = HolderKinematics(planar_chain(), Holder(opening=(0.0, 0.0, 1.0)))
    m = kin.motion(np.array(q))
    assert np.allclose(m.position, planar_position(q), atol=1e-12)
    assert np.allclose(m.rotation @ m.rotation.T, np.eye(3), atol=1e-12)
    # the opening (the tool's z) points along the last link, away from the wrist
    a3 = sum(q)
    assert np.allclose(m.opening, [0.0, math.sin(a3), -math.cos(a3)], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(angles, st.lists(st.floats(-5, 5), min_size=3, max_size=3), st.floats(-1.0, 1.0))
def test_kinematic_velocities_are_the_derivatives_of_the_pose(q, qd, twist):
    """The geometric Jacobian's velocity and angular velocity against finite differences of the pose along qd."""
    kin = HolderKinematics(planar_chain(held=twist), Holder(opening=(1.0, 0.0, 0.0)))
    q, qd, h = np.array(q), np.array(qd), 1e-6
    m = kin.motion(q, qd)
    ahead, behind = kin.motion(q + h * qd), kin.motion(q - h * qd)
    assert np.allclose(m.velocity, (ahead.position - behind.position) / (2 * h), atol=1e-6)
    rdot = (ahead.rotation - behind.rotation) / (2 * h)
    omega_hat = rdot @ m.rotation.T  # skew-symmetric [omega]x
    assert np.allclose([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]], m.angular_velocity, atol=1e-6)


def test_kinematics_vectorise_over_any_leading_shape():
    kin = HolderKinematics(planar_chain(), Holder(opening=(0.0, 0.0, 1.0)))
    q = np.random.default_rng(0).uniform(-1, 1, (4, 5, 3))
    m = kin.motion(q, np.ones_like(q))
    assert m.position.shape == (4, 5, 3) and m.rotation.shape == (4, 5, 3, 3) and m.velocity.shape == (4, 5, 3)
    single = kin.motion(q[2, 3], np.ones(3))
    assert np.allclose(m.position[2, 3], single.position) and np.allclose(m.velocity[2, 3], single.velocity)


@given(st.floats(-3, 3))
def test_rotation_about_is_a_rotation(angle):
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    r = rotation_about(axis, np.array(angle))
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(r), 1.0)
    assert np.allclose(r @ axis, axis) and np.isclose(np.trace(r), 1 + 2 * math.cos(angle))


# ------------------------------------------------------------------- flight
def test_descent_time_closed_form():
    # thrown up at 3 m/s from 1 m: comes down through 0.5 m after (3 + sqrt(9 + 2 g 0.5)) / g
    assert math.isclose(float(descent_time(1.0, 3.0, 0.5, G)), (3 + math.sqrt(9 + G)) / G)
    assert math.isclose(float(descent_time(1.0, 0.0, 1.0, G)), 0.0)  # at the plane, at the apex
    assert math.isnan(float(descent_time(1.0, 1.0, 2.0, G)))  # the apex (1.05 m) stays below 2 m


@settings(max_examples=60, deadline=None)
@given(st.floats(0.5, 2.0), st.floats(-5, 5), st.floats(0.0, 1.5))
def test_descent_time_lands_on_the_plane_coming_down(z0, vz, height):
    t = float(descent_time(z0, vz, height, G))
    if math.isnan(t):  # the apex stays below the plane, or the ball is below it and falling
        assert vz**2 / (2 * G) + z0 < height or (z0 < height and vz <= 0)
        return
    assert t >= 0 and math.isclose(z0 + vz * t - 0.5 * G * t * t, height, abs_tol=1e-9)
    assert vz - G * t <= 1e-9  # descending (or at the apex)


# ------------------------------------------------------------------- bounce
def test_bounce_without_friction_reverses_the_normal_velocity_only():
    v, w = bounce(np.array([0.1, 2.0, -4.0]), np.array([3.0, 0.0, 0.0]), 0.8, 0.0, 0.02)
    assert np.allclose(v, [0.1, 2.0, 3.2]) and np.allclose(w, [3.0, 0.0, 0.0])


def test_bounce_sliding_closed_form():
    # slip 2 m/s, normal impulse 1.9 * 4 = 7.6 per unit mass: friction 0.1 gives 0.76, less than the 0.8 that
    # would stop the slip (2/5 of it for a thin shell): the ball slides, loses mu (1 + e) |vz| of its speed
    v, w = bounce(np.array([0.0, 2.0, -4.0]), np.zeros(3), 0.9, 0.1, 0.02)
    assert np.allclose(v, [0.0, 2.0 - 0.76, 3.6])
    assert np.allclose(w, [-0.76 / (2 / 3 * 0.02), 0.0, 0.0])  # spin about -x: topspin for a ball moving along +y


def test_bounce_rolling_closed_form():
    # enough friction: the contact point stops, v_t' = v_t - 2/5 slip (thin shell: k / (1 + k) = 0.4)
    vy, wx, r = 2.0, 30.0, 0.02
    slip = vy + r * wx
    v, w = bounce(np.array([0.0, vy, -4.0]), np.array([wx, 0.0, 0.0]), 0.9, 1.0, r)
    assert np.allclose(v[:2], [0.0, vy - 0.4 * slip])
    assert math.isclose(v[1] + r * w[0], 0.0, abs_tol=1e-12)  # leaves rolling
    solid, _ = bounce(np.array([0.0, vy, -4.0]), np.array([wx, 0.0, 0.0]), 0.9, 1.0, r, inertia_factor=0.4)
    assert math.isclose(solid[1], vy - slip * 0.4 / 1.4)


@settings(max_examples=60, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-8, -0.5), st.floats(-50, 50), st.floats(-50, 50),
       st.floats(0.3, 1.0), st.floats(0.0, 1.0))
def test_bounce_invariants(vx, vy, vz, wx, wy, e, mu):
    """The normal velocity is -e vz; the tangential impulse is at most mu times the normal; the slip never
    reverses (friction only slows it); angular momentum about the contact point is kept."""
    v_in, w_in, r = np.array([vx, vy, vz]), np.array([wx, wy, 0.0]), 0.02
    v, w = bounce(v_in, w_in, e, mu, r)
    assert math.isclose(v[2], -e * vz, rel_tol=1e-12)
    dv = v[:2] - v_in[:2]
    assert np.linalg.norm(dv) <= mu * (1 + e) * -vz + 1e-9
    slip_in = np.array([vx - r * wy, vy + r * wx])
    slip_out = np.array([v[0] - r * w[1], v[1] + r * w[0]])
    assert float(slip_in @ slip_out) >= -1e-9
    # L about the contact point: m r x v + I w (tangential part), per unit mass, with I = 2/3 r^2
    def l_contact(vv, ww):
        return np.cross(np.array([0.0, 0.0, r]), vv)[:2] + 2 / 3 * r * r * ww[:2]
    assert np.allclose(l_contact(v_in, w_in), l_contact(v, w), atol=1e-9)


def test_fit_bounce_recovers_the_coefficients():
    rng = np.random.default_rng(0)
    v_in = np.column_stack([np.zeros(6), rng.uniform(1.5, 3.0, 6), rng.uniform(-5, -3, 6)])
    w_in = np.column_stack([rng.uniform(80, 120, 6), np.zeros(6), np.zeros(6)])  # slip 3.5-5.5 m/s: it slides
    v_out, _ = bounce(v_in, w_in, 0.86, 0.15, 0.02)
    prior = BounceCoefficients(0.9, 0.3)
    fitted = fit_bounce(v_in, w_in, v_out, 0.02, prior, (0.05, 0.1), 1e-4)
    assert fitted.n_observed == 6
    assert math.isclose(fitted.restitution, 0.86, abs_tol=1e-4) and math.isclose(fitted.friction, 0.15, abs_tol=1e-3)
    assert fit_bounce(np.empty((0, 3)), np.empty((0, 3)), np.empty((0, 3)), 0.02, prior, (0.05, 0.1), 0.01) == prior
    # rolling bounces only bound mu from below: it stays near the prior, above the bound
    w_roll = np.column_stack([np.zeros(6), np.zeros(6), np.zeros(6)])
    v_roll, _ = bounce(v_in, w_roll, 0.86, 0.8, 0.02)
    rolled = fit_bounce(v_in, w_roll, v_roll, 0.02, prior, (0.05, 0.1), 1e-4)
    assert rolled.friction >= 0.2 and math.isclose(rolled.restitution, 0.86, abs_tol=1e-4)


# ----------------------------------------------------------------- residual
def test_residual_is_its_prior_without_data_and_learns_a_bias():
    res = Residual(sd=0.01, length=0.5, noise=0.003, refit_min=8)
    x = np.zeros(15)
    m, v, dm, dv = res.predict_with_grad(x)
    assert m == 0.0 and math.isclose(v, 1e-4) and not dm.any() and not dv.any()
    fits = GPFits(np.random.default_rng(0), n_restarts=0, length_scale_prior=2.0, refit=True)
    X = np.random.default_rng(1).normal(0, 0.05, (3, 15))
    assert not res.fit(X, np.full(3, 0.012), fits)  # fewer than refit_min points: no optimisation
    mean, var = res.predict(X)
    assert np.all(np.abs(mean - 0.012) < 0.002) and np.all(var < 1e-4)
    far_mean, far_var = res.predict(X + 5.0)
    assert abs(far_mean[0]) < 1e-6 and math.isclose(far_var[0], 1e-4, rel_tol=1e-6)
    # the gradient of the residual's mean and variance (the GP's own, analytic) against finite differences
    x0 = X[0] + 0.1
    _, _, dm0, dv0 = res.predict_with_grad(x0)
    eps = 1e-6
    fd_m = np.array([(res.predict_with_grad(x0 + eps * e)[0] - res.predict_with_grad(x0 - eps * e)[0]) / (2 * eps)
                     for e in np.eye(15)])
    fd_v = np.array([(res.predict_with_grad(x0 + eps * e)[1] - res.predict_with_grad(x0 - eps * e)[1]) / (2 * eps)
                     for e in np.eye(15)])
    assert np.allclose(dm0, fd_m, atol=1e-8) and np.allclose(dv0, fd_v, atol=1e-10)
