"""The comparison of a re-simulated rollout with a stored one: the outcome exactly, the numbers within a tolerance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beerpong_core.comparison import DEFAULT_TOLERANCE, assert_same, compare, compare_many
from beerpong_core.rollout import Bounce, Rollout


def _rollout(**changes) -> Rollout:
    r = Rollout(parameters=np.linspace(0, 1, 15), cup_position=[0.0, 2.8, 0.8], reward=0.9, success=True, delta=0.01,
                dist2_bottom=0.01, release_time=0.15, release_position=[0.0, 0.6, 1.2],
                release_velocity=[0.0, 2.2, 2.2], final_position=[0.0, 2.8, 0.85], end_time=1.5,
                peak_torque_ratio=0.5, saturated_time=0.0,
                bounces=(Bounce(0.7, [0.0, 1.9, 0.82], "table"), Bounce(1.36, [0.0, 2.8, 0.86], "cup_liquid")))
    return r.replace(**changes)


def test_the_same_record_is_identical():
    a = _rollout()
    c = compare(a, a.replace())
    assert c.identical and c.same and c.largest == {} and "bit for bit" in c.verdict()


def test_last_bits_are_the_same_within_the_tolerance_and_named():
    a = _rollout()
    b = a.replace(reward=a.reward + 3e-8, final_position=a.final_position + [0, 4e-5, 0])
    c = compare(a, b)
    assert c.same and not c.identical and set(c.largest) == {"reward", "final_position"}
    assert c.largest["final_position"].absolute == pytest.approx(4e-5)
    assert c.largest["reward"].relative == pytest.approx(3e-8 / 0.9, rel=1e-6)
    assert "within 0.0001" in c.verdict() and "final_position" in c.verdict()
    assert not compare(a, b, tolerance=1e-9).same and compare(a, b, tolerance=1e-9).outcome_same


def test_numbers_above_one_are_compared_relatively():
    a = _rollout(end_time=1000.0)
    assert compare(a, a.replace(end_time=1000.0 * (1 + 5e-5))).same
    assert not compare(a, a.replace(end_time=1000.0 * (1 + 5e-4))).same


@pytest.mark.parametrize("change, fragment", [
    ({"success": False}, "success: True -> False"),
    ({"status": "joint_limit"}, "status: 'ok' -> 'joint_limit'"),
    ({"flags": ("torque_saturated",)}, "flags: none -> torque_saturated"),
    ({"bounces": (Bounce(0.7, [0.0, 1.9, 0.82], "table"), Bounce(1.36, [0.0, 2.8, 0.86], "cup_rim"))},
     "bounces: table, cup_liquid -> table, cup_rim"),
    ({"bounces": (Bounce(0.7, [0.0, 1.9, 0.82], "table"),)}, "bounces: table, cup_liquid -> table"),
    ({"release_time": math.nan}, "released: True -> False"),
    ({"peak_torque_ratio": 1.5}, "safe: True -> False"),
])
def test_an_outcome_change_fails_whatever_the_tolerance(change, fragment):
    a = _rollout()
    c = compare(a, a.replace(**change), tolerance=1.0)
    assert not c.same and fragment in c.outcome_changes
    with pytest.raises(AssertionError, match="outcome"):
        assert_same(a, a.replace(**change), tolerance=1.0)


def test_nan_equals_nan_and_a_nan_against_a_number_is_infinitely_far():
    a = _rollout(dist2_mid=math.nan)
    assert compare(a, a.replace()).identical
    c = compare(a, a.replace(dist2_mid=0.0))
    assert c.largest["dist2_mid"].absolute == math.inf and not c.same


def test_compare_many_pools_the_largest_and_labels_the_changes():
    a, b = _rollout(), _rollout(reward=0.5)
    c = compare_many([a, b], [a.replace(reward=0.9 + 1e-9), b.replace(success=False)],
                     labels=["run-0000:0", "run-0000:1"])
    assert c.n_compared == 2 and c.n_identical == 0 and not c.same
    assert c.outcome_changes == ("run-0000:1: success: True -> False",)
    assert c.largest["reward"].absolute == pytest.approx(1e-9)
    with pytest.raises(ValueError, match="2 stored rollouts against 1"):
        compare_many([a, b], [a])


def test_a_bad_tolerance_is_refused():
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="tolerance"):
            compare(_rollout(), _rollout(), tolerance=bad)


@settings(max_examples=100, deadline=None)
@given(st.floats(-1e3, 1e3), st.floats(0, 1e-3))
def test_within_the_tolerance_is_exactly_the_rule(value, gap):
    a = _rollout(end_time=value)
    c = compare(a, a.replace(end_time=value + gap))
    assert c.within_tolerance == (abs((value + gap) - value)
                                  <= DEFAULT_TOLERANCE * max(1.0, abs(value), abs(value + gap)))
