"""Parameter vectors given by a user: read from a file, checked, and the cup a file names.

A parameter file (``bp throw --params``, ``bp replay --params``) is one of:

* a JSON list of numbers, or whitespace/comma-separated numbers;
* ``{"parameters": [...]}``, optionally with ``"cup"`` (what ``bp store best``
  prints): the throw at that cup unless another is asked for; or ``bp learn
  --json``'s summary, whose ``policy_parameters`` (the learner's policy) are taken;
* ``{"throws": [{"parameters": [...], "cup_distance": C}, ...]}``
  (``datasets/known_good.json``): the entry for the cup asked for, else the first.

:func:`throw_from_file` reads any of them; :func:`as_parameters` checks a
vector (numbers, length, finite) and :func:`check_bounds` that it lies in the
simulator's bounds, each with a message that names the problem and the fix.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError

__all__ = ["throw_from_file", "as_parameters", "check_bounds", "MAX_FILE_BYTES"]

#: A parameter file is read up to this many bytes (a few numbers; anything longer is not one).
MAX_FILE_BYTES = 1_000_000
#: JSON nested deeper than this is refused before it is parsed (a parameter file is one or two levels deep).
MAX_JSON_DEPTH = 20


def _read(path: str, n_params: int) -> Any:
    """The parsed content of a parameter file (a list, or a dict with ``parameters`` or ``throws``)."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"parameter file {path!r} does not exist", "give the path of a JSON or text file")
    if p.is_dir():
        raise ConfigError(f"parameter file {path!r} is a directory", "give the path of a JSON or text file")
    example = f"write {n_params} numbers, e.g. [1.25, 1.2, 0.0, ...]"
    try:
        raw = p.read_bytes()[:MAX_FILE_BYTES]
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path!r} is not a text file (byte {exc.start} is not UTF-8)",
                          f"{example} as JSON") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {path!r}: {exc.strerror or exc}",
                          "check the path and its permissions") from None
    if not text.strip():
        raise ConfigError(f"parameter file {path!r} is empty", example)
    depth = 0
    for ch in text:  # brackets inside strings count too: a file that deep is no parameter file anyway
        depth += ch in "[{"
        depth -= ch in "]}"
        if depth > MAX_JSON_DEPTH:
            raise ConfigError(f"{path!r} nests JSON more than {MAX_JSON_DEPTH} levels deep: not a parameter file",
                              f'{example} or {{"parameters": [...]}}')
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        try:
            return [float(x) for x in text.replace(",", " ").split()]
        except ValueError:
            raise ConfigError(f"{path!r} is neither JSON nor a list of numbers",
                              f'{example} or {{"parameters": [...]}}') from None


def _pick_throw(data: dict, path: str, cup: float | None) -> tuple[Any, float | None, str]:
    """``(parameters, cup, label)`` of the entry of a ``{"throws": [...]}`` file for ``cup`` (the first without one)."""
    throws = [t for t in data["throws"] if isinstance(t, dict) and "parameters" in t]
    if not throws:
        raise ConfigError(f"{path!r} lists no throws with 'parameters'", 'write {"throws": [{"parameters": [...]}]}')
    if cup is None:
        t = throws[0]
        return t["parameters"], _cup_of(t.get("cup_distance")), f"{path}, entry 0"
    for i, t in enumerate(throws):
        if _cup_of(t.get("cup_distance")) is not None and abs(float(t["cup_distance"]) - cup) < 1e-6:
            return t["parameters"], cup, f"{path}, entry {i}"
    cups = ", ".join(f"{float(t['cup_distance']):g}" for t in throws if _cup_of(t.get("cup_distance")) is not None)
    raise ConfigError(f"{path!r} has no throw for the cup at {cup:g} m", f"use --cup with one of: {cups}")


def _cup_of(value: Any) -> float | None:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value) and value > 0:
        return float(value)
    return None


def throw_from_file(path: str, n_params: int, cup: float | None = None) -> tuple[np.ndarray, float | None, str]:
    """``(parameters (n_params,), cup or None, label)`` from a parameter file (see the module docstring).

    The cup is ``cup`` when given, else the one the file names (None if it names none); the parameters
    are checked with :func:`as_parameters`.
    """
    data = _read(path, n_params)
    label = path
    if isinstance(data, dict) and "parameters" not in data and isinstance(data.get("throws"), list):
        params, file_cup, label = _pick_throw(data, path, cup)
    elif isinstance(data, dict):
        key = "parameters" if "parameters" in data else "policy_parameters"  # bp store best's, bp learn --json's
        if key not in data or data[key] is None:
            raise ConfigError(f"{path!r} holds a JSON object without 'parameters' (or a learner's "
                              "'policy_parameters')", 'write {"parameters": [...]} or a plain JSON list')
        params, file_cup = data[key], _cup_of(data.get("cup"))
        if cup is None and file_cup is not None:
            label = f"{path} (its cup, {file_cup:g} m)"
    else:
        params, file_cup = data, None
    return as_parameters(params, n_params), (cup if cup is not None else file_cup), label


def as_parameters(params: Any, n: int) -> np.ndarray:
    """``params`` as a finite ``(n,)`` float array, or a :class:`ConfigError` saying what is wrong."""
    if isinstance(params, (list, tuple)):
        wrong = [i for i, x in enumerate(params) if isinstance(x, bool) or not isinstance(x, (int, float))]
        if wrong:
            raise ConfigError(f"parameters {wrong} are not numbers (e.g. {str(params[wrong[0]])[:40]!r})",
                              f"give {n} numbers, without quotes: [1.25, 1.2, 0.0, ...]")
    elif not isinstance(params, np.ndarray):
        raise ConfigError(f"the parameters are a {type(params).__name__}, not a list of numbers", f"give {n} numbers")
    try:
        arr = np.asarray(params, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError("the parameters are not numbers (or too large for a float)", f"give {n} numbers") from None
    if arr.shape != (n,):
        raise ConfigError(f"expected {n} parameters, got shape {arr.shape}",
                          f"give {n} numbers, the simulator's parameters in its order (bp plugins --details)")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"parameters {np.flatnonzero(~np.isfinite(arr)).tolist()} are not finite",
                          "replace NaN/inf with finite numbers")
    return arr


def check_bounds(sim: Any, arr: np.ndarray) -> None:
    """A clean error for parameters outside the simulator's bounds (a user's file; a learner never gives them)."""
    low, high = sim.parameter_bounds()
    outside = np.flatnonzero((arr < low) | (arr > high))
    if outside.size:
        i = int(outside[0])
        raise ConfigError(f"parameter {i} = {arr[i]:g} is outside the simulator's bounds [{low[i]:g}, {high[i]:g}]"
                          + (f" (and {outside.size - 1} more)" if outside.size > 1 else ""),
                          "give parameters within the bounds a learner searches (bp plugins lists the simulator)")
