"""Tests of the GP forward model and the One Step PILCO objective."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numpy.typing import NDArray
from scipy.integrate import quad

from beerpong_learners.gp import FORMAT_NAME, GaussianProcess, robust_cholesky
from beerpong_learners.osp_objective import (
    expected_reward,
    expected_reward_and_grad,
    log_objective_mu_var_and_grad,
    objective_and_grad,
    objective_mu_var_and_grad,
    plan,
    reward_second_moment_and_grad,
    reward_variance_and_grad,
)

Array = NDArray[np.float64]


def central_difference(fun: Callable[[Array], float], x: Array, step: float = 1e-6) -> Array:
    """Central-difference gradient of a scalar function, shape (d,)."""
    x = np.asarray(x, dtype=float)
    grad = np.empty_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = step
        grad[i] = (fun(x + e) - fun(x - e)) / (2.0 * step)
    return grad


def assert_gradient_close(analytic: Array, numeric: Array, rtol: float = 1e-6) -> None:
    """Agreement relative to the size of the gradient."""
    scale = max(np.max(np.abs(numeric)), 1e-12)
    np.testing.assert_allclose(analytic, numeric, rtol=0.0, atol=rtol * scale)


def smooth_data(n: int, d: int, seed: int = 0, noise: float = 0.02) -> tuple[Array, Array]:
    """Inputs on an offset, anisotropic box and a smooth target."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, (n, d)) * np.linspace(0.5, 3.0, d) + 2.0  # (n, d)
    y = np.sin(X @ np.linspace(1.0, 0.2, d)) + 0.1 * X[:, 0] ** 2 + 5.0  # (n,)
    return X, y + noise * rng.normal(size=n)


@pytest.fixture
def fitted_gp() -> GaussianProcess:
    X, y = smooth_data(40, 3)
    return GaussianProcess(n_restarts=1, random_state=0).fit(X, y)


# ----------------------------------------------------------------------
# GP gradients
# ----------------------------------------------------------------------
@pytest.mark.parametrize("normalize", [True, False])
def test_lml_gradient_matches_central_differences(normalize: bool) -> None:
    X, y = smooth_data(30, 3, seed=1)
    gp = GaussianProcess(normalize_inputs=normalize, standardize_outputs=normalize)
    gp.fit(X, y, optimize=False)
    rng = np.random.default_rng(2)
    for _ in range(3):
        params = np.concatenate([[0.3], rng.normal(0.0, 0.4, 3), [np.log(0.05)]])
        _, grad = gp.log_marginal_likelihood(params, eval_gradient=True)
        numeric = central_difference(lambda p: gp.log_marginal_likelihood(p), params, 1e-5)
        assert_gradient_close(grad, numeric, rtol=1e-7)


def test_lml_noise_gradient_is_zero_below_floor() -> None:
    X, y = smooth_data(20, 2)
    gp = GaussianProcess(noise_floor=1e-3).fit(X, y, optimize=False)
    params = np.array([0.0, 0.0, 0.0, np.log(1e-5)])
    _, grad = gp.log_marginal_likelihood(params, eval_gradient=True)
    assert grad[-1] == 0.0


def test_predict_with_grad_matches_predict_and_differences(fitted_gp: GaussianProcess) -> None:
    gp = fitted_gp
    rng = np.random.default_rng(3)
    for x in gp.X_[:2] + rng.normal(0.0, 0.3, (2, 3)):
        mu, var, dmu, dvar = gp.predict_with_grad(x)
        mean_ref, var_ref = gp.predict(x[None, :])
        np.testing.assert_allclose([mu, var], [mean_ref[0], var_ref[0]], rtol=1e-10, atol=1e-14)
        num_mu = central_difference(lambda z: gp.predict(z[None, :])[0][0], x)
        num_var = central_difference(lambda z: gp.predict(z[None, :])[1][0], x)
        assert_gradient_close(dmu, num_mu)
        assert_gradient_close(dvar, num_var)


# ----------------------------------------------------------------------
# Reward moments
# ----------------------------------------------------------------------
def gaussian_expectation(fun: Callable[[float], float], mu: float, var: float) -> float:
    """E[fun(x)] for x ~ N(mu, var) by quadrature."""
    sd = np.sqrt(var)
    def density(x: float) -> float:
        return np.exp(-0.5 * (x - mu) ** 2 / var) / np.sqrt(2.0 * np.pi * var)

    value, _ = quad(lambda x: fun(x) * density(x), mu - 12 * sd, mu + 12 * sd,
                    epsabs=1e-13, epsrel=1e-11, limit=200)
    return value


@pytest.mark.parametrize("mu, var, target, b", [
    (2.5, 0.04, 2.7, 0.01), (3.0, 1e-4, 3.0, 0.02), (1.0, 2.0, 3.2, 0.5), (2.0, 0.3, 2.1, 0.05),
])
def test_reward_moments_match_quadrature(mu: float, var: float, target: float, b: float) -> None:
    def reward(d2: float) -> float:
        return np.exp(-((d2 - target) ** 2) / (2.0 * b))

    first = gaussian_expectation(reward, mu, var)
    second = gaussian_expectation(lambda d2: reward(d2) ** 2, mu, var)
    np.testing.assert_allclose(expected_reward(mu, var, target, b), first, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(reward_second_moment_and_grad(mu, var, target, b)[0], second,
                               rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(reward_variance_and_grad(mu, var, target, b)[0],
                               second - first**2, rtol=1e-7, atol=1e-14)


def test_reward_moments_match_monte_carlo() -> None:
    rng = np.random.default_rng(4)
    mu, var, target, b = 2.4, 0.02, 2.5, 0.01
    d2 = rng.normal(mu, np.sqrt(var), 2_000_000)
    r = np.exp(-((d2 - target) ** 2) / (2.0 * b))
    assert expected_reward(mu, var, target, b) == pytest.approx(r.mean(), rel=3e-3)
    assert reward_variance_and_grad(mu, var, target, b)[0] == pytest.approx(r.var(), rel=5e-3)


@pytest.mark.parametrize("function", [
    expected_reward_and_grad, reward_second_moment_and_grad, reward_variance_and_grad,
    lambda mu, var, t, b: objective_mu_var_and_grad(mu, var, t, b, kappa=1.7),
])
@pytest.mark.parametrize("mu, var", [(2.5, 0.04), (2.9, 0.3), (2.71, 1e-3)])
def test_moment_gradients_match_central_differences(
    function: Callable, mu: float, var: float
) -> None:
    target, b = 2.7, 0.02
    _, d_mu, d_var = function(mu, var, target, b)
    numeric = central_difference(lambda p: float(function(p[0], p[1], target, b)[0]),
                                 np.array([mu, var]), step=1e-7)
    assert_gradient_close(np.array([d_mu, d_var]), numeric, rtol=1e-6)


@pytest.mark.parametrize("kappa", [0.0, 1.7])
@pytest.mark.parametrize("mu, var", [(2.5, 0.04), (2.9, 0.3), (2.71, 1e-3)])
def test_log_objective_is_log_of_objective(kappa: float, mu: float, var: float) -> None:
    log_j, dlog_mu, dlog_var = log_objective_mu_var_and_grad(mu, var, 2.7, 0.02, kappa)
    j, d_mu, d_var = objective_mu_var_and_grad(mu, var, 2.7, 0.02, kappa)
    assert log_j == pytest.approx(np.log(j), rel=1e-12)
    np.testing.assert_allclose([dlog_mu, dlog_var], [d_mu / j, d_var / j], rtol=1e-10)


def test_log_objective_stays_finite_where_objective_underflows() -> None:
    log_j, dlog_mu, dlog_var = log_objective_mu_var_and_grad(0.0, 1e-6, 10.0, 0.01, 1.0)
    assert objective_mu_var_and_grad(0.0, 1e-6, 10.0, 0.01, 1.0)[0] == 0.0
    assert np.isfinite(log_j) and dlog_mu > 0.0 and np.isfinite(dlog_var)


def test_moments_broadcast_over_arrays() -> None:
    mu = np.linspace(2.0, 3.0, 5)
    value, d_mu, d_var = reward_variance_and_grad(mu, 0.1, 2.5, 0.01)
    assert value.shape == d_mu.shape == d_var.shape == (5,)
    assert np.all(value >= 0.0)


def test_objective_and_grad_matches_central_differences(fitted_gp: GaussianProcess) -> None:
    gp = fitted_gp
    target = float(np.median(gp.y_))
    for kappa, log_scale in ((0.0, False), (2.0, False), (2.0, True)):
        for theta in gp.X_[:3] + 0.2:
            _, grad = objective_and_grad(gp, theta, target, 0.05, kappa, log_scale)
            numeric = central_difference(
                lambda z, k=kappa, log=log_scale: objective_and_grad(gp, z, target, 0.05, k, log)[0], theta)
            assert_gradient_close(grad, numeric, rtol=1e-6)


# ----------------------------------------------------------------------
# Agreement with scikit-learn
# ----------------------------------------------------------------------
def test_agrees_with_sklearn() -> None:
    pytest.importorskip("sklearn")
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    X, y = smooth_data(50, 4, seed=5)
    signal, lengths, noise = 1.7, np.array([0.8, 1.5, 2.0, 3.5]), 0.03
    log_params = np.log(np.concatenate([[signal], lengths, [noise]]))
    ours = GaussianProcess(normalize_inputs=False, standardize_outputs=False)
    ours.fit(X, y, optimize=False, init_params=log_params)

    kernel = (ConstantKernel(signal, constant_value_bounds="fixed")
              * RBF(lengths, length_scale_bounds="fixed")
              + WhiteKernel(noise, noise_level_bounds="fixed"))
    ref = GaussianProcessRegressor(kernel, alpha=0.0, optimizer=None, normalize_y=False)
    ref.fit(X, y)

    Xq = smooth_data(20, 4, seed=6)[0]
    mean_ref, std_ref = ref.predict(Xq, return_std=True)  # std includes the white noise
    mean, var = ours.predict(Xq, include_noise=True)
    np.testing.assert_allclose(mean, mean_ref, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.sqrt(var), std_ref, rtol=1e-8, atol=1e-10)
    latent_var = ours.predict(Xq)[1]
    np.testing.assert_allclose(latent_var + noise, var, rtol=1e-12)
    assert ours.log_marginal_likelihood() == pytest.approx(ref.log_marginal_likelihood_value_,
                                                           rel=1e-10)

    # Same log parametrisation: [log s, log l (d), log noise].
    free_kernel = (ConstantKernel(signal) * RBF(lengths) + WhiteKernel(noise))
    free_ref = GaussianProcessRegressor(free_kernel, alpha=0.0, optimizer=None).fit(X, y)
    theta = log_params + 0.1
    lml_ref, grad_ref = free_ref.log_marginal_likelihood(theta, eval_gradient=True)
    lml, grad = ours.log_marginal_likelihood(theta, eval_gradient=True)
    assert lml == pytest.approx(lml_ref, rel=1e-10)
    np.testing.assert_allclose(grad, grad_ref, rtol=1e-7, atol=1e-9)


# ----------------------------------------------------------------------
# Robustness and fitting
# ----------------------------------------------------------------------
def test_robust_cholesky_adds_jitter_only_when_needed() -> None:
    rng = np.random.default_rng(7)
    A = rng.normal(size=(5, 5))
    spd = A @ A.T + np.eye(5)
    factor, jitter = robust_cholesky(spd)
    assert jitter == 0.0
    np.testing.assert_allclose(factor @ factor.T, spd, rtol=1e-12)
    singular = np.ones((4, 4))
    factor, jitter = robust_cholesky(singular)
    assert jitter > 0.0
    np.testing.assert_allclose(factor @ factor.T, singular + jitter * np.eye(4), atol=1e-12)


def test_duplicated_points_never_crash() -> None:
    X, y = smooth_data(10, 3)
    X = np.vstack([X, X, X, X[:1].repeat(5, axis=0)])  # (35, 3), many duplicates
    y = np.concatenate([y, y, y, y[:1].repeat(5)])
    gp = GaussianProcess(noise_floor=1e-300, n_restarts=2, random_state=0)
    params = np.array([0.0, 0.5, 0.5, 0.5, np.log(1e-300)])
    gp.fit(X, y, optimize=False, init_params=params)
    assert gp.jitter_ > 0.0
    mean, var = gp.predict(X)
    assert np.all(np.isfinite(mean)) and np.all(var >= 0.0)
    assert np.all(np.isfinite(gp.predict_with_grad(X[0])[3]))
    gp.fit(X, y)
    assert np.all(np.isfinite(gp.log_params_))
    assert np.all(np.isfinite(gp.predict(X)[0]))


def test_fit_recovers_length_scale_in_1d() -> None:
    rng = np.random.default_rng(8)
    X = np.sort(rng.uniform(0.0, 10.0, 40))[:, None]  # (40, 1)
    y = np.sin(X[:, 0]) + 0.01 * rng.normal(size=40)
    gp = GaussianProcess(n_restarts=3, random_state=0).fit(X, y)
    # A unit-frequency sine is fitted with an SE length scale of about 1.
    assert 0.6 < gp.length_scales_[0] < 2.0
    assert gp.noise_variance_ < 1e-3
    Xq = np.linspace(0.5, 9.5, 50)[:, None]
    np.testing.assert_allclose(gp.predict(Xq, return_var=False), np.sin(Xq[:, 0]), atol=0.05)


def test_length_scale_prior_pulls_the_fit() -> None:
    X, y = smooth_data(30, 2, seed=9)
    gp = GaussianProcess(n_restarts=0, length_scale_prior=(np.log(5.0), 0.01)).fit(X, y)
    np.testing.assert_allclose(np.exp(gp.log_params_[1:-1]), 5.0, rtol=0.05)


def test_fixed_noise_is_kept_in_original_units() -> None:
    X, y = smooth_data(30, 2, seed=10)
    gp = GaussianProcess(fixed_noise=0.01, n_restarts=1, random_state=0).fit(X, y)
    assert gp.noise_variance_ == pytest.approx(0.01, rel=1e-12)


def test_set_data_keeps_physical_hyperparameters(fitted_gp: GaussianProcess) -> None:
    gp = fitted_gp
    before = (gp.signal_variance_, gp.length_scales_.copy(), gp.noise_variance_)
    X, y = smooth_data(60, 3, seed=11)
    gp.set_data(3.0 * X, y)
    assert gp.X_.shape == (60, 3)
    assert gp.signal_variance_ == pytest.approx(before[0], rel=1e-12)
    np.testing.assert_allclose(gp.length_scales_, before[1], rtol=1e-12)
    assert gp.noise_variance_ == pytest.approx(before[2], rel=1e-12)


@pytest.mark.parametrize("fortran", [True, False])
def test_fast_triangular_solve_is_scipys_bit_for_bit(fortran: bool) -> None:
    from scipy.linalg import solve_triangular

    from beerpong_learners.gp import _solve_lower

    rng = np.random.default_rng(0)
    a = rng.normal(size=(60, 60))
    factor, _ = robust_cholesky(a @ a.T + 60 * np.eye(60))
    factor = np.asfortranarray(factor) if fortran else np.ascontiguousarray(factor)
    b = rng.normal(size=60)
    assert np.array_equal(_solve_lower(factor, b), solve_triangular(factor, b, lower=True, check_finite=False))
    assert np.array_equal(_solve_lower(factor, b, transpose=True),
                          solve_triangular(factor, b, lower=True, trans="T", check_finite=False))


def test_plan_asks_the_model_once_per_point(fitted_gp: GaussianProcess) -> None:
    from beerpong_learners.osp_objective import _LastPointCache

    calls = []

    class Counting:
        X_ = fitted_gp.X_

        def predict_with_grad(self, x):
            calls.append(np.array(x))
            return fitted_gp.predict_with_grad(x)

    cached = _LastPointCache(Counting())
    x = fitted_gp.X_[0] + 0.1
    first = cached.predict_with_grad(x)
    again = cached.predict_with_grad(x.copy())
    assert len(calls) == 1 and again is first
    other = cached.predict_with_grad(x + 0.01)
    assert len(calls) == 2 and other[0] == fitted_gp.predict_with_grad(x + 0.01)[0]


def test_warm_start_refit_is_not_worse(fitted_gp: GaussianProcess) -> None:
    gp = fitted_gp
    X, y = smooth_data(41, 3)
    gp.set_data(X, y)
    lml_kept = gp.log_marginal_likelihood()
    gp.fit(X, y, n_restarts=0)
    assert gp.log_marginal_likelihood() >= lml_kept - 1e-9


# ----------------------------------------------------------------------
# Planning
# ----------------------------------------------------------------------
def linear_model(seed: int = 12) -> tuple[GaussianProcess, Array]:
    rng = np.random.default_rng(seed)
    a = np.array([0.8, -0.5, 0.3])
    X = rng.uniform(-1.0, 1.0, (40, 3))  # (40, 3)
    gp = GaussianProcess(n_restarts=1, random_state=0).fit(X, X @ a)
    return gp, a


def test_plan_reaches_target_of_linear_function() -> None:
    gp, a = linear_model()
    target = 0.4
    starts = np.random.default_rng(13).uniform(-1.0, 1.0, (5, 3))
    result = plan(gp, target, b=1e-3, kappa=0.0, starts=starts, bounds=(-1.0, 1.0))
    assert result.theta is not None and not result.discarded
    assert abs(result.mu - target) < 0.01
    assert abs(a @ result.theta - target) < 0.02
    assert result.value > 0.9
    assert result.value == max(c.value for c in result.candidates)
    assert np.all(np.abs(result.theta) <= 1.0)


def test_plan_log_scale_escapes_the_flat_region() -> None:
    gp, a = linear_model()
    target, b = 0.4, 1e-4
    start = np.array([[-0.9, 0.9, -0.9]])  # a @ start = -1.44: J underflows to 0
    flat = plan(gp, target, b=b, kappa=0.0, starts=start, bounds=(-1.0, 1.0))
    assert flat.value < 1e-100
    result = plan(gp, target, b=b, kappa=0.0, starts=start, bounds=(-1.0, 1.0), log_scale=True)
    assert abs(result.mu - target) < 0.01 and result.value > 0.5


def test_plan_discards_distant_solutions() -> None:
    gp, _ = linear_model()
    starts = np.array([[0.9, -0.9, 0.9], [0.0, 0.0, 0.0]])
    result = plan(gp, 0.4, b=1e-3, kappa=1.0, starts=starts, bounds=(-1.0, 1.0),
                  max_distance=1e-6)
    assert result.all_discarded and result.theta is None
    assert len(result.discarded) == 2
    for candidate in result.candidates:
        distance = np.min(np.linalg.norm(gp.X_ - candidate.theta, axis=1))
        assert candidate.distance == pytest.approx(distance)
    near = plan(gp, 0.4, b=1e-3, kappa=1.0, starts=starts, bounds=(-1.0, 1.0),
                max_distance=10.0, data=gp.X_[:5])
    assert near.theta is not None and not near.discarded


def test_plan_keeps_the_model_confident_with_max_var() -> None:
    """The latent variance at the plan respects max_var; without it the bonus goes where the model is unsure."""
    rng = np.random.default_rng(5)
    X = rng.uniform(-0.3, 0.3, (12, 3))  # data in a small patch of the box
    gp = GaussianProcess(n_restarts=1, random_state=0).fit(X, X @ [0.8, -0.5, 0.3])
    starts = np.vstack([X[0], rng.uniform(-1.0, 1.0, (3, 3))])
    free = plan(gp, 0.9, b=1e-3, kappa=1.0, starts=starts, bounds=(-1.0, 1.0))
    max_var = 0.2 * free.var
    bound = plan(gp, 0.9, b=1e-3, kappa=1.0, starts=starts, bounds=(-1.0, 1.0), max_var=max_var)
    assert bound.theta is not None
    assert bound.var <= 1.01 * max_var < free.var
    assert all(c.feasible == (c.var <= 1.01 * max_var) for c in bound.candidates)
    # the plan is the best-scored feasible candidate
    chosen = next(c for c in bound.candidates if c.theta is bound.theta)
    assert chosen.feasible and chosen.score == max(c.score for c in bound.candidates if c.feasible)


# ----------------------------------------------------------------------
# Serialisation
# ----------------------------------------------------------------------
def test_save_load_round_trip(tmp_path, fitted_gp: GaussianProcess) -> None:
    import h5py

    path = tmp_path / "gp.h5"
    fitted_gp.save(path)
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == FORMAT_NAME
        assert set(f) == {"X", "y", "log_params"}
    loaded = GaussianProcess.load(path)
    assert loaded.get_params() == fitted_gp.get_params()
    Xq = fitted_gp.X_ + 0.1
    np.testing.assert_array_equal(loaded.log_params_, fitted_gp.log_params_)
    for a, b in zip(loaded.predict(Xq), fitted_gp.predict(Xq), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)

    state = fitted_gp.to_dict()
    assert all(isinstance(state[k], np.ndarray) for k in ("X", "y", "log_params"))
    clone = GaussianProcess.from_dict(state)
    np.testing.assert_allclose(clone.predict(Xq)[0], fitted_gp.predict(Xq)[0], rtol=1e-12)


def test_unfitted_round_trip(tmp_path) -> None:
    gp = GaussianProcess(length_scale_prior=(0.0, 1.0), fixed_noise=1e-3, random_state=3)
    gp.save(tmp_path / "empty.h5")
    loaded = GaussianProcess.load(tmp_path / "empty.h5")
    assert not loaded.is_fitted and loaded.get_params() == gp.get_params()


# ----------------------------------------------------------------------
# Property test
# ----------------------------------------------------------------------
@st.composite
def gp_problems(draw: st.DrawFn) -> tuple[Array, Array, Array, Array]:
    n = draw(st.integers(1, 12))
    d = draw(st.integers(1, 3))
    coords = st.floats(-5.0, 5.0, allow_nan=False)
    X = draw(hnp.arrays(np.float64, (n, d), elements=coords))
    y = draw(hnp.arrays(np.float64, (n,), elements=st.floats(-100.0, 100.0)))
    Xq = draw(hnp.arrays(np.float64, (4, d), elements=coords))
    log_params = draw(hnp.arrays(np.float64, (d + 2,), elements=st.floats(-6.0, 6.0)))
    return X, y, Xq, log_params


@settings(max_examples=60, deadline=None)
@given(gp_problems())
def test_predictive_variance_is_between_zero_and_signal(problem) -> None:
    X, y, Xq, log_params = problem
    gp = GaussianProcess().fit(X, y, optimize=False, init_params=log_params)
    _, var = gp.predict(np.vstack([Xq, X]))
    assert np.all(var >= 0.0)
    assert np.all(var <= gp.signal_variance_ * (1.0 + 1e-12))
    _, var_one, _, _ = gp.predict_with_grad(Xq[0])
    assert 0.0 <= var_one <= gp.signal_variance_ * (1.0 + 1e-12)


def test_hyperparameter_fit_runs_on_one_blas_thread(monkeypatch) -> None:
    from threadpoolctl import threadpool_info

    seen = []
    real_lml = GaussianProcess._lml

    def lml(self, *args, **kwargs):
        seen.append({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})
        return real_lml(self, *args, **kwargs)

    monkeypatch.setattr(GaussianProcess, "_lml", lml)
    X, y = smooth_data(30, 3, seed=13)
    GaussianProcess(n_restarts=0).fit(X, y)
    assert seen and all(s == {1} for s in seen)
