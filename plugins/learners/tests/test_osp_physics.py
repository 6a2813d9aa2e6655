"""Tests of ``osp-physics`` against the real Drake simulator: its kinematics against the Drake arm, its nominal model
against real rollouts, every gradient it plans with against finite differences, the bounce coefficients it fits
from rollouts, and cold learning on a few cases.

The learner learns the robot from the simulator's Task and must not import the simulator: checked in a fresh
interpreter.  The simulator is called here only to compare with and to throw (in tests, never by the learner).
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.drake
pytest.importorskip("pydrake")
pytest.importorskip("beerpong_sim_drake")

from beerpong_core.experiment import Experiment  # noqa: E402
from beerpong_core.testing import LineSimulator  # noqa: E402
from beerpong_learners.osp_constraints import Aim, log_factor  # noqa: E402
from beerpong_learners.osp_forward_model import ForwardModel, Points  # noqa: E402
from beerpong_learners.osp_gp_fits import GPFits  # noqa: E402
from beerpong_learners.osp_objective import objective_and_grad  # noqa: E402
from beerpong_learners.osp_physics import PhysicsPilco  # noqa: E402
from beerpong_learners.osp_physics_model import PhysicsForwardModel  # noqa: E402
from beerpong_learners.osp_targets import first_contact, rim_crossing, second_bounce_time  # noqa: E402
from beerpong_learners.physics_flight import BounceCoefficients  # noqa: E402
from beerpong_learners.physics_kinematics import HolderKinematics  # noqa: E402
from beerpong_learners.physics_model import OUTPUTS, NominalModel  # noqa: E402

RIM = 0.12


@pytest.fixture(scope="module")
def task(drake_sim):
    return drake_sim.task()


@pytest.fixture(scope="module")
def throws(drake_sim):
    """Six initial throws (seeds 0-5) at the 2.8 m cup: (parameters (6, 15), rollouts)."""
    thetas = np.array([drake_sim.initial_parameters(np.random.default_rng(s)) for s in range(6)])
    cup = drake_sim.cup_position(2.8)
    return thetas, [drake_sim.simulate(t, cup) for t in thetas]


def central(f, x, eps=1e-5):
    return np.array([(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(len(x))])


def fits(seed=0):
    return GPFits(np.random.default_rng(seed), n_restarts=0, length_scale_prior=2.0, refit=True)


def test_importing_the_learner_imports_no_drake():
    code = ("import sys, beerpong_learners.osp_physics, beerpong_learners.physics_model; "
            "assert 'pydrake' not in sys.modules and 'beerpong_sim_drake' not in sys.modules, "
            "sorted(m for m in sys.modules if 'drake' in m)")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_kinematics_of_the_task_match_the_drake_arm(drake_sim, task):
    """The Task's chain (the learner's forward kinematics) against Drake's holder pose, opening and spatial
    velocity, at joint vectors across the range."""
    kin = HolderKinematics(task.robot, task.holder)
    rng = np.random.default_rng(0)
    q, qd = rng.uniform(-1.5, 1.5, (6, 3)), rng.normal(0.0, 3.0, (6, 3))
    position, opening = drake_sim.arm.holder_poses(q)
    mine = kin.motion(q, qd)
    assert np.allclose(mine.position, position, atol=1e-8) and np.allclose(mine.opening, opening, atol=1e-8)
    plant = drake_sim.arm.plant
    ctx = plant.CreateDefaultContext()
    holder = plant.GetBodyByName("holder")
    for i in range(len(q)):
        plant.SetPositionsAndVelocities(ctx, np.concatenate([q[i], qd[i]]))
        v = holder.EvalSpatialVelocityInWorld(ctx)
        assert np.allclose(mine.velocity[i], v.translational(), atol=1e-8)
        assert np.allclose(mine.angular_velocity[i], v.rotational(), atol=1e-8)


def test_nominal_model_predicts_real_rollouts(drake_sim, task, throws):
    """With the scene's own bounce coefficients (read here, in a test: the learner fits them), the nominal model
    of the desired motion predicts each throw's release within 1.5 ms and where it comes down within 1.5 cm."""
    table = drake_sim.sim_config.table
    model = NominalModel(task, BounceCoefficients(table.restitution, table.friction))
    thetas, rollouts = throws
    cup = rollouts[0].cup_position
    pred = model.predict(thetas, float(cup[2]) + RIM)
    assert pred.released.all()
    for i, r in enumerate(rollouts):
        assert abs(pred.release_time[i] - r.release_time) < 1.5e-3
        assert abs(pred.first_y[i] - first_contact(r)) < 0.01
        assert abs(pred.rim_y[i] - rim_crossing(r, RIM)) < 0.015
        assert abs(pred.second_time[i] - second_bounce_time(r)) < 0.01
        assert pred.limit_excess[i] < 0 and pred.speed_excess[i] < 0  # the paper's throws stay within the limits


def test_every_gradient_of_the_nominal_model_matches_central_differences(task, throws):
    model = NominalModel(task, BounceCoefficients(0.9, 0.2))
    for theta in throws[0][:3]:
        pred, jac = model.predict_with_jacobian(theta, 0.924)
        row = model.predict(theta[None, :], 0.924)
        for name in OUTPUTS:
            assert math.isclose(getattr(pred, name)[0], getattr(row, name)[0], rel_tol=1e-9, abs_tol=1e-12), name
            fd = central(lambda x, name=name: float(getattr(model.predict(x[None, :], 0.924), name)[0]), theta)
            scale = max(1.0, float(np.abs(fd).max()))
            # the release margin's peaks are second differences of positions at the 1 ms step, its slope a third:
            # strongly curved in theta, so forward differences of 1e-6 rad are off by a few parts in a thousand
            tolerance = {"slope": 1e-2, "clearance": 2e-3}.get(name, 1e-4)
            assert np.allclose(jac[name], fd, rtol=tolerance, atol=tolerance * scale), (name, jac[name], fd)


def test_forward_model_fits_the_bounce_and_the_residual_from_rollouts(drake_sim, task, throws):
    model = PhysicsForwardModel(task, rim_height=RIM)
    assert isinstance(model, ForwardModel) and model.fitted
    thetas, rollouts = throws
    model.aim(float(rollouts[0].cup_position[2]) + RIM)
    before = model.predict(thetas)[0]
    model.observe(rollouts)
    model.fit(Points(thetas, np.zeros(6), np.ones(6, bool), np.full(6, np.nan)), fits())
    # the simulator bounces on the table's face in closed form: one bounce gives its restitution exactly
    assert math.isclose(model.coefficients_.restitution, drake_sim.sim_config.table.restitution, abs_tol=1e-3)
    observed = np.array([rim_crossing(r, RIM) for r in rollouts])
    after, var = model.predict(thetas)
    assert np.abs(after - observed).max() < 0.004 < np.abs(before - observed).max()  # the prior's e was off
    assert np.all(var < model.residual.sd**2)
    assert model.in_residual_.all() and np.abs(model.residuals_).max() < 0.015
    # the forward model's gradient (nominal by forward differences + the residual GP's analytic one)
    theta = thetas[0] + 0.02
    _, _, dmu, dv = model.predict_with_grad(theta)
    fd_mu = central(lambda x: model.predict(x[None, :])[0][0], theta)
    assert np.allclose(dmu, fd_mu, atol=1e-4 * max(1, abs(dmu).max()))
    assert np.allclose(dv, central(lambda x: model.predict(x[None, :])[1][0], theta), atol=1e-8)


def test_planner_objective_and_constraints_gradients_match_finite_differences(task, throws):
    """What SLSQP sees: log J through the physics model, and the log-probabilities of every constraint."""
    learner = PhysicsPilco()
    lo, hi = task.bounds
    learner.setup(task.n_params, (lo, hi), throws[0][0], seed=0, task=task)
    assert learner.physics_ and "nominal model" in learner.summary()
    learner.model_.aim(0.924)
    learner.tell(throws[1][:2])
    learner.model_.fit(Points(learner.X_, learner.y_, learner.in_model_, learner.release_), fits())
    model, aim = learner.model_, Aim(2.8)
    for theta in (throws[0][2], throws[0][3] + 0.05):
        _, grad = objective_and_grad(model, theta, 2.8, learner.b, learner.kappa, log_scale=True)
        fd = central(lambda x: objective_and_grad(model, x, 2.8, learner.b, learner.kappa, log_scale=True)[0], theta)
        assert np.allclose(grad, fd, rtol=1e-3, atol=1e-3 * max(1.0, abs(fd).max()))
        for c in learner.constraints_:
            lp, g = c.log_prob(theta, aim)
            assert math.isclose(lp, float(c.log_prob_many(theta[None, :], aim)[0]), rel_tol=1e-6, abs_tol=1e-9)
            fd = central(lambda x, c=c: c.log_prob(x, aim)[0], theta)
            assert np.allclose(g, fd, rtol=1e-3, atol=1e-3 * max(1.0, abs(fd).max())), c.name
        both = log_factor(learner.constraints_, aim)(theta)
        assert math.isclose(both[0], sum(c.log_prob(theta, aim)[0] for c in learner.constraints_))


def first_success(seed, cup, budget=6, **settings):
    exp = Experiment(learner="osp-physics", scenario="static", cup=cup, seed=seed, rollouts=budget,
                     learner_settings=settings).build()
    found = {}

    def on_rollout(k, r):
        if r.success and r.safe and "k" not in found:
            found["k"] = k + 1

    exp.run(on_rollout=on_rollout, until=lambda res: "k" in found)
    return found.get("k"), exp.learner_


def test_osp_physics_succeeds_cold_within_three_throws():
    # settings were chosen on seeds 0-9 at cups 2.0-3.7 m: these are other seeds
    for seed, cup in ((41, 2.15), (42, 3.55)):
        k, learner = first_success(seed, cup)
        assert k is not None and k <= 3, (seed, cup, k)
        assert learner.physics_ and "bounces" in learner.summary()


def test_osp_physics_cold_first_successes_over_cases():
    cases = [(50 + i, cup) for i, cup in enumerate((2.05, 2.45, 2.85, 3.25, 3.65, 2.65))]
    counts = [first_success(seed, cup, budget=10)[0] for seed, cup in cases]
    assert None not in counts and np.median(counts) <= 2, counts


def test_osp_physics_without_the_residual_still_plans_on_the_nominal_model():
    k, learner = first_success(43, 2.6, residual=False)
    assert k is not None and k <= 3 and learner.model_.residual is None


def test_osp_physics_without_a_robot_is_osp():
    learner = PhysicsPilco()
    sim = LineSimulator()
    learner.setup(sim.n_params, sim.parameter_bounds(), np.zeros(sim.n_params), seed=0)
    assert not learner.physics_ and "OSP's GP instead" in learner.summary()
    cup = sim.cup_position(2.8)
    for _ in range(3):
        learner.tell([sim.simulate(p, cup) for p in learner.ask(cup)])
    assert type(learner.model_).__name__ == "GPForwardModel"
