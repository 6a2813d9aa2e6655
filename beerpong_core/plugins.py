"""The plugin manager: loads the ``beerpong`` entry points and collects what they register.

::

    from beerpong_core.plugins import get_registry
    reg = get_registry()
    sim = reg.simulators["drake"].factory()
    learner_cls = reg.learners["power"].factory

Loading is lazy and happens once per process.  A plugin whose import raises,
or that implements a hook no hookspec declares (a misspelt ``bp_register_*``:
what pluggy's ``check_pending`` finds), is skipped with a :class:`PluginWarning`
naming it and the error, and listed in :attr:`Registry.broken`; every other
plugin keeps working.  The same name registered twice under one kind raises a
:class:`~beerpong_core.errors.PluginError` naming both sources.

A registered factory is called with a user's options through
:func:`call_factory`, which turns the plugin's own exception into a one-line
:class:`~beerpong_core.errors.ConfigError` or ``PluginError`` naming the
plugin, the options and the error.
"""

from __future__ import annotations

import importlib.metadata
import sys
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import FrameType, ModuleType
from typing import Any

import pluggy

from . import hookspecs
from .errors import BeerpongError, BeerpongWarning, ConfigError, PluginError

__all__ = ["PluginWarning", "Entry", "Registry", "Lazy", "call_factory", "get_plugin_manager", "get_registry",
           "reset"]

KINDS = ("simulators", "learners", "scenarios", "loggers")


class PluginWarning(BeerpongWarning):
    """A plugin could not be loaded; the rest of beerpong works without it."""


class Lazy:
    """A class or factory named ``"package.module:Name"``, imported on first use.

    Register ``Lazy("my_plugin.learner:MyLearner")`` instead of the class to
    keep ``bp --help`` from importing the learner's dependencies.  Calling it
    calls the class; :meth:`resolve` returns the class itself.
    """

    def __init__(self, target: str) -> None:
        if ":" not in target:
            raise ValueError(f"Lazy target must look like 'package.module:Name', got {target!r}")
        self.target = target
        self._obj: Any = None

    def resolve(self) -> Any:
        """The named object; :class:`PluginError` naming the target if its module or the name is missing."""
        if self._obj is None:
            import importlib

            module, _, name = self.target.partition(":")
            try:
                obj = importlib.import_module(module)
                for part in name.split("."):
                    obj = getattr(obj, part)
            except ImportError as exc:
                raise PluginError(
                    f"{self!r}: module {module!r} does not import ({type(exc).__name__}: {exc})",
                    "install the distribution that provides it, or fix the name in its registration") from None
            except AttributeError:
                raise PluginError(f"{self!r}: module {module!r} has no {name!r}",
                                  "fix the name in the plugin's registration (bp plugins --check finds this)") from None
            self._obj = obj
        return self._obj

    def missing(self) -> str | None:
        """Why :meth:`resolve` would fail, found without importing the target's module; None if it looks fine.

        For ``bp plugins``, which must not import every learner to list it: resolving OSP alone imports scipy
        and took 0.65 s, twice the whole listing (0.35 s).  The module is located with
        :func:`importlib.util.find_spec` (which imports only its parent packages, usually the plugin's own
        module, imported already); the name is looked up in the module when it is imported already, else
        among the top-level definitions and imports of its source, parsed with :mod:`ast` (1-2 ms for a
        small module, 18 ms for OSP's 800 lines; the listing of the built-in learners and the CMA-ES example
        went from 0.351 s to 0.377 s, median of 15 runs on 2 shared cores).  A module that defines names at
        run time (a module ``__getattr__``, a star import, a name set in a loop) or has no Python source is
        taken on trust, and an error the module raises when imported is found only by :meth:`resolve`
        (``bp plugins --details``, ``bp plugins --check``).
        """
        if self._obj is not None:
            return None
        import importlib.util

        module, _, name = self.target.partition(":")
        first = name.split(".")[0]
        loaded = sys.modules.get(module)
        if loaded is not None:
            return None if hasattr(loaded, first) else f"{self!r}: module {module!r} has no {name!r}"
        try:
            spec = importlib.util.find_spec(module)
        except Exception as exc:  # noqa: BLE001 - a parent package that does not import, or a bad name
            return f"{self!r}: module {module!r} does not import ({type(exc).__name__}: {exc})"
        if spec is None:
            return f"{self!r}: module {module!r} does not import (ModuleNotFoundError: No module named {module!r})"
        defined = _top_level_names(spec.origin)
        if defined is None or first in defined:
            return None
        return f"{self!r}: module {module!r} has no {name!r}"

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.resolve()(*args, **kwargs)

    def __repr__(self) -> str:
        return f"Lazy({self.target!r})"


def _top_level_names(origin: str | None) -> set[str] | None:
    """The names a module's source defines or imports at its top level (in ``if``/``try``/``with`` blocks too);
    None when that cannot be known without running it (no ``.py`` source, a module ``__getattr__``, a star import)."""
    import ast

    if not origin or not origin.endswith(".py"):
        return None
    try:
        with open(origin, "rb") as f:
            tree = ast.parse(f.read(), origin)
    except (OSError, SyntaxError, ValueError):
        return None  # resolve() reports what is wrong with it
    names: set[str] = set()
    body = list(tree.body)
    while body:
        node = body.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            if node.name == "__getattr__":
                return None
            names.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            for alias in node.names:
                if alias.name == "*":
                    return None
                names.add(alias.asname or alias.name.split(".")[0])
        elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names.update(n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name))
        elif isinstance(node, (ast.If, ast.Try, ast.With)) or type(node).__name__ == "TryStar":
            for part in ("body", "orelse", "finalbody"):
                body.extend(getattr(node, part, ()))
            for handler in getattr(node, "handlers", ()):
                body.extend(handler.body)
        elif isinstance(node, (ast.For, ast.While, ast.AsyncFor)):
            return None  # names made in a loop: not known without running it
    return names


def resolve(factory: Any) -> Any:
    """The class behind a registered factory (unwraps :class:`Lazy`)."""
    return factory.resolve() if isinstance(factory, Lazy) else factory


def _one_line(text: object, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def call_factory(entry: Entry, options: Mapping[str, Any] | None = None, *, given_as: str = "options",
                 **fixed: Any) -> Any:
    """``entry.factory(**fixed, **options)``: a registered simulator, learner or scenario built with a user's options.

    ``options`` are what the user chose (``--set``, ``--scenario-set``, a simulator's options), named in an
    error as ``given_as``; ``fixed`` are the keywords beerpong itself passes (a scenario's ``cup``,
    ``cup_range`` and ``seed``).  A :class:`~beerpong_core.errors.BeerpongError` the plugin raises passes
    unchanged (it is a user message already).  Any other exception becomes one line naming the plugin
    (its entry point and distribution), the options and the error: a
    :class:`~beerpong_core.errors.ConfigError` when options were given (their values are the likeliest
    cause), a :class:`~beerpong_core.errors.PluginError` when none were (the plugin fails with its
    defaults).  Every place that builds a plugin from the registry calls this.
    """
    options = dict(options or {})
    try:
        return entry.factory(**fixed, **options)
    except BeerpongError:
        raise
    except Exception as exc:  # a plugin's own exception, of whatever type
        raise _factory_error(entry, options, fixed, given_as, exc) from exc


def _factory_error(entry: Entry, options: dict[str, Any], fixed: dict[str, Any], given_as: str,
                   exc: Exception) -> BeerpongError:
    kind = entry.kind[:-1]
    source = f"plugin {entry.plugin!r}"
    if entry.distribution != "(not installed)":
        source += f", {entry.distribution} {entry.version}".rstrip()
    error = f"{type(exc).__name__}: {_one_line(exc)}" if str(exc).strip() else type(exc).__name__
    who = entry.distribution if entry.distribution != "(not installed)" else f"plugin {entry.plugin!r}"
    if options:
        shown = list(options.items())[:4]  # a stored configuration can hold dozens
        given = " ".join(f"{given_as} {k}={_one_line(v, 60)}" for k, v in shown)
        given += f" (and {len(options) - len(shown)} more)" if len(options) > len(shown) else ""
        return ConfigError(f"{kind} {entry.name!r} ({source}) failed with {given}: {error}",
                           f"check the value{'s' if len(options) > 1 else ''} (bp plugins --details lists what "
                           f"{entry.name!r} takes); if {'they are' if len(options) > 1 else 'it is'} valid, the "
                           f"plugin is at fault: report it to the authors of {who}")
    called = f" (called with {', '.join(f'{k}={v!r}' for k, v in fixed.items())})" if fixed else ""
    return PluginError(f"{kind} {entry.name!r} ({source}) failed to build{called}: {error}",
                       f"the plugin fails with its defaults: report it to the authors of {who} (bp plugins --check "
                       f"--only {entry.name} runs its conformance checks), or use another {kind}")


@dataclass(frozen=True)
class Entry:
    """One registered simulator, learner, scenario or logger."""

    kind: str
    name: str
    factory: Callable[..., Any]
    description: str
    plugin: str  # the entry point (or plugin object) that registered it
    distribution: str
    version: str


@dataclass
class Registry:
    simulators: dict[str, Entry] = field(default_factory=dict)
    learners: dict[str, Entry] = field(default_factory=dict)
    scenarios: dict[str, Entry] = field(default_factory=dict)
    loggers: dict[str, Entry] = field(default_factory=dict)
    broken: list[tuple[str, str]] = field(default_factory=list)  # (plugin, error) skipped at load

    def of(self, kind: str) -> dict[str, Entry]:
        return getattr(self, kind)

    def get(self, kind: str, name: str) -> Entry:
        table = self.of(kind)
        if name not in table:
            import difflib

            known = ", ".join(sorted(table)) or "none"
            close = difflib.get_close_matches(name, list(table), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise PluginError(f"no {kind[:-1]} named {name!r} is registered (known: {known})",
                              f"{hint}check the spelling, or install the plugin that provides it "
                              "(`bp plugins` lists them)")
        return table[name]


_state: dict[str, Any] = {}


def _source_of(plugin: object, pm: pluggy.PluginManager) -> tuple[str, str, str]:
    name = pm.get_name(plugin) or str(getattr(plugin, "__name__", repr(plugin)))
    dist = _state.get("dists", {}).get(name)
    if dist is None:
        return name, "(not installed)", ""
    return name, dist[0], dist[1]


def _collect(pm: pluggy.PluginManager) -> Registry:
    registry = Registry()
    for kind in KINDS:
        hook = getattr(pm.hook, f"bp_register_{kind}")
        for impl in hook.get_hookimpls():
            plugin_name, dist, version = _source_of(impl.plugin, pm)
            table = registry.of(kind)

            def register(name: str, factory: Callable[..., Any], *, description: str = "",
                         _kind=kind, _table=table, _src=(plugin_name, dist, version)) -> None:
                if not isinstance(name, str) or not name:
                    raise PluginError(f"plugin {_src[0]!r} registered a {_kind[:-1]} with a bad name {name!r}")
                if name in _table:
                    old = _table[name]
                    raise PluginError(
                        f"the {_kind[:-1]} name {name!r} is registered twice: by plugin {old.plugin!r} "
                        f"({old.distribution} {old.version}) and by plugin {_src[0]!r} ({_src[1]} {_src[2]})",
                        "uninstall one of the two distributions, or rename one of the registrations")
                _table[name] = Entry(_kind, name, factory, description, *_src)

            try:
                impl.function(register)
            except PluginError:
                raise
            except Exception as exc:  # noqa: BLE001 - a broken plugin must not break beerpong
                _warn(f"beerpong plugin {plugin_name!r} failed in bp_register_{kind}: {type(exc).__name__}: {exc}")
                registry.broken.append((plugin_name, f"{type(exc).__name__}: {exc}"))
    return registry


def _load_entry_points(pm: pluggy.PluginManager) -> list[tuple[str, str]]:
    broken = []
    dists: dict[str, tuple[str, str]] = {}
    for ep in sorted(importlib.metadata.entry_points(group=hookspecs.PROJECT), key=lambda e: e.name):
        if pm.get_plugin(ep.name) is not None or pm.is_blocked(ep.name):
            continue
        try:
            module = ep.load()
        except Exception as exc:  # noqa: BLE001 - ImportError, SyntaxError, anything: warn and go on
            _warn(f"beerpong plugin {ep.name!r} ({ep.value}) could not be loaded: {type(exc).__name__}: {exc}")
            broken.append((ep.name, f"{type(exc).__name__}: {exc}"))
            continue
        if not _register(pm, module, ep.name, broken):
            continue
        if ep.dist is not None:
            dists[ep.name] = (ep.dist.name, ep.dist.version)
    _state["dists"] = dists
    return broken


_HOOK_FIX = "rename the function to one of the hooks in beerpong_core.hookspecs"


def _warn(message: str) -> None:
    """A :class:`PluginWarning` attributed to the first caller outside beerpong_core and pluggy (a user's own
    line, not this module's: Python prints the source line a warning is attributed to).  ``bp`` prints it as
    one line without any (cli.py)."""
    level = 1
    frame: FrameType | None = sys._getframe(0)
    while frame is not None and frame.f_globals.get("__name__", "").split(".")[0] in ("beerpong_core", "pluggy"):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, PluginWarning, stacklevel=level)


def _skip(label: str, error: str, broken: list[tuple[str, str]]) -> None:
    _warn(f"beerpong plugin {label!r} is skipped: {error}")
    broken.append((label, error))


def _register(pm: pluggy.PluginManager, plugin: object, name: str | None, broken: list[tuple[str, str]]) -> bool:
    """``pm.register``; a hook implementation whose arguments the hook does not have skips the plugin as broken."""
    try:
        pm.register(plugin, name=name)
    except pluggy.PluginValidationError as exc:
        label = name or str(getattr(plugin, "__name__", repr(plugin)))
        _skip(label, f"{_one_line(exc)}; fix: give the function the hook's arguments (beerpong_core.hookspecs)", broken)
        return False
    return True


def _drop_unknown_hooks(pm: pluggy.PluginManager) -> list[tuple[str, str]]:
    """Unregister, as broken, every plugin implementing a hook that no hookspec declares (a misspelt name).

    What pluggy's ``check_pending`` raises for, but for the one plugin only: the others keep working.
    """
    import difflib

    hooks = {name: hook for name, hook in vars(pm.hook).items() if not name.startswith("_")}
    known = sorted(name for name, hook in hooks.items() if hook.has_spec())
    unknown: dict[int, tuple[object, list[str]]] = {}
    for name, hook in sorted(hooks.items()):
        if hook.has_spec():
            continue
        for impl in hook.get_hookimpls():
            if not impl.optionalhook:
                unknown.setdefault(id(impl.plugin), (impl.plugin, []))[1].append(name)
    broken: list[tuple[str, str]] = []
    for plugin, names in unknown.values():
        label = pm.get_name(plugin) or repr(plugin)
        module = getattr(plugin, "__name__", type(plugin).__name__)
        pm.unregister(plugin)
        hints = []
        for n in names:
            close = difflib.get_close_matches(n, known, n=1)
            hints.append(f"{n!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        where = "" if module == label else f" in {module}"
        _skip(label, f"unknown hook{'s' if len(names) > 1 else ''} {', '.join(hints)}{where}; fix: {_HOOK_FIX} "
                     f"({', '.join(known)})", broken)
    return broken


def get_plugin_manager(extra_plugins: Iterable[ModuleType | object] = ()) -> pluggy.PluginManager:
    """The process's plugin manager, with every entry point loaded (cached)."""
    if "pm" not in _state:
        pm = pluggy.PluginManager(hookspecs.PROJECT)
        pm.add_hookspecs(hookspecs)
        broken = _load_entry_points(pm)
        for plugin in extra_plugins:
            _register(pm, plugin, None, broken)
        broken += _drop_unknown_hooks(pm)
        try:
            pm.check_pending()  # nothing is pending now: the plugins that were are unregistered
        except pluggy.PluginValidationError as exc:
            raise PluginError(f"a beerpong plugin implements an unknown hook: {_one_line(exc)}", _HOOK_FIX) from None
        _state["pm"] = pm
        _state["broken"] = broken
    return _state["pm"]


def get_registry(extra_plugins: Iterable[ModuleType | object] = ()) -> Registry:
    """Everything the plugins registered (cached per process; :func:`reset` clears it)."""
    if "registry" not in _state:
        pm = get_plugin_manager(extra_plugins)
        registry = _collect(pm)
        registry.broken[:0] = _state.get("broken", [])
        _state["registry"] = registry
    return _state["registry"]


def reset() -> None:
    """Forget the loaded plugins (tests use this)."""
    _state.clear()
