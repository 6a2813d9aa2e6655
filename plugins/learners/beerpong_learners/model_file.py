"""OSP's model file (``bp gp fit --out``, ``bp learn --model``): the forward model and the rollouts behind it.

The file is a :meth:`GaussianProcess.save` file (root attributes
``format="beerpong-gp"``, ``version``; datasets ``X``, ``y``,
``log_params``: the GP of OSP's forward-model target on every usable
rollout) plus, from version 2, a group ``/osp``:

| item | kind | content |
| --- | --- | --- |
| `rollouts_json` | u1 (b,), gzip | the rollouts it was fitted on (``Rollout.to_dict`` each, JSON, no trajectories) |
| `target` | attr, str | what ``y`` is: ``rim`` (where the ball comes down through the rim plane) or ``d2`` |
| `rim_height` | attr, float | the rim plane's height above the cup position used for ``y`` (m) |
| `report` | attr, str | the JSON report of ``bp gp fit`` (held-out metrics, rollouts left out and why) |

The rollouts make a model file as good as warm-starting from them: OSP
takes them exactly as ``--warm-start`` takes stored rollouts (its forward
model, its first-contact, deadline and release-time models, its release
branches), so the two give the same throws.  A version-1 file (``X, y``
only) still loads: OSP then knows only the forward model's points.
"""

from __future__ import annotations

import gzip
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from beerpong_core.rollout import Rollout

from .gp import FORMAT_NAME, GaussianProcess

__all__ = ["load_model_file", "save_model_file"]


def save_model_file(path: str | Path, gp: GaussianProcess, rollouts: Sequence[Rollout], *, target: str,
                    rim_height: float, report: dict[str, Any]) -> None:
    """Write ``gp`` and the ``rollouts`` it came from (see the module docstring)."""
    import h5py

    gp.save(path)
    records = []
    for r in rollouts:
        d = r.to_dict()
        d.pop("ball_trajectory", None)
        records.append(d)
    blob = gzip.compress(json.dumps(records).encode("utf-8"), compresslevel=6)
    with h5py.File(path, "a") as f:
        g = f.create_group("osp")
        g.create_dataset("rollouts_json", data=np.frombuffer(blob, dtype=np.uint8))
        g.attrs["target"] = target
        g.attrs["rim_height"] = float(rim_height)
        g.attrs["report"] = json.dumps(report)


def load_model_file(path: str | Path) -> tuple[GaussianProcess, list[Rollout] | None, dict[str, Any]]:
    """``(gp, rollouts or None, info)``: a model file's GP, its rollouts (None in a version-1 file) and attributes.

    Raises ``ValueError``/``OSError``/``KeyError`` for what is not such a file.
    """
    import h5py

    gp = GaussianProcess.load(path)
    with h5py.File(path, "r") as f:
        if _text(f.attrs.get("format")) != FORMAT_NAME:
            raise ValueError(f"not a {FORMAT_NAME} file")
        if "osp" not in f:
            return gp, None, {}
        g = f["osp"]
        ds = g.get("rollouts_json")
        if not isinstance(ds, h5py.Dataset) or ds.dtype != np.uint8 or len(ds.shape) != 1:
            raise ValueError("osp/rollouts_json is not a byte dataset")
        if ds.is_virtual or ds.external or ds.shape[0] > Path(path).stat().st_size:
            raise ValueError("osp/rollouts_json claims more bytes than the file holds")
        blob = ds[()].tobytes()
        try:
            info = {"target": _text(g.attrs.get("target")), "rim_height": float(g.attrs.get("rim_height", np.nan)),
                    "report": json.loads(_text(g.attrs.get("report")) or "{}")}
        except RecursionError:
            raise ValueError("osp's report nests JSON too deeply") from None
    text = _inflate(blob, MAX_ROLLOUTS_JSON).decode("utf-8")
    try:
        records = json.loads(text)
    except RecursionError:
        raise ValueError("osp/rollouts_json nests JSON too deeply") from None
    if not isinstance(records, list) or not all(isinstance(d, dict) for d in records):
        raise ValueError("osp/rollouts_json is not a list of rollout records")
    rollouts = [Rollout.from_dict(d) for d in records]
    return gp, rollouts, info


#: The most the rollouts of a model file may inflate to (bytes): ~2 kB a rollout, 100,000 rollouts.
MAX_ROLLOUTS_JSON = 256 * 2**20


def _inflate(blob: bytes, limit: int) -> bytes:
    """``gzip.decompress(blob)``, refused once the output passes ``limit`` bytes (a gzip bomb stops at once)."""
    import zlib

    inflater = zlib.decompressobj(wbits=16 + zlib.MAX_WBITS)
    out = inflater.decompress(blob, limit + 1)
    if len(out) > limit or inflater.unconsumed_tail:
        raise ValueError(f"osp/rollouts_json inflates to more than {limit // 2**20} MiB: not a model file's")
    return out


def _text(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else "" if value is None else str(value)
