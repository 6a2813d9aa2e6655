"""Tests of ``osp-paper``: the paper's One Step PILCO, OSP with every addition off, on the real Drake simulator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from beerpong_core.errors import ConfigError
from beerpong_core.experiment import Experiment
from beerpong_learners.osp import OneStepPilco
from beerpong_learners.osp_paper import PaperPilco

#: The settings in which osp-paper differs from osp, with the paper's value (docs/learners.md's table).
PAPER = {"target": "d2", "d2_data": "all", "late_bounce": "zero", "length_scale_prior": 0.0, "n_initial": 1,
         "n_seeds": 1, "trust_region": 0.0, "max_sd": 0.0, "sqp_max_iter": 100, "first_bounce_margin": 0.0,
         "deadline": 0.0, "release_window": 0.0, "branch_models": False, "min_step": 0.0, "warm_start_max": 0}


def test_osp_paper_is_osp_with_the_paper_s_settings_and_nothing_else():
    paper, osp = PaperPilco(), OneStepPilco()
    differ = {f.name for f in dataclasses.fields(OneStepPilco) if getattr(paper, f.name) != getattr(osp, f.name)}
    assert differ == set(PAPER)
    assert {k: getattr(paper, k) for k in PAPER} == PAPER
    assert paper.start_var == 0.035 and paper.max_distance == osp.max_distance  # N(0, 0.035 I), the distance rule


@pytest.mark.parametrize("key", ["trust_region", "length_scale_prior", "min_step"])
def test_settings_that_zero_turns_off_refuse_negative_values(key):
    with pytest.raises(ConfigError, match=f"{key} must be a number >= 0"):
        OneStepPilco(**{key: -1.0})


def paper_run(seed: int, cup: float, rollouts: int, **settings):
    exp = Experiment(learner="osp-paper", scenario="static", cup=cup, seed=seed, rollouts=rollouts,
                     learner_settings=settings).build()
    return exp.run().rollouts


@pytest.mark.drake
def test_the_literal_method_repeats_its_throw_on_a_deterministic_simulator():
    """From one rollout the expected reward peaks at that rollout's parameters: SQP plans it again, and a
    deterministic simulator teaches nothing new (the paper's 3.1.3: "stuck near the initialization")."""
    rollouts = paper_run(0, 2.8, 4)
    assert all(np.array_equal(r.parameters, rollouts[0].parameters) for r in rollouts)


@pytest.mark.drake
@pytest.mark.slow
def test_the_paper_s_method_with_a_nudge_of_repeats_learns_the_throw():
    rollouts = paper_run(0, 2.8, 20, min_step=0.01)
    assert any(r.success and r.safe for r in rollouts)
