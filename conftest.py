"""Shared fixtures.

``drake_sim`` builds ONE real Drake simulator per test session (building the
two diagrams costs about a second); tests that use it must not depend on the
order in which other tests used it (every rollout resets all state, which
``test_sim_drake.py`` checks).

This file must not import pydrake at module level: the non-Drake test files
have to run on a machine without it.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent


@pytest.fixture(scope="session", autouse=True)
def _gp_fit_cache(tmp_path_factory):
    """Every test (and every bp subprocess a test starts) caches GP fits in a directory of this session's,
    not in the user's ~/.cache: a test sees no fit of an earlier session."""
    old = os.environ.get("BEERPONG_CACHE_DIR")
    os.environ["BEERPONG_CACHE_DIR"] = str(tmp_path_factory.mktemp("beerpong-cache"))
    yield
    if old is None:
        os.environ.pop("BEERPONG_CACHE_DIR", None)
    else:
        os.environ["BEERPONG_CACHE_DIR"] = old


@pytest.fixture(scope="session")
def drake_sim():
    """The real ``DrakeWamSimulator`` with the default configuration, diagrams built once."""
    pytest.importorskip("pydrake")
    from beerpong_sim_drake.simulator import DrakeWamSimulator

    sim = DrakeWamSimulator()
    # build both phases now, so the first test that uses them is not charged for it
    sim.build()
    return sim


@pytest.fixture
def subprocess_env():
    """Environment for running ``python -m beerpong_core.cli`` / ``bp`` as a subprocess."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


@pytest.fixture
def not_stores(tmp_path):
    """Files a user might pass where a rollout store belongs, each with what its error must say.

    ``{name: (path, fragment)}``: a text file, an HDF5 file of someone else's, an empty file and a
    path that does not exist (real files in ``tmp_path``, for the CLI's store-reading commands).
    """
    import h5py
    import numpy as np

    text = tmp_path / "notes.txt"
    text.write_text("not a store\n")
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(5)
    empty = tmp_path / "empty.h5"
    empty.write_bytes(b"")
    return {"text": (text, "not an HDF5 file"), "foreign": (foreign, "not a beerpong rollout store"),
            "empty": (empty, "empty"), "missing": (tmp_path / "missing.h5", "does not exist")}
