"""PoWER's optional variants (``reward_power``, ``reuse_rule``): their update formulas on numbers worked out by
hand, and a short run on the real Drake simulator showing that each changes the run as documented (the defaults
keep today's behaviour: ``test_learners.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from beerpong_core.errors import ConfigError
from beerpong_core.experiment import Experiment
from beerpong_core.rollout import Rollout
from beerpong_learners.power import PowerLearner, power_update

P = 15
CUP = np.array([0.0, 2.8, 0.804])
WIDE = (np.full(P, -10.0), np.full(P, 10.0))


def told(learner, *rewards, cup=CUP):
    """One ask/tell round whose rollouts get ``rewards`` in turn; returns the rollouts told."""
    batch = learner.ask(cup)
    rollouts = [Rollout(parameters=p, cup_position=cup, reward=r) for p, r in zip(batch, rewards, strict=True)]
    learner.tell(rollouts)
    return rollouts


def test_defaults_are_todays_rule_and_bad_values_are_refused():
    power = PowerLearner()
    assert (power.reuse_rule, power.reward_power) == ("excess", 1.0)
    assert {"reuse_rule", "reward_power"} <= set(PowerLearner.hyperparameters)
    with pytest.raises(ConfigError):
        PowerLearner(reuse_rule="nearest")
    with pytest.raises(ConfigError):
        PowerLearner(reward_power=0.0)


def test_reward_power_weights_with_reward_to_the_k_and_the_excess_over_R_to_the_k():
    power = PowerLearner(n_samples=2, reuse_fraction=1.0, reward_power=2.0)
    theta0 = np.zeros(P)
    power.setup(P, WIDE, theta0, seed=1)
    first = told(power, 0.8, 0.2)
    s1, s2 = (r.parameters for r in first)
    theta1 = (0.64 * s1 + 0.04 * s2) / 0.68  # weights r^2
    np.testing.assert_allclose(power.theta_, theta1, rtol=0, atol=1e-14)
    assert power.current_reward_ == pytest.approx(0.5)  # R stays the plain mean reward
    second = told(power, 0.1, 0.3)
    t1, t2 = (r.parameters for r in second)
    # the 0.8 rollout beats R = 0.5 and is reused with weight 0.8^2 - 0.5^2 = 0.39
    assert power.reused_ == [first[0]]
    w = np.array([0.01, 0.09, 0.39])
    expected = theta1 + (w[0] * (t1 - theta1) + w[1] * (t2 - theta1) + w[2] * (s1 - theta1)) / w.sum()
    np.testing.assert_allclose(power.theta_, expected, rtol=0, atol=1e-14)


def test_plain_reuse_reuses_a_rollout_below_the_current_reward_which_excess_drops():
    runs = {}
    for rule in ("plain", "excess"):
        power = PowerLearner(n_samples=2, reuse_fraction=1.0, reuse_rule=rule)
        power.setup(P, WIDE, np.zeros(P), seed=3)
        first = told(power, 0.4, 0.4)
        second = told(power, 0.9, 0.7)  # R = 0.8 now
        theta2 = power.theta_.copy()
        third = told(power, 0.1, 0.1)
        runs[rule] = (first, second, third, theta2, power)
    first, second, third, theta2, plain = runs["plain"]
    assert plain.reused_ == [second[0], second[1], first[0], first[1]]  # all four past, best first
    samples = np.array([r.parameters for r in third + [second[0], second[1], first[0], first[1]]])
    weights = np.array([0.1, 0.1, 0.9, 0.7, 0.4, 0.4])  # each by its reward
    np.testing.assert_allclose(plain.theta_, power_update(theta2, samples, weights), rtol=0, atol=1e-14)
    assert runs["excess"][4].reused_ == [runs["excess"][1][0]]  # excess: only 0.9 beats R = 0.8


def test_best_reuse_updates_over_the_best_of_all_rollouts_at_this_cup_this_batch_included():
    power = PowerLearner(n_samples=3, reuse_fraction=0.5, reuse_rule="best")
    power.setup(P, WIDE, np.zeros(P), seed=4)
    first = told(power, 0.2, 0.6, 0.4)  # ceil(0.5 * 3) = 2 best of 3: 0.6 and 0.4
    np.testing.assert_allclose(power.theta_, (0.6 * first[1].parameters + 0.4 * first[2].parameters) / 1.0,
                               rtol=0, atol=1e-14)
    assert power.reused_ == []  # both are this batch's
    theta1 = power.theta_.copy()
    second = told(power, 0.5, 0.1, 0.9)  # 3 best of 6: 0.9 (this batch), 0.6 (past), 0.5 (this batch)
    chosen = [second[2], first[1], second[0]]
    assert power.reused_ == [first[1]]
    expected = power_update(theta1, np.array([r.parameters for r in chosen]), np.array([0.9, 0.6, 0.5]))
    np.testing.assert_allclose(power.theta_, expected, rtol=0, atol=1e-14)


@pytest.mark.drake
@pytest.mark.parametrize("settings", [{"reward_power": 10.0}, {"reuse_rule": "best"}, {"reuse_rule": "plain"}])
def test_each_variant_changes_a_real_run_as_documented(settings):
    """On the Drake simulator: the same first batch (the same seed), then the variant's update of it; the default
    run's mean differs."""
    runs = {}
    for name, s in (("default", {}), ("variant", settings)):
        exp = Experiment(learner="power", scenario="static", cup=2.8, seed=5, rollouts=20, learner_settings=s).build()
        theta0 = exp.learner_.theta_.copy()
        means: list[np.ndarray] = []
        result = exp.run(until=lambda res, exp=exp, means=means: means.append(exp.learner_.theta_.copy()) or False)
        runs[name] = (theta0, result.rollouts, means, exp.learner_)
    (t0, rollouts, means, _), (v0, vrollouts, vmeans, learner) = runs["default"], runs["variant"]
    np.testing.assert_array_equal(t0, v0)
    first, vfirst = rollouts[:10], vrollouts[:10]
    assert [r.parameters.tobytes() for r in first] == [r.parameters.tobytes() for r in vfirst]  # same batch
    samples = np.array([r.parameters for r in vfirst])
    rewards = np.array([r.reward for r in vfirst])
    assert rewards.max() > 0  # some throw bounced twice: the update has weights to use
    if "reward_power" in settings:
        expected = power_update(v0, samples, rewards ** settings["reward_power"])
    elif settings["reuse_rule"] == "best":  # ceil(5 % of 10) = 1: the mean jumps to the best throw
        expected = samples[int(np.argmax(rewards))]
    else:  # plain: nothing past to reuse in the first update: the default's update
        expected = power_update(v0, samples, rewards)
    np.testing.assert_allclose(vmeans[0], learner.clip(expected), rtol=0, atol=1e-12)
    if settings.get("reuse_rule") == "plain":
        np.testing.assert_array_equal(vmeans[0], means[0])
        # the second update reuses the best past throw whatever the current reward
        assert learner.reused_ == [max(vfirst, key=lambda r: r.reward)]
    else:
        assert not np.allclose(vmeans[0], means[0])
