"""The plugin manager: loads the ``beerpong`` entry points and collects what they register.

::

    from beerpong_core.plugins import get_registry
    reg = get_registry()
    sim = reg.simulators["drake"].factory()
    learner_cls = reg.learners["power"].factory

Loading is lazy and happens once per process.  A plugin whose import raises
is skipped with a :class:`PluginWarning` naming the entry point and the
error.  A hook implementation that matches no hook raises (pluggy's
``check_pending``).  The same name registered twice under one kind raises a
:class:`~beerpong_core.errors.PluginError` naming both sources.
"""

from __future__ import annotations

import importlib.metadata
import warnings
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, Callable, Iterable

import pluggy

from . import hookspecs
from .errors import PluginError

__all__ = ["PluginWarning", "Entry", "Registry", "Lazy", "get_plugin_manager", "get_registry", "reset"]

KINDS = ("simulators", "learners", "scenarios")


class PluginWarning(UserWarning):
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
                raise PluginError(f"{self!r}: module {module!r} does not import ({type(exc).__name__}: {exc})",
                                  "install the distribution that provides it, or fix the name in its registration") from None
            except AttributeError:
                raise PluginError(f"{self!r}: module {module!r} has no {name!r}",
                                  "fix the name in the plugin's registration (bp plugins --check finds this)") from None
            self._obj = obj
        return self._obj

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.resolve()(*args, **kwargs)

    def __repr__(self) -> str:
        return f"Lazy({self.target!r})"


def resolve(factory: Any) -> Any:
    """The class behind a registered factory (unwraps :class:`Lazy`)."""
    return factory.resolve() if isinstance(factory, Lazy) else factory


@dataclass(frozen=True)
class Entry:
    """One registered simulator, learner or scenario."""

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
                              f"{hint}check the spelling, or install the plugin that provides it (`bp plugins` lists them)")
        return table[name]


_state: dict[str, Any] = {}


def _source_of(plugin: object, pm: pluggy.PluginManager) -> tuple[str, str, str]:
    name = pm.get_name(plugin) or getattr(plugin, "__name__", repr(plugin))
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
            except Exception as exc:  # a broken plugin must not break beerpong
                warnings.warn(f"beerpong plugin {plugin_name!r} failed in bp_register_{kind}: "
                              f"{type(exc).__name__}: {exc}", PluginWarning, stacklevel=2)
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
        except Exception as exc:  # ImportError, SyntaxError, anything: warn and go on
            warnings.warn(f"beerpong plugin {ep.name!r} ({ep.value}) could not be loaded: "
                          f"{type(exc).__name__}: {exc}", PluginWarning, stacklevel=2)
            broken.append((ep.name, f"{type(exc).__name__}: {exc}"))
            continue
        pm.register(module, name=ep.name)
        if ep.dist is not None:
            dists[ep.name] = (ep.dist.name, ep.dist.version)
    _state["dists"] = dists
    return broken


def get_plugin_manager(extra_plugins: Iterable[ModuleType | object] = ()) -> pluggy.PluginManager:
    """The process's plugin manager, with every entry point loaded (cached)."""
    if "pm" not in _state:
        pm = pluggy.PluginManager(hookspecs.PROJECT)
        pm.add_hookspecs(hookspecs)
        broken = _load_entry_points(pm)
        for plugin in extra_plugins:
            pm.register(plugin)
        try:
            pm.check_pending()
        except pluggy.PluginValidationError as exc:
            raise PluginError(f"a beerpong plugin implements an unknown hook: {exc}",
                              "rename the function to one of the hooks in beerpong_core.hookspecs") from None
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
