"""Tests of the rollout record (beerpong_core.rollout) and the paper's reward (beerpong_core.reward).

The reward tests use hand-made ball trajectories whose reward can be worked
out on paper, including the window rule: only samples from 20 ms before to
4 ms after the second bounce count.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from beerpong_core.reward import CupGeometry, is_success, paper_reward
from beerpong_core.rollout import BODIES, N_PARAMS, STATUSES, Bounce, Rollout

CUP = np.array([0.0, 2.8, 0.804])
GEOM = CupGeometry()
R_BALL = 0.02


def full_rollout(**changes) -> Rollout:
    bounces = (Bounce(0.41, [0.0, 2.3, 0.82], "table"), Bounce(0.62, [0.01, 2.79, 0.824], "cup_bottom"))
    traj = np.column_stack([np.arange(5) * 0.001 + 0.05, np.random.default_rng(0).normal(size=(5, 3))])
    kwargs = dict(
        parameters=np.linspace(-1, 1, N_PARAMS), cup_position=CUP, reward=0.93, status="ok", success=True,
        delta=0.007, dist2_bottom=0.0004, dist2_mid=0.01, dist2_top=0.05, bounces=bounces, release_time=0.051,
        release_position=[0.0, -0.05, 0.98], release_velocity=[0.0, 5.4, 0.1], final_position=[0.0, 2.8, 0.824],
        end_time=0.7, flags=("torque_saturated",), ball_trajectory=traj,
    )
    kwargs.update(changes)
    return Rollout(**kwargs)


# ------------------------------------------------------------------ Rollout
def test_rollout_arrays_are_read_only_copies_and_record_is_frozen():
    params = np.zeros(N_PARAMS)
    r = full_rollout(parameters=params)
    params[0] = 99.0  # the caller's array is copied
    assert r.parameters[0] == 0.0
    for name in ("parameters", "cup_position", "release_position", "release_velocity", "final_position",
                 "ball_trajectory"):
        arr = getattr(r, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError):
            arr[0] = 1.0
    assert not r.bounces[0].position.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.reward = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.bounces[0].body = "floor"  # type: ignore[misc]
    assert isinstance(r.bounces, tuple) and isinstance(r.flags, tuple)
    assert r.ball_trajectory.dtype == np.float32
    with pytest.raises(TypeError):
        hash(r)


def test_rollout_defaults_are_nan_and_derived_fields():
    r = Rollout(parameters=np.zeros(N_PARAMS), cup_position=CUP, reward=0.0)
    assert r.status == "ok" and r.success is False and r.bounces == () and r.flags == ()
    assert math.isnan(r.delta) and math.isnan(r.release_time) and math.isnan(r.d2)
    assert np.isnan(r.release_position).all() and r.ball_trajectory is None
    assert not r.released and r.n_bounces == 0 and r.second_bounce is None
    full = full_rollout()
    assert full.released and full.n_bounces == 2 and full.d2 == pytest.approx(2.79)
    assert full.second_bounce == full.bounces[1]


def test_rollout_equality_treats_nan_as_equal():
    a = Rollout(parameters=np.full(N_PARAMS, np.nan), cup_position=CUP, reward=0.0, status="invalid_parameters")
    b = Rollout(parameters=np.full(N_PARAMS, np.nan), cup_position=CUP.copy(), reward=0.0, status="invalid_parameters")
    assert a == b and not (a != b)
    assert full_rollout() == full_rollout()
    assert full_rollout() != full_rollout(reward=0.92)
    assert full_rollout() != full_rollout(delta=math.nan)
    assert full_rollout() != full_rollout(ball_trajectory=None)
    assert full_rollout() != full_rollout(flags=())
    assert full_rollout() != full_rollout(bounces=full_rollout().bounces[:1])
    p = np.linspace(-1, 1, N_PARAMS)
    p[3] += 1e-15
    assert full_rollout() != full_rollout(parameters=p)
    assert full_rollout().replace(reward=0.5) == full_rollout(reward=0.5)
    assert (full_rollout() == "not a rollout") is False


@pytest.mark.parametrize("rollout", [
    pytest.param(full_rollout(), id="full"),
    pytest.param(Rollout(parameters=np.full(N_PARAMS, np.nan), cup_position=CUP, reward=0.0,
                         status="invalid_parameters"), id="invalid"),
    pytest.param(full_rollout(bounces=(), delta=math.nan, ball_trajectory=None, success=False, flags=()),
                 id="nobounce"),
])
def test_rollout_json_round_trip(rollout):
    d = rollout.to_dict()
    text = json.dumps(d, allow_nan=False)  # NaN is written as null: strict JSON
    back = Rollout.from_dict(json.loads(text))
    assert back == rollout
    assert back.to_dict() == d
    assert d["n_bounces"] == rollout.n_bounces
    assert (d["d2"] is None) == math.isnan(rollout.d2)


def test_rollout_with_infinite_parameters_is_strict_json():
    r = Rollout(parameters=np.r_[np.zeros(14), np.inf], cup_position=CUP, reward=0.0, status="invalid_parameters")
    json.dumps(r.to_dict(), allow_nan=False)


def test_rollout_to_dict_values():
    d = full_rollout().to_dict()
    assert d["status"] == "ok" and d["success"] is True and d["flags"] == ["torque_saturated"]
    assert d["bounces"][1] == {"time": 0.62, "position": [0.01, 2.79, 0.824], "body": "cup_bottom"}
    assert d["d2"] == pytest.approx(2.79) and len(d["parameters"]) == N_PARAMS
    assert len(d["ball_trajectory"]) == 5 and len(d["ball_trajectory"][0]) == 4


@pytest.mark.parametrize("changes", [
    {"status": "exploded"},
    {"cup_position": [0.0, 2.8]},
    {"parameters": np.zeros((3, 5))},
    {"release_position": [1.0, 2.0]},
    {"ball_trajectory": np.zeros((4, 3))},
    {"ball_trajectory": np.zeros(4)},
], ids=["status", "cup", "params2d", "release", "traj3", "traj1d"])
def test_rollout_rejects_bad_fields(changes):
    with pytest.raises(ValueError):
        full_rollout(**changes)


def test_bounce_rejects_bad_body_and_shape():
    with pytest.raises(ValueError, match="unknown bounce body"):
        Bounce(0.1, [0, 0, 0], "ceiling")
    with pytest.raises(ValueError):
        Bounce(0.1, [0, 0], "table")
    with pytest.raises(ValueError):
        Rollout.from_dict({**full_rollout().to_dict(), "bounces": [{"time": 0.1, "position": [0, 0, 0], "body": "x"}]})
    for body in BODIES:
        assert Bounce(0.1, [0, 0, 0], body).body == body


def test_statuses_are_documented():
    assert set(STATUSES) == {"ok", "no_release", "joint_limit", "solver_failed", "invalid_parameters"}
    assert all(len(v) > 20 for v in STATUSES.values())


def test_summary_mentions_everything():
    text = full_rollout().summary()
    for word in ("status", "release", "bounces", "cup_bottom", "d2", "reward", "success", "torque_saturated"):
        assert word in text
    assert "release       none" in Rollout(parameters=np.zeros(N_PARAMS), cup_position=CUP, reward=0.0).summary()


# ------------------------------------------------------------------- reward
def falling_into_cup(speed: float = 3.0, t2: float = 0.5, step: float = 0.001):
    """A ball falling straight down the cup's axis at ``speed`` whose 2nd bounce is on the cup bottom at ``t2``."""
    times = np.arange(int(round((t2 - 0.1) / step)), int(round((t2 + 0.02) / step)) + 1) * step
    z = CUP[2] + R_BALL + speed * np.abs(t2 - times)  # down, then back up (symmetric rebound)
    pos = np.column_stack([np.full_like(times, CUP[0]), np.full_like(times, CUP[1]), z])
    bounces = [Bounce(t2 - 0.25, [0.0, 2.0, 0.82], "table"), Bounce(t2, CUP + [0, 0, R_BALL], "cup_bottom")]
    return times, pos, bounces


def test_reward_zero_with_fewer_than_two_bounces():
    times, pos, bounces = falling_into_cup()
    for bs in ([], bounces[:1]):
        terms = paper_reward(times, pos, bs, CUP, GEOM)
        assert terms.reward == 0.0
        assert all(math.isnan(x) for x in (terms.delta, terms.dist2_bottom, terms.dist2_mid, terms.dist2_top))


def test_reward_of_second_bounce_on_cup_bottom_is_about_one():
    times, pos, bounces = falling_into_cup(speed=3.0)
    terms = paper_reward(times, pos, bounces, CUP, GEOM)
    # nearest approach: bottom centre -> the ball at rest on the bottom, r above it; the middle point
    # (6 cm up) is passed inside the window (3 m/s * 20 ms = 6 cm above the bounce, z in [0.02, 0.08],
    # samples every 3 mm: the nearest is 1 mm off); the top point (12 cm up) is 4 cm above the highest
    # windowed sample.
    assert terms.dist2_bottom == pytest.approx(R_BALL**2)
    assert terms.dist2_mid == pytest.approx(0.001**2)
    assert terms.dist2_top == pytest.approx((GEOM.height - R_BALL - 0.06) ** 2)
    expected_delta = R_BALL**2 + 0.1 * 0.001**2 + 0.1 * (GEOM.height - R_BALL - 0.06) ** 2
    assert terms.delta == pytest.approx(expected_delta, abs=1e-6)
    assert terms.reward == pytest.approx(math.exp(-10 * expected_delta), abs=1e-5)
    assert terms.reward > 0.99


def test_reward_formula_on_a_far_miss():
    # second bounce on the table 1 m short of the cup, ball far from the cup in the whole window
    times = np.arange(300, 330) * 0.001
    pos = np.column_stack([np.zeros(30), np.linspace(1.7, 1.8, 30), np.full(30, 0.82)])
    bounces = [Bounce(0.1, [0, 1.0, 0.82], "table"), Bounce(0.31, [0, 1.8 - 0.1 * 10 / 29, 0.82], "table")]
    terms = paper_reward(times, pos, bounces, CUP, GEOM)
    c_b, c_m, c_t = GEOM.points(CUP)
    d2 = [np.min(np.sum((np.vstack([pos[(times >= 0.29 - 1e-9) & (times <= 0.314 + 1e-9)], bounces[1].position])
                         - c) ** 2, axis=1)) for c in (c_b, c_m, c_t)]
    assert (terms.dist2_bottom, terms.dist2_mid, terms.dist2_top) == pytest.approx(tuple(d2))
    assert terms.delta == pytest.approx(d2[0] + 0.1 * d2[1] + 0.1 * d2[2])
    assert terms.reward == pytest.approx(math.exp(-10 * terms.delta))
    assert terms.reward < 1e-4


def _window_case(offset: float):
    """A ball far from the cup except for one sample at ``t2 + offset`` exactly at the cup's bottom centre."""
    t2 = 0.5
    times = np.arange(400, 601) * 0.001
    pos = np.tile([1.0, 1.0, 2.0], (times.size, 1))  # 1 m off in x and y, high above
    k = int(np.argmin(np.abs(times - (t2 + offset))))
    pos[k] = CUP
    bounces = [Bounce(0.2, [1.0, 1.0, 0.82], "table"), Bounce(t2, [1.0, 1.0, 2.0], "table")]
    return paper_reward(times, pos, bounces, CUP, GEOM)


@pytest.mark.parametrize("offset", [-0.025, -0.021, 0.005, 0.010, 0.050])
def test_samples_outside_the_window_do_not_count(offset):
    far = _window_case(offset)
    baseline = _window_case(0.090)  # the special sample 90 ms after the bounce: certainly excluded
    assert far.reward == baseline.reward
    assert far.dist2_bottom == pytest.approx(float(np.sum((np.array([1.0, 1.0, 2.0]) - CUP) ** 2)))
    assert far.reward < 1e-10


@pytest.mark.parametrize("offset", [-0.020, -0.019, -0.010, 0.0, 0.003, 0.004])
def test_samples_inside_the_window_count(offset):
    terms = _window_case(offset)
    # the sample at the bottom centre is the nearest approach to all three points
    assert terms.dist2_bottom == 0.0
    assert terms.dist2_mid == pytest.approx((GEOM.height / 2) ** 2)
    assert terms.dist2_top == pytest.approx(GEOM.height**2)
    assert terms.reward == pytest.approx(math.exp(-10 * 0.1 * ((GEOM.height / 2) ** 2 + GEOM.height**2)))
    assert terms.reward > 0.98


def test_window_follows_the_second_bounce_not_the_first_or_third():
    times, pos, bounces = falling_into_cup(speed=3.0, t2=0.5)
    good = paper_reward(times, pos, bounces, CUP, GEOM)
    # the same trajectory, but a second bounce 60 ms earlier (while the ball is 18 cm above the bottom)
    early = [bounces[0], Bounce(0.44, pos[np.argmin(np.abs(times - 0.44))], "table"), bounces[1]]
    moved = paper_reward(times, pos, early, CUP, GEOM)
    assert moved.reward < good.reward - 0.05
    # a third bounce right at the cup does not help a second bounce far away
    far_second = [bounces[0], Bounce(0.2, [1.0, 1.0, 0.82], "table"), bounces[1]]
    times2 = np.r_[np.arange(150, 260) * 0.001, times]
    pos2 = np.vstack([np.tile([1.0, 1.0, 0.82], (110, 1)), pos])
    assert paper_reward(times2, pos2, far_second, CUP, GEOM).reward < 1e-10


def test_bounce_position_counts_even_without_samples_in_window():
    bounces = [Bounce(0.2, [0, 2.0, 0.82], "table"), Bounce(0.5, CUP + [0, 0, R_BALL], "cup_bottom")]
    terms = paper_reward(np.array([0.1, 0.9]), np.array([[5.0, 5, 5], [5.0, 5, 5]]), bounces, CUP, GEOM)
    assert terms.dist2_bottom == pytest.approx(R_BALL**2)
    assert terms.dist2_mid == pytest.approx((GEOM.height / 2 - R_BALL) ** 2)


def test_cup_geometry_points_and_contains():
    b, m, t = GEOM.points(CUP)
    np.testing.assert_allclose(m - b, [0, 0, GEOM.height / 2])
    np.testing.assert_allclose(t - b, [0, 0, GEOM.height])
    assert GEOM.contains(CUP + [0, 0, R_BALL], CUP, R_BALL)
    assert GEOM.contains(CUP + [0.02, 0, 0.1], CUP, R_BALL)
    assert not GEOM.contains(CUP + [0, 0, GEOM.height + 0.01], CUP, R_BALL)  # above the rim
    assert not GEOM.contains(CUP + [0.05, 0, R_BALL], CUP, R_BALL)  # beside the cup
    assert not GEOM.contains(CUP + [0, 0, -0.01], CUP, R_BALL)  # below the bottom


# ------------------------------------------------------------------ success
def B(body: str, t: float = 0.0) -> Bounce:
    return Bounce(t, [0.0, 0.0, 0.0], body)


@pytest.mark.parametrize("bodies, in_cup, expected", [
    (["table", "cup_bottom"], True, True),
    (["table", "cup_wall", "cup_bottom", "cup_bottom"], True, True),
    (["table", "cup_rim", "cup_bottom"], True, True),
    (["cup_bottom", "cup_bottom"], True, False),  # straight into the cup
    (["cup_wall", "cup_bottom"], True, False),
    (["table", "table", "cup_bottom"], True, False),  # two table bounces first
    (["floor", "cup_bottom"], True, False),
    (["table", "cup_bottom"], False, False),  # bounced out again
    (["table", "cup_rim", "table"], False, False),
    (["table"], False, False),
    ([], False, False),
    (["table"], True, False),  # inside at the end without a cup contact is impossible: not a success
])
def test_is_success_rules(bodies, in_cup, expected):
    bounces = [B(body, 0.1 * i) for i, body in enumerate(bodies)]
    assert is_success(bounces, in_cup) is expected


# A ball that touches the cup, comes back to the table and only then drops in bounced on the table twice
# before entering: no success.  (tools/find_throws.py used to find such throws: table, cup_rim, table,
# cup_rim, cup_wall, cup_bottom at 2.8 m.)
@pytest.mark.parametrize("bodies", [
    ["table", "cup_rim", "table", "cup_bottom"],
    ["table", "cup_rim", "table", "table", "cup_rim", "cup_wall"],
])
def test_is_success_rejects_table_bounces_after_touching_the_rim(bodies):
    bounces = [B(body, 0.1 * i) for i, body in enumerate(bodies)]
    assert is_success(bounces, True) is False


@pytest.mark.parametrize("first", ["cup_bottom", "cup_wall", "cup_rim", "cup_liquid", "floor"])
def test_a_throw_whose_first_contact_is_not_the_table_scores_zero(first):
    """The game's rule, by default: a throw straight into the cup (or hitting the cup or floor first) is no throw
    that bounced once on the table, and must not score like a success."""
    times, pos, bounces = falling_into_cup(speed=3.0)
    rule_breaker = [Bounce(bounces[0].time, bounces[0].position, first), bounces[1]]
    terms = paper_reward(times, pos, rule_breaker, CUP, GEOM)
    assert terms.reward == 0.0 and math.isnan(terms.delta)
    # the reading before 0.2 is kept as an option: the second contact counts whatever the first was
    old = paper_reward(times, pos, rule_breaker, CUP, GEOM, bounce_reading="every_contact")
    assert old.reward == pytest.approx(paper_reward(times, pos, bounces, CUP, GEOM).reward) and old.reward > 0.99


def test_an_unknown_bounce_reading_is_refused():
    times, pos, bounces = falling_into_cup()
    with pytest.raises(ValueError, match="bounce_reading"):
        paper_reward(times, pos, bounces, CUP, GEOM, bounce_reading="table")
