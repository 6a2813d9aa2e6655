"""The store's layout as data: schema version, the datasets of a run, the codes of its enums.

What ``docs/store-format.md`` specifies item by item: :data:`SCHEMA_VERSION`,
:data:`FORMAT`, every dataset of a run (:data:`COLUMNS`: table, dtype, shape,
units, meaning, role; made by :func:`columns_of` from the fields of
:class:`~beerpong_core.rollout.Rollout`, so a field added there is a column
here), the integer codes of ``status`` and ``bounces_body``
(:data:`STATUS_NAMES`, :data:`BODY_NAMES`), the bookkeeping datasets
(:data:`BOOKKEEPING`), the filters (:func:`dataset_options`) and the
JSON-valued run attributes; with the helpers that encode attributes as JSON,
hash a configuration (:func:`config_hash`), name runs and check a schema version.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import h5py
import numpy as np

from .. import __version__
from ..errors import StoreError
from ..rollout import BODIES, FIELD_KINDS, STATUSES, Rollout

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
class Column:
    """One dataset of a run: its table, dtype, trailing shape, units, meaning and role.

    ``role`` says where its values come from: ``field`` (the :class:`~beerpong_core.rollout.Rollout` field of the
    same name, written and read back), ``derived`` (a property of the record, written for readers of the file,
    not read back: the record derives it), ``locator`` (where a rollout's rows of a flat table are), ``context``
    (the ``iteration`` and ``sample`` given to ``append``) or ``flat`` (a flat table of ragged data).
    """

    name: str
    table: str  # "rollout" (one row per rollout), "bounce", "trajectory" or "flags" (flat tables)
    dtype: Any
    tail: tuple[int, ...]  # trailing shape; _P stands for the run's n_params
    units: str
    description: str
    role: str = "field"
    added: bool = False  # joined schema version 1 after its first files: a run without it reads as the default
    codes: tuple[str, ...] | None = None  # an enum's names in code order (the file's own are in its 'codes')


_P = -1
_STATUS_DTYPE = h5py.enum_dtype({name: code for code, name in enumerate(STATUS_NAMES)}, basetype="u1")
_BODY_DTYPE = h5py.enum_dtype({name: code for code, name in enumerate(BODY_NAMES)}, basetype="u1")

# The columns of the ragged fields and of the append's arguments: what the store adds to the record's fields.
_RAGGED: dict[str, tuple[Column, ...]] = {
    "bounces": (
        Column("d2", "rollout", "f8", (), "m", "derived, for convenience: y of the second bounce, NaN with fewer "
               "than two bounces", "derived"),
        Column("n_bounces", "rollout", "i4", (), "count",
               "number of bounces; rows bounce_start .. bounce_start + n_bounces - 1 of bounces_*", "derived"),
        Column("bounce_start", "rollout", "i8", (), "row index", "first row of this rollout in bounces_*", "locator"),
        Column("bounces_time", "bounce", "f8", (), "s", "flat bounce table: episode time of first contact", "flat"),
        Column("bounces_position", "bounce", "f8", (3,), "m", "flat bounce table: ball centre at contact", "flat"),
        Column("bounces_body", "bounce", _BODY_DTYPE, (), "code",
               "flat bounce table: body hit, HDF5 enum, names in code order in attribute 'codes'", "flat",
               codes=BODY_NAMES),
    ),
    "flags": (
        Column("flags_start", "rollout", "i8", (), "byte index", "first byte of this rollout's flags in flags_json",
               "locator"),
        Column("flags_len", "rollout", "i8", (), "bytes", "length of this rollout's flags JSON in flags_json",
               "locator"),
        Column("flags_json", "flags", "u1", (), "ASCII bytes",
               "flat byte table: each rollout's flags as a JSON list of strings (ASCII, \\u-escaped)", "flat"),
    ),
    "trajectory": (
        Column("traj_start", "rollout", "i8", (), "row index",
               "first row of this rollout in trajectory; -1 when no trajectory was recorded", "locator"),
        Column("traj_len", "rollout", "i8", (), "rows", "number of trajectory rows of this rollout (0: none)",
               "locator"),
        Column("trajectory", "trajectory", "f4", (4,), "s, m, m, m",
               "flat ball trajectories after release, rows [t, x, y, z]; gzip-compressed", "flat"),
    ),
}
_CONTEXT = (
    Column("iteration", "rollout", "i8", (), "index", "learner update index the rollout belongs to", "context"),
    Column("sample", "rollout", "i8", (), "index", "index of the rollout within its batch", "context"),
)
_NUMBER_TAILS = {"number": (), "vector3": (3,), "vector": (_P,)}


def columns_of(record: type = Rollout) -> tuple[Column, ...]:
    """The datasets of a run that stores ``record`` objects: one per field (in field order), the ragged fields' flat
    tables and locators, and the append's context.  The only list of the store's columns."""
    out: list[Column] = []
    for f in dataclasses.fields(record):
        kind, added = f.metadata.get("kind"), f.metadata.get("added")
        # a field of a kind the store keeps is made by rollout._field, which gives it units and a doc
        units: str = f.metadata.get("units", "")
        doc: str = f.metadata.get("doc", "")
        if kind in _NUMBER_TAILS:
            out.append(Column(f.name, "rollout", "f8", _NUMBER_TAILS[kind], units, doc, added=bool(added)))
        elif kind == "flag":
            out.append(Column(f.name, "rollout", np.bool_, (), units, doc, added=bool(added)))
        elif kind == "status":
            out.append(Column(f.name, "rollout", _STATUS_DTYPE, (), units, doc, added=bool(added), codes=STATUS_NAMES))
        elif kind in _RAGGED:
            out.extend(_RAGGED[kind])
        else:
            raise TypeError(f"{record.__name__}.{f.name}: the store keeps no field of kind {kind!r} "
                            f"(one of {', '.join(FIELD_KINDS)})")
    return (*out, *_CONTEXT)


#: Every dataset of a run that holds rollouts, in table order.
COLUMNS: tuple[Column, ...] = columns_of(Rollout)
# Columns a run written before they existed lacks (read as the field's default); every other column is required.
_ADDED_COLUMNS = tuple(c.name for c in COLUMNS if c.added)
#: The datasets with one row per rollout.
ROLLOUT_COLUMNS = tuple(c for c in COLUMNS if c.table == "rollout")
#: The record's fields a run stores as one per-rollout dataset each (the others are ragged).
FIELD_COLUMNS = tuple(c for c in ROLLOUT_COLUMNS if c.role == "field")
#: The columns :meth:`StoreReader.arrays` returns (with ``run`` and ``index``).
ARRAY_COLUMNS = tuple(c for c in ROLLOUT_COLUMNS if c.role in ("field", "derived", "context"))
_CHUNK_ROWS = {"rollout": 128, "bounce": 256, "trajectory": 4096, "flags": 4096}
_TABLE_ROWS = {
    "rollout": "one row per rollout",
    "bounce": "flat table, rows located by bounce_start / n_bounces",
    "trajectory": "flat table, rows located by traj_start / traj_len",
    "flags": "flat table, bytes located by flags_start / flags_len",
}
# Bookkeeping datasets: not rollout data.
_N_COMPLETE = "n_complete"  # (1,) int64
_CLOSED = "closed"  # (1,) uint8
_ERROR = "error"  # (k,) uint8: the message of the error that ended the run (added to schema version 1 later)
_ERROR_BYTES = 10_000  # the most of a message the writer keeps
_CLOSED_NORMALLY, _ENDED_BY_ERROR = 1, 2
BOOKKEEPING: tuple[Column, ...] = (
    Column(_N_COMPLETE, "bookkeeping", "i8", (), "count", "rows of the per-rollout datasets that are complete; read "
           "only these", "bookkeeping"),
    Column(_CLOSED, "bookkeeping", "u1", (), "code", "1 once the writer closed the run normally; 2 if an error "
           "ended it (message in 'error'); 0 while written or after a crash", "bookkeeping"),
    Column(_ERROR, "bookkeeping", "u1", (), "UTF-8 bytes", "the message of the error that ended the run "
           "(closed = 2); empty otherwise", "bookkeeping", added=True),
)
# Run attributes holding JSON text (each a JSON object); ``spec`` is optional (added to schema version 1 later).
_JSON_ATTRS = ("learner_params", "scenario_config", "simulator_config", "extra", "spec")
#: Filters a dataset of a store may use: shuffle and gzip (deflate) as the writer sets them, Fletcher-32 checksums.
_FILTERS = {h5py.h5z.FILTER_SHUFFLE: "shuffle", h5py.h5z.FILTER_DEFLATE: "gzip",
            h5py.h5z.FILTER_FLETCHER32: "fletcher32"}


def dataset_options(col: Column) -> dict[str, Any]:
    """What the writer passes to ``create_dataset`` for ``col`` besides its shape: a Fletcher-32 checksum on every
    chunk of every dataset (a flipped byte is an error, not a number), gzip level 4 and shuffle on the trajectory
    table (only there: the small per-rollout chunks, rewritten at each flush, cost write time and file size
    compressed; benchmarks/bench_store_write.py, docs/results.md)."""
    options: dict[str, Any] = {"fletcher32": True}
    if col.table == "trajectory":
        options.update(compression="gzip", compression_opts=4, shuffle=True)
    return options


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


def text_attr(text: str) -> np.bytes_:
    """``text`` as the writer stores a text attribute: a fixed-length UTF-8 string.

    h5py would store a ``str`` as a variable-length string, whose bytes live in HDF5's global heap, which carries
    no checksum: a flipped byte there changed a JSON attribute without an error.  A fixed-length string lives in
    the attribute's message, under the object header's checksum.  Every reader reads it as text.
    """
    data = text.encode("utf-8")
    # [()] of a 0-d array is its scalar, which numpy's stubs type as an array
    return cast(np.bytes_, np.array(data, dtype=h5py.string_dtype("utf-8", max(1, len(data))))[()])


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
