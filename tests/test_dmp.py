"""Tests of the DMP policy (beerpong_core.dmp) against independent re-implementations.

* the fast ``lfilter`` rollout against a plain Python loop over the exact ZOH
  recurrence (to 1e-10);
* against scipy's ``solve_ivp`` of the continuous ODE written out from the
  equations in the module docstring, with and without the goal filter;
* convergence, the smooth start, imitation (``fit``), the policy's parameter
  validation and layout, and the paper's initialisation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from beerpong_core.dmp import DMP, DMPConfig, DMPPolicy, paper_initial_parameters
from beerpong_core.errors import ConfigError

DT = 0.001
WEIGHTS = np.array([0.4, -0.3, 0.2, 0.1])
VARIANTS = [pytest.param(None, id="printed"), pytest.param(12.5, id="goal_filter")]
TAUS = [0.6, 1.0]


# ----------------------------------------------------------------- references
def reference_bases(c: DMPConfig) -> tuple[np.ndarray, np.ndarray]:
    """Centres and widths from the docstring: c_i = exp(-alpha_x (i-1)/(N-1)), h_i = wf / (c_{i+1}-c_i)^2."""
    n = c.n_basis
    centres = np.array([math.exp(-c.alpha_x * i / (n - 1)) for i in range(n)])
    widths = [c.width_factor / (centres[i + 1] - centres[i]) ** 2 for i in range(n - 1)]
    widths.append(widths[-1])
    return centres, np.array(widths)


def reference_forcing(c: DMPConfig, t: float, w: np.ndarray) -> float:
    """f(t) including the onset gate of the smooth-start variant, written from the equations."""
    centres, widths = reference_bases(c)
    x = math.exp(-c.alpha_x * t / c.tau)
    psi = np.exp(-widths * (x - centres) ** 2)
    f = c.scale * x * float(psi @ w) / float(psi.sum())
    if c.goal_filter is not None:
        f *= 1.0 - math.exp(-c.goal_filter * t / c.tau)
    return f


def reference_filtered_goal(c: DMPConfig, t: float, goal: float, y0: float) -> float:
    if c.goal_filter is None:
        return goal
    return goal + (y0 - goal) * math.exp(-c.goal_filter * t / c.tau)


def zoh_loop(c: DMPConfig, goal: float, w: np.ndarray, y0: float, dt: float, n_steps: int, yd0: float = 0.0):
    """The exact ZOH discretisation run as a plain Python loop, the input held at each step's midpoint."""
    k = c.alpha_y * c.beta_y / c.tau**2
    d = c.alpha_y / c.tau
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 0], aug[1, 1], aug[1, 2] = -k, -d, 1.0
    m = expm(aug * dt)
    ad, bd = m[:2, :2], m[:2, 2]
    s = np.array([y0 - goal, yd0])
    ys, yds = [s[0] + goal], [s[1]]
    for i in range(n_steps):
        tm = (i + 0.5) * dt
        # s = (y - g, y'): s'' dynamics with the filtered goal's lag as an extra input
        u = reference_forcing(c, tm, w) / c.tau**2 + k * (reference_filtered_goal(c, tm, goal, y0) - goal)
        s = ad @ s + bd * u
        ys.append(s[0] + goal)
        yds.append(s[1])
    return np.array(ys), np.array(yds)


def ivp_solution(c: DMPConfig, goal: float, w: np.ndarray, y0: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy's solution of tau z' = alpha_y (beta_y (g_f - y) - z) + f(x), tau y' = z, tau x' = -alpha_x x,
    tau g_f' = alpha_g (g - g_f)."""

    centres, widths = reference_bases(c)

    def rhs(time, state):
        y, z, x, gf = state
        psi = np.exp(-widths * (x - centres) ** 2)
        f = c.scale * x * float(psi @ w) / float(psi.sum())
        if c.goal_filter is not None:
            f *= 1.0 - math.exp(-c.goal_filter * time / c.tau)
            g_used, dgf = gf, c.goal_filter * (goal - gf) / c.tau
        else:
            g_used, dgf = goal, 0.0
        return [z / c.tau, (c.alpha_y * (c.beta_y * (g_used - y) - z) + f) / c.tau, -c.alpha_x * x / c.tau, dgf]

    sol = solve_ivp(rhs, (0.0, float(t[-1])), [y0, 0.0, 1.0, y0], t_eval=t, method="DOP853", rtol=1e-11, atol=1e-12)
    assert sol.success
    return sol.y[0], sol.y[1] / c.tau


# ------------------------------------------------------------------- basics
@pytest.mark.parametrize("n_basis", [1, 2, 4, 20])
def test_basis_centres_and_widths_follow_the_docstring(n_basis):
    c = DMPConfig(n_basis=n_basis)
    d = DMP(c)
    assert d.centres.shape == d.widths.shape == (n_basis,)
    if n_basis == 1:
        return
    centres, widths = reference_bases(c)
    np.testing.assert_allclose(d.centres, centres, rtol=1e-14)
    np.testing.assert_allclose(d.widths, widths, rtol=1e-12)
    assert d.centres[0] == 1.0 and d.centres[-1] == pytest.approx(math.exp(-c.alpha_x))


@pytest.mark.parametrize("goal_filter", VARIANTS)
@pytest.mark.parametrize("tau", TAUS)
def test_rollout_equals_plain_zoh_loop(goal_filter, tau):
    c = DMPConfig(tau=tau, goal_filter=goal_filter)
    d = DMP(c)
    n = int(round(1.5 * tau / DT))
    y, yd, ydd = d.rollout(1.1, WEIGHTS, -0.3, DT, n)
    y_ref, yd_ref = zoh_loop(c, 1.1, WEIGHTS, -0.3, DT, n)
    assert y.shape == yd.shape == ydd.shape == (n + 1,)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(yd, yd_ref, rtol=0, atol=1e-10)
    # the reported acceleration is the ODE's right-hand side at the sample times
    t = np.arange(n + 1) * DT
    k = c.alpha_y * c.beta_y / tau**2
    ydd_ref = np.array([
        k * (reference_filtered_goal(c, ti, 1.1, -0.3) - yi) - c.alpha_y / tau * ydi
        + reference_forcing(c, ti, WEIGHTS) / tau**2
        for ti, yi, ydi in zip(t, y_ref, yd_ref, strict=True)
    ])
    np.testing.assert_allclose(ydd, ydd_ref, rtol=0, atol=1e-7)


def test_rollout_with_initial_velocity_and_few_steps_equals_loop():
    c = DMPConfig(tau=0.6, goal_filter=12.5)
    d = DMP(c)
    for n in (1, 2, 3, 50):
        y, yd, _ = d.rollout(0.7, WEIGHTS, 0.2, DT, n, yd0=1.5)
        y_ref, yd_ref = zoh_loop(c, 0.7, WEIGHTS, 0.2, DT, n, yd0=1.5)
        assert y.shape == (n + 1,)
        np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(yd, yd_ref, rtol=0, atol=1e-10)


def test_rollout_with_zero_steps_returns_initial_state():
    d = DMP(DMPConfig(tau=0.6, goal_filter=12.5))
    y, yd, ydd = d.rollout(0.7, WEIGHTS, 0.2, DT, 0, yd0=1.5)
    assert y.tolist() == [0.2] and yd.tolist() == [1.5] and ydd.shape == (1,)


@pytest.mark.parametrize("goal_filter", VARIANTS)
@pytest.mark.parametrize("tau", TAUS)
def test_rollout_agrees_with_solve_ivp(goal_filter, tau):
    c = DMPConfig(tau=tau, goal_filter=goal_filter)
    d = DMP(c)
    n = int(round(2 * tau / DT))
    t = np.arange(n + 1) * DT
    y, yd, _ = d.rollout(1.1, WEIGHTS, -0.3, DT, n)
    y_ivp, yd_ivp = ivp_solution(c, 1.1, WEIGHTS, -0.3, t)
    err = np.abs(y - y_ivp).max()
    assert err < 1e-4, f"ZOH rollout differs from the continuous solution by {err:.2e} rad"
    # velocities (rad/s) agree to a small fraction of their range
    assert np.abs(yd - yd_ivp).max() < 1e-3 * max(1.0, np.abs(yd_ivp).max())


@pytest.mark.parametrize("goal_filter", VARIANTS)
def test_rollout_converges_to_goal(goal_filter):
    c = DMPConfig(tau=0.6, goal_filter=goal_filter)
    d = DMP(c)
    y, yd, ydd = d.rollout(1.3, np.array([0.5, -0.5, 0.5, -0.5]), -0.3, DT, int(round(3.0 / DT)))
    assert abs(y[-1] - 1.3) < 1e-6
    assert abs(yd[-1]) < 1e-5 and abs(ydd[-1]) < 1e-3
    # and the goal alone (no weights) is reached without overshoot (critically damped, beta = alpha / 4)
    y0, _, _ = d.rollout(1.3, np.zeros(4), -0.3, DT, int(round(3.0 / DT)))
    assert y0.max() <= 1.3 + 1e-9
    assert np.all(np.diff(y0) >= -1e-12)


def test_smooth_start_has_zero_initial_acceleration_and_printed_variant_does_not():
    smooth = DMP(DMPConfig(tau=0.6, goal_filter=12.5))
    printed = DMP(DMPConfig(tau=0.6, goal_filter=None))
    for w in (np.zeros(4), WEIGHTS):
        _, yd_s, ydd_s = smooth.rollout(1.2, w, -0.3, DT, 100)
        _, yd_p, ydd_p = printed.rollout(1.2, w, -0.3, DT, 100)
        assert yd_s[0] == 0.0 and yd_p[0] == 0.0
        assert abs(ydd_s[0]) < 1e-9
        c = printed.config
        expected = (c.alpha_y * c.beta_y * (1.2 - -0.3) + printed.forcing_features(np.zeros(1))[0] @ w) / c.tau**2
        assert ydd_p[0] == pytest.approx(expected, rel=1e-12)
        assert abs(ydd_p[0]) > 100.0
        # the smooth start ramps up: the acceleration in the first 10 ms stays far below the printed jump
        assert np.abs(ydd_s[:10]).max() < 0.25 * abs(ydd_p[0])


# ---------------------------------------------------------------- imitation
def _fit_roundtrip(c: DMPConfig, duration: float, goal: float | None):
    d = DMP(c)
    n = int(round(duration / DT))
    t = np.arange(n + 1) * DT
    y, _, _ = d.rollout(1.1, WEIGHTS, -0.3, DT, n)
    g, w = d.fit(t, y, goal=goal)
    y_fit, _, _ = d.rollout(g, w, -0.3, DT, n)
    return g, w, np.abs(y_fit - y).max()


@pytest.mark.parametrize("goal_known", [True, False], ids=["goal_given", "goal_from_demo"])
def test_fit_recovers_known_weights_smooth_start(goal_known):
    # a long demonstration has converged, so the default goal (the last position) is right too
    duration = 0.6 if goal_known else 1.8
    g, w, err = _fit_roundtrip(DMPConfig(tau=0.6, goal_filter=12.5), duration, 1.1 if goal_known else None)
    assert g == pytest.approx(1.1, abs=1e-6)
    assert np.abs(w - WEIGHTS).max() < 1e-2
    assert err < 1e-3


def test_fit_recovers_known_weights_printed_equations():
    g, w, err = _fit_roundtrip(DMPConfig(tau=0.6, goal_filter=None), 1.8, None)
    assert g == pytest.approx(1.1, abs=1e-6)
    assert np.abs(w - WEIGHTS).max() < 1e-2
    assert err < 1e-3


@pytest.mark.parametrize("goal_filter", VARIANTS)
def test_fit_reproduces_minimum_jerk_demo_with_20_bases(goal_filter):
    c = DMPConfig(tau=0.6, goal_filter=goal_filter, n_basis=20)
    d = DMP(c)
    t = np.arange(int(round(0.6 / DT)) + 1) * DT
    s = t / 0.6
    y0, g = -0.3, 1.2
    demo = y0 + (g - y0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    g_fit, w = d.fit(t, demo)
    assert g_fit == g
    y_fit, _, _ = d.rollout(g_fit, w, y0, DT, t.size - 1)
    err = np.abs(y_fit - demo).max()
    assert err < 3e-3, f"min-jerk demo reproduced to {err * 1e3:.2f} mrad"


# ------------------------------------------------------------------- policy
POLICY = DMPPolicy(start=(-0.3, 0.0, 0.3), config=DMPConfig(tau=0.6, goal_filter=12.5))


@pytest.mark.parametrize("bad, words", [
    (np.zeros(14), ["shape", "(15,)"]),
    (np.zeros((3, 5)), ["shape", "(15,)"]),
    (np.zeros(16), ["shape"]),
    ([], ["shape"]),
    (np.r_[np.zeros(14), np.nan], ["not finite", "14"]),
    (np.r_[np.inf, np.zeros(13), -np.inf], ["not finite", "0", "14"]),
    (["a"] * 15, ["not numbers"]),
    ("1 2 3", ["not numbers"]),
    ([1.0] * 14 + [None], ["not finite"]),
], ids=["14", "3x5", "16", "empty", "nan", "inf", "strings", "string", "none"])
def test_policy_validate_errors_are_config_errors_with_help(bad, words):
    with pytest.raises(ConfigError) as info:
        POLICY.validate(bad)
    err = info.value
    assert isinstance(err, ValueError)  # callers catching ValueError (numpy style) catch it too
    for word in words:
        assert word in err.problem, (word, err.problem)
    assert err.fix, "a ConfigError must say how to fix it"
    with pytest.raises(ConfigError):
        POLICY.trajectory(bad, DT, 0.1)


def test_policy_validate_accepts_lists_and_ints():
    p = POLICY.validate(list(range(15)))
    assert p.dtype == np.float64 and p.shape == (15,)


def test_parameter_layout_split_join_round_trip():
    rng = np.random.default_rng(1)
    p = rng.normal(size=15)
    goals, weights = POLICY.split(p)
    assert goals.shape == (3,) and weights.shape == (3, 4)
    np.testing.assert_array_equal(goals, p[:3])
    np.testing.assert_array_equal(weights[1], p[7:11])  # [g1, g2, g3, w_1 (4), w_2 (4), w_3 (4)]
    np.testing.assert_array_equal(POLICY.join(goals, weights), p)
    g2, w2 = POLICY.split(POLICY.join(goals, weights))
    np.testing.assert_array_equal(g2, goals)
    np.testing.assert_array_equal(w2, weights)
    assert POLICY.n_params == 15 and POLICY.n_joints == 3


def test_policy_trajectory_uses_one_dmp_per_joint():
    p = np.r_[1.2, 1.1, 0.1, WEIGHTS, -WEIGHTS, 0.5 * WEIGHTS]
    t, q, qd, qdd = POLICY.trajectory(p, DT, 1.0)
    assert t.shape == (1001,) and q.shape == qd.shape == qdd.shape == (1001, 3)
    assert t[-1] == pytest.approx(1.0)
    d = DMP(POLICY.config)
    goals, weights = POLICY.split(p)
    for j in range(3):
        y, yd, ydd = d.rollout(goals[j], weights[j], POLICY.start[j], DT, 1000)
        np.testing.assert_array_equal(q[:, j], y)
        np.testing.assert_array_equal(qd[:, j], yd)
        np.testing.assert_array_equal(qdd[:, j], ydd)
    np.testing.assert_allclose(q[0], POLICY.start, rtol=0, atol=1e-12)


def test_policy_rejects_mismatched_start():
    with pytest.raises(ConfigError):
        DMPPolicy(start=(0.0, 0.0))


@pytest.mark.parametrize("kwargs", [
    {"n_basis": 0}, {"tau": 0.0}, {"alpha_y": -1.0}, {"goal_filter": 0.0}, {"goal_filter": math.inf},
    {"tau": math.nan},
])
def test_dmp_config_rejects_bad_constants(kwargs):
    with pytest.raises(ConfigError):
        DMPConfig(**kwargs)


def test_paper_initial_parameters_ranges():
    draws = np.array([paper_initial_parameters(np.random.default_rng(s)) for s in range(400)])
    assert draws.shape == (400, 15)
    lo = np.r_[1.15, 1.10, -0.2, np.full(12, -0.5)]
    hi = np.r_[1.35, 1.30, 0.2, np.full(12, 0.5)]
    assert np.all(draws >= lo - 1e-12) and np.all(draws <= hi + 1e-12)
    # uniform draws fill their ranges (not a narrower box)
    span = draws.max(axis=0) - draws.min(axis=0)
    assert np.all(span > 0.9 * (hi - lo))
    np.testing.assert_allclose(draws.mean(axis=0), (lo + hi) / 2, atol=0.05 * (hi - lo).max())
    # seeded: the same generator state gives the same draw
    np.testing.assert_array_equal(paper_initial_parameters(np.random.default_rng(7)),
                                  paper_initial_parameters(np.random.default_rng(7)))
    assert paper_initial_parameters(np.random.default_rng(0), n_basis=6).shape == (21,)


# ----------------------------------------------------------------- property
@settings(max_examples=40, deadline=None)
@given(
    goal=st.floats(-2.0, 2.0),
    y0=st.floats(-1.0, 1.0),
    weights=st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4),
    smooth=st.booleans(),
    tau=st.sampled_from([0.3, 0.6, 1.0]),
)
def test_property_rollout_is_finite_and_reaches_goal(goal, y0, weights, smooth, tau):
    d = DMP(DMPConfig(tau=tau, goal_filter=12.5 if smooth else None))
    y, yd, ydd = d.rollout(goal, np.array(weights), y0, DT, int(round(4 * tau / DT)))
    assert np.all(np.isfinite(y)) and np.all(np.isfinite(yd)) and np.all(np.isfinite(ydd))
    assert y[0] == pytest.approx(y0, abs=1e-12)
    assert abs(y[-1] - goal) < 1e-3 * max(1.0, abs(goal - y0))
    # the error keeps shrinking over the last movement duration
    tail = np.abs(y[-int(tau / DT):] - goal)
    assert tail[-1] <= tail[0] + 1e-12


@settings(max_examples=200, deadline=None)
@given(a1=st.floats(-1.99, 1.99), a2=st.floats(0.0, 0.99), e1=st.floats(-10, 10), e0=st.floats(-10, 10),
       v=hnp.arrays(np.float64, st.integers(1, 60), elements=st.floats(-100, 100)))
def test_the_recurrence_is_lfilter_bit_for_bit(a1, a2, e1, e0, v):
    from scipy.signal import lfilter, lfiltic

    from beerpong_core.dmp import _recurrence

    a = np.array([1.0, a1, a2])
    expected = lfilter([1.0], a, v, zi=lfiltic([1.0], a, [e1, e0]))[0]
    assert np.array_equal(_recurrence(a, v, e1, e0), expected)


def test_lfilters_kernel_loads_without_scipy_signal(subprocess_env):
    """The DMP's kernel comes without importing scipy.signal (1.3 s); if SciPy moved it, say so."""
    import subprocess
    import sys

    code = ("import sys; from beerpong_core.dmp import _linear_filter; k = _linear_filter(); "
            "print(k is not None, 'scipy.signal' in sys.modules, 'scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=subprocess_env, check=True)
    assert out.stdout.split() == ["True", "False", "False"], (
        "scipy.signal._sigtools._linear_filter could not be loaded by path (a new SciPy layout?): the DMP falls "
        "back to importing scipy.signal, 1.3 s slower; update beerpong_core.dmp._linear_filter")
