"""FD's optional ``step_rule``: ``"sigma"`` takes a normalised step whose length is the paper's sigma rule at the
current reward estimate (the default ``"fixed"``, ``step_size``, is checked in ``test_learners.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from beerpong_core.errors import ConfigError
from beerpong_core.experiment import Experiment
from beerpong_core.rollout import Rollout
from beerpong_learners.fd import FiniteDifferenceLearner, least_squares_gradient

P = 15
CUP = np.array([0.0, 2.8, 0.804])
WIDE = (np.full(P, -10.0), np.full(P, 10.0))


def test_default_is_the_fixed_step_and_bad_values_are_refused():
    assert FiniteDifferenceLearner().step_rule == "fixed"
    assert "step_rule" in FiniteDifferenceLearner.hyperparameters
    with pytest.raises(ConfigError):
        FiniteDifferenceLearner(step_rule="adaptive")


@pytest.mark.parametrize("r0, expected", [(0.0, 0.1), (0.8, 0.06), (0.95, 0.015)])
def test_sigma_step_is_the_sigma_rule_at_the_new_reward_estimate(r0, expected):
    """A linear reward r0 + g . (theta - theta0): the fit is exact, so the step is sigma(r0) along g."""
    g = np.linspace(-0.2, 0.3, P) / 10.0
    fd = FiniteDifferenceLearner(step_rule="sigma")
    theta0 = np.zeros(P)
    fd.setup(P, WIDE, theta0, seed=0)
    batch = fd.ask(CUP)
    fd.tell([Rollout(parameters=p, cup_position=CUP, reward=r0 + float(g @ (p - theta0))) for p in batch])
    assert fd.reward_estimate_ == pytest.approx(r0, abs=1e-9)
    step = fd.theta_ - theta0
    assert np.linalg.norm(step) == pytest.approx(expected, rel=1e-6)
    np.testing.assert_allclose(step / np.linalg.norm(step), g / np.linalg.norm(g), atol=1e-9)


@pytest.mark.drake
def test_sigma_step_on_a_real_run():
    """On the Drake simulator: the same first batch as the default run (the same seed); its step has the
    length sigma(r0) of the batch's own fit, the default's 0.05 rad, both along the same gradient."""
    steps = {}
    for rule in ("fixed", "sigma"):
        exp = Experiment(learner="fd", scenario="static", cup=2.8, seed=3, rollouts=20,
                         learner_settings={"step_rule": rule}).build()
        theta0 = exp.learner_.theta_.copy()
        result = exp.run()
        steps[rule] = (theta0, result.rollouts, exp.learner_)
    (t0, rollouts, fixed), (s0, srollouts, sigma) = steps["fixed"], steps["sigma"]
    assert [r.parameters.tobytes() for r in rollouts] == [r.parameters.tobytes() for r in srollouts]
    thetas = np.array([r.parameters for r in srollouts])
    rewards = np.array([r.reward for r in srollouts])
    assert np.ptp(rewards) > 0  # a batch with a gradient
    grad, r0 = least_squares_gradient(thetas - s0, rewards)
    expected = min(30 * (1 - min(max(r0, 0.0), 1.0)) * 0.01, 0.1)
    assert sigma.exploration_std() == pytest.approx(expected)
    np.testing.assert_allclose(sigma.theta_, sigma.clip(s0 + expected * grad / np.linalg.norm(grad)), atol=1e-12)
    np.testing.assert_allclose(fixed.theta_, fixed.clip(t0 + 0.05 * grad / np.linalg.norm(grad)), atol=1e-12)
