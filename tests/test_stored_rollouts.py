"""``StoreReader.stored_rollouts``: stored rollouts as columns, each built only when asked for (real stores)."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from beerpong_core.errors import StoreError
from beerpong_core.store import open_store
from beerpong_core.store.stored_rollouts import StoredRollouts, concat_rollouts

REPO = Path(__file__).resolve().parents[1]
RUN42 = REPO / "datasets" / "run42.h5"


def test_stored_rollouts_are_the_stores_rollouts_and_columns():
    with open_store(RUN42) as store:
        built = store.rollouts()
        lazy = store.stored_rollouts()
        arrays = store.arrays()
        one_run = store.stored_rollouts(run="run-0003")
        near = store.stored_rollouts(cup=(2.5, 3.0))
        assert [r for r in near] == store.rollouts(cup=(2.5, 3.0))
    # read after the store is closed: the columns are in memory
    assert len(lazy) == len(built) == 300 and isinstance(lazy, StoredRollouts)
    assert list(lazy) == built and lazy[17] == built[17] and lazy[-1] == built[-1] and lazy[3:9] == built[3:9]
    assert lazy.take([299, 0, 150]) == [built[299], built[0], built[150]]
    with pytest.raises(IndexError):
        lazy[300]
    columns = lazy.arrays()
    for name, values in columns.items():
        assert np.array_equal(values, arrays[name], equal_nan=values.dtype.kind == "f"), name
    times, positions, bodies = lazy.bounces(3)  # (300, 3), (300, 3, 3), (300, 3)
    for i, r in enumerate(built):
        for j in range(3):
            if j < r.n_bounces:
                b = r.bounces[j]
                assert (times[i, j], bodies[i, j]) == (b.time, b.body) and np.array_equal(positions[i, j], b.position)
            else:
                assert np.isnan(times[i, j]) and bodies[i, j] == "" and np.all(np.isnan(positions[i, j]))
    assert list(one_run) == built[150:200]
    both = concat_rollouts(one_run, lazy)
    assert isinstance(both, StoredRollouts) and len(both) == 350 and both[50] == built[0]
    assert concat_rollouts([], lazy) is lazy and concat_rollouts(lazy, []) is lazy
    assert concat_rollouts(built[:2], one_run) == [*built[:2], *built[150:200]]


def test_a_rollout_whose_bounces_lie_outside_the_table_is_an_error_when_read(tmp_path):
    """The offsets every built rollout would check are checked for every row when the columns are read."""
    damaged = tmp_path / "offsets.h5"
    shutil.copy(RUN42, damaged)
    with h5py.File(damaged, "r+") as f:
        f["runs/run-0002/bounce_start"][7] = 10**9
    with open_store(damaged) as store, pytest.raises(StoreError, match="run-0002, rollout 7 is damaged"):
        store.stored_rollouts()
