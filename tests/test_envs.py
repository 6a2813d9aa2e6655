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


def test_passes_gymnasiums_env_checker(env):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its advice on normalised action spaces (RescaleAction does that)
        check_env(env.unwrapped)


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
