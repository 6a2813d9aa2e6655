"""Tests of the built-in learners (beerpong_learners: FD, PoWER, One Step PILCO).

FD and PoWER are checked on their update formulas with numbers worked out by
hand and on synthetic rewards told through the ask/tell interface.  OSP is
checked end to end on a test-only simulator whose second bounce ``d2`` is a
known smooth function of the parameters, so "did it find the cup" has an exact
answer without Drake: cold start from the paper's initialisation, warm start
from rollouts at other cups, and the shifting cup through ``run_learning``.
"""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from beerpong_core.dmp import paper_initial_parameters
from beerpong_core.learning import run_learning
from beerpong_core.protocols import Learner, Simulator
from beerpong_core.rollout import Bounce, Rollout
from beerpong_core.scenarios import ShiftingScenario, StaticScenario
from beerpong_learners.fd import FiniteDifferenceLearner, least_squares_gradient
from beerpong_learners.osp import OneStepPilco
from beerpong_learners.osp_constraints import Aim, Deadline, FirstBounce, ReleaseBranch, log_factor
from beerpong_learners.osp_interval import interval_log_prob
from beerpong_learners.osp_objective import objective_mu_var_and_grad
from beerpong_learners.osp_targets import in_forward_model, model_target, second_bounce_time
from beerpong_learners.power import PowerLearner, power_update

P = 15
CUP = np.array([0.0, 2.8, 0.804])
WIDE = (np.full(P, -10.0), np.full(P, 10.0))


def told(learner, rewards_of, cup=CUP):
    """One ask/tell round with synthetic rewards; returns the rollouts told."""
    batch = learner.ask(cup)
    rollouts = [Rollout(parameters=p, cup_position=cup, reward=rewards_of(p)) for p in batch]
    learner.tell(rollouts)
    return rollouts


def in_turn(*rewards):
    """A reward function that returns ``rewards`` one after the other, whatever the parameters."""
    values = iter(rewards)
    return lambda _params: next(values)


# --------------------------------------------------------------- test simulator
class SmoothD2Simulator:
    """A test-only simulator: the second bounce lands at a known, smooth ``d2(theta)``.

    ``d2 = offset + a . (theta - theta_ref) + wiggle * sin(w . (theta - theta_ref))``
    (a mildly nonlinear function, ``|a| = slope`` m/rad, ``|w| = 1``).  Every
    throw is released and bounces twice, first half way, then at ``y = d2``;
    the reward is ``exp(-(d2 - cup_y)^2 / (2 b))`` and it is a success when
    ``|d2 - cup_y| < 0.02`` m.
    """

    name = "test-smooth-d2"
    n_params = P
    cup_range = (2.0, 3.7)
    default_cup = 2.8
    table_z = 0.8
    tolerance = 0.02

    def __init__(self, offset: float = 2.5, slope: float = 2.0, wiggle: float = 0.05, b: float = 0.01,
                 seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.a = rng.normal(size=P)
        self.a *= slope / np.linalg.norm(self.a)  # (P,)
        self.w = rng.normal(size=P)
        self.w /= np.linalg.norm(self.w)  # (P,)
        self.offset, self.slope, self.wiggle, self.b = offset, slope, wiggle, b
        self.theta_ref = np.r_[1.25, 1.2, np.zeros(P - 2)]  # the mean of the paper's initialisation
        self.calls = 0

    def d2_of(self, theta) -> float:
        x = np.asarray(theta, dtype=float) - self.theta_ref
        return float(self.offset + self.a @ x + self.wiggle * math.sin(self.w @ x))

    def cup_position(self, distance: float) -> np.ndarray:
        return np.array([0.0, float(distance), self.table_z])

    def simulate(self, params, cup_position, *, record_trajectory: bool = False) -> Rollout:
        self.calls += 1
        p = np.asarray(params, dtype=float)
        cup = np.asarray(cup_position, dtype=float)
        if p.shape != (P,) or not np.all(np.isfinite(p)):
            return Rollout(parameters=np.full(P, np.nan), cup_position=cup, reward=0.0, status="invalid_parameters")
        d2 = self.d2_of(p)
        err = d2 - cup[1]
        z = self.table_z + 0.02
        hit = abs(err) < self.tolerance
        bounces = (Bounce(0.40, [0.0, 0.5 * d2, z], "table"),
                   Bounce(0.70, [0.0, d2, z], "cup_bottom" if hit else "table"))
        traj = np.array([[0.05, 0.0, 0.0, 1.0], [0.70, 0.0, d2, z]], dtype=np.float32) if record_trajectory else None
        return Rollout(parameters=p, cup_position=cup, reward=math.exp(-err**2 / (2 * self.b)), status="ok",
                       success=hit, delta=err**2, dist2_bottom=err**2, dist2_mid=err**2, dist2_top=err**2,
                       bounces=bounces, release_time=0.05, release_position=[0.0, 0.0, 1.0],
                       release_velocity=[0.0, 4.0, 1.0], final_position=[0.0, d2, z], end_time=1.0,
                       ball_trajectory=traj)

    def config(self):
        return {"offset": self.offset, "slope": self.slope, "wiggle": self.wiggle, "b": self.b}

    def initial_parameters(self, rng: np.random.Generator) -> np.ndarray:
        return paper_initial_parameters(rng, 4)

    def parameter_bounds(self):
        return np.r_[-1.0, -1.0, -2.0, np.full(P - 3, -2.0)], np.r_[3.0, 3.0, 2.0, np.full(P - 3, 2.0)]


#: OSP's settings on the toy: it has no table edge (its first bounce, at d2 / 2, comes down as near as
#: 1 m, where the Drake scene's table begins), so the first bounce's lower bound is off; and its
#: flights are not a scene's (a 0.3 s hop between the bounces that barely reaches a rim's height) while
#: its success is defined by d2 itself, so OSP models the paper's d2.
TOY_OSP = {"first_bounce_min": 0.0, "target": "d2"}


@pytest.fixture(scope="module")
def toy():
    return SmoothD2Simulator()


def test_the_test_simulator_is_a_simulator(toy):
    assert isinstance(toy, Simulator)
    rng = np.random.default_rng(0)
    theta = toy.initial_parameters(rng)
    r = toy.simulate(theta, toy.cup_position(2.8))
    assert r.d2 == toy.d2_of(theta) and r.n_bounces == 2 and r.released
    assert model_target(r) == r.d2
    assert toy.simulate(theta, toy.cup_position(2.8)) == r  # deterministic
    # success exactly when |d2 - t| < 0.02, reward the Gaussian of the miss
    assert toy.simulate(theta, toy.cup_position(r.d2 + 0.019)).success
    miss = toy.simulate(theta, toy.cup_position(r.d2 + 0.021))
    assert not miss.success and miss.reward == pytest.approx(math.exp(-0.021**2 / 0.02))
    assert toy.simulate(np.full(P, np.nan), toy.cup_position(2.8)).status == "invalid_parameters"


@pytest.mark.parametrize("cls", [FiniteDifferenceLearner, PowerLearner, OneStepPilco])
def test_learners_declare_their_hyperparameters(cls):
    """``hyperparameters`` (what ``--set`` validates) names exactly the ``__init__`` keywords, with their types."""
    learner = cls()
    assert isinstance(learner, Learner)
    sig = inspect.signature(cls.__init__)
    names = [n for n in sig.parameters if n != "self"]
    assert sorted(cls.hyperparameters) == sorted(names)
    for n in names:
        default = sig.parameters[n].default
        assert isinstance(default, cls.hyperparameters[n]), (n, default)
    assert cls(**learner.get_params()).get_params() == learner.get_params()


# --------------------------------------------------------------------------- FD
@pytest.mark.parametrize("seed", range(5))
def test_least_squares_gradient_is_exact_on_a_linear_reward(seed):
    rng = np.random.default_rng(seed)
    a, c = rng.normal(size=P), float(rng.normal())
    theta = rng.normal(size=P)
    deltas = 0.01 * rng.normal(size=(20, P))  # (20, 15)
    rewards = (theta + deltas) @ a + c  # r = a . theta_i + c
    grad, r0 = least_squares_gradient(deltas, rewards)
    np.testing.assert_allclose(grad, a, rtol=0, atol=1e-9)
    assert r0 == pytest.approx(a @ theta + c, abs=1e-11)  # the intercept: the reward of theta itself


def test_fd_improves_a_concave_reward():
    rng = np.random.default_rng(1)
    u = rng.normal(size=P)
    u /= np.linalg.norm(u)
    theta0 = 0.3 * rng.normal(size=P)
    target = theta0 + 0.5 * u

    def reward(p):
        return 1.0 - float(np.sum((p - target) ** 2))

    fd = FiniteDifferenceLearner()
    assert fd.batch_size == 20
    fd.setup(P, WIDE, theta0, seed=0)
    for _ in range(15):
        rollouts = told(fd, reward)
        assert len(rollouts) == 20
    assert fd.n_updates_ == 15
    assert reward(theta0) == pytest.approx(0.75)
    assert reward(fd.theta_) > 0.99
    assert np.linalg.norm(fd.theta_ - target) < 0.1
    # the normalised step: never more than step_size per update
    assert np.linalg.norm(fd.theta_ - theta0) <= 15 * fd.step_size + 1e-12
    assert fd.reward_estimate_ == pytest.approx(reward(fd.theta_), abs=0.02)


@pytest.mark.parametrize("r, expected_in_sigma0", [
    (0.0, 10.0), (-3.0, 10.0), (0.5, 10.0), (2.0 / 3.0, 10.0), (0.7, 9.0), (0.9, 3.0), (0.99, 0.3), (1.0, 0.0),
    (1.7, 0.0),
])
def test_fd_exploration_follows_the_paper_rule(r, expected_in_sigma0):
    """sigma = min(30 (1 - r) sigma0, 10 sigma0), r the estimated reward clipped to [0, 1]."""
    for sigma0 in (0.01, 0.003):
        fd = FiniteDifferenceLearner(sigma0=sigma0)
        fd.setup(P, WIDE, np.zeros(P), seed=0)
        fd.reward_estimate_ = r
        assert fd.exploration_std() == pytest.approx(expected_in_sigma0 * sigma0, abs=1e-15)


def test_fd_samples_are_drawn_with_that_std_and_a_flat_batch_keeps_the_mean():
    fd = FiniteDifferenceLearner(sigma0=0.01)
    theta0 = np.linspace(-0.5, 0.5, P)
    fd.setup(P, WIDE, theta0, seed=3)
    batch = fd.ask(CUP)  # r = 0 at the start: sigma = 10 sigma0 = 0.1
    assert batch.shape == (20, P)
    assert np.std(batch - theta0) == pytest.approx(0.1, rel=0.15)
    fd.tell([Rollout(parameters=p, cup_position=CUP, reward=0.0) for p in batch])  # no second bounce anywhere
    np.testing.assert_array_equal(fd.theta_, theta0)
    assert fd.exploration_std() == pytest.approx(0.1)
    fd.reward_estimate_ = 0.9
    batch = fd.ask(CUP)
    assert np.std(batch - theta0) == pytest.approx(0.03, rel=0.15)


# ------------------------------------------------------------------------ PoWER
def test_power_update_on_a_worked_example():
    theta = np.array([0.0, 0.0])
    samples = np.array([[1.0, 0.0], [0.0, 2.0]])
    # theta + (1 * [1, 0] + 3 * [0, 2]) / 4
    np.testing.assert_allclose(power_update(theta, samples, np.array([1.0, 3.0])), [0.25, 1.5], rtol=0, atol=1e-15)
    theta = np.array([1.0, -1.0])
    samples = np.array([[2.0, -1.0], [1.0, 1.0], [0.0, 0.0]])
    # eps = [1, 0], [0, 2], [-1, 1]; weights 0.5, 0.25, 0.25: [0.5 - 0.25, 0.5 + 0.25] / 1
    np.testing.assert_allclose(power_update(theta, samples, np.array([0.5, 0.25, 0.25])), [1.25, -0.25],
                               rtol=0, atol=1e-15)
    # only the ratio of the weights matters
    np.testing.assert_allclose(power_update(theta, samples, np.array([2.0, 1.0, 1.0])), [1.25, -0.25],
                               rtol=0, atol=1e-15)
    # all weights 0: unchanged (and a copy)
    out = power_update(theta, samples, np.zeros(3))
    np.testing.assert_array_equal(out, theta)
    assert out is not theta


@pytest.mark.parametrize("R, expected", [(0.0, 1 / 40), (-1.0, 1 / 40), (0.6, 0.01), (0.9, 0.0025), (0.95, 0.002),
                                         (0.99, 0.002), (1.0, 0.002), (2.0, 0.002)])
def test_power_exploration_with_the_papers_scale_is_one_minus_reward_over_forty_with_a_floor(R, expected):
    power = PowerLearner(std_scale=1 / 40, min_std=0.002)
    power.setup(P, WIDE, np.zeros(P), seed=0)
    power.current_reward_ = R
    assert power.exploration_std() == pytest.approx(expected)


@pytest.mark.parametrize("R, expected", [(0.0, 0.1), (0.5, 0.05), (0.95, 0.01), (1.0, 0.01)])
def test_power_default_exploration_is_one_minus_reward_over_ten(R, expected):
    power = PowerLearner()
    power.setup(P, WIDE, np.zeros(P), seed=0)
    power.current_reward_ = R
    assert power.exploration_std() == pytest.approx(expected)


@pytest.mark.parametrize("seed", [0, 3])
def test_power_moves_toward_the_optimum_of_a_toy_reward(seed):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=P)
    u /= np.linalg.norm(u)
    theta0 = 0.3 * rng.normal(size=P)
    target = theta0 + 0.4 * u

    def reward(p):  # exp(-|theta - theta*|^2), in units where the optimum is 0.4 / sqrt(0.1) away
        return float(np.exp(-np.sum((p - target) ** 2) / 0.1))

    power = PowerLearner()
    assert power.batch_size == 10
    power.setup(P, WIDE, theta0, seed=seed)
    for _ in range(40):
        told(power, reward)
    step = power.theta_ - theta0
    assert reward(power.theta_) > 2 * reward(theta0)
    assert np.linalg.norm(power.theta_ - target) < 0.75 * 0.4
    assert step @ u / np.linalg.norm(step) > 0.7  # mostly along the way to theta*


def test_power_reuses_past_rollouts_above_the_current_reward_weighted_by_the_excess():
    power = PowerLearner(n_samples=2, reuse_fraction=1.0)  # every past rollout at this cup is a candidate
    theta0 = np.zeros(P)
    power.setup(P, WIDE, theta0, seed=1)
    first = told(power, in_turn(0.8, 0.2))
    s1, s2 = (r.parameters for r in first)
    theta1 = theta0 + (0.8 * (s1 - theta0) + 0.2 * (s2 - theta0)) / 1.0  # nothing to reuse yet
    np.testing.assert_allclose(power.theta_, theta1, rtol=0, atol=1e-14)
    assert power.reused_ == []
    assert power.current_reward_ == pytest.approx(0.5)
    second = told(power, in_turn(0.1, 0.3))
    t1, t2 = (r.parameters for r in second)
    # R = 0.5: the 0.8 rollout is reused with weight 0.8 - 0.5; the 0.2 one (below R) is not
    assert power.reused_ == [first[0]]
    expected = theta1 + (0.1 * (t1 - theta1) + 0.3 * (t2 - theta1) + 0.3 * (s1 - theta1)) / (0.1 + 0.3 + 0.3)
    np.testing.assert_allclose(power.theta_, expected, rtol=0, atol=1e-14)
    assert power.current_reward_ == pytest.approx(0.2)


def test_power_does_not_reuse_a_rollout_below_the_current_reward():
    power = PowerLearner(n_samples=2, reuse_fraction=1.0)
    power.setup(P, WIDE, np.zeros(P), seed=2)
    first = told(power, in_turn(0.4, 0.4))  # R becomes 0.4
    theta1 = power.theta_.copy()
    second = told(power, in_turn(0.9, 0.7))  # the past best, 0.4, does not beat R = 0.4
    assert power.reused_ == []
    t1, t2 = (r.parameters for r in second)
    np.testing.assert_allclose(power.theta_, theta1 + (0.9 * (t1 - theta1) + 0.7 * (t2 - theta1)) / 1.6,
                               rtol=0, atol=1e-14)
    assert power.current_reward_ == pytest.approx(0.8)
    told(power, in_turn(0.1, 0.1))  # R = 0.8: of the past (0.4, 0.4, 0.9, 0.7) only 0.9 is reused
    assert power.reused_ == [second[0]]
    assert first[0] not in power.reused_ and first[1] not in power.reused_


def test_power_does_not_reuse_rollouts_at_another_cup():
    power = PowerLearner(n_samples=2, reuse_fraction=1.0)
    power.setup(P, WIDE, np.zeros(P), seed=3)
    told(power, in_turn(0.8, 0.2), cup=CUP)
    theta1 = power.theta_.copy()
    other = CUP + np.array([0.0, 0.4, 0.0])
    second = told(power, in_turn(0.1, 0.3), cup=other)  # the 0.8 at the old cup says nothing here
    assert power.reused_ == []
    t1, t2 = (r.parameters for r in second)
    np.testing.assert_allclose(power.theta_, theta1 + (0.1 * (t1 - theta1) + 0.3 * (t2 - theta1)) / 0.4,
                               rtol=0, atol=1e-14)
    # back at the first cup, its rollouts are candidates again (R = 0.2 now)
    told(power, in_turn(0.05, 0.05), cup=CUP)
    assert [r.reward for r in power.reused_] == [0.8]


# -------------------------------------------------------------------------- OSP
G = 9.81  # m/s^2


def _flight(p1, v, until):
    """Ball position ``until`` s after a bounce at ``p1`` leaving with velocity ``v`` = (vy, vz), no drag."""
    vy, vz = v
    return np.array([0.0, p1[1] + vy * until, p1[2] + vz * until - 0.5 * G * until**2])


def test_model_target_cases():
    """The d2 the GP learns (osp_targets.py's module docstring), case by case, with numbers worked out by hand."""
    cup = CUP
    b1 = Bounce(0.4, [0.0, 1.4, 0.82], "table")
    t_down = 2 * 2.0 / G  # leaving b1 with (vy, vz) = (3, 2) m/s, the ball is back at z = 0.82 after 4/g s
    b2 = Bounce(0.4 + t_down, _flight(b1.position, (3.0, 2.0), t_down), "table")
    full = Rollout(parameters=np.zeros(P), cup_position=cup, reward=0.5, release_time=0.1,
                   bounces=(b1, b2, Bounce(1.1, [0, 3.2, 0.82], "table")), final_position=[0.0, 3.3, 0.0],
                   end_time=1.2)
    # >= 2 bounces, the first on the table: the second bounce's y, whatever came after
    assert model_target(full) == full.d2 == pytest.approx(1.4 + 3.0 * t_down)
    # ... wherever the second one was
    on_rim = full.replace(bounces=(b1, Bounce(b2.time, b2.position, "cup_rim")))
    assert model_target(on_rim) == on_rim.d2
    # released, one table bounce, the episode over before the second (a lob): where it would have come
    # down (the same flight: 1.4 + 3 t_down), or 0 with late_bounce="zero"
    lob = full.replace(bounces=(b1,), reward=0.0, end_time=0.6, final_position=_flight(b1.position, (3.0, 2.0), 0.2))
    assert model_target(lob) == pytest.approx(1.4 + 3.0 * t_down, abs=1e-9)
    assert model_target(lob, late_bounce="zero") == 0.0
    # first contact with the cup: against the rule, 0 like a failure; with the floor: where it came down
    assert model_target(full.replace(bounces=(Bounce(0.5, [0, 2.8, 0.82], "cup_bottom"), b2))) == 0.0
    assert model_target(full.replace(bounces=(Bounce(0.5, [0, 4.1, 0.02], "floor"),))) == 4.1
    # no bounce at all, never released, not simulated, solver failure: 0
    assert model_target(full.replace(bounces=(), final_position=[0.0, 1.9, 0.9])) == 0.0
    for status in ("no_release", "invalid_parameters", "solver_failed"):
        assert model_target(full.replace(status=status)) == 0.0, status
    assert model_target(Rollout(parameters=np.zeros(P), cup_position=cup, reward=0.0, status="no_release")) == 0.0
    assert model_target(Rollout(parameters=np.zeros(P), cup_position=cup, reward=0.0)) == 0.0  # never released
    # a clipped motion was simulated: its outcome counts
    assert model_target(full.replace(status="joint_limit", flags=("position_clipped",))) == full.d2
    # target="rim": where the flight after the first bounce comes down through the rim plane
    rim_z = cup[2] + 0.12
    t_rim = max(np.roots([-0.5 * G, 2.0, 0.82 - rim_z]).real)  # the later root: on the way down
    assert model_target(full, target="rim", rim_height=0.12) == pytest.approx(1.4 + 3.0 * t_rim, abs=1e-9)
    assert model_target(full, target="rim", rim_height=5.0) == full.d2  # never that high: d2 itself
    assert model_target(lob, target="rim", rim_height=0.12) == pytest.approx(1.4 + 3.0 * t_rim, abs=1e-9)


def test_second_bounce_time_and_the_d2_model_data_cases():
    """The deadline model's target and which rollouts the d2 model is fitted on, case by case."""
    cup = CUP
    b1 = Bounce(0.4, [0.0, 1.4, 0.82], "table")
    t_down = 2 * 2.0 / G
    b2 = Bounce(0.4 + t_down, _flight(b1.position, (3.0, 2.0), t_down), "table")
    full = Rollout(parameters=np.zeros(P), cup_position=cup, reward=0.5, release_time=0.1, bounces=(b1, b2),
                   final_position=[0.0, 3.3, 0.0], end_time=1.2)
    assert second_bounce_time(full) == pytest.approx(b2.time, abs=1e-12)
    assert in_forward_model(full)
    # a lob: the episode ended in the flight after the first bounce; exact from the same flight
    lob = full.replace(bounces=(b1,), reward=0.0, end_time=0.6, final_position=_flight(b1.position, (3.0, 2.0), 0.2))
    assert second_bounce_time(lob) == pytest.approx(0.4 + t_down, abs=1e-9)
    assert in_forward_model(lob) and not in_forward_model(lob, late_bounce="zero")
    # into the cup second: the time the flight comes down to the table's plane (the cup bottom is about there)
    in_cup = full.replace(bounces=(b1, Bounce(b2.time - 0.05, _flight(b1.position, (3.0, 2.0), t_down - 0.05),
                                              "cup_wall")))
    assert second_bounce_time(in_cup) == pytest.approx(b2.time, abs=1e-9)
    # first contact not the table: no second-bounce time, and not a d2 data point (except with d2_data="all")
    for first in (Bounce(0.5, [0, 2.8, 0.82], "cup_bottom"), Bounce(0.5, [0, 0.7, 0.02], "floor")):
        r = full.replace(bounces=(first, b2))
        assert math.isnan(second_bounce_time(r)) and not in_forward_model(r) and in_forward_model(r, d2_data="all")
    for r in (full.replace(status="no_release"), full.replace(bounces=()), full.replace(status="solver_failed"),
              Rollout(parameters=np.zeros(P), cup_position=cup, reward=0.0)):
        assert math.isnan(second_bounce_time(r)) and not in_forward_model(r)


def osp_rollouts_to_success(sim, seed: int, target: float, prior=(), limit: int = 25) -> int | None:
    """1-based index of OSP's first success at ``target`` (None within ``limit``), from the paper's init.

    ``n_initial=1``: the paper's single start, so these tests measure the model-based search itself."""
    learner = OneStepPilco(n_initial=1, **TOY_OSP)
    learner.setup(P, sim.parameter_bounds(), sim.initial_parameters(np.random.default_rng(seed)), seed)
    if prior:
        learner.warm_start(list(prior))
    cup = sim.cup_position(target)
    for i in range(limit):
        batch = learner.ask(cup)
        assert batch.shape == (1, P)
        r = sim.simulate(batch[0], cup)
        learner.tell([r])
        if r.success:
            return i + 1
    return None


@pytest.mark.slow
def test_osp_finds_the_cup_from_the_paper_initialisation(toy):
    # One run is chaotic at the level of rounding: one BLAS thread instead of two changed these
    # runs from (4, 6, 11, 8, 23, 9, 1, 9) to (12, 6, 20, 6, 16, 11, 1, 8) rollouts.  So the test
    # holds the distribution: every run succeeds, and the median is small.
    cases = [(0, 2.4), (1, 3.3), (2, 2.9), (3, 2.4), (4, 2.9), (5, 2.6), (6, 3.1), (7, 2.2)]
    counts = [osp_rollouts_to_success(toy, seed, target, limit=40) for seed, target in cases]
    assert None not in counts, counts
    assert np.median(counts) <= 12, counts


def test_osp_warm_started_at_other_cups_reaches_a_new_cup_faster(toy):
    target = 2.5
    for seed in range(3):
        rng = np.random.default_rng(100 + seed)
        prior = []
        while len(prior) < 100:
            cup = float(rng.uniform(2.0, 3.7))
            r = toy.simulate(toy.initial_parameters(rng), toy.cup_position(cup))
            # other cups only, and no throw that happens to land at the new cup: the model has to generalise
            if abs(cup - target) > 0.1 and abs(r.d2 - target) > 0.15:
                prior.append(r)
        warm = osp_rollouts_to_success(toy, seed, target, prior)
        cold = osp_rollouts_to_success(toy, seed, target)
        assert warm is not None and warm <= 5, (seed, warm, cold)
        assert cold is None or warm < cold, (seed, warm, cold)


def test_osp_plans_for_the_new_cup_right_after_a_move(toy):
    seed = 1
    learner = OneStepPilco(**TOY_OSP)
    learner.setup(P, toy.parameter_bounds(), toy.initial_parameters(np.random.default_rng(seed)), seed)
    scenario = ShiftingScenario(cup=2.8, cup_range=toy.cup_range, every=10, seed=seed)
    seen = {}

    def on_rollout(k, r):  # called before the learner is told, so last_plan_ is the plan of rollout k
        plan = learner.last_plan_
        seen[k] = (scenario.cup_distance(k), r, None if plan is None else (plan.value, plan.mu, plan.var))

    result = run_learning(toy, learner, scenario, n_rollouts=50, on_rollout=on_rollout)
    assert len(result.rollouts) == 50 and result.n_updates == 50 and not result.interrupted
    for k in (10, 20, 30, 40):
        old, new = scenario.cup_distance(k - 1), seen[k][0]
        assert abs(new - old) > 0.1, (k, old, new)  # (the cup did move, for this seed)
        cup_y, r, (value, mu, var) = seen[k]
        assert r.cup_position[1] == new
        # the plan's objective value is J at the new target, not at the old one
        j_new = float(objective_mu_var_and_grad(mu, var, new, learner.b, learner.kappa)[0])
        j_old = float(objective_mu_var_and_grad(mu, var, old, learner.b, learner.kappa)[0])
        assert value == pytest.approx(j_new, rel=1e-9, abs=1e-300)
        assert value != pytest.approx(j_old, rel=1e-3)
        # it heads for the new cup: the first throw after the move lands closer to it than the last one before
        before = seen[k - 1][1]
        assert abs(r.d2 - new) < abs(before.d2 - new), (k, old, new, before.d2, r.d2)
    # with 40 rollouts of data the model is good: the first throw after the last move lands at the new cup
    new, r = seen[40][0], seen[40][1]
    assert abs(r.d2 - new) < 0.05, (new, r.d2)
    assert abs(r.d2 - new) < 0.2 * abs(new - scenario.cup_distance(39))
    assert sum(r.success for r in result.rollouts[40:]) >= 1


def test_osp_under_a_static_scenario_through_run_learning(toy):
    learner = OneStepPilco(n_initial=1, **TOY_OSP)
    learner.setup(P, toy.parameter_bounds(), toy.initial_parameters(np.random.default_rng(3)), 3)
    result = run_learning(toy, learner, StaticScenario(cup=2.4), n_rollouts=12)
    assert result.first_success is not None and result.first_success <= 12
    assert len(learner.y_) == 12  # every told rollout is a model data point (no discarded plans here)
    np.testing.assert_array_equal(learner.y_, [model_target(r) for r in result.rollouts])


def test_osp_initial_design_comes_before_planning_and_not_after_a_warm_start(toy):
    cup = toy.cup_position(2.5)
    learner = OneStepPilco(n_initial=4, initial_std=0.3)
    learner.setup(P, toy.parameter_bounds(), toy.initial_parameters(np.random.default_rng(0)), 0)
    first = None
    for i in range(4):
        theta = learner.ask(cup)[0]
        assert learner.last_plan_ is None, f"rollout {i + 1} of the initial design was planned"
        first = theta if first is None else first
        if i:
            assert 0.3 < np.linalg.norm(theta - first) < 0.3 * 4 * np.sqrt(P)
        learner.tell([toy.simulate(theta, cup)])
    learner.ask(cup)
    assert learner.last_plan_ is not None  # the fifth is planned

    warm = OneStepPilco(n_initial=4)
    warm.setup(P, toy.parameter_bounds(), toy.initial_parameters(np.random.default_rng(0)), 0)
    warm.warm_start(list(learner.history_))
    warm.ask(cup)
    assert warm.last_plan_ is not None  # warm data: plan at once


@pytest.mark.parametrize("low, high", [(None, 2.5), (1.2, None), (1.2, 2.5), (2.4, 2.5), (-3.0, -2.0)])
def test_interval_log_prob_matches_quadrature_and_finite_differences(low, high):
    from scipy.integrate import quad
    from scipy.stats import norm

    from beerpong_learners.gp import GaussianProcess

    rng = np.random.default_rng(1)
    X = rng.normal(0.0, 0.3, (15, 4))
    gp = GaussianProcess(fixed_noise=1e-4).fit(X, 2.0 + X @ [1.0, -0.5, 0.3, 0.2] + 0.1 * np.sin(3 * X[:, 0]))
    for theta in rng.normal(0.0, 0.4, (3, 4)):
        value, grad = interval_log_prob(gp, theta, 0.01, low, high)
        mu, var = gp.predict(theta[None, :])
        sd = math.sqrt(float(var[0]) + 0.01)
        # independent reference: quadrature of the density, scaled by its value at the interval's end nearest mu
        lo, hi = (-np.inf if low is None else low), (np.inf if high is None else high)
        near = float(np.clip(mu[0], lo, hi))
        mass, _ = quad(lambda y, m=mu[0], s=sd, c=near: math.exp(norm.logpdf(y, m, s) - norm.logpdf(c, m, s)), lo, hi,
                       points=None if not (np.isfinite(lo) and np.isfinite(hi)) else [near], epsabs=0, epsrel=1e-11)
        assert value == pytest.approx(math.log(mass) + norm.logpdf(near, mu[0], sd), rel=1e-7, abs=1e-8)
        eps = 1e-6
        fd = [(interval_log_prob(gp, theta + eps * e, 0.01, low, high)[0]
               - interval_log_prob(gp, theta - eps * e, 0.01, low, high)[0]) / (2 * eps) for e in np.eye(4)]
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7)


def _lobbing_line_rollouts(sim, rng, n):
    """LineSimulator throws, half of them lobs whose second bounce comes after 2 s (a varied deadline model)."""
    out = []
    for x in rng.normal(0.0, 0.3, (n, P)):
        r = sim.simulate(x, sim.cup_position(2.8))
        late = 1.6 + 0.5 * float(np.tanh(x[0] + x[1]))  # (s) when the second bounce comes
        b1, b2 = r.bounces
        out.append(r.replace(bounces=(b1, Bounce(late, b2.position, b2.body))))
    return out


def test_osp_score_points_is_the_planners_objective_without_a_start():
    from beerpong_core.testing import LineSimulator
    from beerpong_learners.osp_objective import objective_and_grad

    sim = LineSimulator()
    learner = OneStepPilco(n_initial=1)
    learner.setup(P, sim.parameter_bounds(), np.zeros(P), 0)
    rng = np.random.default_rng(0)
    learner.tell(_lobbing_line_rollouts(sim, rng, 14))
    learner.ask(sim.cup_position(2.8))  # fits every model on the 14 points
    deadline = next(c for c in learner.constraints_ if isinstance(c, Deadline))
    assert np.nanstd(deadline.y_) > 0.05  # the deadline model has something to learn
    # the vectorised scores that pick the starts are the planner's objective, log J + sum of log P, over the
    # constraints that need no start (the release branch needs one)
    thetas = rng.normal(0.0, 0.3, (3, P))
    combined = log_factor(learner.constraints_, Aim(2.8))
    expected = [objective_and_grad(learner.model_, t, 2.8, learner.b, learner.kappa, log_scale=True)[0] + combined(t)[0]
                for t in thetas]
    np.testing.assert_allclose(learner.score_points(thetas, 2.8), expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("settings, kinds", [
    ({}, [FirstBounce, Deadline, ReleaseBranch]),
    ({"first_bounce_margin": 0.0}, [Deadline, ReleaseBranch]),
    ({"deadline": 0.0, "release_window": 0.0}, [FirstBounce]),
    ({"first_bounce_margin": 0.0, "deadline": 0.0, "release_window": 0.0}, []),  # the paper's OSP
])
def test_osp_settings_choose_its_constraints(settings, kinds):
    from beerpong_core.testing import LineSimulator

    sim = LineSimulator()
    learner = OneStepPilco(first_bounce_min=1.1, **settings)
    learner.setup(P, sim.parameter_bounds(), np.zeros(P), 0)
    assert [type(c) for c in learner.constraints_] == kinds
    for c in learner.constraints_:
        if isinstance(c, FirstBounce):
            assert (c.margin, c.low) == (0.3, 1.1)
        if isinstance(c, Deadline):
            assert c.deadline == 2.0  # no task: the paper's 2 s
        if isinstance(c, ReleaseBranch):
            assert c.window == 0.02
    # every point told reaches every constraint's data
    learner.tell([sim.simulate(x, sim.cup_position(2.8)) for x in np.random.default_rng(0).normal(0.0, 0.3, (4, P))])
    assert all(len(c.y_) == len(learner.X_) == 4 for c in learner.constraints_)


def _line_osp(**settings):
    """``(sim, learner)``: the conformance kit's LineSimulator and an OSP set up on it, planning from the first ask."""
    from beerpong_core.testing import LineSimulator

    sim = LineSimulator()
    learner = OneStepPilco(n_initial=1, **settings)
    learner.setup(P, sim.parameter_bounds(), np.zeros(P), 0)
    return sim, learner


def _two_branch_rollouts(sim, rng, n):
    """LineSimulator throws whose release comes at 0.05 s where x[0] < 0 and at 0.15 s elsewhere (two branches)."""
    return [sim.simulate(x, sim.cup_position(2.8)).replace(release_time=0.05 if x[0] < 0 else 0.15)
            for x in rng.normal(0.0, 0.3, (n, P))]


def test_osp_plans_each_start_inside_the_branch_of_its_seed(monkeypatch):
    """Every SQP group plans on its seed's branch model, with the constraints at its seed's release time."""
    import beerpong_learners.osp as osp_module

    sim, learner = _line_osp(n_seeds=3)
    learner.tell(_two_branch_rollouts(sim, np.random.default_rng(2), 30))
    calls = []  # (first start, model, log_factor) of each plan() call
    real_plan = osp_module.plan

    def spy(gp, target, b, kappa, starts, bounds, **kw):
        calls.append((np.array(starts[0]), gp, kw["log_factor"]))
        return real_plan(gp, target, b, kappa, starts, bounds, **kw)

    monkeypatch.setattr(osp_module, "plan", spy)
    learner.ask(sim.cup_position(2.8))
    assert len(calls) == 3
    # the seeds: the 3 executed throws the model rates best, best first
    idx = np.flatnonzero(learner.in_model_)
    best = idx[np.argsort(-learner.score_points(learner.X_[idx], 2.8), kind="stable")][:3]
    rows = [int(np.flatnonzero((learner.X_ == start).all(axis=1))[0]) for start, _, _ in calls]
    assert rows == best.tolist()
    theta = np.full(P, 0.1)
    for row, (_, model, factor) in zip(rows, calls, strict=True):
        assert model is learner.model_.branch_gps_[row]  # its seed's branch model
        expected = log_factor(learner.constraints_, Aim(2.8, float(learner.release_[row])))
        assert factor(theta)[0] == expected(theta)[0]
        assert factor(theta)[0] != log_factor(learner.constraints_, Aim(2.8))(theta)[0]  # the branch factor is on


# ------------------------------------------------------------------ warm start from a large store
def test_osp_warm_start_subset_keeps_the_throws_nearest_the_cup_and_failures_near_them():
    from beerpong_core.experiment import setup_learner
    from beerpong_core.testing import LineSimulator

    sim = LineSimulator()
    rng = np.random.default_rng(5)
    stored = [sim.simulate(rng.uniform(-0.6, 0.6, sim.n_params), sim.cup_position(2.5)) for _ in range(900)]
    failures = [Rollout(parameters=rng.uniform(-0.6, 0.6, sim.n_params), cup_position=sim.cup_position(2.5),
                        reward=0.0, status="no_release") for _ in range(300)]
    learner = OneStepPilco(warm_start_max=100)
    setup_learner(learner, sim, 0)
    everything = stored + failures
    kept = learner.warm_start_subset(everything, 3.0)
    assert len(kept) == 100
    in_model = [r for r in kept if learner.in_model(r)]
    assert len(in_model) == 75 and len(kept) - len(in_model) == 25
    # the 75 forward-model throws are the 75 whose d2 lies nearest 3.0 m
    nearest = sorted(stored, key=lambda r: abs(learner.model_value(r) - 3.0))[:75]
    assert {id(r) for r in in_model} == {id(r) for r in nearest}
    assert kept == learner.warm_start_subset(everything, 3.0)  # deterministic
    # below the cap, everything is kept; with the cap off too
    assert learner.warm_start_subset(everything[:50], 3.0) == everything[:50]
    off = OneStepPilco(warm_start_max=0)
    setup_learner(off, sim, 0)
    assert len(off.warm_start_subset(everything, 3.0)) == len(everything)
    # the learner takes the subset at its first ask, for the cup asked about, and says so
    learner.warm_start(everything)
    assert len(learner.y_) == 0  # nothing fitted before the cup is known
    learner.ask(sim.cup_position(3.0))
    assert len(learner.y_) == 100 and learner.warm_start_kept_ == 100
    assert "kept 100 of 1200 stored rollouts" in learner.warm_start_summary_


def test_base_learner_warm_start_starts_from_the_stored_throw_nearest_the_cup():
    from beerpong_core.experiment import setup_learner
    from beerpong_core.testing import LineSimulator
    from beerpong_learners.power import PowerLearner

    sim = LineSimulator()
    rng = np.random.default_rng(2)
    stored = [sim.simulate(rng.uniform(-0.6, 0.6, sim.n_params), sim.cup_position(2.2)) for _ in range(200)]
    learner = PowerLearner()
    setup_learner(learner, sim, 0)
    learner.warm_start(stored)
    learner.ask(sim.cup_position(3.3))
    best = min(stored, key=lambda r: abs(r.d2 - 3.3))
    assert learner.started_from_ is best
    np.testing.assert_array_equal(learner.theta_, best.parameters)
    assert "starts from one of 200 stored throws" in learner.warm_start_summary_
