"""Tests of the beerpong-cmaes plugin: the conformance kit, the entry point, bp learn on Drake, learning on the line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from beerpong_cmaes.learner import CmaesLearner
from beerpong_core.testing import parametrize_with_checks


# (1) the conformance kit: every check of the Learner contract, one test each
@parametrize_with_checks(learners=[CmaesLearner])
def test_conformance(check):
    check()


# (2) installed, the plugin is found through its entry point
def test_registered_through_the_entry_point():
    from beerpong_core.plugins import get_registry, resolve

    entry = get_registry().learners["cmaes"]
    assert entry.distribution == "beerpong-cmaes"
    assert entry.plugin == "cmaes"
    assert resolve(entry.factory) is CmaesLearner


# (3) bp learn runs it on the real simulator and stores every rollout
def test_bp_learn_on_drake(tmp_path):
    pytest.importorskip("beerpong_sim_drake", reason="needs the Drake simulator: pip install 'beerpong-cmaes[test]'")
    from beerpong_core.store import open_store

    out = tmp_path / "c.h5"
    proc = subprocess.run([sys.executable, "-m", "beerpong_core.cli", "learn", "--plugin", "cmaes", "--rollouts", "12",
                           "--quiet", "--json", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["learner"] == "cmaes" and summary["rollouts"] == 12
    with open_store(out) as store:
        runs = store.runs()
        assert len(runs) == 1
        assert runs[0].metadata["learner"] == "cmaes"
        assert runs[0].n_rollouts == 12


# (4) it learns on the toy line
def test_learns_on_the_line():
    """On the line (``d2 = a . theta + 2``, a 5 cm wide reward) the mean moves onto the cup.

    The step size is that of the line: the default (0.15 of each range, set for
    the arm) spreads the line's d2 by some 3.5 m, and in 200 rollouts CMA-ES
    has not yet shrunk it.  Measured, seeds 0-19: best reward >= 0.98, the
    final mean's d2 within 9 cm of the cup (seed 0: 0.986, 4 cm, from 2.57 m
    off).  The best reward alone proves little (samples this wide hit the cup
    by chance): told random rewards, seed 0 ends 2.8 m off; told ``1 - reward``,
    it still samples a best of 0.9995 but its mean ends 1.2 m off.
    """
    from beerpong_core.experiment import Experiment
    from beerpong_core.testing import LineSimulator, registered

    with registered(simulators={"line": LineSimulator}):
        exp = Experiment(learner="cmaes", simulator="line", cup=2.8, seed=0, rollouts=200,
                         learner_settings={"sigma_fraction": 0.02})
        result = exp.run()
    assert len(result.rollouts) == 200
    assert result.best_reward > 0.9
    assert abs(exp.simulator_.d2(result.learner.theta_) - 2.8) < 0.2


# the design for a prefix told: the next ask completes the generation, and cma is told whole generations
def test_prefix_then_the_rest_of_the_generation():
    import numpy as np

    from beerpong_core.experiment import setup_learner
    from beerpong_core.testing import LineSimulator

    sim = LineSimulator()
    learner = CmaesLearner()
    setup_learner(learner, sim, seed=0)
    cup = sim.cup_position(2.8)
    generation = learner.ask(cup)
    assert generation.shape == (learner.batch_size, sim.n_params) == (12, 15)
    learner.tell([sim.simulate(p, cup) for p in generation[:5]])
    rest = learner.ask(cup)
    assert np.array_equal(rest, generation[5:]) and learner.es_.countiter == 0
    learner.tell([sim.simulate(p, cup) for p in rest])
    assert learner.es_.countiter == 1
    assert learner.ask(cup).shape == (12, 15)
