"""The conformance kit (beerpong_core.testing) on every registered plugin, and on plugins that break it.

Every check of every registered simulator, learner and scenario is one test
here: the built-ins are plugins like any other, so they must pass what a
third-party plugin's CI runs.  The second half builds broken plugins (a
scenario whose cup is always 99 m, a learner without ``name``, an ``int``
hyperparameter defaulting to 2.5, a ``Lazy`` naming nothing, a learner that
breaks the bounds only once it plans) and checks that the right check fails,
naming what is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest

from beerpong_core.learner import BaseLearner
from beerpong_core.plugins import Lazy, get_registry
from beerpong_core.testing import (check_learner, check_scenario, learner_checks, parametrize_with_checks,
                                   registry_checks, scenario_checks)

CHECKS = registry_checks()


def test_every_registered_plugin_has_checks():
    reg = get_registry()
    covered = {(c.kind, c.plugin) for c in CHECKS}
    for kind in ("simulators", "learners", "scenarios"):
        for name in reg.of(kind):
            assert (kind[:-1], name) in covered


@pytest.mark.parametrize("check", CHECKS, ids=[c.id for c in CHECKS])
def test_registered_plugin_conforms(check):
    check()


# ------------------------------------------------------------------ the helper a plugin's own CI uses
@dataclass(eq=False, repr=False)
class HillClimber(BaseLearner):
    """A minimal conforming learner: keep the best of a batch of perturbations."""

    name: ClassVar[str] = "hill"
    n_samples: int = 4
    std: float = 0.05

    @property
    def batch_size(self) -> int:
        return self.n_samples

    def _propose(self, cup_position):
        return self.clip(self.theta_ + self.std * self.rng_.standard_normal((self.n_samples, self.n_params_)))

    def _update(self, rollouts):
        self.theta_ = max(rollouts, key=lambda r: r.reward).parameters


@parametrize_with_checks(learners=[HillClimber])
def test_parametrize_with_checks_runs_every_check_of_a_third_party_learner(check):
    check()


# ------------------------------------------------------------------ broken plugins are caught
def failing(checks, name: str) -> str:
    """The message of check ``name`` (which must fail)."""
    (check,) = [c for c in checks if c.name == name]
    with pytest.raises(AssertionError) as info:
        check()
    return str(info.value)


class FarCup:
    name = "far"

    def __init__(self, cup: float, cup_range=(2.0, 3.7), seed: int = 0) -> None:
        pass

    def cup_distance(self, k: int) -> float:
        return 99.0

    def config(self):
        return {}


def test_a_scenario_whose_cup_is_always_99_m_fails_in_range():
    msg = failing(scenario_checks(FarCup), "in_range")
    assert "scenario 'far' fails in_range" in msg and "99.0 m lies outside the simulator's cup range" in msg
    with pytest.raises(AssertionError, match="99.0"):
        check_scenario(FarCup)


class NoKeywords:
    name = "rigid"

    def __init__(self, distance: float) -> None:
        self.distance = distance

    def cup_distance(self, k):
        return self.distance

    def config(self):
        return {}


def test_a_scenario_factory_without_the_experiment_keywords_fails():
    assert "must accept cup=, cup_range= and seed=" in failing(scenario_checks(NoKeywords), "members")


@dataclass(eq=False, repr=False)
class Nameless(HillClimber):
    name: ClassVar[Any] = None


def test_a_learner_without_name_fails_has_name():
    assert "has no 'name'" in failing(learner_checks(Nameless), "has_name")


class BadDefault(HillClimber):
    def __init__(self, n_samples: int = 2.5, std: float = 0.05) -> None:  # type: ignore[assignment]
        self.n_samples, self.std = n_samples, std


def test_an_int_hyperparameter_defaulting_to_2_5_fails():
    msg = failing(learner_checks(BadDefault), "hyperparameters")
    assert "n_samples is declared int but defaults to 2.5" in msg


class Undeclared(HillClimber):
    hyperparameters: ClassVar = {"n_samples": int}


def test_hyperparameters_that_miss_an_init_keyword_fail():
    assert "must name exactly the __init__ keyword arguments" in failing(learner_checks(Undeclared), "hyperparameters")


def test_a_lazy_target_that_does_not_exist_fails_resolves(fresh_registry):
    reg = fresh_registry
    from beerpong_core.plugins import Entry

    reg.learners["ghost"] = Entry("learners", "ghost", Lazy("beerpong_learners.fd:NoSuchLearner"), "", "x", "x", "0")
    checks = [c for c in registry_checks(reg, kinds=("learners",)) if c.plugin == "ghost"]
    assert [c.name for c in checks] == ["resolves"]
    msg = failing(checks, "resolves")
    assert "NoSuchLearner" in msg and "does not import" in msg


@dataclass(eq=False, repr=False)
class BreaksWhenPlanning(HillClimber):
    """Fine for its first 8 rollouts (an initial design), out of bounds once it 'plans'."""

    name: ClassVar[str] = "late"
    n_samples: int = 1

    def _propose(self, cup_position):
        if len(self.history_) >= 8:
            return self.theta_[None, :] + 100.0
        return super()._propose(cup_position)


def test_a_learner_breaking_the_bounds_only_after_its_initial_design_is_caught():
    assert "ask left the parameter bounds after 8 rollouts" in failing(learner_checks(BreaksWhenPlanning), "ask_tell")


@dataclass(eq=False, repr=False)
class NeedsWholeBatches(HillClimber):
    name: ClassVar[str] = "whole"

    def _update(self, rollouts):
        assert len(rollouts) == self.n_samples, "partial batch"
        super()._update(rollouts)


def test_a_learner_refusing_a_prefix_of_its_batch_is_caught():
    with pytest.raises(AssertionError, match="partial batch"):
        check_learner(NeedsWholeBatches)


@dataclass(eq=False, repr=False)
class LeaksState(HillClimber):
    name: ClassVar[str] = "leaky"

    def _update(self, rollouts):
        self.last = rollouts
        super()._update(rollouts)


def test_learned_state_without_a_trailing_underscore_is_caught():
    assert "['last']" in failing(learner_checks(LeaksState), "learned_state")


@dataclass(eq=False, repr=False)
class IgnoresSeed(HillClimber):
    name: ClassVar[str] = "fixed"

    def _setup(self):
        self.rng_ = np.random.default_rng(0)
        self.theta_ = np.zeros(self.n_params_)


def test_a_learner_that_ignores_its_seed_is_caught():
    assert "different seed gave the same first proposals" in failing(learner_checks(IgnoresSeed), "reproducible")


@pytest.fixture
def fresh_registry():
    from beerpong_core.plugins import Registry

    reg = get_registry()
    copy = Registry(dict(reg.simulators), dict(reg.learners), dict(reg.scenarios), list(reg.broken))
    yield copy


def test_the_examples_of_docs_plugins_md_pass_the_kit():
    """docs/plugins.md's learner and scenario, executed as written, pass every check."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "plugins.md").read_text()
    blocks = re.findall(r"```python\n(.+?)\n```", text, flags=re.S)
    scope: dict = {}
    for marker in ("class MyLearner", "class EveryOther"):
        (block,) = [b for b in blocks if marker in b]
        exec(compile(block, "docs/plugins.md", "exec"), scope)
    check_learner(scope["MyLearner"])
    check_scenario(scope["EveryOther"])
