"""A store is what the writer writes, or it is refused: every run checked against the layout on open.

:func:`check_runs` walks ``/runs`` before any rollout is read: the links (hard links only: no external or soft
link is followed), each run's attributes (names, types, sizes; JSON objects where JSON is stored) and each
dataset (dtype, rank, shape against the layout and ``n_complete``; chunked, in this file, no external storage, no
virtual dataset, only the writer's filters; its chunk, claimed size and stored size bounded by the file's size
and by limits, so that nothing is read that does not fit).  Each run becomes a :class:`RunLayout`, what the reader
needs to read it.  :func:`check_values` checks the values the writer checks, as they are read.  Every failure is
one :class:`~beerpong_core.errors.StoreError` naming the run, the dataset or attribute, and what is wrong.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..errors import StoreError
from ..rollout import STATUSES
from .layout import (
    _ERROR,
    _ERROR_BYTES,
    _FILTERS,
    _JSON_ATTRS,
    _N_COMPLETE,
    _P,
    BOOKKEEPING,
    COLUMNS,
    ROLLOUT_COLUMNS,
    Column,
    _attr_str,
    _check_schema,
    _run_index,
)

# Bounds on what one dataset or attribute may claim before anything of it is read.  The writer's largest chunk is
# 64 KiB (4096 trajectory rows); its datasets hold what the file holds (gzip's deflate expands at most ~1032:1).
_MAX_CHUNK_BYTES = 1 << 20
_MAX_DATASET_BYTES = 1 << 32  # 4 GiB
_MAX_ATTR_BYTES = 1 << 22  # 4 MiB: the writer's attributes are JSON texts of a few KB
_DEFLATE_RATIO = 1100
_SLACK = 1 << 20  # rows a writer resized but never wrote (its last append failed) hold no bytes in the file

_REPAIR = "restore the file from a copy: it was damaged, or not written by beerpong"

# Run attributes: name -> kind ("str", "int" or "json"); the optional ones may be absent.
_ATTRS: dict[str, str] = {
    "schema_version": "int", "beerpong_version": "str", "learner": "str", "learner_params": "json",
    "scenario": "str", "scenario_config": "json", "simulator": "str", "simulator_config": "json",
    "simulator_config_hash": "str", "start_time": "str", "host": "str", "writer_pid": "int", "n_params": "int",
    "extra": "json", "seed": "int", "spec": "json",
}
_OPTIONAL_ATTRS = ("seed", "spec")
assert set(_JSON_ATTRS) == {k for k, v in _ATTRS.items() if v == "json"}


@dataclass(frozen=True)
class RunLayout:
    """One run that passed :func:`check_runs`: its group, decoded attributes and what its datasets are."""

    run_id: str
    group: h5py.Group = field(repr=False)
    metadata: dict[str, Any] = field(repr=False)
    n_params: int
    present: frozenset[str]  # its datasets (a run written before a column was added lacks it)
    checksums: bool  # every dataset of the run carries Fletcher-32 checksums
    codes: dict[str, list[str]] = field(repr=False)  # the file's names of each enum's codes
    deflated: frozenset[str] = frozenset()  # datasets stored gzip-compressed
    datasets: dict[str, h5py.Dataset] = field(default_factory=dict, repr=False)  # the checked datasets, open


def damaged(path: Path, run_id: str, what: str, problem: str, fix: str = _REPAIR) -> StoreError:
    """The one error of a run that is not what the writer writes: ``what`` names the dataset or attribute."""
    return StoreError(f"{path}: run {run_id}, {what}: {problem}", fix)


_HARD = h5py.h5l.TYPE_HARD


def _link_kind(group: h5py.Group, name: str) -> str | None:
    """None for a hard link (an object of this file); else what the link is, without following it."""
    if group.id.links.get_info(name.encode()).type == _HARD:
        return None
    link = group.get(name, getlink=True)
    if isinstance(link, h5py.ExternalLink):
        return f"an external link to {link.filename}:{link.path}"
    if isinstance(link, h5py.SoftLink):
        return f"a soft link to {link.path}"
    return "a user-defined link"


def check_runs(f: h5py.File, path: Path) -> list[RunLayout]:
    """Every completely created run of ``f`` (the ones with ``n_complete``), checked, in run order."""
    size = path.stat().st_size
    # Never h5py's get() or "in": they answer None and False when HDF5 fails (a checksum), and a damaged
    # store would read as one without runs.  _check_root saw to it that /runs is a hard link to a group.
    if not f.id.links.exists(b"runs"):
        return []
    runs = f["runs"]
    names = list(runs)
    out = []
    for name in sorted(names, key=lambda n: (_run_index(n) is None, _run_index(n) or 0, n)):
        where = "the link to it"
        try:
            link = _link_kind(runs, name)
            if link:
                raise damaged(path, name, "the run itself", f"it is {link}, not a group in this file")
            group = runs[name]
            if not isinstance(group, h5py.Group) or _N_COMPLETE not in set(group):
                continue  # not a run, or a run a killed writer left half-made: never read
            out.append(_check_run(group, name, path, size))
        except StoreError:
            raise
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
            raise damaged(path, name, where, _h5_problem(exc)) from None
    return out


def _h5_problem(exc: BaseException) -> str:
    message = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)  # KeyError's str quotes
    text = message.splitlines()[0] if message else type(exc).__name__
    if "checksum" in text:
        return f"its HDF5 metadata fail their checksum ({text})"
    return f"HDF5 cannot read it ({text})"


def _check_run(group: h5py.Group, run_id: str, path: Path, size: int) -> RunLayout:
    where = "its attributes"
    swmr = group.file.swmr_mode
    try:
        metadata = _check_attrs(group, run_id, path, size)
        n_params = metadata["n_params"]
        checksums = True
        deflated: set[str] = set()
        codes: dict[str, list[str]] = {}
        datasets: dict[str, h5py.Dataset] = {}
        members = set(group)
        for name in members:
            where = f"member {name!r}"
            link = _link_kind(group, name)
            if link:
                raise damaged(path, run_id, where, f"it is {link}; a run holds only its own datasets")
        n_complete = None
        for col in (*BOOKKEEPING, *COLUMNS):
            where = f"dataset {col.name!r}"
            if col.name not in members:
                if col.added:
                    continue
                raise damaged(path, run_id, where, "it is missing (every run of the writer has it)")
            try:
                ds = h5py.Dataset(h5py.h5d.open(group.id, col.name.encode()))
            except (KeyError, ValueError, OSError, RuntimeError):
                obj = group[col.name]  # not a dataset (or no object): say what it is, or h5py's error
                raise damaged(path, run_id, where, f"it is a {type(obj).__name__.lower()}, not a dataset") from None
            if swmr:
                ds.refresh()  # a SWMR reader's view may predate n_complete's
            filters = _check_dataset(ds, col, run_id, path, size, n_params)
            datasets[col.name] = ds
            checksums = checksums and "fletcher32" in filters
            if "gzip" in filters:
                deflated.add(col.name)
            if col.codes is not None:
                codes[col.name] = _codes(ds, col, run_id, path)
            if col.name == _N_COMPLETE:
                n_complete = int(ds[0])
                if n_complete < 0:
                    raise damaged(path, run_id, where, f"it says the run holds {n_complete} rollouts",
                                  "restore the file from a copy (the rows themselves may be intact: h5py can read "
                                  "them)")
            elif col.table == "rollout" and n_complete is not None and (rows := ds.id.shape[0]) < n_complete:
                raise damaged(path, run_id, where,
                              f"it has {rows} rows, but n_complete says the run holds {n_complete} rollouts: "
                              "its n_complete counter is damaged",
                              "restore the file from a copy (the rows themselves may be intact: h5py can read them)")
    except StoreError:
        raise
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
        raise damaged(path, run_id, where, _h5_problem(exc)) from None
    return RunLayout(run_id=run_id, group=group, metadata=metadata, n_params=n_params, present=frozenset(datasets),
                     checksums=checksums, codes=codes, deflated=frozenset(deflated), datasets=datasets)


def _check_attrs(group: h5py.Group, run_id: str, path: Path, size: int) -> dict[str, Any]:
    """The run's attributes decoded (JSON ones as dicts; ``spec`` None when absent), each of its kind."""
    meta: dict[str, Any] = {}
    attrs = group.attrs
    for name in attrs:
        what = f"attribute {name!r}"
        try:
            stored = attrs.get_id(name).get_storage_size()
            if stored > min(size, _MAX_ATTR_BYTES):
                raise damaged(path, run_id, what, f"it claims {stored:,} bytes in a file of {size:,}")
            value = attrs[name]
        except StoreError:
            raise
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
            raise damaged(path, run_id, what, _h5_problem(exc)) from None
        kind = _ATTRS.get(name)
        if kind is None:  # an attribute of a later version: kept as it reads, never interpreted
            meta[name] = value.item() if isinstance(value, np.generic) else value
            continue
        meta[name] = _attr_value(value, kind, run_id, path, what)
    for name in _ATTRS:
        if name not in meta and name not in _OPTIONAL_ATTRS:
            raise damaged(path, run_id, f"attribute {name!r}", "it is missing (every run of the writer has it)")
    meta.setdefault("spec", None)
    _check_schema(meta["schema_version"], f"run {run_id} of {path}")
    if meta["n_params"] < 1:
        raise damaged(path, run_id, "attribute 'n_params'", f"{meta['n_params']} is not a parameter count (>= 1)")
    return meta


def _attr_value(value: Any, kind: str, run_id: str, path: Path, what: str) -> Any:
    if kind == "int":
        if isinstance(value, np.ndarray) or isinstance(value, (bool, np.bool_)) \
                or not isinstance(value, (int, np.integer)):
            raise damaged(path, run_id, what, f"{_shown(value)} is not an integer")
        return int(value)
    if isinstance(value, np.ndarray) or not isinstance(value, (str, bytes)):
        raise damaged(path, run_id, what, f"{_shown(value)} is not a string")
    try:
        text = _attr_str(value)
    except UnicodeDecodeError:
        raise damaged(path, run_id, what, "it is not UTF-8 text") from None
    if kind == "str":
        return text
    try:
        decoded = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise damaged(path, run_id, what, f"it is not JSON ({type(exc).__name__}: {str(exc)[:80]})") from None
    if not isinstance(decoded, dict):
        raise damaged(path, run_id, what, f"{_shown(text)} is JSON but not an object ({{...}})")
    return decoded


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _expected_dtype(col: Column) -> str:
    if col.codes is not None:
        return "an HDF5 enum of 1-byte codes"
    if col.dtype is np.bool_:
        return "booleans (HDF5 enum FALSE/TRUE)"
    return np.dtype(col.dtype).str[1:]


def _dtype_ok(col: Column, dtype: np.dtype) -> bool:
    if col.codes is not None:
        return dtype.kind == "u" and dtype.itemsize == 1 and h5py.check_enum_dtype(dtype) is not None
    if col.dtype is np.bool_:
        return dtype == np.bool_
    want = _WANT[col.name]
    return dtype.kind == want.kind and dtype.itemsize == want.itemsize and dtype.metadata is None


_WANT = {c.name: np.dtype(c.dtype) for c in (*COLUMNS, *BOOKKEEPING)}
_CHUNKED, _VIRTUAL = h5py.h5d.CHUNKED, h5py.h5d.VIRTUAL


def _check_dataset(ds: h5py.Dataset, col: Column, run_id: str, path: Path, size: int, n_params: int) -> set[str]:
    """The dataset's filters by name, once its dtype, shape, storage and claimed size are the writer's."""
    dsid = ds.id
    dtype = dsid.dtype
    if not _dtype_ok(col, dtype):
        raise damaged(path, run_id, f"dataset {col.name!r}", f"its dtype is {dtype}, not {_expected_dtype(col)}")
    tail = (n_params,) if col.tail == (_P,) else col.tail
    shape = dsid.shape
    one = col.table == "bookkeeping" and col.name != _ERROR  # n_complete, closed: shape (1,)
    if len(shape) != 1 + len(tail) or shape[1:] != tail or (one and shape != (1,)):
        expected = (1,) if one else ("n", *tail)
        raise damaged(path, run_id, f"dataset {col.name!r}", f"its shape is {shape}, not {_shape_text(expected)}"
                      + (f" (the run's n_params is {n_params})" if col.tail == (_P,) else ""))
    dcpl = dsid.get_create_plist()
    layout = dcpl.get_layout()
    if layout != _CHUNKED or dcpl.get_external_count():
        what = f"dataset {col.name!r}"
        if layout == _VIRTUAL:
            raise damaged(path, run_id, what, "it is a virtual dataset (its data are in other datasets or files)")
        if dcpl.get_external_count():
            name = dcpl.get_external(0)[0].decode(errors="replace")
            raise damaged(path, run_id, what, f"its data are stored outside the file (in {name})")
        raise damaged(path, run_id, what, "it is not chunked (the writer writes only chunked datasets)")
    filters = set()
    for i in range(dcpl.get_nfilters()):
        code = dcpl.get_filter(i)[0]
        if code not in _FILTERS:
            raise damaged(path, run_id, f"dataset {col.name!r}", f"it uses HDF5 filter {code}; the writer uses only "
                          "shuffle, gzip and Fletcher-32")
        filters.add(_FILTERS[code])
    chunk_bytes = math.prod(dcpl.get_chunk()) * dtype.itemsize
    if chunk_bytes > _MAX_CHUNK_BYTES:
        raise damaged(path, run_id, f"dataset {col.name!r}",
                      f"its chunks claim {chunk_bytes:,} bytes each (at most {_MAX_CHUNK_BYTES:,})")
    stored = dsid.get_storage_size()
    if stored > size:
        raise damaged(path, run_id, f"dataset {col.name!r}", f"it claims {stored:,} stored bytes in a file of {size:,}")
    check_claim(shape[0], col, tail, dtype.itemsize, "gzip" in filters, size, run_id, path)
    if col.name == _ERROR and shape[0] > _ERROR_BYTES:
        raise damaged(path, run_id, f"dataset {col.name!r}",
                      f"it claims {shape[0]:,} bytes; the writer keeps at most {_ERROR_BYTES:,}")
    return filters


def check_claim(rows: int, col: Column, tail: tuple[int, ...], itemsize: int, deflated: bool, size: int,
                run_id: str, path: Path) -> None:
    """StoreError unless ``rows`` rows of ``col`` fit in what a file of ``size`` bytes can hold, and in the limit."""
    claimed = rows * math.prod(tail) * itemsize
    bound = min(_MAX_DATASET_BYTES, size * (_DEFLATE_RATIO if deflated else 1) + _SLACK)
    if claimed > bound:
        raise damaged(path, run_id, f"dataset {col.name!r}",
                      f"it claims {rows:,} rows ({claimed:,} bytes), more than a file of {size:,} bytes holds"
                      + (f" (the limit is {_MAX_DATASET_BYTES:,})" if claimed > _MAX_DATASET_BYTES else ""))


def _shape_text(shape: tuple) -> str:
    return "(" + ", ".join(str(x) for x in shape) + ("," if len(shape) == 1 else "") + ")"


def _codes(ds: h5py.Dataset, col: Column, run_id: str, path: Path) -> list[str]:
    """The names of an enum dataset's codes, in code order: its ``codes`` attribute (the layout's if it has none)."""
    if "codes" not in set(ds.attrs):  # (iterated: "in" would answer False when HDF5 fails to read it)
        return list(col.codes or ())
    what = f"dataset {col.name!r}, attribute 'codes'"
    aid = ds.attrs.get_id("codes")
    if aid.get_storage_size() > _MAX_ATTR_BYTES:
        raise damaged(path, run_id, what, f"it claims {aid.get_storage_size():,} bytes")
    value = ds.attrs["codes"]
    try:
        names = json.loads(_attr_str(value)) if isinstance(value, (str, bytes)) else None
    except (ValueError, RecursionError):
        names = None
    if not isinstance(names, list) or not all(isinstance(x, str) for x in names) or len(set(names)) != len(names):
        raise damaged(path, run_id, what, f"{_shown(value)} is not a JSON list of distinct names")
    return names


def check_values(d: dict[str, np.ndarray], layout: RunLayout, path: Path, rows: np.ndarray | None = None) -> None:
    """StoreError for a value the writer never writes: a reward outside [0, 1] or not finite, a cup position that
    is not finite, parameters that are not finite with status ``ok``, a status code the file does not name.

    ``d``: the run's per-rollout columns as read (at least ``reward``, ``cup_position``, ``parameters`` and
    ``status``); ``rows`` (default: all) the rows to check.
    """
    run_id = layout.run_id
    idx = np.arange(d["reward"].shape[0]) if rows is None else rows
    status = d["status"][idx].astype(np.int64)  # (k,)
    names = layout.codes.get("status", [])
    bad = np.flatnonzero(status >= len(names))
    if bad.size:
        i = int(idx[bad[0]])
        raise damaged(path, run_id, "dataset 'status'", f"rollout {i} has status code {int(status[bad[0]])}, "
                      f"not one of the file's {len(names)} codes")
    unknown = [k for k in np.unique(status) if names[k] not in STATUSES]
    if unknown:
        i = int(idx[np.flatnonzero(status == unknown[0])[0]])
        raise StoreError(f"{path}: run {run_id}, dataset 'status': rollout {i} has status "
                         f"{names[unknown[0]]!r}, which this beerpong-core does not know",
                         "upgrade beerpong-core (pip install -U beerpong-core)")
    reward = d["reward"][idx]  # (k,)
    bad = np.flatnonzero(~(np.isfinite(reward) & (reward >= 0.0) & (reward <= 1.0)))
    if bad.size:
        raise damaged(path, run_id, "dataset 'reward'", f"rollout {int(idx[bad[0]])} has reward "
                      f"{float(reward[bad[0]])!r}, outside [0, 1] (the writer stores none such)")
    cup = d["cup_position"][idx]  # (k, 3)
    bad = np.flatnonzero(~np.all(np.isfinite(cup), axis=1))
    if bad.size:
        raise damaged(path, run_id, "dataset 'cup_position'", f"rollout {int(idx[bad[0]])} has cup position "
                      f"{cup[bad[0]].tolist()} (the writer stores only finite ones)")
    ok = names.index("ok") if "ok" in names else -1
    params = d["parameters"][idx]  # (k, P)
    bad = np.flatnonzero((status == ok) & ~np.all(np.isfinite(params), axis=1))
    if bad.size:
        raise damaged(path, run_id, "dataset 'parameters'", f"rollout {int(idx[bad[0]])} has non-finite parameters "
                      "with status 'ok' (the writer stores none such)")


#: The per-rollout columns :func:`check_values` needs: read with any other column of a run.
CHECKED_COLUMNS = ("reward", "cup_position", "parameters", "status")
assert all(c in {col.name for col in ROLLOUT_COLUMNS} for c in CHECKED_COLUMNS)
