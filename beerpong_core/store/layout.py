"""The store's layout as data: schema version, the datasets of a run, the codes of its enums.

What ``docs/store-format.md`` specifies item by item: :data:`SCHEMA_VERSION`,
:data:`FORMAT`, every dataset of a run (``_COLUMNS``: table, dtype, shape,
units, meaning), the integer codes of ``status`` and ``bounces_body``
(:data:`STATUS_NAMES`, :data:`BODY_NAMES`), the bookkeeping datasets and the
JSON-valued run attributes; with the helpers that encode attributes as JSON,
hash a configuration (:func:`config_hash`), name runs and check a schema version.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from .. import __version__
from ..errors import StoreError
from ..rollout import BODIES, STATUSES


#: Version of the layout described in docs/store-format.md.
SCHEMA_VERSION = 1

#: Value of the root attribute ``format`` that marks a beerpong store.
FORMAT = "beerpong-rollouts"

#: HDF5 format bounds: SWMR needs at least the 1.10 format; a lower bound of
#: "v110" (not "latest") keeps files readable by HDF5 1.10+ tools such as HDFView.
_LIBVER = ("v110", "latest")

# Integer codes of ``status`` and ``bounces_body``: the index in these tuples.
# The first entries are frozen (files written with them must keep decoding);
# names added to rollout.STATUSES / BODIES later get the next free codes.  The
# mapping is also written into each file, and readers decode with the file's.
_FROZEN_STATUSES = ("ok", "no_release", "joint_limit", "solver_failed", "invalid_parameters")
_FROZEN_BODIES = ("table", "cup_bottom", "cup_wall", "cup_rim", "floor", "other")

#: Status names in code order: ``STATUS_NAMES[code]``.
STATUS_NAMES: tuple[str, ...] = _FROZEN_STATUSES + tuple(s for s in STATUSES if s not in _FROZEN_STATUSES)
#: Bounce body names in code order: ``BODY_NAMES[code]``.
BODY_NAMES: tuple[str, ...] = _FROZEN_BODIES + tuple(b for b in BODIES if b not in _FROZEN_BODIES)
_STATUS_CODE = {name: code for code, name in enumerate(STATUS_NAMES)}
_BODY_CODE = {name: code for code, name in enumerate(BODY_NAMES)}

_RUN_PREFIX = "run-"


@dataclass(frozen=True)
class _Column:
    """One dataset of a run: its table, dtype, trailing shape, units and meaning."""

    name: str
    table: str  # "rollout" (one row per rollout), "bounce", "trajectory" or "flags" (flat tables)
    dtype: Any
    tail: tuple[int, ...]  # trailing shape; _P stands for the run's n_params
    units: str
    description: str


_P = -1
_STATUS_DTYPE = h5py.enum_dtype({name: code for code, name in enumerate(STATUS_NAMES)}, basetype="u1")
_BODY_DTYPE = h5py.enum_dtype({name: code for code, name in enumerate(BODY_NAMES)}, basetype="u1")

_COLUMNS: tuple[_Column, ...] = (
    _Column("parameters", "rollout", "f8", (_P,), "policy-defined",
            "policy parameter vector of the rollout (layout: beerpong_core.dmp)"),
    _Column("cup_position", "rollout", "f8", (3,), "m",
            "world position of the centre of the cup's bottom; [1] (y) is the cup distance"),
    _Column("reward", "rollout", "f8", (), "1", "reward exp(-10 * delta); 0 with fewer than two bounces"),
    _Column("delta", "rollout", "f8", (), "m^2",
            "dist2_bottom + 0.1 * dist2_mid + 0.1 * dist2_top; NaN with fewer than two bounces"),
    _Column("dist2_bottom", "rollout", "f8", (), "m^2",
            "minimal squared distance ball centre - cup bottom centre around the second bounce; NaN if none"),
    _Column("dist2_mid", "rollout", "f8", (), "m^2",
            "minimal squared distance ball centre - cup middle centre around the second bounce; NaN if none"),
    _Column("dist2_top", "rollout", "f8", (), "m^2",
            "minimal squared distance ball centre - cup top centre around the second bounce; NaN if none"),
    _Column("d2", "rollout", "f8", (), "m",
            "derived, for convenience: y of the second bounce, NaN with fewer than two bounces"),
    _Column("n_bounces", "rollout", "i4", (), "count",
            "number of bounces; rows bounce_start .. bounce_start + n_bounces - 1 of bounces_*"),
    _Column("bounce_start", "rollout", "i8", (), "row index", "first row of this rollout in bounces_*"),
    _Column("success", "rollout", np.bool_, (), "bool",
            "the game's rule (one table bounce, then only the cup, in the cup at the end), on a safe throw"),
    _Column("status", "rollout", _STATUS_DTYPE, (), "code",
            "outcome status: HDF5 enum, names in code order in attribute 'codes'"),
    _Column("release_time", "rollout", "f8", (), "s", "episode time of ball release; NaN if never released"),
    _Column("release_position", "rollout", "f8", (3,), "m", "ball centre at release; NaN if never released"),
    _Column("release_velocity", "rollout", "f8", (3,), "m/s", "ball velocity at release; NaN if never released"),
    _Column("final_position", "rollout", "f8", (3,), "m", "ball centre when the episode ended"),
    _Column("end_time", "rollout", "f8", (), "s", "episode time when simulation stopped"),
    _Column("peak_torque_ratio", "rollout", "f8", (), "1",
            "peak |commanded torque| / limit over the active joints until release; NaN: not measured"),
    _Column("saturated_time", "rollout", "f8", (), "s",
            "time until release during which a commanded torque exceeded its limit; NaN: not measured"),
    _Column("flags_start", "rollout", "i8", (), "byte index", "first byte of this rollout's flags in flags_json"),
    _Column("flags_len", "rollout", "i8", (), "bytes", "length of this rollout's flags JSON in flags_json"),
    _Column("iteration", "rollout", "i8", (), "index", "learner update index the rollout belongs to"),
    _Column("sample", "rollout", "i8", (), "index", "index of the rollout within its batch"),
    _Column("traj_start", "rollout", "i8", (), "row index",
            "first row of this rollout in trajectory; -1 when no trajectory was recorded"),
    _Column("traj_len", "rollout", "i8", (), "rows", "number of trajectory rows of this rollout (0: none)"),
    _Column("bounces_time", "bounce", "f8", (), "s", "flat bounce table: episode time of first contact"),
    _Column("bounces_position", "bounce", "f8", (3,), "m", "flat bounce table: ball centre at contact"),
    _Column("bounces_body", "bounce", _BODY_DTYPE, (), "code",
            "flat bounce table: body hit, HDF5 enum, names in code order in attribute 'codes'"),
    _Column("trajectory", "trajectory", "f4", (4,), "s, m, m, m",
            "flat ball trajectories after release, rows [t, x, y, z]; gzip-compressed"),
    _Column("flags_json", "flags", "u1", (), "ASCII bytes",
            "flat byte table: each rollout's flags as a JSON list of strings (ASCII, \\u-escaped)"),
)
_COLUMN = {c.name: c for c in _COLUMNS}
# Columns added to schema version 1 after its first files were written (beerpong-core 0.2): a run without
# them reads as NaN there; every other column is required.
_ADDED_COLUMNS = ("peak_torque_ratio", "saturated_time")
_ROLLOUT_COLUMNS = tuple(c for c in _COLUMNS if c.table == "rollout")
_CHUNK_ROWS = {"rollout": 128, "bounce": 256, "trajectory": 4096, "flags": 4096}
_TABLE_ROWS = {
    "rollout": "one row per rollout",
    "bounce": "flat table, rows located by bounce_start / n_bounces",
    "trajectory": "flat table, rows located by traj_start / traj_len",
    "flags": "flat table, bytes located by flags_start / flags_len",
}
# Bookkeeping datasets (shape (1,)): not rollout data.
_N_COMPLETE = "n_complete"
_CLOSED = "closed"
_ERROR = "error"  # (k,) uint8: the message of the error that ended the run (added in beerpong-core 0.2)
_CLOSED_NORMALLY, _ENDED_BY_ERROR = 1, 2
# Run attributes holding JSON text.
_JSON_ATTRS = ("learner_params", "scenario_config", "simulator_config", "extra")


# ------------------------------------------------------------------ small helpers
def _json_default(obj: Any) -> Any:
    """Make numpy scalars/arrays, mappings and paths JSON-serialisable."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Mapping):
        return dict(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _to_json(value: Any, what: str, *, compact: bool = False) -> str:
    """``value`` as JSON text, or a StoreError naming ``what``."""
    try:
        if compact:
            return json.dumps(value, sort_keys=True, separators=(",", ":"), default=_json_default)
        return json.dumps(value, sort_keys=True, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise StoreError(
            f"{what} cannot be stored as JSON: {exc}",
            f"pass only numbers, strings, booleans, None, lists and dicts with string keys in {what}",
        ) from None


def config_hash(config: Mapping[str, Any]) -> str:
    """A stable 16-hex-digit hash of a configuration mapping.

    The first 16 hex digits of the SHA-256 of
    ``json.dumps(config, sort_keys=True, separators=(",", ":"))``; numpy
    scalars and arrays hash like the equivalent Python numbers and lists.
    """
    text = _to_json(config, "the configuration", compact=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _attr_str(value: Any) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def _run_id(index: int) -> str:
    return f"{_RUN_PREFIX}{index:04d}"


def _run_index(run_id: str) -> int | None:
    """4 for "run-0004"; None for a name that is not a run id."""
    if not run_id.startswith(_RUN_PREFIX):
        return None
    digits = run_id[len(_RUN_PREFIX):]
    return int(digits) if digits.isdigit() else None


def _check_schema(value: Any, where: str) -> int:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise StoreError(
            f"{where} has schema_version {value!r}: not a version this store format ever had "
            f"(an integer from 1 to {SCHEMA_VERSION})",
            "the file's attributes were changed or damaged; restore it from a copy",
        )
    version = value
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"{where} uses rollout-store schema version {version}; this beerpong-core {__version__} "
            f"reads versions up to {SCHEMA_VERSION}",
            "upgrade beerpong-core (pip install -U beerpong-core)",
        )
    return version
