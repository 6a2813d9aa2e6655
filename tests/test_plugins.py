"""Tests of the plugin machinery (beerpong_core.plugins, beerpong_core.hookspecs) with real entry points.

Third-party plugins are faked the way an installed distribution looks to
``importlib.metadata``: a ``NAME-VERSION.dist-info`` directory (METADATA and
entry_points.txt) next to the plugin module, on ``sys.path`` via PYTHONPATH,
and ``bp`` runs as a subprocess, so nothing leaks into this process.  The
in-process tests use :func:`beerpong_core.plugins.reset` and the
``extra_plugins`` argument.
"""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import pytest

from beerpong_core import hookspecs, plugins
from beerpong_core.errors import BeerpongError, PluginError

REPO = Path(__file__).resolve().parents[1]


def fake_distribution(root: Path, dist: str, version: str, entry_points: dict[str, str],
                      modules: dict[str, str]) -> Path:
    """Write ``modules`` (name -> source) and a dist-info for ``dist`` registering ``entry_points`` in ``beerpong``."""
    root.mkdir(parents=True, exist_ok=True)
    for name, source in modules.items():
        (root / f"{name}.py").write_text(textwrap.dedent(source))
    info = root / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    eps = "[beerpong]\n" + "".join(f"{k} = {v}\n" for k, v in entry_points.items())
    (info / "entry_points.txt").write_text(eps)
    (info / "RECORD").write_text("")
    return root


def bp(args, *paths: Path, timeout: float = 120):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(str(p) for p in paths)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return subprocess.run([sys.executable, "-m", "beerpong_core.cli", *args], capture_output=True, text=True,
                          env=env, timeout=timeout)


def bp_env(args, extra_env: dict[str, str], *paths: Path, timeout: float = 120):
    """:func:`bp` with more environment variables."""
    env = dict(os.environ, **extra_env)
    env["PYTHONPATH"] = os.pathsep.join(str(p) for p in paths)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return subprocess.run([sys.executable, "-m", "beerpong_core.cli", *args], capture_output=True, text=True,
                          env=env, timeout=timeout)


@pytest.fixture
def fresh_plugins():
    """A plugin manager loaded anew for the test, and forgotten after it."""
    plugins.reset()
    yield plugins
    plugins.reset()


def module_from(name: str, source: str) -> types.ModuleType:
    mod = types.ModuleType(name)
    exec(textwrap.dedent(source), mod.__dict__)
    return mod


BROKEN_IMPORT = """
raise ImportError("broken_plugin_mod needs a package that is not installed")
"""

THIRD_PARTY = """
from beerpong_core.hookspecs import hookimpl
import click


class FancyScenario:
    name = "fancy"

    def __init__(self, cup=2.5, **_):
        self.cup = cup

    def cup_distance(self, k):
        return self.cup

    def config(self):
        return {"cup": self.cup}


@hookimpl
def bp_register_scenarios(register):
    register("fancy", FancyScenario, description="a third-party scenario")


@hookimpl
def bp_register_commands(cli):
    @cli.command("hello")
    def hello():
        '''Say hello from a third-party plugin.'''
        click.echo("hello from the third party")
"""


# ------------------------------------------------------------ broken plugin
def test_broken_plugin_does_not_break_help_or_plugins(tmp_path):
    root = fake_distribution(tmp_path / "site", "beerpong-broken", "0.3", {"broken": "broken_plugin_mod"},
                             {"broken_plugin_mod": BROKEN_IMPORT})
    res = bp(["--help"], root)
    assert res.returncode == 0, res.stderr
    assert "throw" in res.stdout
    assert "'broken'" in res.stderr and "ImportError" in res.stderr
    assert "Traceback" not in res.stderr

    res = bp(["plugins"], root)
    assert res.returncode == 0, res.stderr
    assert "'broken'" in res.stderr
    assert "drake" in res.stdout and "beerpong-sim-drake" in res.stdout
    assert "static" in res.stdout
    assert "Traceback" not in res.stderr

    res = bp(["plugins", "--json"], root)
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    assert [b["plugin"] for b in data["broken"]] == ["broken"]
    assert "ImportError" in data["broken"][0]["error"]
    assert "drake" in {r["name"] for r in data["plugins"]}


RAISES_IN_HOOK = """
from beerpong_core.hookspecs import hookimpl

@hookimpl
def bp_register_scenarios(register):
    raise RuntimeError("no scenario today")
"""


def test_a_broken_plugin_is_one_warning_line_without_python_s_source_line(tmp_path):
    """Python's warnings print the file and source line a warning is attributed to: beerpong's own, not the user's."""
    root = fake_distribution(tmp_path / "site", "beerpong-broken", "0.3", {"broken": "broken_plugin_mod"},
                             {"broken_plugin_mod": BROKEN_IMPORT})
    message = ("beerpong plugin 'broken' (broken_plugin_mod) could not be loaded: ImportError: broken_plugin_mod "
               "needs a package that is not installed")
    res = bp(["--help"], root)
    assert res.returncode == 0 and res.stderr == f"warning: {message}\n", res.stderr
    res = bp(["plugins"], root)  # listed once, as broken, not also warned about
    assert res.returncode == 0
    assert res.stderr == ("broken plugin 'broken': ImportError: broken_plugin_mod needs a package that is not "
                          "installed\n"), res.stderr
    # a plugin failing inside its hook, found when a command builds the registry
    raiser = fake_distribution(tmp_path / "raiser", "beerpong-raiser", "0.1", {"raiser": "raiser_mod"},
                               {"raiser_mod": RAISES_IN_HOOK})
    res = bp(["throw", "--sim", "nosuch"], raiser)
    assert res.returncode == 2 and "no simulator named 'nosuch'" in res.stderr
    assert res.stderr.startswith("warning: beerpong plugin 'raiser' failed in bp_register_scenarios: RuntimeError: "
                                 "no scenario today\nError: "), res.stderr
    assert "plugins.py" not in res.stderr and "Warning:" not in res.stderr


def test_broken_plugin_in_process_warns_and_is_skipped(tmp_path, monkeypatch, fresh_plugins):
    import importlib

    root = fake_distribution(tmp_path / "site", "beerpong-broken", "0.3", {"broken": "broken_plugin_mod"},
                             {"broken_plugin_mod": BROKEN_IMPORT})
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()
    with pytest.warns(plugins.PluginWarning, match="'broken'"):
        reg = fresh_plugins.get_registry()
    assert [name for name, _ in reg.broken] == ["broken"]
    assert "drake" in reg.simulators and "static" in reg.scenarios


def test_plugin_failing_inside_its_hook_is_skipped_with_a_warning(fresh_plugins):
    bad = module_from("raising_plugin", """
        from beerpong_core.hookspecs import hookimpl

        @hookimpl
        def bp_register_scenarios(register):
            raise RuntimeError("no scenario today")
    """)
    with pytest.warns(plugins.PluginWarning, match="raising_plugin.*RuntimeError"):
        reg = fresh_plugins.get_registry(extra_plugins=[bad])
    assert ("raising_plugin", "RuntimeError: no scenario today") in reg.broken
    assert {"static", "shifting"} <= set(reg.scenarios)


# ---------------------------------------------------------- misspelt hook
def test_misspelt_hook_skips_that_plugin_only(fresh_plugins):
    typo = module_from("typo_plugin", """
        from beerpong_core.hookspecs import hookimpl

        @hookimpl
        def bp_register_learnerz(register):
            register("never", object)

        @hookimpl
        def bp_register_scenarios(register):
            register("typo-scenario", object)
    """)
    fine = module_from("fine_plugin", """
        from beerpong_core.hookspecs import hookimpl

        @hookimpl
        def bp_register_scenarios(register):
            register("fine-scenario", object)
    """)
    with pytest.warns(plugins.PluginWarning, match="'typo_plugin' is skipped: unknown hook 'bp_register_learnerz'"):
        reg = fresh_plugins.get_registry(extra_plugins=[typo, fine])
    ((name, error),) = reg.broken
    assert name == "typo_plugin"
    assert "'bp_register_learnerz' (did you mean 'bp_register_learners'?)" in error
    assert "fix: rename the function to one of the hooks in beerpong_core.hookspecs" in error
    # the whole plugin is out (not only its misspelt hook), everything else is in
    assert "typo-scenario" not in reg.scenarios and "never" not in reg.learners
    assert fresh_plugins.get_plugin_manager().get_plugin("typo_plugin") is None
    assert {"fine-scenario", "static", "shifting"} <= set(reg.scenarios) and "drake" in reg.simulators


def test_a_hook_with_arguments_the_hook_does_not_have_skips_that_plugin(fresh_plugins):
    odd = module_from("odd_args_plugin", """
        from beerpong_core.hookspecs import hookimpl

        @hookimpl
        def bp_register_learners(register, extra):
            pass
    """)
    with pytest.warns(plugins.PluginWarning, match="'odd_args_plugin' is skipped"):
        reg = fresh_plugins.get_registry(extra_plugins=[odd])
    ((name, error),) = reg.broken
    assert name == "odd_args_plugin" and "extra" in error and "fix:" in error
    assert "\n" not in error and "osp" in reg.learners


TYPO = """
from beerpong_core.hookspecs import hookimpl

@hookimpl
def bp_register_learnerz(register):
    pass
"""


def test_misspelt_hook_in_an_installed_plugin_breaks_only_that_plugin(tmp_path):
    root = fake_distribution(tmp_path / "site", "beerpong-typo", "1.0", {"typo": "typo_plugin_mod"},
                             {"typo_plugin_mod": TYPO})
    hint = "unknown hook 'bp_register_learnerz' (did you mean 'bp_register_learners'?) in typo_plugin_mod"
    # the listing works, and says which plugin is broken, its misspelt hook and the fix
    res = bp(["plugins"], root)
    assert res.returncode == 0, (res.stdout, res.stderr)
    assert "drake" in res.stdout and "osp" in res.stdout and "static" in res.stdout
    assert f"broken plugin 'typo': {hint}; fix: rename the function" in res.stderr
    assert res.stderr.count("bp_register_learnerz") == 1, res.stderr  # said once
    assert "Traceback" not in res.stderr and "plugins.py" not in res.stderr
    data = json.loads(bp(["plugins", "--json"], root).stdout)
    assert [b["plugin"] for b in data["broken"]] == ["typo"] and hint in data["broken"][0]["error"]
    # the checks fail on it
    res = bp(["plugins", "--check", "--only", "static"], root)
    assert res.returncode == 1 and f"broken plugin 'typo': {hint}" in res.stderr
    # every other command works, with one warning line
    res = bp(["--help"], root)
    assert res.returncode == 0 and "throw" in res.stdout
    assert res.stderr == f"warning: beerpong plugin 'typo' is skipped: {hint}; fix: rename the function to one of " \
                         "the hooks in beerpong_core.hookspecs (bp_register_commands, bp_register_learners, " \
                         "bp_register_loggers, bp_register_scenarios, bp_register_simulators)\n"
    res = bp(["throw", "--sim", "nosuch"], root)
    assert res.returncode == 2 and "no simulator named 'nosuch'" in res.stderr and "Traceback" not in res.stderr


# ------------------------------------------------------------- duplicates
DUP = """
from beerpong_core.hookspecs import hookimpl

class Sim:
    pass

@hookimpl
def bp_register_simulators(register):
    register("twin", Sim, description="one of two")
"""


def test_duplicate_names_are_a_plugin_error_naming_both(fresh_plugins):
    a, b = module_from("twin_plugin_a", DUP), module_from("twin_plugin_b", DUP)
    with pytest.raises(PluginError) as info:
        fresh_plugins.get_registry(extra_plugins=[a, b])
    message = str(info.value)
    assert "'twin'" in message and "twin_plugin_a" in message and "twin_plugin_b" in message
    assert info.value.fix


def test_duplicate_of_a_builtin_name_names_the_builtin(fresh_plugins):
    clash = module_from("clash_plugin", """
        from beerpong_core.hookspecs import hookimpl

        @hookimpl
        def bp_register_scenarios(register):
            register("static", object)
    """)
    with pytest.raises(PluginError) as info:
        fresh_plugins.get_registry(extra_plugins=[clash])
    assert "clash_plugin" in str(info.value) and "core_scenarios" in str(info.value)
    assert "beerpong-core" in str(info.value)


def test_duplicate_across_installed_distributions_names_both(tmp_path):
    one = fake_distribution(tmp_path / "one", "beerpong-twin-one", "1.0", {"twin_one": "twin_one_mod"},
                            {"twin_one_mod": DUP})
    two = fake_distribution(tmp_path / "two", "beerpong-twin-two", "2.0", {"twin_two": "twin_two_mod"},
                            {"twin_two_mod": DUP})
    res = bp(["plugins"], one, two)
    assert res.returncode == 2, (res.stdout, res.stderr)
    err = res.stderr
    assert "Error:" in err and "'twin'" in err
    for word in ("twin_one", "twin_two", "beerpong-twin-one", "beerpong-twin-two", "1.0", "2.0"):
        assert word in err, word
    assert "Traceback" not in err
    # the rest of bp still works
    res = bp(["--help"], one, two)
    assert res.returncode == 0, res.stderr


# ------------------------------------------------------------ third party
def test_third_party_plugin_shows_up_with_distribution_and_version(tmp_path):
    root = fake_distribution(tmp_path / "site", "beerpong-thirdparty", "1.2.3", {"thirdparty": "thirdparty_mod"},
                             {"thirdparty_mod": THIRD_PARTY})
    res = bp(["plugins"], root)
    assert res.returncode == 0, res.stderr
    fancy = [ln for ln in res.stdout.splitlines() if ln.split()[:1] == ["fancy"]]
    assert len(fancy) == 1, res.stdout
    assert "beerpong-thirdparty" in fancy[0] and "1.2.3" in fancy[0] and "a third-party scenario" in fancy[0]
    assert "drake" in res.stdout  # the built-ins are still there

    data = json.loads(bp(["plugins", "--json"], root).stdout)
    row = next(r for r in data["plugins"] if r["name"] == "fancy")
    assert row == {"kind": "scenario", "name": "fancy", "distribution": "beerpong-thirdparty", "version": "1.2.3",
                   "plugin": "thirdparty", "description": "a third-party scenario", "error": None}

    # its command is part of bp
    res = bp(["--help"], root)
    assert res.returncode == 0 and "hello" in res.stdout
    res = bp(["hello"], root)
    assert res.returncode == 0 and "hello from the third party" in res.stdout


def test_third_party_plugin_in_process(tmp_path, monkeypatch, fresh_plugins):
    import importlib

    root = fake_distribution(tmp_path / "site", "beerpong-thirdparty", "1.2.3", {"thirdparty": "thirdparty_mod"},
                             {"thirdparty_mod": THIRD_PARTY})
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()
    reg = fresh_plugins.get_registry()
    entry = reg.scenarios["fancy"]
    assert (entry.distribution, entry.version, entry.plugin) == ("beerpong-thirdparty", "1.2.3", "thirdparty")
    assert entry.factory(cup=3.1).cup_distance(7) == 3.1
    with pytest.raises(PluginError) as info:
        reg.get("scenarios", "fanci")
    assert "fancy" in str(info.value) and info.value.fix
    monkeypatch.delitem(sys.modules, "thirdparty_mod", raising=False)


def test_registry_is_cached_until_reset(fresh_plugins):
    assert fresh_plugins.get_registry() is fresh_plugins.get_registry()
    first = fresh_plugins.get_registry()
    fresh_plugins.reset()
    assert fresh_plugins.get_registry() is not first


# ---------------------------------------------------------------- hookspecs
def _hookspecs():
    specs = [(name, obj) for name, obj in vars(hookspecs).items()
             if inspect.isfunction(obj) and hasattr(obj, f"{hookspecs.PROJECT}_spec")]
    assert specs, "no hookspecs found"
    return specs


def test_every_hookspec_is_a_hook_of_the_manager(fresh_plugins):
    pm = fresh_plugins.get_plugin_manager()
    for name, _ in _hookspecs():
        assert hasattr(pm.hook, name)
    assert {n for n, _ in _hookspecs()} >= {"bp_register_simulators", "bp_register_learners",
                                            "bp_register_scenarios", "bp_register_commands"}


@pytest.mark.parametrize("name", [n for n, _ in _hookspecs()])
def test_hookspec_docstring_is_a_manual(name):
    doc = inspect.getdoc(getattr(hookspecs, name)) or ""
    assert len(doc) >= 200, f"{name}'s docstring has {len(doc)} characters; document the contract"


@pytest.mark.parametrize("name", [n for n, _ in _hookspecs()])
def test_hookspec_is_in_docs_plugins_md(name):
    doc = REPO / "docs" / "plugins.md"
    if not doc.is_file():
        pytest.skip("docs/plugins.md does not exist")
    assert name in doc.read_text(), f"docs/plugins.md does not mention {name}"


GHOST = '''
from beerpong_core.hookspecs import hookimpl
from beerpong_core.plugins import Lazy

@hookimpl
def bp_register_learners(register):
    register("ghost", Lazy("ghost_mod:NoSuchLearner"), description="names a class that does not exist")
'''


def test_a_lazy_target_that_does_not_exist_is_listed_as_broken_then_a_clean_error_and_a_failed_check(tmp_path):
    root = fake_distribution(tmp_path / "site", "beerpong-ghost", "0.1", {"ghost": "ghost_mod"}, {"ghost_mod": GHOST})
    problem = "Lazy('ghost_mod:NoSuchLearner'): module 'ghost_mod' has no 'NoSuchLearner'"
    listed = bp(["plugins"], root)
    assert listed.returncode == 0, listed.stderr
    lines = listed.stdout.splitlines()
    at = next(i for i, ln in enumerate(lines) if ln.split()[:1] == ["ghost"])
    assert lines[at + 1].strip() == f"cannot import: {problem}", listed.stdout  # marked in the listing ...
    assert not any("cannot import" in ln for ln in lines[:at] + lines[at + 2:])  # ... and only it
    assert f"broken learner 'ghost' (plugin 'ghost', beerpong-ghost 0.1): cannot import: {problem}" in listed.stderr
    assert "bp plugins --check --only ghost" in listed.stderr
    rows = {r["name"]: r for r in json.loads(bp(["plugins", "--json"], root).stdout)["plugins"]}
    assert rows["ghost"]["error"] == problem and rows["osp"]["error"] is None
    learn = bp(["learn", "--plugin", "ghost", "--rollouts", "1", "--out", str(tmp_path / "g.h5"), "--quiet"], root)
    assert learn.returncode == 2, learn.stderr
    assert problem in learn.stderr
    assert "Traceback" not in learn.stderr and not (tmp_path / "g.h5").exists()
    check = bp(["plugins", "--check", "--only", "ghost"], root)
    assert check.returncode == 1
    assert "FAIL  learner  ghost  resolves" in check.stdout and "NoSuchLearner" in check.stdout
    details = bp(["plugins", "--details"], root)
    assert details.returncode == 0 and f"cannot import: {problem}" in details.stdout


LAZY_TARGETS = '''
from beerpong_core.hookspecs import hookimpl
from beerpong_core.plugins import Lazy

@hookimpl
def bp_register_learners(register):
    register("heavy", Lazy("heavy_learner_mod:Heavy"), description="a fine target in a module not imported yet")
    register("nameless", Lazy("heavy_learner_mod:Missing"), description="a missing name in that module")
    register("nowhere", Lazy("no_such_module_anywhere:Learner"), description="a module that does not exist")
'''

HEAVY = '''
import os
open(os.environ["HEAVY_MARKER"], "w").close()  # importing this module is what the listing must not do

if True:
    class Heavy:
        name = "heavy"
'''


def test_the_listing_finds_missing_lazy_targets_without_importing_them(tmp_path):
    root = fake_distribution(tmp_path / "site", "beerpong-lazy", "0.2", {"lazy": "lazy_targets_mod"},
                             {"lazy_targets_mod": LAZY_TARGETS, "heavy_learner_mod": HEAVY})
    marker = tmp_path / "imported"
    env = {"HEAVY_MARKER": str(marker)}
    res = bp_env(["plugins", "--json"], env, root)
    assert res.returncode == 0, res.stderr
    rows = {r["name"]: r for r in json.loads(res.stdout)["plugins"]}
    assert rows["heavy"]["error"] is None
    assert rows["nameless"]["error"] == "Lazy('heavy_learner_mod:Missing'): module 'heavy_learner_mod' has no 'Missing'"
    assert rows["nowhere"]["error"] == ("Lazy('no_such_module_anywhere:Learner'): module 'no_such_module_anywhere' "
                                        "does not import (ModuleNotFoundError: No module named "
                                        "'no_such_module_anywhere')")
    assert not marker.exists(), "bp plugins imported the learner's module to list it"
    res = bp_env(["plugins", "--details"], env, root)  # --details imports, and says so for what does not
    assert res.returncode == 0 and marker.exists()
    assert "cannot import: Lazy('heavy_learner_mod:Missing')" in res.stdout


def test_lazy_missing_reads_the_module_s_top_level_only(tmp_path, monkeypatch):
    import importlib

    (tmp_path / "lazy_static_mod.py").write_text(textwrap.dedent("""
        import os as operating_system
        from json import dumps as to_json
        A: int = 1
        B = C = 2
        try:
            from no_such_optional import D
        except ImportError:
            D = None
        def f():
            E = 3
        class G:
            H = 4
    """))
    (tmp_path / "lazy_dynamic_mod.py").write_text("def __getattr__(name):\n    return name\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    found = {n: plugins.Lazy(f"lazy_static_mod:{n}").missing() for n in
             ("operating_system", "to_json", "A", "B", "C", "D", "f", "G", "G.H", "E", "H")}
    assert [n for n, problem in found.items() if problem] == ["E", "H"]
    assert plugins.Lazy("lazy_dynamic_mod:Anything").missing() is None  # taken on trust: resolve() decides
    assert "lazy_static_mod" not in sys.modules and "lazy_dynamic_mod" not in sys.modules


# ------------------------------------------------------------ a plugin's factory raising
FAULTY = '''
from dataclasses import dataclass
from typing import ClassVar

from beerpong_core.errors import ConfigError
from beerpong_core.hookspecs import hookimpl
from beerpong_core.learner import BaseLearner
from beerpong_core.testing import LineSimulator


class FarScenario:
    name = "far"
    options = {"far": float, "strict": bool}

    def __init__(self, cup, cup_range, seed, far=3.0, strict=False):
        if far > cup_range[1]:
            raise ValueError(f"far={far} m lies beyond the cup range")
        if strict:
            raise ConfigError("far: strict mode is not ready", "leave strict off")
        self.far = far

    def cup_distance(self, k):
        return self.far

    def config(self):
        return {"far": self.far}


class Flaky:
    name = "flaky"

    def __init__(self, cup, cup_range, seed):
        raise RuntimeError("flaky cannot start")


@dataclass(eq=False, repr=False)
class Picky(BaseLearner):
    name: ClassVar[str] = "picky"
    step: float = 0.1

    def __post_init__(self):
        if self.step > 1:
            raise ValueError("step must be at most 1")

    def _propose(self, cup_position):
        return self.theta_[None, :]

    def _update(self, rollouts):
        pass


def line(**options):
    if options:
        raise KeyError(f"line takes no options, got {sorted(options)}")
    return LineSimulator()


@hookimpl
def bp_register_simulators(register):
    register("line", line, description="the kit's line simulator")


@hookimpl
def bp_register_learners(register):
    register("picky", Picky)


@hookimpl
def bp_register_scenarios(register):
    register("far", FarScenario)
    register("flaky", Flaky)
'''


def test_a_scenario_factory_raising_for_an_option_is_one_line_naming_plugin_option_and_error(tmp_path):
    root = fake_distribution(tmp_path / "site", "beerpong-faulty", "0.4", {"faulty": "faulty_mod"},
                             {"faulty_mod": FAULTY})
    res = bp(["learn", "--plugin", "picky", "--sim", "line", "--scenario", "far", "--scenario-set", "far=9",
              "--rollouts", "2", "--out", str(tmp_path / "r.h5"), "--quiet"], root)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr and not (tmp_path / "r.h5").exists()
    error, fix = res.stderr.splitlines()
    assert error == ("Error: scenario 'far' (plugin 'faulty', beerpong-faulty 0.4) failed with --scenario-set far=9.0: "
                     "ValueError: far=9.0 m lies beyond the cup range")
    assert fix.startswith("  fix: check the value (bp plugins --details lists what 'far' takes)")
    assert "report it to the authors of beerpong-faulty" in fix


@pytest.fixture
def faulty_plugin(monkeypatch, fresh_plugins):
    """FAULTY registered in a fresh registry (in sys.modules, which its dataclass needs)."""
    mod = types.ModuleType("faulty_plugin")
    monkeypatch.setitem(sys.modules, "faulty_plugin", mod)
    exec(textwrap.dedent(FAULTY), mod.__dict__)
    return fresh_plugins.get_registry(extra_plugins=[mod])


def test_every_place_that_builds_a_plugin_turns_its_exception_into_a_user_error(faulty_plugin):
    from beerpong_core.errors import ConfigError
    from beerpong_core.executors import SimulatorSpec
    from beerpong_core.experiment import Experiment

    source = "(plugin 'faulty_plugin')"

    def error_of(build, kind=ConfigError):
        with pytest.raises(kind) as info:
            build()
        assert "\n" not in info.value.problem and info.value.fix
        assert isinstance(info.value.__cause__, Exception)  # the plugin's own exception, for a Python user
        return info.value.problem

    assert error_of(lambda: Experiment(learner="picky", simulator="line", scenario="far",
                                       scenario_settings={"far": 9.0}).build()) == \
        f"scenario 'far' {source} failed with --scenario-set far=9.0: ValueError: far=9.0 m lies beyond the cup range"
    assert error_of(lambda: Experiment(learner="picky", simulator="line", scenario="flaky").build(), PluginError) == \
        (f"scenario 'flaky' {source} failed to build (called with cup=2.8, cup_range=(2.0, 3.7), seed=0): "
         "RuntimeError: flaky cannot start")
    assert error_of(lambda: Experiment(learner="picky", learner_settings=["step=3"], simulator="line").build()) == \
        f"learner 'picky' {source} failed with --set step=3.0: ValueError: step must be at most 1"
    assert error_of(lambda: Experiment(learner="picky", simulator="line", simulator_settings={"width": 2}).build()) \
        .startswith(f"simulator 'line' {source} failed with --sim-set width=2: KeyError:")
    assert "simulator 'line'" in error_of(lambda: SimulatorSpec("line", {"width": 2}).build())
    # the plugin's own user error passes as it is
    with pytest.raises(ConfigError, match="^far: strict mode is not ready"):
        Experiment(learner="picky", simulator="line", scenario="far", scenario_settings={"strict": True}).build()
    pytest.importorskip("gymnasium")
    from beerpong_core.envs import BeerpongEnv

    assert "--scenario-set far=9.0: ValueError" in error_of(
        lambda: BeerpongEnv(simulator="line", scenario="far", scenario_settings={"far": 9.0}))
    assert "--sim-set width=2: KeyError" in error_of(
        lambda: BeerpongEnv(simulator="line", simulator_settings={"width": 2}))


def test_the_cli_s_simulators_are_built_by_the_shared_helper(faulty_plugin, tmp_path):
    from click.testing import CliRunner

    from beerpong_core.cli import cli
    from beerpong_core.experiment import build_simulator
    from beerpong_core.testing import assert_user_error

    with pytest.raises(BeerpongError, match="simulator 'line' .* failed with --sim-set width=2: KeyError"):
        build_simulator("line", {"width": 2})
    res = CliRunner().invoke(cli, ["learn", "--plugin", "picky", "--sim", "line", "--set", "step=3", "--quiet",
                                   "--rollouts", "1", "--out", str(tmp_path / "r.h5")])
    assert_user_error(res, "learner 'picky' (plugin 'faulty_plugin') failed with --set step=3.0: ValueError: "
                           "step must be at most 1")


# ------------------------------------------------------------------ bp plugins' columns and details
LONG_NAMES = '''
from dataclasses import dataclass
from typing import ClassVar

from beerpong_core.hookspecs import hookimpl
from beerpong_core.learner import BaseLearner


@dataclass(eq=False, repr=False)
class AlwaysOne(BaseLearner):
    name: ClassVar[str] = "always-one-at-a-time"
    std: float = 0.1

    @property
    def batch_size(self) -> int:
        return 1

    def _propose(self, cup_position):
        return self.theta_[None, :]

    def _update(self, rollouts):
        pass


@dataclass(eq=False, repr=False)
class Sized(AlwaysOne):
    name: ClassVar[str] = "sized"
    n_samples: int = 6

    @property
    def batch_size(self) -> int:
        return self.n_samples


@hookimpl
def bp_register_learners(register):
    register("always-one-at-a-time", AlwaysOne, description="one throw per ask")
    register("sized", Sized, description="n_samples throws per ask")
'''


def test_bp_plugins_columns_fit_long_names_and_details_give_the_real_batch_size(tmp_path):
    root = fake_distribution(tmp_path / "site", "beerpong-a-distribution-with-a-long-name", "10.20.30",
                             {"long": "long_names_mod"}, {"long_names_mod": LONG_NAMES})
    res = bp(["plugins"], root)
    assert res.returncode == 0, res.stderr
    rows = json.loads(bp(["plugins", "--json"], root).stdout)["plugins"]
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("  ") and not ln.startswith("   ")]
    assert len(lines) == len(rows) >= 9
    for column in ("distribution", "version", "description"):  # each column starts where it does on every line
        starts = {ln.index(r[column], len(r["name"]) + 2) for ln, r in zip(lines, rows, strict=True)}
        assert len(starts) == 1, (column, res.stdout)
    details = bp(["plugins", "--details"], root)
    assert details.returncode == 0, details.stderr
    text = details.stdout
    assert "batch size 1; capabilities: warm_start" in text.split("always-one-at-a-time", 1)[1].split("\n")[1]
    assert "batch size 6 with the defaults (set by n_samples);" in text.split("  sized ", 1)[1].split("\n")[1]
    if "  cmaes " in text:  # examples/beerpong-cmaes, installed as CONTRIBUTING.md says
        assert "batch size set by popsize and the number of parameters (known after setup);" in \
            text.split("  cmaes ", 1)[1].split("\n")[1]
    assert "set by its hyperparameters" not in text
    data = {r["name"]: r for r in json.loads(bp(["plugins", "--details", "--json"], root).stdout)["plugins"]}
    assert (data["always-one-at-a-time"]["batch_size"], data["always-one-at-a-time"]["batch_size_set_by"]) == (1, [])
    assert (data["sized"]["batch_size"], data["sized"]["batch_size_set_by"]) == (6, ["n_samples"])
    assert (data["osp"]["batch_size"], data["osp"]["batch_size_set_by"]) == (1, [])
    if "cmaes" in data:
        assert (data["cmaes"]["batch_size"], data["cmaes"]["batch_size_set_by"]) == \
            (None, ["popsize", "the number of parameters"])
