"""OSP's warm start from stored rollouts as columns (``StoredRollouts``): the same choice and the same first throw
as from the rollouts built, while building only the rollouts it fits on (the shipped run42.h5, real Drake)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from beerpong_core.store import open_store
from beerpong_core.store.stored_rollouts import RunColumns, StoredRollouts
from beerpong_learners.osp_targets import Flights, ForwardTarget

pytestmark = pytest.mark.drake

RUN42 = Path(__file__).resolve().parents[3] / "datasets" / "run42.h5"


def test_every_rule_of_the_forward_model_is_the_same_on_columns_and_on_rollouts():
    with open_store(RUN42) as store:
        lazy, built = store.stored_rollouts(), store.rollouts()
    from_columns, from_rollouts = Flights.of(lazy), Flights.of(built)
    for target, late, data in itertools.product(["rim", "d2"], ["extrapolate", "zero"], ["table", "all"]):
        rule = ForwardTarget(target, 0.12, late, data)
        values, included = rule.values(from_columns), rule.included(from_columns)
        assert np.array_equal(values, rule.values(from_rollouts), equal_nan=True)
        assert np.array_equal(included, rule.included(from_rollouts))
        for k, r in enumerate(built):  # and each rollout's own rule
            assert rule.includes(r) == included[k] and (rule.value(r) == values[k] or np.isnan(values[k]))


@pytest.mark.parametrize("cup", [2.3, 3.1])
def test_a_warm_start_from_columns_chooses_and_throws_as_from_rollouts_building_only_what_it_fits(cup, monkeypatch):
    from beerpong_core.experiment import Experiment

    settings = {"warm_start_max": 60}
    built: list[int] = []
    original = RunColumns.rollout
    monkeypatch.setattr(RunColumns, "rollout", lambda self, j: built.append(j) or original(self, j))
    lazy_exp = Experiment(learner="osp", cup=cup, seed=5, warm_start=[str(RUN42)], learner_settings=settings).build()
    assert isinstance(lazy_exp.prior_, StoredRollouts) and len(lazy_exp.prior_) == 300 and not built
    first = lazy_exp.learner_.ask(lazy_exp.simulator_.cup_position(cup))
    assert 0 < len(built) <= 60  # only the rollouts it fits on were built
    monkeypatch.setattr(RunColumns, "rollout", original)

    list_exp = Experiment(learner="osp", cup=cup, seed=5, learner_settings=settings).build()
    list_exp.learner_.warm_start(list(lazy_exp.prior_), sources=[str(RUN42)])
    again = list_exp.learner_.ask(list_exp.simulator_.cup_position(cup))
    assert np.array_equal(lazy_exp.learner_.X_, list_exp.learner_.X_)
    assert np.array_equal(lazy_exp.learner_.y_, list_exp.learner_.y_)
    assert np.array_equal(first, again)
    assert lazy_exp.learner_.summary() == list_exp.learner_.summary()
    assert "kept 60 of 300 stored rollouts" in lazy_exp.learner_.summary()


def test_exploit_after_a_warm_start_throws_the_stored_success_from_columns_as_from_rollouts():
    """At a cup the store has successes at, exploit=True throws the one whose target came nearest the cup."""
    from beerpong_core.experiment import Experiment

    cup = 2.7
    lazy_exp = Experiment(learner="osp", cup=cup, seed=2, warm_start=[str(RUN42)],
                          learner_settings={"exploit": True}).build()
    first = lazy_exp.learner_.ask(lazy_exp.simulator_.cup_position(cup))
    list_exp = Experiment(learner="osp", cup=cup, seed=2, learner_settings={"exploit": True}).build()
    list_exp.learner_.warm_start(list(lazy_exp.prior_))
    assert np.array_equal(first, list_exp.learner_.ask(list_exp.simulator_.cup_position(cup)))
    wins = [r for r in lazy_exp.prior_ if r.success and r.safe and abs(r.cup_position[1] - cup) < 1e-9]
    assert wins and any(np.array_equal(first[0], r.parameters) for r in wins)
