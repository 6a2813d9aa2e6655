"""Which stored rollouts OSP fits on after a warm start: all of them, or ``cap`` chosen for the cup.

A GP costs n^3, so a large store is cut to ``cap`` rollouts at the first
``ask`` (which names the cup).  Three quarters of the cap go to the forward
model's throws whose target lies nearest the cup; the rest to the other
throws (no first bounce on the table, straight into the cup, ...) nearest
those in parameter space (scaled by the bounds), which tell the constraint
models where failure begins; either share fills up from the other when it
runs short.  In file order within equal distances, so the choice is
deterministic.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["warm_start_rows", "warm_start_subset"]

T = TypeVar("T")


def warm_start_rows(target: float, cap: int, in_model: np.ndarray, values: np.ndarray, X: np.ndarray,
                    scale: np.ndarray) -> np.ndarray:
    """(k,) the rows to fit on for a cup at ``target`` (m), in order (module docstring).

    ``in_model`` (n,) marks the forward model's data points, ``values`` (n,)
    their targets, ``X`` (n, n_params) the parameters, ``scale`` (n_params,)
    the bounds' widths.  ``cap <= 0`` or ``n <= cap`` keeps every row.
    """
    n = len(values)
    if cap <= 0 or n <= cap:
        return np.arange(n)
    model_rows = np.flatnonzero(in_model)
    other_rows = np.flatnonzero(~in_model)
    n_model = min(len(model_rows), max(cap - len(other_rows), (3 * cap) // 4))
    chosen = model_rows[np.argsort(np.abs(values[model_rows] - target), kind="stable")[:n_model]]
    n_other = min(len(other_rows), cap - n_model)
    if n_other > 0:
        X = X / scale  # (n, n_params)
        anchors = X[chosen] if len(chosen) else X[other_rows[:1]]
        d, _ = cKDTree(anchors).query(X[other_rows])  # (n_other,) distance to the nearest chosen throw
        chosen = np.concatenate([chosen, other_rows[np.argsort(d, kind="stable")[:n_other]]])
    return np.sort(chosen)


def warm_start_subset(rollouts: Sequence[T], target: float, cap: int, in_model: np.ndarray, values: np.ndarray,
                      X: np.ndarray, scale: np.ndarray) -> list[T]:
    """The rollouts at :func:`warm_start_rows`, in their order."""
    return [rollouts[int(i)] for i in warm_start_rows(target, cap, in_model, values, X, scale)]
