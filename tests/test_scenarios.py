"""Tests of the built-in scenarios (beerpong_core.scenarios): where the cup stands for rollout k.

``static`` keeps one cup; ``shifting`` (the paper's 1.3 / 3.2) draws a new
U[low, high] distance every ``every`` rollouts, seeded, and must be a pure
function of ``k`` (any instance, any query order) so runs can be replayed.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beerpong_core.errors import ConfigError
from beerpong_core.plugins import get_registry
from beerpong_core.protocols import Scenario
from beerpong_core.scenarios import ShiftingScenario, StaticScenario


# ------------------------------------------------------------------ static
@pytest.mark.parametrize("cup", [2.0, 2.8, 3.7, 3.14159])
def test_static_returns_its_cup_for_every_k(cup):
    s = StaticScenario(cup=cup)
    assert isinstance(s, Scenario)
    assert all(s.cup_distance(k) == cup for k in [0, 1, 9, 10, 11, 99, 10_000, 2**40])
    assert isinstance(s.cup_distance(5), float)
    assert s.config() == {"cup": cup}


@pytest.mark.parametrize("cup", [None, math.nan, math.inf, -math.inf])
def test_static_needs_a_finite_cup(cup):
    with pytest.raises(ConfigError, match="finite cup distance"):
        StaticScenario(cup=cup)


def test_registered_as_plugins():
    reg = get_registry()
    assert reg.scenarios["static"].factory is StaticScenario
    assert reg.scenarios["shifting"].factory is ShiftingScenario
    # every scenario gets cup, cup_range and seed; options only as it declares them
    s = reg.scenarios["static"].factory(cup=2.5, cup_range=(2.0, 3.7), seed=3)
    assert s.cup_distance(123) == 2.5
    assert StaticScenario.options == {} and set(ShiftingScenario.options) == {"every", "low", "high", "draw_first"}


def test_scenario_options_come_from_scenario_set_and_are_checked(tmp_path):
    from beerpong_core.errors import ConfigError
    from beerpong_core.experiment import Experiment
    from beerpong_core.testing import LineSimulator, registered

    with registered(simulators={"line": LineSimulator}):
        exp = Experiment(learner="power", simulator="line", scenario="shifting", cup=2.5,
                         scenario_settings=["every=3", "low=2.2", "high=2.6"]).build()
        assert (exp.scenario_.every, exp.scenario_.low, exp.scenario_.high) == (3, 2.2, 2.6)
        assert exp.spec_.scenario_settings == {"every": 3, "low": 2.2, "high": 2.6}  # typed, as stored
        with pytest.raises(ConfigError, match="scenario 'static' has no option 'every'"):
            Experiment(learner="power", simulator="line", scenario_settings=["every=3"]).build()
        with pytest.raises(ConfigError, match="did you mean 'every'"):
            Experiment(learner="power", simulator="line", scenario="shifting", scenario_settings=["evry=3"]).build()
        with pytest.raises(ConfigError, match="leaves the simulator's cup range"):
            Experiment(learner="power", simulator="line", scenario="shifting", scenario_settings={"high": 9.0}).build()


# ---------------------------------------------------------------- shifting
def blocks(s: ShiftingScenario, n_blocks: int) -> list[float]:
    return [s.cup_distance(b * s.every) for b in range(n_blocks)]


@pytest.mark.parametrize("every", [1, 3, 10])
@pytest.mark.parametrize("seed", [0, 1, 7])
def test_shifting_is_constant_within_a_block_and_changes_between_blocks(every, seed):
    s = ShiftingScenario(cup_range=(2.0, 3.7), every=every, seed=seed)
    assert isinstance(s, Scenario)
    n_blocks = 12
    values = [s.cup_distance(k) for k in range(n_blocks * every)]
    for b in range(n_blocks):
        block = values[b * every:(b + 1) * every]
        assert len(set(block)) == 1, (b, block)
    firsts = blocks(s, n_blocks)
    # continuous draws: neighbouring blocks differ (for these seeds they all do)
    assert all(a != b for a, b in itertools.pairwise(firsts)), firsts
    assert len(set(firsts)) == n_blocks


def test_shifting_default_moves_every_ten_rollouts():
    s = ShiftingScenario(seed=4)
    assert s.every == 10
    assert s.cup_distance(0) == s.cup_distance(9) != s.cup_distance(10) == s.cup_distance(19)


def test_shifting_first_block_uses_first_cup_or_cup():
    with_cup = ShiftingScenario(cup=2.8, every=10, seed=5)
    assert [with_cup.cup_distance(k) for k in range(10)] == [2.8] * 10
    assert with_cup.cup_distance(10) != 2.8
    first = ShiftingScenario(cup=2.8, first_cup=3.1, every=10, seed=5)  # first_cup wins over cup
    assert [first.cup_distance(k) for k in range(10)] == [3.1] * 10
    # only the first block: the later ones are the seeded draws, the same with or without a first cup
    plain = ShiftingScenario(every=10, seed=5)
    for k in range(10, 60):
        assert with_cup.cup_distance(k) == first.cup_distance(k) == plain.cup_distance(k)
    assert plain.cup_distance(0) not in (2.8, 3.1)
    assert first.config()["first_cup"] == 3.1 and plain.config()["first_cup"] is None


@given(low=st.floats(0.5, 4.0), width=st.floats(0.0, 2.0), every=st.integers(1, 20), seed=st.integers(0, 2**31),
       ks=st.lists(st.integers(0, 10_000), min_size=1, max_size=40))
@settings(max_examples=80, deadline=None)
def test_shifting_values_stay_within_the_range(low, width, every, seed, ks):
    high = low + width
    s = ShiftingScenario(cup_range=(low, high), every=every, seed=seed)
    for k in ks:
        v = s.cup_distance(k)
        assert isinstance(v, float)
        assert low <= v <= high


@given(seed=st.integers(0, 2**31), every=st.integers(1, 15), first_cup=st.none() | st.floats(2.0, 3.7),
       ks=st.lists(st.integers(0, 5_000), min_size=1, max_size=60), order_seed=st.integers(0, 1000))
@settings(max_examples=80, deadline=None)
def test_shifting_is_a_pure_function_of_k(seed, every, first_cup, ks, order_seed):
    """Two instances with one config agree on every k, whatever order (and how often) each is asked."""
    a = ShiftingScenario(cup_range=(2.0, 3.7), every=every, seed=seed, first_cup=first_cup)
    b = ShiftingScenario(cup_range=(2.0, 3.7), every=every, seed=seed, first_cup=first_cup)
    forward = {k: a.cup_distance(k) for k in ks}
    shuffled = list(ks)
    np.random.default_rng(order_seed).shuffle(shuffled)
    for k in shuffled[::-1] + shuffled:
        assert b.cup_distance(k) == forward[k]
        assert a.cup_distance(k) == forward[k]  # asking again changes nothing
    # the same block gives the same value through any of its k
    for k in ks:
        first = (k // every) * every
        assert a.cup_distance(k) == a.cup_distance(first) == a.cup_distance(first + every - 1)


def test_shifting_seeds_give_different_schedules_and_config_round_trips():
    a = blocks(ShiftingScenario(seed=1), 8)
    b = blocks(ShiftingScenario(seed=2), 8)
    assert a != b
    s = ShiftingScenario(cup_range=(2.1, 3.3), every=7, seed=9, first_cup=2.5)
    cfg = dict(s.config())
    assert cfg == {"low": 2.1, "high": 3.3, "every": 7, "seed": 9, "first_cup": 2.5}
    # the stored config rebuilds the same schedule
    again = ShiftingScenario(cup_range=(cfg["low"], cfg["high"]), every=cfg["every"], seed=cfg["seed"],
                             first_cup=cfg["first_cup"])
    assert [again.cup_distance(k) for k in range(100)] == [s.cup_distance(k) for k in range(100)]


def test_shifting_with_an_empty_range_is_that_one_cup():
    s = ShiftingScenario(cup_range=(2.6, 2.6), every=3, seed=0)
    assert {s.cup_distance(k) for k in range(30)} == {2.6}


@pytest.mark.parametrize("kwargs, match", [
    ({"cup_range": (3.0, 2.0)}, "bad cup range"),
    ({"cup_range": (math.nan, 3.0)}, "bad cup range"),
    ({"cup_range": (2.0, math.inf)}, "bad cup range"),
    ({"cup_range": (-math.inf, 3.0)}, "bad cup range"),
    ({"every": 0}, "every >= 1"),
    ({"every": -10}, "every >= 1"),
])
def test_shifting_bad_configs(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ShiftingScenario(**kwargs)


@pytest.mark.parametrize("cup_range", [(2.0,), (2.0, 2.5, 3.0)])
def test_shifting_cup_range_of_wrong_length_is_a_config_error(cup_range):
    with pytest.raises(ConfigError):
        ShiftingScenario(cup_range=cup_range)
