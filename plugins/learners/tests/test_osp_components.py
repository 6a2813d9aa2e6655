"""Tests of One Step PILCO's components, through their public interfaces (beerpong_learners.osp_*).

The model targets and the reasons a rollout is left out, the interval
log-probability, each :class:`Constraint` (its ``log_prob`` and its gradient
against finite differences), the forward model and its release branches, the
planner's objective as SLSQP sees it (finite differences), the initial
design, the warm-start subset and the GP fits.  Invariants get hypothesis
tests.  End-to-end tests of the learner are in ``test_learners.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from beerpong_core.rollout import BODIES, Bounce, Rollout
from beerpong_core.testing import LineSimulator
from beerpong_learners.gp import GaussianProcess
from beerpong_learners.osp import OneStepPilco
from beerpong_learners.osp_constraints import (
    RELEASE_NOISE_STD,
    T2_NOISE_STD,
    Aim,
    Constraint,
    Deadline,
    FirstBounce,
    ReleaseBranch,
    log_factor,
    log_prob_many,
)
from beerpong_learners.osp_design import InitialDesign
from beerpong_learners.osp_forward_model import BRANCH_MIN_POINTS, ForwardModel, GPForwardModel, Points
from beerpong_learners.osp_gp_fits import GPFits
from beerpong_learners.osp_interval import UNDERFLOW, interval_log_prob, log_interval
from beerpong_learners.osp_objective import objective_and_grad
from beerpong_learners.osp_targets import (
    GRAVITY,
    ForwardTarget,
    first_contact,
    flight_after_first_bounce,
    forward_model_left_out,
    in_forward_model,
    model_target,
    release_time,
    release_time_left_out,
    rim_crossing,
    second_bounce_time,
    second_bounce_time_left_out,
)
from beerpong_learners.osp_warm_start import warm_start_subset

P = 15
CUP = np.array([0.0, 2.8, 0.8])


def central_difference(f, x, eps=1e-6):
    """(d,) central differences of the scalar ``f`` at ``x`` (d,)."""
    return np.array([(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(len(x))])


def fits(seed=0, refit=True, noise_std=0.005):
    """A round of GP fits as OSP makes them (its default prior and restarts)."""
    return GPFits(np.random.default_rng(seed), n_restarts=2, length_scale_prior=2.0, refit=refit,
                  noise_var=noise_std**2)


def fitted(constraint, X, values, seed=0):
    """``constraint`` told ``values`` (n,) at the points ``X`` (n, P) and fitted on them."""
    constraint.record(np.asarray(values, dtype=float))
    constraint.fit(X, fits(seed))
    return constraint


# ---------------------------------------------------------------- rollouts
def _flight_rollout(t1=0.4, y1=1.4, z1=0.82, vy=3.0, vz=2.0, end=None, second="table", status="ok",
                    release=0.1, first="table"):
    """A rollout whose flight after a first bounce at (t1, y1, z1) leaves with (vy, vz): a second bounce where it
    comes back to z1 (on ``second``), or, with ``end`` before that, the episode over in mid-flight."""
    t_down = 2 * vz / GRAVITY

    def at(dt):
        return [0.0, y1 + vy * dt, z1 + vz * dt - 0.5 * GRAVITY * dt**2]

    b1 = Bounce(t1, [0.0, y1, z1], first)
    if end is None:
        bounces, final, end_time = (b1, Bounce(t1 + t_down, at(t_down), second)), at(t_down), t1 + t_down + 0.1
    else:
        bounces, final, end_time = (b1,), at(end - t1), end
    return Rollout(parameters=np.zeros(P), cup_position=CUP, reward=0.5, status=status, release_time=release,
                   bounces=bounces, final_position=final, end_time=end_time)


flights = st.fixed_dictionaries({
    "t1": st.floats(0.2, 0.8), "y1": st.floats(1.0, 2.5), "z1": st.floats(0.8, 0.85),
    "vy": st.floats(0.5, 5.0), "vz": st.floats(0.5, 4.0)})


@settings(max_examples=60, deadline=None)
@given(flight=flights, late=st.booleans())
def test_flight_after_the_first_bounce_is_the_projectile_through_both_known_points(flight, late):
    t_down = 2 * flight["vz"] / GRAVITY
    r = _flight_rollout(**flight, end=flight["t1"] + 0.5 * t_down if late else None)
    t1, y1, z1, vy, vz = flight_after_first_bounce(r)
    assert (t1, y1, z1) == (flight["t1"], flight["y1"], flight["z1"])
    assert vy == pytest.approx(flight["vy"], rel=1e-9) and vz == pytest.approx(flight["vz"], rel=1e-9)
    # the second bounce's time: back at the table's plane, whether or not it came within the episode
    assert second_bounce_time(r) == pytest.approx(flight["t1"] + t_down, rel=1e-9)
    # the rim crossing lies on that flight, on its way down
    rim = 0.12
    y = rim_crossing(r, rim)
    height = CUP[2] + rim
    if vz**2 < 2 * GRAVITY * (height - z1):
        assert math.isnan(y)  # never that high
    else:
        dt = (y - y1) / vy
        assert z1 + vz * dt - 0.5 * GRAVITY * dt**2 == pytest.approx(height, abs=1e-9)
        assert vz - GRAVITY * dt <= 0.0


@settings(max_examples=200, deadline=None)
@given(status=st.sampled_from(["ok", "no_release", "joint_limit", "solver_failed", "invalid_parameters"]),
       first=st.sampled_from(BODIES), late=st.booleans(), released=st.booleans(),
       d2_data=st.sampled_from(["table", "all"]), target=st.sampled_from(["rim", "d2"]),
       late_bounce=st.sampled_from(["extrapolate", "zero"]))
def test_every_target_is_left_out_exactly_where_its_rule_gives_a_reason(status, first, late, released, d2_data,
                                                                         target, late_bounce):
    r = _flight_rollout(status=status, first=first, end=0.6 if late else None, release=0.1 if released else math.nan)
    rule = ForwardTarget(target, 0.12, late_bounce, d2_data)
    reason = forward_model_left_out(r, d2_data, target, 0.12, late_bounce)
    assert rule.left_out(r) == reason and rule.includes(r) == (reason is None)
    assert in_forward_model(r, d2_data, target, 0.12, late_bounce) == (reason is None)
    assert rule.value(r) == model_target(r, target, 0.12, late_bounce)
    if reason is None:
        assert math.isfinite(rule.value(r))
    if d2_data == "table":  # the table-first rule, and its words
        table_first = status not in ("no_release", "solver_failed", "invalid_parameters") and released \
            and first == "table"
        assert (reason is None) == (table_first and (not late or late_bounce == "extrapolate"))
    # the second-bounce time and the release time: NaN exactly where a reason is given
    assert math.isnan(second_bounce_time(r)) == (second_bounce_time_left_out(r) is not None)
    assert math.isnan(release_time(r)) == (release_time_left_out(r) is not None)
    assert math.isfinite(first_contact(r))  # every rollout teaches the first-contact model


@pytest.mark.parametrize("r, reason", [
    (_flight_rollout(), None),
    (_flight_rollout(status="no_release", release=math.nan), "status no_release"),
    (_flight_rollout(release=math.nan), "never released"),
    (_flight_rollout(first="cup_rim"), "first contact on the cup_rim, not the table"),
    (_flight_rollout(first="floor"), "first contact on the floor, not the table"),
    (Rollout(parameters=np.zeros(P), cup_position=CUP, reward=0.0, release_time=0.1), "no contact after release"),
])
def test_the_forward_models_reasons_are_the_ones_bp_gp_fit_reports(r, reason):
    assert ForwardTarget("rim", 0.12, "extrapolate", "table").left_out(r) == reason
    lob = _flight_rollout(end=0.6)
    assert ForwardTarget("rim", 0.12, "zero", "table").left_out(lob) == \
        "no second bounce within the episode (late_bounce=zero)"
    assert ForwardTarget("rim", 0.12, "zero", "all").left_out(lob) is None  # the paper's: every rollout


# ---------------------------------------------------------------- interval
class _Linear:
    """A model with ``mu = a . theta + m0`` and ``var = v0 exp(c . theta)``: ``predict_with_grad`` only."""

    def __init__(self, a, m0, c, v0):
        self.a, self.m0, self.c, self.v0 = np.asarray(a, float), m0, np.asarray(c, float), v0

    def predict_with_grad(self, theta):
        var = self.v0 * math.exp(float(self.c @ theta))
        return float(self.a @ theta + self.m0), var, self.a.copy(), var * self.c


bounds = st.one_of(st.none(), st.floats(-3.0, 3.0))


@settings(max_examples=300, deadline=None)
@given(mu=st.floats(-5.0, 5.0), sd=st.floats(1e-3, 3.0), low=bounds, high=bounds, widen=st.floats(0.0, 2.0))
def test_interval_log_probability_invariants(mu, sd, low, high, widen):
    assume(low is None or high is None or low < high)
    value = float(log_interval(np.array([mu]), np.array([sd]), low, high)[0])
    assert value <= 0.0
    # the point entry point gives the same value (to its arithmetic's last bits: osp_interval's docstring)
    point, _ = interval_log_prob(_Linear(np.zeros(2), mu, np.zeros(2), sd**2), np.zeros(2), 0.0, low, high)
    assert point == pytest.approx(value, rel=1e-12, abs=1e-300)
    # a wider interval is at least as likely, to the last bits of the arithmetic (widened by 5e-152 it came out
    # 2 ulp lower: the erf of bounds that differ below their own precision)
    wider = float(log_interval(np.array([mu]), np.array([sd]), None if low is None else low - widen,
                               None if high is None else high + widen)[0])
    assert wider >= value - 8 * np.finfo(float).eps * abs(value) or value == UNDERFLOW
    # mirrored: P(low < y < high | mu) = P(-high < y < -low | -mu)
    mirrored = float(log_interval(np.array([-mu]), np.array([sd]), None if high is None else -high,
                                  None if low is None else -low)[0])
    assert mirrored == pytest.approx(value, rel=1e-9, abs=1e-12)
    # two-sided = the difference of the one-sided ones (where that does not cancel away)
    if low is not None and high is not None and value > -20:
        below_high = math.exp(float(log_interval(np.array([mu]), np.array([sd]), None, high)[0]))
        below_low = math.exp(float(log_interval(np.array([mu]), np.array([sd]), None, low)[0]))
        assert math.exp(value) == pytest.approx(below_high - below_low, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("low, high", [(None, 2.5), (1.2, None), (1.2, 2.5), (2.4, 2.5), (-3.0, -2.0), (None, None)])
def test_interval_log_prob_gradient_matches_finite_differences(low, high):
    model = _Linear([0.8, -0.3, 0.5], 2.2, [0.4, 0.1, -0.2], 0.04)
    for theta in np.random.default_rng(3).normal(0.0, 0.5, (4, 3)):
        _, grad = interval_log_prob(model, theta, 0.01, low, high)
        fd = central_difference(lambda t: interval_log_prob(model, t, 0.01, low, high)[0], theta)
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-8)


def test_far_intervals_keep_a_slope_and_an_empty_one_has_none():
    model = _Linear([1.0], 0.0, [0.0], 1e-6)
    value, grad = interval_log_prob(model, np.array([0.0]), 0.0, 50.0, 50.001)  # 50000 std away: in logs
    assert -2e9 < value < -1e9 and grad[0] > 0.0
    assert log_interval(np.array([0.0]), np.array([1e-3]), 50.0, 50.001)[0] == pytest.approx(value, rel=1e-12)
    value, grad = interval_log_prob(model, np.array([0.0]), 0.0, 1e-3, 1e-3)  # no width: the tails cancel exactly
    assert value == UNDERFLOW and np.all(grad == 0.0)
    assert log_interval(np.array([0.0]), np.array([1e-3]), 1e-3, 1e-3)[0] == UNDERFLOW


# ---------------------------------------------------------------- constraints
def _line_data(n=20, seed=0):
    """``(X, rollouts)``: LineSimulator throws at 2.8 m, half released early (x[0] < 0) and half late."""
    sim = LineSimulator()
    X = np.random.default_rng(seed).normal(0.0, 0.3, (n, P))
    rollouts = [sim.simulate(x, sim.cup_position(2.8)).replace(release_time=0.05 if x[0] < 0 else 0.15) for x in X]
    return X, rollouts


def _lob_times(X):
    """(n,) second-bounce times around the 2 s deadline, a smooth function of the parameters."""
    return 1.6 + 0.5 * np.tanh(X[:, 0] + X[:, 1])


def _constraints_on_line_data():
    X, rollouts = _line_data(24)
    first = fitted(FirstBounce(margin=0.3, low=1.2), X, [first_contact(r) for r in rollouts])
    open_low = fitted(FirstBounce(margin=0.3, low=0.0), X, [first_contact(r) for r in rollouts])
    deadline = fitted(Deadline(deadline=1.8), X, _lob_times(X))
    branch = fitted(ReleaseBranch(window=0.02), X, [release_time(r) for r in rollouts])
    return X, {"first_bounce": first, "first_bounce_open_low": open_low, "deadline": deadline,
               "release_branch": branch}


@pytest.mark.parametrize("name", ["first_bounce", "first_bounce_open_low", "deadline", "release_branch"])
def test_every_constraints_log_prob_gradient_matches_finite_differences(name):
    _, constraints = _constraints_on_line_data()
    c = constraints[name]
    assert isinstance(c, Constraint)
    aim = Aim(2.8, 0.05)
    thetas = np.random.default_rng(7).normal(0.0, 0.3, (3, P))
    for theta in thetas:
        value, grad = c.log_prob(theta, aim)
        assert value <= 0.0 and grad.shape == (P,)
        np.testing.assert_allclose(grad, central_difference(lambda t: c.log_prob(t, aim)[0], theta),
                                   rtol=1e-5, atol=1e-7)
    # the vectorised scores are the same values
    np.testing.assert_allclose(c.log_prob_many(thetas, aim), [c.log_prob(t, aim)[0] for t in thetas],
                               rtol=1e-12, atol=1e-12)


def test_constraints_state_their_intervals_noise_and_points_without_a_rollout():
    X, constraints = _constraints_on_line_data()
    first, open_low, deadline, branch = (constraints[k] for k in
                                         ("first_bounce", "first_bounce_open_low", "deadline", "release_branch"))
    assert first.interval(Aim(2.8)) == (1.2, pytest.approx(2.5)) and open_low.interval(Aim(2.8))[0] is None
    assert deadline.interval(Aim(2.8)) == (None, 1.8)
    assert branch.interval(Aim(2.8, 0.05)) == (pytest.approx(0.03), pytest.approx(0.07))
    assert first.noise_var_ == 0.005**2  # the learner's noise schedule
    assert deadline.noise_var_ == T2_NOISE_STD**2 and branch.noise_var_ == RELEASE_NOISE_STD**2
    # a discarded plan is recorded in the first-contact model at its forward value (0), nowhere else
    np.testing.assert_array_equal(first.unobserved(np.array([0.0, 2.5])), [0.0, 2.5])
    assert np.isnan(deadline.unobserved(np.array([0.0]))).all() and np.isnan(branch.unobserved(np.array([0.0]))).all()
    # which observed throws met them (best_for), and whether each applies
    np.testing.assert_array_equal(deadline.met(Aim(2.8)), _lob_times(X) <= 1.8)
    np.testing.assert_array_equal(first.met(Aim(2.8)), first.y_ < 2.5)
    assert branch.met(Aim(2.8)) is None
    assert branch.applies(Aim(2.8, 0.05)) and not branch.applies(Aim(2.8))  # no start: it ranks nothing
    assert not Deadline().applies(Aim(2.8))  # not fitted
    assert not fitted(Deadline(), X, np.full(len(X), np.nan)).applies(Aim(2.8))  # no data point: not fitted


def test_the_release_branch_keeps_a_plan_in_its_start_branch():
    X, rollouts = _line_data(30, seed=1)
    branch = fitted(ReleaseBranch(window=0.02), X, [release_time(r) for r in rollouts])
    inside, across = X[np.argmin(X[:, 0])], X[np.argmax(X[:, 0])]  # deepest in the early branch, and the late
    assert branch.log_prob(inside, Aim(2.8, 0.05))[0] > math.log(0.9)  # in the start's branch: no cost
    assert branch.log_prob(across, Aim(2.8, 0.05))[0] < math.log(0.01)  # in the other: all but forbidden
    assert branch.log_prob(across, Aim(2.8, 0.15))[0] > math.log(0.9)


def test_log_factor_sums_the_constraints_that_apply_in_their_order():
    _, constraints = _constraints_on_line_data()
    first, deadline, branch = constraints["first_bounce"], constraints["deadline"], constraints["release_branch"]
    theta = np.full(P, 0.1)
    aim = Aim(2.8, 0.05)
    assert log_factor([], aim) is None and log_factor([branch], Aim(2.8)) is None
    assert log_factor([deadline], aim)(theta)[0] == deadline.log_prob(theta, aim)[0]
    value, grad = log_factor([first, deadline, branch], aim)(theta)
    parts = [c.log_prob(theta, aim) for c in (first, deadline, branch)]
    assert value == sum(p[0] for p in parts)
    np.testing.assert_array_equal(grad, sum(p[1] for p in parts))
    scores = log_prob_many([first, deadline, branch], theta[None, :], Aim(2.8), np.zeros(1))  # no start: no branch
    assert scores[0] == pytest.approx(first.log_prob(theta, aim)[0] + deadline.log_prob(theta, aim)[0], rel=1e-12)


# ---------------------------------------------------------------- forward model
def _points(rollouts, release=None):
    rule = ForwardTarget("rim", 0.12, "extrapolate", "table")
    return Points(np.array([r.parameters for r in rollouts]), np.array([rule.value(r) for r in rollouts]),
                  np.array([rule.includes(r) for r in rollouts]),
                  np.array([r.release_time for r in rollouts]) if release is None else release)


def test_the_gp_forward_model_plans_each_start_on_its_release_branch():
    _, rollouts = _line_data(30, seed=3)
    model = GPForwardModel(branch_window=0.02)
    assert isinstance(model, ForwardModel) and not model.fitted
    points = _points(rollouts)
    assert model.fit(points, fits()) and model.fitted  # the first fit optimises the hyperparameters
    early = [i for i, r in enumerate(rollouts) if r.release_time == 0.05 and points.in_model[i]]
    assert len(early) >= BRANCH_MIN_POINTS  # the setup gives the early branch its own model
    gp = model.for_start(early[0])
    assert gp is not model.gp_ and gp is model.branch_gps_[early[0]]
    np.testing.assert_array_equal(gp.X_, points.X[early])  # that branch's throws, and only those
    hyper = gp.signal_variance_, gp.length_scales_.copy()
    # one more early throw, a round without a refit: only the data change, the same model
    x = np.zeros(P)
    x[0] = -0.2
    more = rollouts + [LineSimulator().simulate(x, CUP).replace(release_time=0.05)]
    assert not model.fit(_points(more), fits(refit=False))
    assert model.for_start(early[0]) is gp
    assert gp.signal_variance_ == pytest.approx(hyper[0], rel=1e-9)
    np.testing.assert_allclose(gp.length_scales_, hyper[1], rtol=1e-9)
    np.testing.assert_array_equal(gp.X_, _points(more).X[early + [30]])
    # the global model: a branch of fewer than BRANCH_MIN_POINTS, branch models off, a point of unknown release
    few = GPForwardModel(branch_window=0.02)
    few.fit(_points(rollouts[: BRANCH_MIN_POINTS - 1]), fits())
    assert few.for_start(0) is few.gp_
    off = GPForwardModel(branch_window=0.0)
    off.fit(points, fits())
    assert off.for_start(early[0]) is off.gp_
    unknown = GPForwardModel(branch_window=0.02)  # e.g. a format-1 model file's points carry no release time
    release = points.release.copy()
    release[-1] = np.nan
    unknown.fit(Points(points.X, points.y, points.in_model, release), fits())
    assert unknown.for_start(early[0]) is unknown.gp_


def test_the_planners_objective_gradient_matches_finite_differences():
    """What SLSQP maximises from a start: log J on the start's forward model plus the constraints at its aim."""
    sim = LineSimulator()
    learner = OneStepPilco(n_initial=1, deadline=1.8)
    learner.setup(P, sim.parameter_bounds(), np.zeros(P), 0)
    X, rollouts = _line_data(30, seed=4)
    learner.tell(rollouts)
    learner.ask(sim.cup_position(2.8))  # fits every model
    assert [type(c) for c in learner.constraints_] == [FirstBounce, Deadline, ReleaseBranch]
    row = int(np.argmin(X[:, 0]))
    aim = Aim(2.8, float(learner.release_[row]))
    model, factor = learner.model_.for_start(row), log_factor(learner.constraints_, aim)

    def objective(theta):
        value, grad = objective_and_grad(model, theta, 2.8, learner.b, learner.kappa, log_scale=True)
        lg, dlg = factor(theta)
        return value + lg, grad + dlg

    for theta in X[row] + np.random.default_rng(5).normal(0.0, 0.05, (3, P)):
        np.testing.assert_allclose(objective(theta)[1], central_difference(lambda t: objective(t)[0], theta),
                                   rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------- design, warm start, fits
@settings(max_examples=200, deadline=None)
@given(n_initial=st.integers(1, 12), n_told=st.integers(1, 20), warm=st.booleans(), has_data=st.booleans())
def test_the_initial_design_runs_until_n_initial_and_while_the_model_has_no_data(n_initial, n_told, warm, has_data):
    wants = InitialDesign(n_initial, 0.3).wants(n_told, warm, has_data)
    if not has_data:
        assert wants  # nothing to plan with
    elif warm:
        assert not wants  # a warm start plans at once
    else:
        assert wants == (n_told < n_initial)


def test_a_design_point_is_the_base_plus_std_times_a_normal_draw():
    base = np.linspace(-1.0, 1.0, P)
    point = InitialDesign(8, 0.3).point(base, np.random.default_rng(4))
    np.testing.assert_array_equal(point, base + 0.3 * np.random.default_rng(4).standard_normal(P))


@settings(max_examples=100, deadline=None)
@given(n_model=st.integers(0, 40), n_other=st.integers(0, 40), cap=st.integers(-1, 60), target=st.floats(2.0, 3.7),
       seed=st.integers(0, 100))
def test_the_warm_start_subset_keeps_cap_rollouts_in_their_order(n_model, n_other, cap, target, seed):
    rng = np.random.default_rng(seed)
    n = n_model + n_other
    in_model = rng.permutation(np.r_[np.ones(n_model, bool), np.zeros(n_other, bool)])
    values = rng.uniform(1.5, 4.0, n)
    X = rng.uniform(-1.0, 1.0, (n, 3))
    items = list(range(n))
    kept = warm_start_subset(items, target, cap, in_model, values, X, np.full(3, 2.0))
    if cap <= 0 or n <= cap:
        assert kept == items
        return
    assert len(kept) == cap and kept == sorted(set(kept))  # cap of them, each once, in their order
    n_kept_model = int(in_model[kept].sum())
    assert n_kept_model == min(n_model, max(cap - n_other, (3 * cap) // 4))
    # the model's share: those whose target lies nearest the cup
    kept_model = [i for i in kept if in_model[i]]
    dropped_model = [i for i in items if in_model[i] and i not in kept]
    if kept_model and dropped_model:
        assert max(abs(values[kept_model] - target)) <= min(abs(values[dropped_model] - target))
    assert kept == warm_start_subset(items, target, cap, in_model, values, X, np.full(3, 2.0))  # deterministic


def test_gp_fits_seed_each_new_gp_from_the_learners_stream_and_optimise_from_three_points():
    a, b = fits(seed=9), fits(seed=9)
    assert [a.new(1e-4).random_state for _ in range(3)] == [b.new(1e-4).random_state for _ in range(3)]
    X = np.random.default_rng(0).normal(size=(5, 2))
    y = X @ [1.0, -1.0]
    two = a.fit(None, X[:2], y[:2], 1e-4, refit=True, first=True)
    assert isinstance(two, GaussianProcess) and two.fixed_noise == 1e-4
    start = two.log_params_.copy()
    same = a.fit(two, X[:2], y[:2], 1e-4, refit=True, first=False)  # fewer than 3 points: only the data
    assert same is two
    np.testing.assert_array_equal(two.log_params_, start)
    three = a.fit(None, X, y, 1e-4, refit=False, first=True)  # a first fit optimises
    assert not np.array_equal(three.log_params_, a.new(1e-4).fit(X, y, optimize=False).log_params_)
