"""The conformance kit (beerpong_core.testing) on every registered plugin, and on plugins that break it.

Every check of every registered simulator, learner and scenario is one test
here: the built-ins are plugins like any other, so they must pass what a
third-party plugin's CI runs.  The second half builds broken plugins (a
scenario whose cup is always 99 m, a learner without ``name``, an ``int``
hyperparameter defaulting to 2.5, a ``Lazy`` naming nothing, a learner that
breaks the bounds only once it plans) and checks that the right check fails,
naming what is wrong.  The last part runs every check function of the kit on
its own: it passes a good plugin, and fails one broken plugin per check with
the message a grouped run gives.
"""

from __future__ import annotations

import inspect
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

import beerpong_core.testing as kit
from beerpong_core.learner import BaseLearner
from beerpong_core.plugins import Entry, Lazy, get_registry
from beerpong_core.rollout import Rollout
from beerpong_core.scenarios import ShiftingScenario
from beerpong_core.task import Task
from beerpong_core.testing import (
    CheckSkipped,
    LineSimulator,
    check_learner,
    check_scenario,
    learner_checks,
    parametrize_with_checks,
    registry_checks,
    scenario_checks,
    simulator_checks,
)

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
    got = outcomes(scenario_checks(NoKeywords))  # said once: what needs the scenario built is skipped
    assert [n for n, o in got.items() if o.startswith("FAIL")] == ["members"]
    assert {got[n] for n in ("pure", "in_range", "config")} == {"skipped: depends on members, which failed"}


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
    assert "ask proposed parameter 0 = 99.87" in failing(learner_checks(BreaksWhenPlanning), "ask_tell")


@dataclass(eq=False, repr=False)
class OneOutOfBounds(HillClimber):
    """Proposes parameter 3 at 3.5 once it has 8 rollouts, unclipped (the LineSimulator's bounds are [-3, 3])."""

    name: ClassVar[str] = "unclipped"
    n_samples: int = 1

    def _propose(self, cup_position):
        theta = np.clip(self.theta_, -1.0, 1.0)[None, :].copy()
        if len(self.history_) >= 8:
            theta[0, 3] = 3.5
        return theta


def test_an_out_of_bounds_proposal_names_the_parameter_its_value_the_bounds_and_clip():
    assert failing(learner_checks(OneOutOfBounds), "ask_tell") == (
        "learner 'unclipped' fails ask_tell: ask proposed parameter 3 = 3.5 after 8 rollouts, outside [-3, 3]; clip "
        "proposals with BaseLearner.clip() (np.clip to the bounds setup received)")


def outcomes(checks) -> dict[str, str]:
    """check name -> "ok", "skipped: <why>" or "FAIL: <message>", each check run as pytest would run it."""
    out = {}
    for c in checks:
        try:
            c()
            out[c.name] = "ok"
        except CheckSkipped as exc:
            out[c.name] = f"skipped: {str(exc).split('skipped: ', 1)[1]}"
        except AssertionError as exc:
            out[c.name] = f"FAIL: {exc}"
    return out


def test_a_broken_ask_fails_one_check_and_skips_those_that_depend_on_it():
    got = outcomes(learner_checks(BreaksWhenPlanning))
    assert [n for n, o in got.items() if o.startswith("FAIL")] == ["ask_tell"]
    assert {n: o for n, o in got.items() if o != "ok" and n != "ask_tell"} == {
        n: "skipped: depends on ask_tell, which failed"
        for n in ("batch_size", "reproducible", "learned_state", "tell_prefix", "warm_start", "learning_loop")}
    # the same when a dependent check runs first (pytest -k batch_size): it skips, ask_tell still says why
    checks = {c.name: c for c in learner_checks(BreaksWhenPlanning)}
    assert outcomes([checks["batch_size"], checks["ask_tell"]]) == {
        "batch_size": "skipped: depends on ask_tell, which failed",
        "ask_tell": got["ask_tell"]}


@dataclass(eq=False, repr=False)
class NoDefaultsWork(HillClimber):
    name: ClassVar[str] = "fragile"

    def __post_init__(self):
        raise ValueError("fragile needs a GPU")


def test_a_learner_that_cannot_be_built_with_its_defaults_fails_get_params_only():
    got = outcomes(learner_checks(NoDefaultsWork))
    assert got["get_params"] == ("FAIL: learner 'fragile' fails get_params: NoDefaultsWork() with every hyperparameter "
                                 "at its default (as bp learn builds it) raised ValueError: fragile needs a GPU")
    assert [n for n, o in got.items() if o.startswith("FAIL")] == ["get_params"]
    assert all(got[n] == "skipped: depends on get_params, which failed"
               for n in ("ask_tell", "batch_size", "reproducible", "learned_state", "tell_prefix", "warm_start",
                         "learning_loop")), got


def test_skipped_checks_are_skips_for_pytest(tmp_path):
    """In a plugin's own CI (parametrize_with_checks), the dependent checks show as skipped, not failed."""
    import subprocess
    import sys

    test = tmp_path / "test_late.py"
    test.write_text(
        "from dataclasses import dataclass\nfrom typing import ClassVar\n"
        "from beerpong_core.testing import parametrize_with_checks\n"
        "from tests.test_conformance import BreaksWhenPlanning\n\n"
        "@parametrize_with_checks(learners=[BreaksWhenPlanning])\n"
        "def test_conformance(check):\n    check()\n")
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs", str(test)],
                         capture_output=True, text=True, cwd=root, timeout=300)
    assert "1 failed, 4 passed, 6 skipped" in res.stdout, res.stdout
    assert "learner 'late' skips batch_size: skipped: depends on ask_tell, which failed" in res.stdout


def test_bp_plugins_check_says_skip_for_what_depends_on_a_failed_check(monkeypatch):
    import sys
    import types

    from click.testing import CliRunner

    from beerpong_core import plugins
    from beerpong_core.cli import cli

    mod = types.ModuleType("late_plugin")
    exec("from beerpong_core.hookspecs import hookimpl\n"
         "@hookimpl\ndef bp_register_learners(register):\n    register('late', BreaksWhenPlanning)\n",
         {"BreaksWhenPlanning": BreaksWhenPlanning, **mod.__dict__}, mod.__dict__)
    monkeypatch.setitem(sys.modules, "late_plugin", mod)
    plugins.reset()
    try:
        plugins.get_registry(extra_plugins=[mod])
        res = CliRunner().invoke(cli, ["plugins", "--check", "--only", "late"])
        data = CliRunner().invoke(cli, ["plugins", "--check", "--only", "late", "--json"])
    finally:
        plugins.reset()
    assert res.exit_code == 1
    lines = res.stdout.splitlines()
    assert sum(ln.startswith("FAIL") for ln in lines) == 1 and "FAIL  learner  late  ask_tell" in lines
    assert "skip  learner  late  batch_size" in lines
    assert sum(ln.startswith("skip") for ln in lines) == 6
    assert "5 of 12 checks passed, 6 skipped" in res.stderr  # resolves, has_name, hyperparameters, ...
    summary = json.loads(data.stdout)
    assert (summary["failed"], summary["skipped"]) == (1, 6)


@dataclass(eq=False, repr=False)
class RefusesPrefixes(HillClimber):
    name: ClassVar[str] = "wholes"

    def _update(self, rollouts):
        if len(rollouts) != self.n_samples:
            raise ValueError(f"expected {self.n_samples} rollouts, got {len(rollouts)}")
        super()._update(rollouts)


def test_a_tell_that_refuses_a_prefix_fails_with_the_check_s_meaning():
    got = outcomes(learner_checks(RefusesPrefixes))
    assert got["tell_prefix"] == (
        "FAIL: learner 'wholes' fails tell_prefix: tell may receive a prefix of the batch (a run stopped by Ctrl-C "
        "tells the rollouts that finished): RefusesPrefixes raised ValueError: expected 4 rollouts, got 2 (told 2 of "
        "the 4 rollouts it asked for)")
    assert got["learning_loop"] == "skipped: depends on tell_prefix, which failed"  # its last batch is cut too
    assert [n for n, o in got.items() if o.startswith("FAIL")] == ["tell_prefix"]
    with pytest.raises(AssertionError, match=r"tell may receive a prefix of the batch .*: RefusesPrefixes raised "
                                             r"ValueError: expected 4 rollouts, got 2"):
        check_learner(RefusesPrefixes)


class NoConfig(LineSimulator):
    name = "noconfig"
    config = None


def test_a_simulator_whose_config_is_none_fails_members_naming_it_and_what_is_expected():
    got = outcomes(simulator_checks(NoConfig()))
    assert got["members"] == (
        "FAIL: simulator 'noconfig' fails members: config is None, not a method: Simulator needs the method config(), "
        "the JSON-serialisable configuration that determines the physics. (see beerpong_core.protocols.Simulator)")
    assert [n for n, o in got.items() if o.startswith("FAIL")] == ["members"]
    assert got["config"] == "skipped: depends on members, which failed"


def test_a_simulator_factory_that_raises_fails_members_only():
    def factory():
        raise RuntimeError("no licence for the physics engine")

    got = outcomes(simulator_checks(factory, label="unlicensed"))
    assert got["members"] == ("FAIL: simulator 'unlicensed' fails members: the factory raised RuntimeError: no licence "
                              "for the physics engine (it must build the simulator from its defaults)")
    assert set(got.values()) == {got["members"], "skipped: depends on members, which failed"}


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


# ------------------------------------------------------------------ every check alone, as a top-level function
CHECK_FUNCTIONS = [*kit.LEARNER_CHECKS, *kit.SIMULATOR_CHECKS, *kit.SCENARIO_CHECKS, kit.check_entry_resolves]
GROUPS = {"learner": learner_checks, "simulator": simulator_checks, "scenario": scenario_checks}


def kind_of(check) -> str:
    return check.__name__.split("_")[1]  # check_learner_ask_tell -> learner


def alone(check, plugin) -> str:
    """Run one check function by itself: "ok", or "FAIL: <message>" (a skip fails the test: it must not skip)."""
    try:
        check(plugin)
    except CheckSkipped as exc:
        pytest.fail(f"{check.__name__} skipped on its own: {exc}")
    except AssertionError as exc:
        return f"FAIL: {exc}"
    return "ok"


def test_every_check_is_a_public_top_level_function_listed_in_all_and_the_docs():
    found = {name for name, obj in vars(kit).items() if name.startswith("check_") and callable(obj)}
    groups = {"check_learner", "check_simulator", "check_scenario"}
    assert found - groups == {f.__name__ for f in CHECK_FUNCTIONS}  # none left out of the ordered tuples
    assert set(kit.__all__) >= found | {"LEARNER_CHECKS", "SIMULATOR_CHECKS", "SCENARIO_CHECKS"}
    scope: dict = {}
    exec("from beerpong_core.testing import *", scope)
    assert all(f.__name__ in scope for f in CHECK_FUNCTIONS)
    text = (Path(__file__).resolve().parents[1] / "docs" / "plugins.md").read_text()
    kit_section = text.split("## The conformance kit", 1)[1].split("\n## ", 1)[0]
    for f in CHECK_FUNCTIONS:
        assert len(inspect.getdoc(f) or "") > 40, f"{f.__name__} needs a docstring saying the contract it checks"
        assert f"``{f.__name__}" in kit.__doc__, f"{f.__name__} is not listed in beerpong_core.testing's docstring"
        assert f"`{f.__name__}(" in kit_section, f"{f.__name__} is not listed in docs/plugins.md's kit section"
    # the groups run exactly these, under the name after the kind
    for kind, group in GROUPS.items():
        plugin = {"learner": HillClimber, "simulator": LineSimulator, "scenario": ShiftingScenario}[kind]
        checks = getattr(kit, f"{kind.upper()}_CHECKS")
        assert [c.name for c in group(plugin)] == [f.__name__.removeprefix(f"check_{kind}_") for f in checks]
        assert len({tuple(inspect.signature(f).parameters) for f in checks}) == 1  # one signature per kind


GOOD = {"learner": HillClimber, "simulator": LineSimulator, "scenario": ShiftingScenario,
        "entry": Entry("scenarios", "shifting", Lazy("beerpong_core.scenarios:ShiftingScenario"), "", "x", "x", "0")}


@pytest.mark.parametrize("check", CHECK_FUNCTIONS, ids=lambda f: f.__name__)
def test_every_check_function_passes_a_good_plugin_on_its_own(check):
    assert alone(check, GOOD[kind_of(check)]) == "ok"


# one broken plugin per check, each breaking that check's contract
@dataclass(eq=False, repr=False)
class Telepathic(HillClimber):
    name: ClassVar[str] = "telepathic"
    capabilities: ClassVar[frozenset] = frozenset({"warm_start", "telepathy"})


@dataclass(eq=False, repr=False)
class ShortBatches(HillClimber):
    """Declares batches of 4 (``n_samples``) and asks 3."""

    name: ClassVar[str] = "short"

    def _propose(self, cup_position):
        return super()._propose(cup_position)[:-1]


@dataclass(eq=False, repr=False)
class NaNAfterWarmStart(HillClimber):
    name: ClassVar[str] = "nan-warm"

    def _propose(self, cup_position):
        batch = super()._propose(cup_position)
        return np.full_like(batch, np.nan) if self.prior_ else batch


@dataclass(eq=False, repr=False)
class OneCupOnly(HillClimber):
    """Cannot follow a moving cup: fine at one cup, raises at the next."""

    name: ClassVar[str] = "one-cup"

    def _setup(self):
        self.cup_ = None

    def _propose(self, cup_position):
        if self.cup_ is None:
            self.cup_ = np.array(cup_position)
        elif not np.array_equal(cup_position, self.cup_):
            raise ValueError("one-cup cannot follow a moving cup")
        return super()._propose(cup_position)


class ArrayConfig(LineSimulator):
    name = "array-config"

    def config(self):
        return {"a": self.a}


class DefaultOutside(LineSimulator):
    name = "default-outside"
    default_cup = 4.0


class StartsOutside(LineSimulator):
    name = "starts-outside"

    def initial_parameters(self, rng):
        return rng.uniform(3.5, 4.0, self.n_params)


class Noisy(LineSimulator):
    name = "noisy"

    def __init__(self) -> None:
        super().__init__()
        self.noise = np.random.default_rng()

    def simulate(self, params, cup_position, *, record_trajectory=False):
        r = super().simulate(params, cup_position)
        return Rollout(parameters=r.parameters, cup_position=r.cup_position, reward=self.noise.uniform(0.0, 1.0))


class RaisesOnNaN(LineSimulator):
    name = "raises-on-nan"

    def simulate(self, params, cup_position, *, record_trajectory=False):
        if not np.all(np.isfinite(params)):
            raise ValueError("NaN in the parameters")
        return super().simulate(params, cup_position)


class WrongTask(LineSimulator):
    name = "wrong-task"

    def task(self):
        return Task(n_params=self.n_params, parameter_names=tuple(f"q{i}" for i in range(self.n_params)),
                    bounds=self.parameter_bounds(), cup_range=self.cup_range, default_cup=3.0)


class UndeclaredOption(FarCup):
    name = "undeclared"
    options: ClassVar = {"every": int}

    def cup_distance(self, k):
        return 2.5


class Unseeded(UndeclaredOption):
    name = "unseeded"
    options: ClassVar = {}

    def __init__(self, cup, cup_range=(2.0, 3.7), seed=0):
        self.rng = np.random.default_rng()  # not the seed: each call a new cup

    def cup_distance(self, k):
        return float(self.rng.uniform(2.0, 3.7))


class SetConfig(UndeclaredOption):
    name = "set-config"
    options: ClassVar = {}

    def config(self):
        return {"cups": {2.0, 3.0}}


BROKEN = {
    kit.check_learner_has_name: (Nameless, "learner 'Nameless' fails has_name: Nameless has no 'name' (a class "
                                           "attribute: the registered name, e.g. name = \"mine\")"),
    kit.check_learner_hyperparameters: (BadDefault, "learner 'hill' fails hyperparameters: hyperparameter n_samples "
                                                    "is declared int but defaults to 2.5"),
    kit.check_learner_get_params: (NoDefaultsWork, "learner 'fragile' fails get_params: NoDefaultsWork() with every "
                                                   "hyperparameter at its default (as bp learn builds it) raised "
                                                   "ValueError: fragile needs a GPU"),
    kit.check_learner_capabilities: (Telepathic, "learner 'telepathic' fails capabilities: unknown capabilities "
                                                 "['telepathy']; known: "),
    kit.check_learner_ask_tell: (OneOutOfBounds, "learner 'unclipped' fails ask_tell: ask proposed parameter 3 = 3.5 "
                                                 "after 8 rollouts, outside [-3, 3]; clip proposals with "
                                                 "BaseLearner.clip() (np.clip to the bounds setup received)"),
    kit.check_learner_batch_size: (ShortBatches, "learner 'short' fails batch_size: batch_size is 4 but ask returned "
                                                 "batches of [3] (bp learn --updates counts on it)"),
    kit.check_learner_reproducible: (IgnoresSeed, "learner 'fixed' fails reproducible: a different seed gave the same "
                                                  "first proposals: is the seed passed to setup used?"),
    kit.check_learner_learned_state: (LeaksState, "learner 'leaky' fails learned_state: learned state must live in "
                                                  "attributes ending in '_' (set by setup): ['last']"),
    kit.check_learner_tell_prefix: (RefusesPrefixes, "learner 'wholes' fails tell_prefix: tell may receive a prefix of "
                                                     "the batch (a run stopped by Ctrl-C tells the rollouts that "
                                                     "finished): RefusesPrefixes raised ValueError: expected 4 "
                                                     "rollouts, got 2 (told 2 of the 4 rollouts it asked for)"),
    kit.check_learner_warm_start: (NaNAfterWarmStart, "learner 'nan-warm' fails warm_start: after warm_start() with "
                                                      "rollouts at other cups, ask() must propose finite parameters"),
    kit.check_learner_learning_loop: (OneCupOnly, "learner 'one-cup' fails learning_loop: ValueError: one-cup cannot "
                                                  "follow a moving cup"),
    kit.check_simulator_members: (NoConfig(), "simulator 'noconfig' fails members: config is None, not a method: "
                                              "Simulator needs the method config(), the JSON-serialisable "
                                              "configuration that determines the physics. (see "
                                              "beerpong_core.protocols.Simulator)"),
    kit.check_simulator_config: (ArrayConfig, "simulator 'array-config' fails config: config() is not "
                                              "JSON-serialisable: Object of type ndarray is not JSON serializable"),
    kit.check_simulator_cups: (DefaultOutside, "simulator 'default-outside' fails cups: default_cup 4.0 lies outside "
                                               "cup_range (2.0, 3.7)"),
    kit.check_simulator_bounds: (StartsOutside, "simulator 'starts-outside' fails bounds: initial_parameters lie "
                                                "outside parameter_bounds; a learner clipping them would not start "
                                                "there"),
    kit.check_simulator_simulate: (Noisy, "simulator 'noisy' fails simulate: simulate is not deterministic: equal "
                                          "inputs gave different rollouts"),
    kit.check_simulator_bad_parameters: (RaisesOnNaN, "simulator 'raises-on-nan' fails bad_parameters: simulate raised "
                                                      "ValueError for bad parameters; return status "
                                                      "invalid_parameters"),
    kit.check_simulator_task: (WrongTask, "simulator 'wrong-task' fails task: task()'s cup_range / default_cup differ "
                                          "from the simulator's"),
    kit.check_scenario_members: (NoKeywords, "scenario 'rigid' fails members: the factory must accept cup=, "
                                             "cup_range= and seed= keywords: "),
    kit.check_scenario_options: (UndeclaredOption, "scenario 'undeclared' fails options: declared options ['every'] "
                                                   "are not keyword arguments of the factory"),
    kit.check_scenario_pure: (Unseeded, "scenario 'unseeded' fails pure: cup_distance(k) must be a pure function of k "
                                        "(asked in another order, it gave other cups)"),
    kit.check_scenario_in_range: (FarCup, "scenario 'far' fails in_range: cup_distance(0) = 99.0 m lies outside the "
                                          "simulator's cup range [2.0, 3.7] m"),
    kit.check_scenario_config: (SetConfig, "scenario 'set-config' fails config: config() is not JSON-serialisable: "
                                           "Object of type set is not JSON serializable"),
    kit.check_entry_resolves: (Entry("learners", "ghost", Lazy("beerpong_learners.fd:NoSuchLearner"), "", "x", "x",
                                     "0"),
                               "learner 'ghost' fails resolves: its registered factory "
                               "Lazy('beerpong_learners.fd:NoSuchLearner') does not import: PluginError: "
                               "Lazy('beerpong_learners.fd:NoSuchLearner'): module 'beerpong_learners.fd' has no "
                               "'NoSuchLearner'"),
}


def test_every_check_function_has_a_broken_plugin():
    assert set(BROKEN) == set(CHECK_FUNCTIONS)


@pytest.mark.parametrize("check", CHECK_FUNCTIONS, ids=lambda f: f.__name__)
def test_every_check_function_fails_a_plugin_breaking_its_contract_on_its_own_with_the_kit_s_message(check):
    plugin, message = BROKEN[check]
    got = alone(check, plugin)
    assert got.startswith(f"FAIL: {message}"), got
    kind = kind_of(check)
    if kind in GROUPS:  # the same message as in a grouped run (bp plugins --check, parametrize_with_checks)
        assert got == f"FAIL: {failing(GROUPS[kind](plugin), check.__name__.removeprefix(f'check_{kind}_'))}"


def test_a_check_run_alone_whose_prerequisite_fails_is_skipped_saying_which():
    with pytest.raises(CheckSkipped) as info:
        kit.check_learner_batch_size(BreaksWhenPlanning)
    assert str(info.value) == "learner 'late' skips batch_size: skipped: depends on ask_tell, which failed"
    with pytest.raises(CheckSkipped, match="simulator 'noconfig' skips config: skipped: depends on members"):
        kit.check_simulator_config(NoConfig())


@dataclass(eq=False, repr=False)
class CountsSetups(HillClimber):
    """Counts the learners the checks set up (each learner a run of its own)."""

    name: ClassVar[str] = "counted"
    setups: ClassVar[list] = []

    def _setup(self):
        CountsSetups.setups.append(self.n_params_)


def test_a_group_runs_the_40_rollout_run_once_for_all_its_checks():
    CountsSetups.setups.clear()
    for check in learner_checks(CountsSetups):
        check()
    grouped = len(CountsSetups.setups)
    CountsSetups.setups.clear()
    for check in kit.LEARNER_CHECKS:
        check(CountsSetups)
    # grouped: the 40-rollout run, 2 for reproducible, the prefix, warm_start, learning_loop; alone, every check
    # that builds on the run or the prefix makes them again
    assert (grouped, len(CountsSetups.setups)) == (6, 13)
