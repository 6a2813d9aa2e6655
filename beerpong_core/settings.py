"""Settings of plugins: checked against what a plugin declares, and typed (the one place they are read).

A learner declares its hyperparameters (``hyperparameters``: name -> type), a
scenario and a simulator factory their ``options`` (name -> type).  A setting
arrives as a Python value (the API, a stored run spec) or as text (``bp learn
--set kappa=1.5``, ``--scenario-set every=5``, ``--sim-set air_drag=true``);
:func:`check_settings` refuses a name the plugin does not declare (naming the
closest one) and a value of the wrong type, and turns text into the declared
type.  Types read from text: ``bool`` (true/false, yes/no, on/off, 1/0),
``int``, ``float`` (finite), ``str``, ``X | None`` (also ``none``), and any
other type as JSON (a tuple or list ``[0.0, 1.2, 0.0]``, a dataclass as an
object ``{"restitution": 0.8, "friction": 0.3}``).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import numbers
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any

from .errors import ConfigError

__all__ = ["check_settings", "parse_settings", "setting_text", "type_name"]


def type_name(kind: Any) -> str:
    """``float``, ``int``, ``float or none``: how a declared type reads in messages."""
    if _is_union(kind):
        return " or ".join("none" if a is type(None) else type_name(a) for a in typing.get_args(kind))
    if typing.get_origin(kind) is not None:
        return str(kind).replace("typing.", "")
    return getattr(kind, "__name__", str(kind))


def _is_union(kind: Any) -> bool:
    return typing.get_origin(kind) in (typing.Union, types.UnionType)


_EXAMPLES = {int: "10", float: "0.5", bool: "true", str: "VALUE"}


def setting_text(value: Any) -> str:
    """A setting's value as ``--set KEY=VALUE`` takes it (the inverse of the parsing below): JSON for lists and
    objects, ``none`` for None, ``true``/``false`` for booleans."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    return json.dumps(value) if isinstance(value, (list, tuple, dict)) else str(value)


def _parse_value(key: str, text: str, kind: Any, option: str) -> Any:
    if _is_union(kind):
        args = typing.get_args(kind)
        if type(None) in args and text.strip().lower() in ("none", "null", ""):
            return None
        others = [a for a in args if a is not type(None)]
        if len(others) == 1:
            return _parse_value(key, text, others[0], option)
        raise ConfigError(f"{option} {key}: its type {type_name(kind)} cannot be given on the command line",
                          "set it from Python instead")
    try:
        if kind is bool:
            low = text.strip().lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if kind is int:
            return int(text)
        if kind is float:
            value = float(text)
            if not math.isfinite(value):
                raise ValueError(text)
            return value
        if kind is str:
            return text
        value = json.loads(text)
        if not _fits(value, kind):
            raise ValueError(text)
        return value
    except (TypeError, ValueError):
        example = _EXAMPLES.get(kind, "[...]" if typing.get_origin(kind) in (tuple, list) else "{...}")
        raise ConfigError(f"{option} {key}={text}: expected a value of type {type_name(kind)}",
                          f"give {key} a {type_name(kind)}, e.g. {option} {key}={example}") from None


def _fits(value: Any, kind: Any) -> bool:
    """Whether ``value`` is of the declared ``kind`` (a JSON list for a tuple, a JSON object for a dataclass)."""
    if kind is Any or kind is None:
        return True
    if _is_union(kind):
        return any(_fits(value, a) for a in typing.get_args(kind))
    if kind is type(None):
        return value is None
    if kind is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool)
    origin = typing.get_origin(kind)
    if origin in (tuple, list):
        args = [a for a in typing.get_args(kind) if a is not Ellipsis]
        if not isinstance(value, (tuple, list)):
            return False
        if origin is tuple and args and Ellipsis not in typing.get_args(kind) and len(value) != len(args):
            return False
        return all(_fits(v, args[min(i, len(args) - 1)]) for i, v in enumerate(value)) if args else True
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):
        return isinstance(value, (kind, Mapping))
    if isinstance(kind, type):
        return isinstance(value, kind)
    return True


def _unknown(key: str, declared: Mapping[str, Any], owner: str, what: str) -> ConfigError:
    known = ", ".join(f"{k} ({type_name(t)})" for k, t in declared.items()) or "none"
    close = difflib.get_close_matches(key, list(declared), n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return ConfigError(f"{owner} has no {what} {key!r}", f"{hint}use one of: {known}")


def parse_settings(items: Sequence[str], declared: Mapping[str, Any], owner: str, *, option: str = "--set",
                   what: str = "hyperparameter") -> dict[str, Any]:
    """``["key=value", ...]`` -> typed keyword arguments, checked against ``declared`` (name -> type).

    ``option`` names the command-line option in messages (``--set``,
    ``--scenario-set``) and ``what`` the kind of setting.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{option} {item!r} is not of the form key=value", f"write {option} key=value")
        if key not in declared:
            raise _unknown(key, declared, owner, what)
        if key in out:
            raise ConfigError(f"{option} {key} is given twice", f"give each {what} once (keep one of the values)")
        out[key] = _parse_value(key, value, declared[key], option)
    return out


def check_settings(settings: Mapping[str, Any] | Sequence[str], declared: Mapping[str, Any], owner: str, *,
                   what: str = "hyperparameter", option: str = "--set") -> dict[str, Any]:
    """Settings given as Python values, as text values, or as ``key=value`` strings, checked against
    ``declared`` (name -> type) and typed."""
    if isinstance(settings, (list, tuple)):
        return parse_settings(settings, declared, owner, option=option, what=what)
    out = {}
    # anything but a list or tuple is read as a mapping (dict() refuses what is not one)
    for key, value in dict(typing.cast(Mapping[str, Any], settings)).items():
        if key not in declared:
            raise _unknown(key, declared, owner, what)
        kind = declared[key]
        if isinstance(value, str) and kind is not str:  # text, as a command line or a KEY=VALUE file gives it
            value = _parse_value(key, value, kind, option)
        elif not _fits(value, kind):
            raise ConfigError(f"{owner}: {what} {key}={value!r} is not of type {type_name(kind)}",
                              f"give {key} a {type_name(kind)}")
        out[key] = value
    return out
