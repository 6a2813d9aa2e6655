"""A store as one table: one row per rollout, every per-rollout field a column.

The columns follow the layout's table (:data:`~beerpong_core.store.layout.ROLLOUT_COLUMNS`, made from the
fields of :class:`~beerpong_core.rollout.Rollout`), so a field added to the record is a column here.
:func:`rollout_table` builds the columns; :func:`write_csv` writes them
(``bp store export --csv``), :func:`to_dataframe` makes a pandas
``DataFrame`` (pandas is optional: ``pip install pandas``).  The columns are
listed, with units, in ``docs/store-format.md`` ("Reading").  Ragged fields
become text: ``bounce_bodies`` and ``flags`` are ``;``-joined, in order.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from .layout import _P, ROLLOUT_COLUMNS

__all__ = ["rollout_table", "to_dataframe", "write_csv"]

_XYZ = ("x", "y", "z")


def _parameter_names(metadata: dict, n: int) -> list[str]:
    names = (metadata.get("extra") or {}).get("parameter_names")
    if isinstance(names, list) and len(names) == n and all(isinstance(x, str) for x in names):
        return [f"theta_{x}" for x in names]
    return [f"theta_{i}" for i in range(n)]


def rollout_table(reader, run=None, learner: str | None = None, cup=None) -> dict[str, list[Any]]:
    """``{column: values}`` of every matching rollout (filters as ``StoreReader.rollouts``), in file order.

    Identity: ``run`` (run id), ``learner``, ``scenario``, ``row`` (within its
    run), ``iteration``, ``sample``.  Then every column of the layout that is a
    field of the rollout or derived from it, in the layout's order
    (:data:`~beerpong_core.store.layout.ROLLOUT_COLUMNS`): a number as it is,
    a (3,) vector as three columns (``cup_x, cup_y, cup_z``, ``release_x``,
    ``release_vx``, ``final_x``; a new field ``NAME`` as ``NAME_x``), with
    ``safe`` after ``success``, the bounces as ``bounce_bodies`` and
    ``bounce_{1,2}_{t,y}`` after ``n_bounces``, the flags as ``flags``.  Then
    the parameters, ``theta_<name>`` (names recorded with the run, else the
    index).  Missing values are NaN (numbers) or ``""`` (text).
    """
    rows: list[dict[str, Any]] = []
    for info, index, d, rollouts in reader._selected(run, learner, cup, None, False):  # each run read once
        names = _parameter_names(dict(info.metadata), int(d["parameters"].shape[1]))
        for k, r in zip(index, rollouts, strict=True):
            row = _row(info, r, int(k), int(d["iteration"][k]), int(d["sample"][k]))
            row.update(zip(names, (float(x) for x in r.parameters), strict=True))
            rows.append(row)
    order = list(dict.fromkeys(name for row in rows for name in row)) or list(_row_names())
    return {name: [row.get(name, math.nan if name.startswith("theta_") else "") for row in rows] for name in order}


def _row_names() -> list[str]:
    """The columns of a table without rollouts (no parameters)."""
    from ..rollout import Rollout

    class _Info:
        run_id: str = ""
        metadata: dict[str, Any] = {}

    return list(_row(_Info, Rollout(parameters=np.zeros(1), cup_position=np.zeros(3), reward=0.0), 0, 0, 0))


def _length(columns: dict[str, list[Any]]) -> int:
    return len(next(iter(columns.values()))) if columns else 0


# How (3,) fields were named before the table drove the export; a new field NAME exports as NAME_x, NAME_y, NAME_z.
_VECTOR_PREFIX = {"cup_position": "cup_", "release_position": "release_", "release_velocity": "release_v",
                  "final_position": "final_"}


def _bounce_cells(r) -> dict[str, Any]:
    out: dict[str, Any] = {"bounce_bodies": ";".join(b.body for b in r.bounces)}
    for k in (0, 1):
        b = r.bounces[k] if len(r.bounces) > k else None
        out[f"bounce_{k + 1}_t"] = b.time if b else math.nan
        out[f"bounce_{k + 1}_y"] = float(b.position[1]) if b else math.nan
    return out


# Text columns of what is not one number: placed after the column named.
_AFTER = {"success": lambda r: {"safe": bool(r.safe)}, "n_bounces": _bounce_cells,
          "flags_start": lambda r: {"flags": ";".join(r.flags)}}


def _row(info, r, row: int, iteration: int, sample: int) -> dict[str, Any]:
    m = info.metadata
    out: dict[str, Any] = {"run": info.run_id, "learner": m.get("learner", ""), "scenario": m.get("scenario", ""),
                           "row": row, "iteration": iteration, "sample": sample}
    for col in ROLLOUT_COLUMNS:
        if col.role in ("field", "derived") and col.tail != (_P,):  # the parameters come last, named
            value = getattr(r, col.name)
            if col.tail == (3,):
                prefix = _VECTOR_PREFIX.get(col.name, f"{col.name}_")
                out.update({f"{prefix}{a}": float(v) for a, v in zip(_XYZ, value, strict=True)})
            elif col.codes is not None:
                out[col.name] = str(value)
            elif col.dtype is np.bool_:
                out[col.name] = bool(value)
            else:
                out[col.name] = int(value) if np.dtype(col.dtype).kind == "i" else float(value)
        if col.name in _AFTER:
            out.update(_AFTER[col.name](r))
    return out


def write_csv(reader, path: str | Path, **filters: Any) -> int:
    """Write :func:`rollout_table` as CSV (a header row, NaN as an empty field); returns the rows written.

    Written to ``PATH.part`` and renamed once complete: a full disk (or any failed write) is one
    :class:`~beerpong_core.errors.StoreError` and leaves no partial file.
    """
    from .faults import _disk_error

    table = rollout_table(reader, **filters)
    names = list(table)
    n = _length(table)
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(names)
            for i in range(n):
                w.writerow([_csv_value(table[c][i]) for c in names])
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise _disk_error(exc, f"{path} could not be written; no file was left", "then export again") from None
    return n


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return v


def to_dataframe(reader, **filters: Any):
    """:func:`rollout_table` as a pandas ``DataFrame`` (one row per rollout)."""
    try:
        import pandas as pd
    except ImportError:
        raise ConfigError("to_dataframe needs pandas, which is not installed",
                          "pip install pandas (or use bp store export --csv)") from None
    frame = pd.DataFrame(rollout_table(reader, **filters))
    for name in ("run", "learner", "scenario", "status"):
        frame[name] = frame[name].astype("category")
    return frame

