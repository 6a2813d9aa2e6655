"""The run spec: one value for a run, checked once, serialisable, and what ``bp learn`` builds from its flags."""

from __future__ import annotations

import json
import math
import shlex

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beerpong_core.errors import ConfigError
from beerpong_core.spec import DEFAULT_ROLLOUTS, RunSpec


@pytest.mark.parametrize("fields, fragment", [
    ({"learner": ""}, "the learner must be a registered name"),
    ({"simulator": 3}, "the simulator must be a registered name"),
    ({"seed": -1}, "the seed must be a non-negative integer"),
    ({"seed": 1.5}, "the seed must be a non-negative integer"),
    ({"seed": True}, "the seed must be a non-negative integer"),
    ({"rollouts": 0}, "the number of rollouts must be an integer >= 1"),
    ({"updates": 2.5}, "the number of updates must be an integer >= 1"),
    ({"rollouts": 3, "updates": 2}, "both a number of rollouts and of updates given"),
    ({"workers": 0}, "workers must be an integer >= 1"),
    ({"cup": math.nan}, "the cup must be a distance in metres"),
    ({"cup": "far"}, "the cup must be a distance in metres"),
    ({"learner_settings": ["kappa"]}, "--set 'kappa' is not of the form key=value"),
    ({"scenario_settings": ["every=3", "every=4"]}, "--scenario-set every is given twice"),
    ({"simulator_settings": 5}, "simulator_settings must map setting names to values"),
    ({"allow_mixed_sim": "yes"}, "allow_mixed_sim must be true or false"),
])
def test_a_bad_field_is_one_error_naming_it(fields, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace("[", r"\[")):
        RunSpec(**fields)


def test_the_budget_is_rollouts_or_updates_and_replace_swaps_it():
    assert RunSpec().budget == ("rollouts", DEFAULT_ROLLOUTS)
    spec = RunSpec(updates=3)
    assert spec.budget == ("updates", 3) and spec.rollouts is None
    assert spec.replace(rollouts=7).budget == ("rollouts", 7)
    assert RunSpec(rollouts=7).replace(updates=2).budget == ("updates", 2)


def test_settings_given_as_key_value_texts_become_a_mapping_of_texts():
    spec = RunSpec(learner_settings=["kappa=1.5", "target=rim"], scenario_settings=("every=3",))
    assert spec.learner_settings == {"kappa": "1.5", "target": "rim"} and spec.scenario_settings == {"every": "3"}


_values = st.one_of(st.integers(-5, 5), st.floats(-3, 3, allow_nan=False), st.booleans(), st.text(max_size=5),
                    st.none(), st.lists(st.floats(-1, 1, allow_nan=False), max_size=3))
_settings = st.dictionaries(st.text("abcdefgh_", min_size=1, max_size=6), _values, max_size=4)


@settings(max_examples=150, deadline=None)
@given(st.builds(RunSpec, learner=st.sampled_from(["osp", "power", "fd"]), learner_settings=_settings,
                 simulator_settings=_settings, scenario=st.sampled_from(["static", "shifting"]),
                 scenario_settings=_settings, cup=st.one_of(st.none(), st.floats(2, 3.7)), seed=st.integers(0, 10**6),
                 rollouts=st.integers(1, 500), warm_start=st.lists(st.text("ab/", min_size=1, max_size=5), max_size=2),
                 model=st.one_of(st.none(), st.just("m.h5")), workers=st.integers(1, 4),
                 record_trajectory=st.booleans()))
def test_to_dict_is_json_and_from_dict_gives_the_same_spec(spec):
    text = json.dumps(spec.to_dict())
    assert RunSpec.from_dict(json.loads(text)) == spec


def test_from_dict_names_what_it_cannot_read():
    with pytest.raises(ConfigError, match="has no field 'lerner'"):
        RunSpec.from_dict({"lerner": "osp"})
    with pytest.raises(ConfigError, match="run spec version 99"):
        RunSpec.from_dict({"version": 99})
    with pytest.raises(ConfigError, match="a run spec is a JSON object"):
        RunSpec.from_dict([1, 2])


def test_the_command_line_of_a_spec_is_bp_learn_s_and_builds_it_again():
    """bp store info --specs prints it: the flags parse back into the same spec."""
    from beerpong_core.cli.learn import learn_cmd, spec_of_flags
    from beerpong_core.experiment import typed_settings

    spec = RunSpec(learner="power", learner_settings={"n_samples": 4, "std_scale": 0.1},
                   simulator_settings={"start_posture": [0.0, 1.2, 0.0]}, scenario="shifting",
                   scenario_settings={"every": 3, "draw_first": True}, cup=2.5, seed=7, updates=2, workers=1)
    words = shlex.split(spec.command_line())
    assert words[:4] == ["bp", "learn", "--plugin", "power"] and "--out" not in words
    parsed = spec_of_flags(**learn_cmd.make_context("learn", words[2:]).params)
    typed = parsed.replace(learner_settings=typed_settings("learners", "power", parsed.learner_settings),
                           simulator_settings=typed_settings("simulators", "drake", parsed.simulator_settings),
                           scenario_settings=typed_settings("scenarios", "shifting", parsed.scenario_settings))
    assert typed == spec


def test_a_run_recorded_before_specs_gets_the_spec_its_metadata_describe():
    """datasets/run42.h5's runs were recorded by bp learn --plugin osp --cup C --rollouts 50 --seed S."""
    from pathlib import Path

    from beerpong_core.store import open_store

    with open_store(Path(__file__).resolve().parents[1] / "datasets" / "run42.h5") as store:
        infos = store.runs()
    specs = [RunSpec.of_run(i.metadata, i.n_rollouts) for i in infos]
    assert [stored for _, stored in specs] == [False] * len(infos)
    assert [(s.learner, s.scenario, s.cup, s.seed, s.rollouts) for s, _ in specs] == [
        ("osp", "static", c, 42 + k, 50) for k, c in enumerate([2.0, 2.35, 2.7, 3.05, 3.4, 3.7])]
    assert specs[0][0].learner_settings["target"] == "rim"
