"""A store as one table: one row per rollout, every per-rollout field a column.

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
    run), ``iteration``, ``sample``.  Outcome: ``cup_x, cup_y, cup_z``,
    ``reward``, ``success`` (the game's rule on a safe throw), ``safe``,
    ``status``, ``delta``, ``dist2_bottom/mid/top``, ``d2``, ``n_bounces``,
    ``bounce_bodies``, ``bounce_{1,2}_{t,y}``, ``release_time``,
    ``release_{x,y,z}``, ``release_v{x,y,z}``, ``final_{x,y,z}``,
    ``end_time``, ``peak_torque_ratio``, ``saturated_time``, ``flags``.  Then
    the parameters, ``theta_<name>`` (names recorded with the run, else the
    index).  Missing values are NaN (numbers) or ``""`` (text).
    """
    from .faults import _H5_ERRORS, _damaged

    rows: list[dict[str, Any]] = []
    try:
        for info, group in reader._select(run, learner, None):  # the runs rollouts() would read, each read once
            if info.n_rollouts == 0:
                continue
            d = reader._read(group, ["cup_position", "iteration", "sample"], info.n_rollouts)
            index = np.flatnonzero(reader._cup_mask(d["cup_position"][:, 1], cup))  # (n_selected,) rows in the run
            rollouts = reader._run_rollouts(info, group, cup, False)
            names = _parameter_names(dict(info.metadata), int(group["parameters"].shape[1]))
            for k, r in zip(index, rollouts):
                row = _row(info, r, int(k), int(d["iteration"][k]), int(d["sample"][k]))
                row.update(zip(names, (float(x) for x in r.parameters)))
                rows.append(row)
    except _H5_ERRORS as exc:
        raise _damaged(reader.path, exc) from None
    order = list(dict.fromkeys(name for row in rows for name in row)) or list(_row_names())
    return {name: [row.get(name, math.nan if name.startswith("theta_") else "") for row in rows] for name in order}


def _row_names() -> list[str]:
    """The columns of a table without rollouts (no parameters)."""
    from ..rollout import Rollout

    class _Info:
        run_id, metadata = "", {}

    return list(_row(_Info, Rollout(parameters=np.zeros(1), cup_position=np.zeros(3), reward=0.0), 0, 0, 0))


def _length(columns: dict[str, list[Any]]) -> int:
    return len(next(iter(columns.values()))) if columns else 0


def _row(info, r, row: int, iteration: int, sample: int) -> dict[str, Any]:
    m = info.metadata
    out: dict[str, Any] = {"run": info.run_id, "learner": m.get("learner", ""), "scenario": m.get("scenario", ""),
                           "row": row, "iteration": iteration, "sample": sample}
    out.update({f"cup_{a}": float(v) for a, v in zip(_XYZ, r.cup_position)})
    out.update(reward=r.reward, success=bool(r.success), safe=bool(r.safe), status=r.status, delta=r.delta,
               dist2_bottom=r.dist2_bottom, dist2_mid=r.dist2_mid, dist2_top=r.dist2_top, d2=r.d2,
               n_bounces=len(r.bounces), bounce_bodies=";".join(b.body for b in r.bounces))
    for k in (0, 1):
        b = r.bounces[k] if len(r.bounces) > k else None
        out[f"bounce_{k + 1}_t"] = b.time if b else math.nan
        out[f"bounce_{k + 1}_y"] = float(b.position[1]) if b else math.nan
    out["release_time"] = r.release_time
    out.update({f"release_{a}": float(v) for a, v in zip(_XYZ, r.release_position)})
    out.update({f"release_v{a}": float(v) for a, v in zip(_XYZ, r.release_velocity)})
    out.update({f"final_{a}": float(v) for a, v in zip(_XYZ, r.final_position)})
    out.update(end_time=r.end_time, peak_torque_ratio=r.peak_torque_ratio, saturated_time=r.saturated_time,
               flags=";".join(r.flags))
    return out


def write_csv(reader, path: str | Path, **filters: Any) -> int:
    """Write :func:`rollout_table` as CSV (a header row, NaN as an empty field); returns the rows written."""
    table = rollout_table(reader, **filters)
    names = list(table)
    n = _length(table)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(names)
        for i in range(n):
            w.writerow([_csv_value(table[c][i]) for c in names])
    tmp.replace(path)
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

