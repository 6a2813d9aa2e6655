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
from beerpong_core.errors import PluginError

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
def test_misspelt_hook_is_a_plugin_error(fresh_plugins):
    typo = module_from("typo_plugin", """
        from beerpong_core.hookspecs import hookimpl

        @hookimpl
        def bp_register_learnerz(register):
            register("never", object)
    """)
    with pytest.raises(PluginError) as info:
        fresh_plugins.get_plugin_manager(extra_plugins=[typo])
    assert "bp_register_learnerz" in str(info.value)
    assert info.value.fix and "hookspecs" in info.value.fix


def test_misspelt_hook_in_an_installed_plugin_is_reported_by_bp(tmp_path):
    root = fake_distribution(tmp_path / "site", "beerpong-typo", "1.0", {"typo": "typo_plugin_mod"}, {
        "typo_plugin_mod": """
            from beerpong_core.hookspecs import hookimpl

            @hookimpl
            def bp_register_learnerz(register):
                pass
        """})
    # an error where the registry is needed ...
    res = bp(["plugins"], root)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "Error:" in res.stderr and "bp_register_learnerz" in res.stderr and "typo_plugin_mod" in res.stderr
    assert "fix:" in res.stderr and "Traceback" not in res.stderr
    # ... a warning for --help, which must keep working
    res = bp(["--help"], root)
    assert res.returncode == 0 and "throw" in res.stdout
    assert "warning:" in res.stderr and "bp_register_learnerz" in res.stderr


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
                   "plugin": "thirdparty", "description": "a third-party scenario"}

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


def test_a_lazy_target_that_does_not_exist_is_listed_then_a_clean_error_and_a_failed_check(tmp_path):
    root = fake_distribution(tmp_path / "site", "beerpong-ghost", "0.1", {"ghost": "ghost_mod"}, {"ghost_mod": GHOST})
    listed = bp(["plugins"], root)
    assert listed.returncode == 0 and "ghost" in listed.stdout  # registering is cheap: nothing is imported yet
    learn = bp(["learn", "--plugin", "ghost", "--rollouts", "1", "--out", str(tmp_path / "g.h5"), "--quiet"], root)
    assert learn.returncode == 2, learn.stderr
    assert "Lazy('ghost_mod:NoSuchLearner'): module 'ghost_mod' has no 'NoSuchLearner'" in learn.stderr
    assert "Traceback" not in learn.stderr and not (tmp_path / "g.h5").exists()
    check = bp(["plugins", "--check", "--only", "ghost"], root)
    assert check.returncode == 1
    assert "FAIL  learner   ghost      resolves" in check.stdout and "NoSuchLearner" in check.stdout
    details = bp(["plugins", "--details"], root)
    assert details.returncode == 0 and "cannot import" in details.stdout
