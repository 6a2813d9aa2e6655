"""The gymnasium environment on the real Drake simulator: gymnasium's own checker, seeding, the one-step episode."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("pydrake")
pytestmark = pytest.mark.drake

from beerpong_core.envs import ENV_ID, BeerpongEnv  # noqa: E402 - it imports gymnasium, skipped above if absent


@pytest.fixture(scope="module")
def env():
    e = gym.make(ENV_ID, render_mode="rgb_array")
    yield e
    e.close()


def _checker_warnings(e) -> list[str]:
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(e.unwrapped)
    return [str(w.message) for w in caught]


def test_passes_gymnasiums_env_checker(env):
    # the parameters' own bounds: gymnasium advises normalising them (normalize_actions=True does)
    advice = _checker_warnings(env)
    assert any("symmetric and normalized" in a for a in advice), advice


@pytest.fixture(scope="module")
def normalised():
    e = gym.make(ENV_ID, normalize_actions=True)
    yield e
    e.close()


def test_the_normalised_env_passes_the_checker_without_advice(normalised):
    assert _checker_warnings(normalised) == []
    space = normalised.action_space
    assert space.shape == (15,) and space.dtype == np.float64
    assert np.all(space.low == -1.0) and np.all(space.high == 1.0)


def test_normalised_actions_map_onto_the_bounds(normalised):
    e = normalised.unwrapped
    low, high = e.parameter_low, e.parameter_high  # (15,) each: the plain env's action space
    assert np.all(low < high)
    assert np.array_equal(e.parameters_of(np.zeros(15)), (low + high) / 2)
    assert np.array_equal(e.parameters_of(-np.ones(15)), low) and np.array_equal(e.parameters_of(np.ones(15)), high)
    mixed = np.linspace(-1.0, 1.0, 15)  # (15,)
    assert np.allclose(e.parameters_of(mixed), low + (mixed + 1) / 2 * (high - low), rtol=0, atol=1e-12)
    assert np.array_equal(gym.make(ENV_ID).unwrapped.parameters_of(mixed), mixed)  # plain: the action itself
    normalised.reset(seed=0)
    _, _, _, _, info = normalised.step(np.zeros(15))
    assert np.array_equal(info["parameters"], (low + high) / 2) and info["clipped"] is False


def test_a_normalised_step_is_the_plain_envs_step_with_the_mapped_action(normalised, drake_sim):
    """The real Drake simulation: the same reward, parameters and outcome as the plain env's for the mapped action,
    and (up to the last bits of the map) as gymnasium's RescaleAction over the plain env."""
    plain = gym.make(ENV_ID)
    theta = drake_sim.initial_parameters(np.random.default_rng(0))  # (15,) a throw that scores
    low, high = normalised.unwrapped.parameter_low, normalised.unwrapped.parameter_high
    action = 2 * (theta - low) / (high - low) - 1  # (15,) within [-1, 1]
    assert np.all(np.abs(action) <= 1)
    mapped = normalised.unwrapped.parameters_of(action)
    obs, _ = normalised.reset(seed=4)
    assert plain.reset(seed=4)[0] == obs
    _, reward, terminated, _, info = normalised.step(action)
    _, plain_reward, _, _, plain_info = plain.step(mapped)
    assert reward > 0.0 and reward == plain_reward and terminated
    assert np.array_equal(info["parameters"], mapped) and np.array_equal(info["parameters"], plain_info["parameters"])
    assert info["success"] == plain_info["success"] and info["d2"] == plain_info["d2"]
    rescaled = gym.wrappers.RescaleAction(gym.make(ENV_ID), -1.0, 1.0)
    rescaled.reset(seed=4)
    _, rescaled_reward, _, _, rescaled_info = rescaled.step(action)
    assert np.allclose(rescaled_info["parameters"], mapped, rtol=0, atol=1e-12)
    assert rescaled_reward == pytest.approx(reward, abs=1e-6)


def test_normalised_actions_outside_minus_one_one_are_clipped_as_rescale_action_over_the_env_is(normalised):
    """RescaleAction maps an action beyond [-1, 1] past the bounds and the env clips it there: so does the option."""
    e = normalised.unwrapped
    beyond = np.where(np.arange(15) % 2, 1.5, -3.0)  # (15,)
    normalised.reset(seed=0)
    _, _, _, _, info = normalised.step(beyond)
    expected = np.where(beyond > 0, e.parameter_high, e.parameter_low)
    assert info["clipped"] is True and np.array_equal(info["parameters"], expected)
    rescaled = gym.wrappers.RescaleAction(gym.make(ENV_ID), -1.0, 1.0)
    rescaled.reset(seed=0)
    _, _, _, _, wrapped = rescaled.step(beyond)
    assert wrapped["clipped"] is True and np.array_equal(wrapped["parameters"], expected)


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_steps_two_envs(mode, drake_sim):
    """gymnasium.make_vec builds the env in both modes (async: in worker processes), keywords passed through."""
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, normalize_actions=True)
    try:
        assert envs.single_action_space == gym.spaces.Box(-1.0, 1.0, (15,), np.float64)
        assert envs.action_space.shape == (2, 15)
        obs, _ = envs.reset(seed=7)
        assert obs.shape == (2, 1) and obs[0, 0] != obs[1, 0]  # each env its own cup, seeds 7 and 8
        again = gym.make(ENV_ID)
        assert again.reset(seed=8)[0][0] == obs[1, 0]
        _, reward, terminated, truncated, info = envs.step(np.zeros((2, 15)))
        assert reward.shape == (2,) and terminated.all() and not truncated.any()
        midpoint = sum(np.asarray(b, dtype=float) for b in drake_sim.parameter_bounds()) / 2  # (15,)
        for thrown in info["parameters"]:  # (2,) of the envs' parameters
            assert np.array_equal(np.asarray(thrown, dtype=float), midpoint)
        _, reward2, terminated2, *_ = envs.step(np.zeros((2, 15)))  # the next step resets each finished env
        assert not terminated2.any() and np.all(reward2 == 0.0)
    finally:
        envs.close()


def test_cups_are_drawn_from_the_seed_within_the_range(env):
    first = [env.reset(seed=s)[0][0] for s in (1, 2, 1)]
    assert first[0] == first[2] and first[0] != first[1]
    env.reset(seed=5)
    cups = [env.reset()[0][0] for _ in range(6)]
    assert len(set(cups)) == 6 and all(2.0 <= c <= 3.7 for c in cups)
    assert env.observation_space.contains(np.array([cups[0]]))


def test_one_step_is_one_rollout_of_the_simulator(env, drake_sim):
    obs, info = env.reset(seed=3)
    theta = drake_sim.initial_parameters(np.random.default_rng(0))
    obs2, reward, terminated, truncated, info = env.step(theta)
    expected = drake_sim.simulate(theta, drake_sim.cup_position(float(obs[0])))
    assert reward == expected.reward and info["success"] == expected.success and info["d2"] == expected.d2
    assert terminated and not truncated and info["clipped"] is False
    assert info["cup"] == float(obs[0]) and "ball_trajectory" not in info
    image = env.render()
    assert image.shape[2] == 3 and image.dtype == np.uint8 and image.std() > 5
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(theta)


def test_before_a_throw_the_render_shows_the_cup_where_it_stands(env):
    """After reset the picture is the scene alone: the table and the cup of the episode, at its distance."""
    images = {}
    for seed in (1, 2):
        obs, _ = env.reset(seed=seed)
        images[float(obs[0])] = env.render()
    near, far = sorted(images)
    assert far - near > 0.05  # two cups far enough apart to tell
    a, b = images[near], images[far]
    assert a.shape == b.shape and a.dtype == np.uint8
    red = [np.flatnonzero(((im[..., 0] > 150) & (im[..., 1] < 80) & (im[..., 2] < 80)).any(axis=0)) for im in (a, b)]
    assert red[0].size and red[1].size and red[0].mean() < red[1].mean()  # the nearer cup is drawn further left


def test_actions_outside_the_bounds_are_clipped(env):
    env.reset(seed=0)
    high = env.action_space.high
    _, _, _, _, info = env.step(high + 1.0)
    assert info["clipped"] is True and np.allclose(info["parameters"], high)


def test_fixed_cup_and_rescaled_actions():
    e = gym.wrappers.RescaleAction(gym.make(ENV_ID, cup=3.1), -1.0, 1.0)
    obs, _ = e.reset(seed=0)
    assert obs[0] == 3.1 and e.reset()[0][0] == 3.1
    _, reward, *_ = e.step(np.zeros(15))
    assert 0.0 <= reward <= 1.0


def test_bad_settings_are_clear_errors():
    from beerpong_core.errors import ConfigError

    with pytest.raises(ConfigError, match="did you mean 'every'"):
        BeerpongEnv(scenario_settings={"evry": 2})
    with pytest.raises(ValueError, match="render_mode 'human'"):
        BeerpongEnv(render_mode="human")
    with pytest.raises(RuntimeError, match="call reset"):
        BeerpongEnv().step(np.zeros(15))
