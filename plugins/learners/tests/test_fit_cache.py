"""The GP fit cache: a hit is the fit's own result, bit for bit; a broken or unwritable cache changes nothing."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from beerpong_learners import fit_cache
from beerpong_learners.fit_cache import FitCache, default_cache_dir
from beerpong_learners.gp import GaussianProcess

REPO = Path(__file__).resolve().parents[3]
RUN42 = REPO / "datasets" / "run42.h5"


def _data(n: int = 120, d: int = 4, seed: int = 0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, d))  # (n, d)
    return X, np.sin(2 * X[:, 0]) + 0.1 * X[:, 1] + 0.01 * rng.standard_normal(n)  # (n,)


def _fit(cache, X, y):
    return GaussianProcess(n_restarts=2, random_state=3, length_scale_prior=(0.7, 1.0)).fit(X, y, cache=cache)


def test_a_hit_is_the_fit_bit_for_bit(tmp_path):
    X, y = _data()
    cold = FitCache(tmp_path)
    a = _fit(cold, X, y)
    assert cold.misses == 1 and len(list(tmp_path.glob("*.json"))) == 1
    warm = FitCache(tmp_path)
    b = _fit(warm, X, y)
    assert warm.hits == 1
    assert np.array_equal(a.log_params_, b.log_params_)
    # the restarts' generator ends where a fit leaves it
    assert np.array_equal(a._rng.uniform(size=3), b._rng.uniform(size=3))
    assert np.array_equal(_fit(None, X, y).log_params_, a.log_params_)


def test_other_data_or_settings_miss(tmp_path):
    X, y = _data()
    cache = FitCache(tmp_path)
    _fit(cache, X, y)
    _fit(cache, X, y + 1e-6)
    GaussianProcess(n_restarts=2, random_state=4, length_scale_prior=(0.7, 1.0)).fit(X, y, cache=cache)
    assert cache.hits == 0 and cache.misses == 3


def test_a_key_ignores_the_last_bits_a_cpu_changes_and_sees_a_real_change():
    """Another CPU's SIMD paths change a start point's last bits (log(mean(y**2)) = -2.2e-16 or 0.0): the same key."""
    X, y = _data()
    start = np.array([0.0, 1.354025100551105, 1.3540251005511053, -4.6, -5.25])
    key = FitCache.key(X, y, {"a": 1}, start, 2)
    drifted = np.array([-2.220446049250313e-16, 1.3540251005511048, 1.354025100551105, -4.6, -5.25])
    assert FitCache.key(X, y, {"a": 1}, drifted, 2) == key
    assert FitCache.key(X, np.nextafter(y, np.inf), {"a": 1}, start, 2) == key
    assert FitCache.key(X, y, {"a": 1}, start + [0, 1e-6, 0, 0, 0], 2) != key
    assert FitCache.key(X, y * (1 + 1e-7), {"a": 1}, start, 2) != key
    assert FitCache.key(X[:-1], y[:-1], {"a": 1}, start, 2) != key
    assert FitCache.key(X, y, {"a": 2}, start, 2) != key and FitCache.key(X, y, {"a": 1}, start, 3) != key


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.integers(1, 30), elements=st.floats(-1e6, 1e6, allow_subnormal=False)))
def test_quantized_is_the_value_on_a_grid_finer_than_a_billionth_of_the_largest(a):
    exponent, grid = fit_cache.quantized(a)
    biggest = np.max(np.abs(a))
    step = 2.0**exponent
    assert step <= max(biggest, 1.0) * 10.0**-fit_cache.KEY_DIGITS or biggest == 0
    assert biggest == 0 or step > biggest * 10.0**-fit_cache.KEY_DIGITS / 2
    assert np.all(np.abs(grid * step - a) <= step / 2)


def test_small_fits_are_not_cached(tmp_path):
    X, y = _data(n=fit_cache.MIN_POINTS - 1)
    cache = FitCache(tmp_path)
    _fit(cache, X, y)
    assert cache.misses == 0 and not list(tmp_path.glob("*.json"))


def test_a_damaged_entry_is_a_miss_and_an_unwritable_cache_no_cache(tmp_path):
    X, y = _data()
    cache = FitCache(tmp_path)
    reference = _fit(cache, X, y).log_params_
    (entry,) = tmp_path.glob("*.json")
    entry.write_text("{not json")
    again = FitCache(tmp_path)
    assert np.array_equal(_fit(again, X, y).log_params_, reference) and again.misses == 1
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert np.array_equal(_fit(FitCache(blocked / "sub"), X, y).log_params_, reference)


def test_sources_export_and_the_environment(tmp_path, monkeypatch):
    X, y = _data()
    writer = FitCache(None)
    _fit(writer, X, y)
    assert writer.export(tmp_path / "shipped.json") == 1
    reader = FitCache(None)
    assert reader.add_source(tmp_path / "shipped.json") == 1 and reader.add_source(tmp_path / "missing.json") == 0
    _fit(reader, X, y)
    assert reader.hits == 1
    monkeypatch.setenv("BEERPONG_CACHE_DIR", "off")
    assert default_cache_dir() is None
    monkeypatch.setenv("BEERPONG_CACHE_DIR", str(tmp_path))
    assert default_cache_dir() == tmp_path / "gp-fits"
    monkeypatch.delenv("BEERPONG_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "beerpong" / "gp-fits"


@pytest.mark.slow
def test_osp_warm_start_proposes_the_same_throw_from_a_warm_cache_sooner(tmp_path, monkeypatch):
    """OSP on the real run42.h5 data: the first proposal with a warm cache equals the cold one."""
    from beerpong_core.experiment import Experiment

    monkeypatch.setenv("BEERPONG_CACHE_DIR", str(tmp_path))
    times, firsts = [], []
    for _ in range(2):
        exp = Experiment(learner="osp", cup=3.1, seed=5, warm_start=[str(RUN42)]).build()
        t0 = time.perf_counter()
        firsts.append(exp.learner_.ask(exp.simulator_.cup_position(3.1)))
        times.append(time.perf_counter() - t0)
        cache = exp.learner_.fit_cache_
    assert np.array_equal(firsts[0], firsts[1])
    assert cache.hits >= 4 and cache.misses == 0
    assert times[1] < times[0] / 2, times
