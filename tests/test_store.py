"""Tests of the HDF5 rollout store (beerpong_core.store) with real files.

Includes crash tests: a real writer subprocess is SIGKILLed mid-run and the
file must still hold every rollout the writer reported as flushed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from beerpong_core.errors import StoreError
from beerpong_core.rollout import BODIES, STATUSES, Bounce, Rollout
from beerpong_core.store import (
    FORMAT,
    SCHEMA_VERSION,
    RolloutStore,
    RunInfo,
    config_hash,
    open_store,
    repair,
)
from beerpong_core.store.layout import COLUMNS

REPO = Path(__file__).resolve().parents[1]

# Shared by this process and the writer subprocesses: rollout i is a pure function of i.
ROLLOUT_SOURCE = """
import numpy as np
from beerpong_core.rollout import BODIES, STATUSES, Bounce, Rollout

def make_rollout(i):
    rng = np.random.default_rng(i)
    bounces = tuple(
        Bounce(0.1 * (j + 1), rng.normal(size=3), BODIES[(i + j) % len(BODIES)]) for j in range(i % 4)
    )
    trajectory = rng.normal(size=(10 * (i % 5), 4)).astype(np.float32) if i % 3 == 0 else None
    return Rollout(
        parameters=rng.normal(size=15),
        cup_position=[0.0, 2.0 + 0.1 * (i % 3), 0.0],
        reward=float(rng.random()),
        status=sorted(STATUSES)[i % len(STATUSES)],
        success=bool(i % 2),
        bounces=bounces,
        release_time=0.3 if i % 2 else float("nan"),
        flags=("position_clipped",) * (i % 2),
        ball_trajectory=trajectory,
    )
"""
_ns: dict[str, Any] = {}
exec(ROLLOUT_SOURCE, _ns)
make_rollout = _ns["make_rollout"]

RUN_KW: dict[str, Any] = dict(
    learner="pi2",
    learner_params={"n_samples": 10, "lambda": 0.5},
    scenario="fixed-cup",
    scenario_config={"cup": 2.1},
    simulator="toy",
    simulator_config={"dt": 0.001, "ball": {"radius": 0.02}},
    seed=7,
)

# Writes rollouts 0, 1, 2, ... (argv: path, limit (-1 = forever), delay s), printing the count after each flush.
WRITER_SOURCE = ROLLOUT_SOURCE + f"""
import sys, time
from beerpong_core.store import RolloutStore
path, limit, delay = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
with RolloutStore.create_run(path, **{RUN_KW!r}) as run:
    i = 0
    while limit < 0 or i < limit:
        run.append(make_rollout(i), iteration=i // 10, sample=i % 10)
        i += 1
        print(i, flush=True)
        if delay:
            time.sleep(delay)
print("done", flush=True)
"""


def start_writer(path: Path, limit: int = -1, delay: float = 0.0) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen(
        [sys.executable, "-c", WRITER_SOURCE, str(path), str(limit), str(delay)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )


def write_run(path: Path, rollouts: list[Rollout], **overrides: Any) -> str:
    kw = {**RUN_KW, **overrides}
    with RolloutStore.create_run(path, **kw) as run:
        for i, r in enumerate(rollouts):
            run.append(r, iteration=i // 4, sample=i % 4)
        return run.run_id


def assert_store_error(excinfo: pytest.ExceptionInfo[BaseException], *words: str) -> None:
    err = excinfo.value
    assert type(err) is StoreError
    assert err.fix, "every StoreError names a fix"
    text = str(err)
    for w in words:
        assert w in text, f"{w!r} not in {text!r}"


# ------------------------------------------------------------- round trip
# A strategy for each kind of Rollout field (rollout.FIELD_KINDS): the round trip draws every field of the record,
# so a field added to the Rollout is drawn, stored and compared with no change here.
f64 = st.floats(allow_nan=True, allow_infinity=True)
vec3 = st.lists(f64, min_size=3, max_size=3)
finite3 = st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=3, max_size=3)
bounces = st.builds(Bounce, time=f64, position=vec3, body=st.sampled_from(BODIES))
trajectories = st.one_of(
    st.none(),
    st.integers(0, 40).flatmap(
        lambda k: arrays(np.float32, (k, 4), elements=st.floats(width=32, allow_nan=True, allow_infinity=True))
    ),
)
KIND_STRATEGIES = {
    "number": lambda p: f64,
    "vector3": lambda p: vec3,
    "vector": lambda p: st.lists(f64, min_size=p, max_size=p),
    "flag": lambda p: st.booleans(),
    "status": lambda p: st.sampled_from(sorted(STATUSES)),
    "bounces": lambda p: st.lists(bounces, max_size=5).map(tuple),
    "flags": lambda p: st.lists(st.text(max_size=12), max_size=4).map(tuple),
    "trajectory": lambda p: trajectories,
}
# what the store accepts (the writer refuses what no simulator returns): a finite cup, a reward in [0, 1], finite
# parameters with status ok (below)
ACCEPTED = {"cup_position": finite3, "reward": st.floats(0.0, 1.0)}


def rollouts_of(n_params: int) -> st.SearchStrategy[Rollout]:
    fields = {f.name: ACCEPTED.get(f.name, KIND_STRATEGIES[f.metadata["kind"]](n_params))
              for f in dataclasses.fields(Rollout)}
    return st.builds(Rollout, **fields).map(
        lambda r: r if r.status != "ok" or np.all(np.isfinite(r.parameters))
        else r.replace(status="invalid_parameters"))


@st.composite
def rollout_lists(draw: st.DrawFn) -> tuple[int, list[Rollout]]:
    n_params = draw(st.integers(1, 20))
    return n_params, draw(st.lists(rollouts_of(n_params), min_size=1, max_size=4))


def expected_column(name: str, rollouts: list[Rollout]) -> np.ndarray:
    """What arrays()[name] holds for ``rollouts`` written with iteration i // 4, sample i % 4."""
    if name == "iteration":
        return np.array([i // 4 for i in range(len(rollouts))])
    if name == "sample":
        return np.array([i % 4 for i in range(len(rollouts))])
    return np.array([getattr(r, name) for r in rollouts])


_cases = itertools.count()


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(case=rollout_lists())
def test_every_field_of_any_rollout_round_trips_through_a_real_file(tmp_path: Path, case) -> None:
    """Every field of hypothesis' Rollouts, written to an HDF5 file and read back: equal; arrays() and the table
    hold every column of the layout as the rollouts do (the table made from the Rollout's fields drives them)."""
    from beerpong_core.store.export import _VECTOR_PREFIX
    from beerpong_core.store.layout import ARRAY_COLUMNS, ROLLOUT_COLUMNS

    n_params, rollouts = case
    path = tmp_path / f"s{next(_cases)}.h5"
    write_run(path, rollouts, n_params=n_params)
    with open_store(path) as store:
        assert store.rollouts(with_trajectories=True) == rollouts
        assert store.rollouts() == [r.replace(ball_trajectory=None) for r in rollouts]
        a = store.arrays()
        table = store.table()
        assert [info.checksums for info in store.runs()] == [True]
    assert set(a) == {c.name for c in ARRAY_COLUMNS} | {"run", "index"}
    for col in ARRAY_COLUMNS:
        want = expected_column(col.name, rollouts)
        got = a[col.name]
        assert got.shape == want.shape, col.name
        assert np.array_equal(got, want, equal_nan=got.dtype.kind == "f"), col.name
    assert a["parameters"].shape == (len(rollouts), n_params)
    for col in ROLLOUT_COLUMNS:
        if col.role not in ("field", "derived") or col.name == "parameters":
            continue
        if col.tail == (3,):
            prefix = _VECTOR_PREFIX.get(col.name, f"{col.name}_")
            got = np.array([table[prefix + axis] for axis in "xyz"]).T
        else:
            got = np.array(table[col.name])
        assert np.array_equal(got, expected_column(col.name, rollouts), equal_nan=got.dtype.kind == "f"), col.name


def test_the_layout_has_a_column_for_every_field_of_the_rollout() -> None:
    from beerpong_core.store.layout import FIELD_COLUMNS, columns_of

    kept = {c.name for c in FIELD_COLUMNS} | {"bounces", "flags", "ball_trajectory"}  # the ragged: flat tables
    assert kept == {f.name for f in dataclasses.fields(Rollout)}
    assert all(c.units and c.description for c in COLUMNS)

    @dataclasses.dataclass(frozen=True)
    class Odd:
        x: complex = dataclasses.field(default=0j, metadata={"kind": "complex"})

    with pytest.raises(TypeError, match="Odd.x: the store keeps no field of kind 'complex'"):
        columns_of(Odd)


ADD_A_FIELD = """
import math, sys
import numpy as np
import beerpong_core
assert beerpong_core.__file__.startswith(sys.argv[1]), beerpong_core.__file__
from beerpong_core.rollout import Rollout
from beerpong_core.store import RolloutStore, open_store

old, new = sys.argv[2], sys.argv[3]
r = Rollout(parameters=np.arange(15.0), cup_position=[0, 2.5, 0.8], reward=0.5, spin_rate=12.5,
            landing_point=[0.1, 2.4, 0.8])
kw = dict(learner="x", learner_params={}, scenario="s", scenario_config={}, simulator="toy", simulator_config={},
          seed=0)
with RolloutStore.create_run(new, **kw) as run:
    run.append(r, iteration=0, sample=0)
with open_store(new) as store:
    assert store.rollouts() == [r]
    a, t = store.arrays(), store.table()
    assert a["spin_rate"].tolist() == [12.5] and a["landing_point"].tolist() == [[0.1, 2.4, 0.8]]
    assert t["spin_rate"] == [12.5] and t["landing_point_y"] == [2.4]
with open_store(old) as store:  # a run written before the field existed reads it as its default
    (back,) = store.rollouts()
    assert math.isnan(back.spin_rate) and np.isnan(back.landing_point).all()
    assert np.isnan(store.arrays()["spin_rate"]).all()
print("ok")
"""


def test_a_field_added_to_the_rollout_alone_is_stored_read_and_exported(tmp_path: Path) -> None:
    """Issue 22: adding a per-rollout field took ~9 edits in 6 files.  Here a copy of beerpong_core gets two new
    fields in rollout.py and nothing else: the store writes, reads, returns and exports them, and reads an older
    run without them as their defaults.  (The simulator that fills them and the docs table are the other two.)"""
    import shutil

    src = tmp_path / "src"
    shutil.copytree(REPO / "beerpong_core", src / "beerpong_core", ignore=shutil.ignore_patterns("__pycache__"))
    rollout_py = src / "beerpong_core" / "rollout.py"
    text = rollout_py.read_text()
    anchor = "    flags: tuple[str, ...] = _field("
    assert text.count(anchor) == 1
    added = ('    spin_rate: float = _field(math.nan, kind="number", units="rad/s", added=True, doc="ball spin")\n'
             '    landing_point: np.ndarray = _field(_NAN3, kind="vector3", units="m", added=True, '
             'doc="first contact")\n')
    rollout_py.write_text(text.replace(anchor, added + anchor))
    old = tmp_path / "old.h5"
    write_run(old, [make_rollout(1)])
    env = dict(os.environ, PYTHONPATH=str(src))
    proc = subprocess.run([sys.executable, "-c", ADD_A_FIELD, str(src), str(old), str(tmp_path / "new.h5")],
                          capture_output=True, text=True, env=env, timeout=60, cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


# ------------------------------------------------------- runs and filters
def test_several_runs_and_filters(tmp_path: Path) -> None:
    path = tmp_path / "runs.h5"
    cfg_a, cfg_b = {"dt": 0.001}, {"dt": 0.002}
    r = [make_rollout(i) for i in range(9)]  # cups 2.0, 2.1, 2.2, 2.0, ...
    write_run(path, r[:6], learner="pi2", simulator_config=cfg_a)
    write_run(path, r[6:8], learner="cma", simulator_config=cfg_b, seed=None, extra={"note": "x"})
    write_run(path, r[8:], learner="pi2", simulator_config=cfg_b)
    with open_store(path) as store:
        infos = store.runs()
        assert [i.run_id for i in infos] == ["run-0000", "run-0001", "run-0002"]
        assert [i.n_rollouts for i in infos] == [6, 2, 1]
        assert all(isinstance(i, RunInfo) and i.closed for i in infos)
        m0, m1 = infos[0].metadata, infos[1].metadata
        assert m0["learner"] == "pi2" and m0["learner_params"] == RUN_KW["learner_params"]
        assert m0["scenario"] == "fixed-cup" and m0["scenario_config"] == {"cup": 2.1}
        assert m0["simulator"] == "toy" and m0["simulator_config"] == cfg_a
        assert m0["simulator_config_hash"] == config_hash(cfg_a)
        assert m0["seed"] == 7 and "seed" not in m1
        assert m1["extra"] == {"note": "x"} and m0["extra"] == {}
        assert m0["schema_version"] == SCHEMA_VERSION and m0["n_params"] == 15
        assert m0["start_time"].endswith("+00:00") and m0["host"] and m0["beerpong_version"]

        assert store.rollouts() == [x.replace(ball_trajectory=None) for x in r]
        assert store.rollouts(with_trajectories=True) == r
        assert store.rollouts(run="run-0001", with_trajectories=True) == r[6:8]
        assert store.rollouts(run=2, with_trajectories=True) == r[8:]
        assert len(store.rollouts(run=["run-0000", 2])) == 7
        assert len(store.rollouts(learner="pi2")) == 7
        assert store.rollouts(learner="nobody") == []
        assert len(store.rollouts(simulator_hash=config_hash(cfg_b))) == 3
        assert len(store.rollouts(simulator_hash=config_hash(cfg_a)[:6])) == 6
        cups = [x.cup_position[1] for x in r]
        assert len(store.rollouts(cup=2.1)) == sum(abs(c - 2.1) < 1e-9 for c in cups)
        assert len(store.rollouts(cup=2.1 + 5e-7)) == sum(abs(c - 2.1) < 1e-9 for c in cups)
        assert len(store.rollouts(cup=(2.05, 2.25))) == sum(2.05 <= c <= 2.25 for c in cups)
        assert len(store.rollouts(learner="pi2", cup=2.0, run=0)) == sum(abs(c - 2.0) < 1e-9 for c in cups[:6])

        a = store.arrays(learner="pi2")
        assert list(a["run"]) == [0] * 6 + [2]
        assert list(a["index"]) == list(range(6)) + [0]
        assert a["cup_position"].shape == (7, 3) and a["reward"].shape == (7,)
        keys = {"parameters", "cup_position", "reward", "d2", "success", "status", "run", "iteration", "sample"}
        assert set(a) >= keys
        empty = store.arrays(learner="nobody")
        assert empty["parameters"].shape == (0, 15) and empty["status"].shape == (0,)

        with pytest.raises(StoreError) as exc:
            store.rollouts(run="run-0042")
        assert_store_error(exc, "run-0042", "run-0000, run-0001, run-0002")
        with pytest.raises(StoreError) as exc:
            store.arrays(run=7)
        assert_store_error(exc, "run-0007")


def test_append_to_existing_file_adds_a_run(tmp_path: Path) -> None:
    path = tmp_path / "s.h5"
    first = [make_rollout(i) for i in range(3)]
    assert write_run(path, first) == "run-0000"
    assert write_run(path, [make_rollout(10)], learner="cma") == "run-0001"
    with open_store(path) as store:
        assert [(i.run_id, i.n_rollouts) for i in store.runs()] == [("run-0000", 3), ("run-0001", 1)]
        assert store.rollouts(run=0, with_trajectories=True) == first
    with h5py.File(path, "r") as f:  # a closed store opens in any HDF5 reader
        assert f.attrs["format"].decode() == FORMAT and f.attrs["schema_version"] == SCHEMA_VERSION
        for col in COLUMNS:
            ds = f["runs/run-0000"][col.name]
            assert ds.attrs["units"] and ds.attrs["description"]
            assert ds.maxshape[0] is None and ds.chunks is not None
        for name, ds in f["runs/run-0000"].items():  # Fletcher-32 on every dataset; gzip and shuffle on one
            assert ds.fletcher32, name
            assert (ds.compression, ds.shuffle) == (("gzip", True) if name == "trajectory" else (None, False)), name
        # text attributes are fixed-length: a variable-length string's bytes would lie in the unchecksummed heap
        for obj in (f, f["runs/run-0000"], f["runs/run-0000/status"]):
            for key in obj.attrs:
                assert h5py.check_string_dtype(obj.attrs.get_id(key).dtype) is None or \
                    h5py.check_string_dtype(obj.attrs.get_id(key).dtype).length is not None, key
        assert f["runs/run-0000/n_complete"][0] == 3


def test_reader_in_the_writing_process(tmp_path: Path) -> None:
    path = tmp_path / "s.h5"
    with RolloutStore.create_run(path, **RUN_KW) as run:
        with open_store(path) as store:
            assert store.runs()[0].n_rollouts == 0
            for i in range(3):
                run.append(make_rollout(i), iteration=0, sample=i)
                info = store.runs()[0]
                assert info.n_rollouts == i + 1 and not info.closed
            assert store.rollouts(with_trajectories=True) == [make_rollout(i) for i in range(3)]
    with open_store(path) as store:
        assert store.runs()[0].closed


def test_config_hash_is_stable() -> None:
    cfg = {"b": [1, 2], "a": 1}
    assert config_hash(cfg) == hashlib.sha256(b'{"a":1,"b":[1,2]}').hexdigest()[:16]
    assert config_hash({"a": 1, "b": [1, 2]}) == config_hash(cfg)
    assert config_hash({"a": np.int64(1), "b": np.array([1, 2])}) == config_hash(cfg)
    assert config_hash({"a": 2}) != config_hash(cfg)


def _doc_tables() -> dict[str, str]:
    """``{dataset: "dtype, shape" cell}`` of the tables under "## Run datasets" in docs/store-format.md, with
    each row's last cell (its content) under ``name + " content"``."""
    doc = (REPO / "docs" / "store-format.md").read_text()
    section = doc.split("## Run datasets", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, str] = {}
    for line in section.splitlines():
        if not line.startswith("| `"):
            continue
        cells = [c.strip() for c in line.strip("|").split(" | ")]
        names = re.findall(r"`([^`]+)`", cells[0])
        assert len(names) == 1, f"one dataset per row: {line}"
        assert names[0] not in rows, f"{names[0]} listed twice"
        rows[names[0]] = cells[1]
        rows[names[0] + " content"] = cells[-1]
    return rows


def _doc_dtype_shape(col) -> str:
    """How the docs write a column's dtype and shape: e.g. "f8 (n, P)", "enum u1 (m,)", "i8 (1,)"."""
    from beerpong_core.store.layout import _P

    if col.codes is not None:
        dtype = "enum u1"
    elif col.dtype is np.bool_:
        dtype = "bool"
    else:
        dtype = np.dtype(col.dtype).str[1:]
    first = {"rollout": "n", "bounce": "m", "trajectory": "k", "flags": "b"}.get(col.table)
    if col.table == "bookkeeping":
        first = "e" if col.name == "error" else "1"
    dims = [first] + ["P" if t == _P else str(t) for t in col.tail]
    return f"{dtype} ({', '.join(dims)}{',' if len(dims) == 1 else ''})"


def test_the_docs_table_lists_exactly_the_layouts_datasets() -> None:
    """docs/store-format.md's dataset tables are the layout's table: the same datasets (one per row), each with
    its dtype and shape, and every column added after the first files marked as added."""
    from beerpong_core.store.layout import BOOKKEEPING

    rows = _doc_tables()
    listed = {k for k in rows if not k.endswith(" content")}
    layout = {c.name: c for c in (*COLUMNS, *BOOKKEEPING)}
    assert listed == set(layout), \
        f"docs only: {sorted(listed - set(layout))}; layout only: {sorted(set(layout) - listed)}"
    for name, col in layout.items():
        assert rows[name] == _doc_dtype_shape(col), \
            f"{name}: the docs say {rows[name]!r}, the layout {_doc_dtype_shape(col)!r}"
        assert ("Added" in rows[name + " content"]) == col.added, f"{name}: marked as added in the docs iff added"


def test_format_doc_names_every_attribute() -> None:
    from beerpong_core.store.schema import _ATTRS

    doc = (REPO / "docs" / "store-format.md").read_text()
    names = ["units", "description", "codes", "format", "schema_version", *_ATTRS]
    missing = [n for n in names if f"`{n}`" not in doc]
    assert not missing, f"docs/store-format.md does not describe {missing}"
    assert f"SCHEMA_VERSION = {SCHEMA_VERSION}" in doc or f"schema version {SCHEMA_VERSION}" in doc.lower()
    attributes = doc.split("## Run `/runs/run-NNNN`: attributes", 1)[1].split("\n## ", 1)[0]
    assert "`spec` | str | JSON object" in attributes and "Added in beerpong-core" in attributes


def test_the_docs_list_the_export_columns() -> None:
    from beerpong_core.store.export import _row_names

    reading = (REPO / "docs" / "store-format.md").read_text().split("## Reading", 1)[1].split("\n## ", 1)[0]
    spelled = set(re.findall(r"`([a-z0-9_]+)`", reading))
    for trio in re.findall(r"`([a-z0-9]+_)x, _y, _z`", reading):  # "`release_x, _y, _z`"
        spelled |= {trio + a for a in "xyz"}
    for trio in re.findall(r"`([a-z0-9]+_v)x, _vy, _vz`", reading):  # "`release_vx, _vy, _vz`"
        spelled |= {trio + a for a in "xyz"}
    for trio in re.findall(r"`([a-z]+)_x, \1_y, \1_z`", reading):  # "`cup_x, cup_y, cup_z`"
        spelled |= {f"{trio}_{a}" for a in "xyz"}
    missing = [c for c in _row_names() if c not in spelled]
    assert not missing, f"the export's columns {missing} are not in docs/store-format.md, Reading"


# ---------------------------------------------------------------- crashes
@pytest.mark.parametrize("kill_after", [20, 26, 33])
def test_sigkilled_writer_leaves_every_reported_rollout(tmp_path: Path, kill_after: int) -> None:
    path = tmp_path / "killed.h5"
    proc = start_writer(path)
    reported = 0
    assert proc.stdout is not None
    for line in proc.stdout:
        reported = int(line)
        if reported >= kill_after:
            break
    proc.send_signal(signal.SIGKILL)  # the writer is mid-append by now
    proc.wait(timeout=10)
    assert reported >= kill_after, proc.stderr.read() if proc.stderr else ""

    with open_store(path) as store:
        (info,) = store.runs()
        assert info.n_rollouts >= reported and not info.closed
        back = store.rollouts(with_trajectories=True)
        assert back == [make_rollout(i) for i in range(info.n_rollouts)]
        assert list(store.arrays()["iteration"]) == [i // 10 for i in range(info.n_rollouts)]
    n = info.n_rollouts

    # A plain HDF5 reader refuses the file until its flags are cleared; a new writer recovers it itself (below,
    # on a copy; here `bp store repair` does it by hand).
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    copy = tmp_path / "killed-copy.h5"
    copy.write_bytes(path.read_bytes())
    with RolloutStore.create_run(copy, **RUN_KW) as run:
        assert run.recovered and run.run_id == "run-0001"
    with open_store(copy) as store:
        assert store.rollouts(run=0, with_trajectories=True) == [make_rollout(i) for i in range(n)]

    size = path.stat().st_size
    assert repair(path) is True
    assert path.stat().st_size >= size  # clearing flags must not truncate the file
    assert repair(path) is False
    with h5py.File(path, "r") as f:
        assert f["runs/run-0000/n_complete"][0] == n
    assert write_run(path, [make_rollout(100)]) == "run-0001"
    with open_store(path) as store:
        assert [i.n_rollouts for i in store.runs()] == [n, 1]
        assert store.rollouts(run=0, with_trajectories=True) == [make_rollout(i) for i in range(n)]


def _kill_while_adding_a_run(path: Path) -> None:
    """A real writer process killed while it adds a run to ``path`` (before its switch to SWMR mode)."""
    code = (
        "import h5py, sys, time\n"
        "f = h5py.File(sys.argv[1], 'r+', libver=('v110', 'latest'))\n"
        "f['runs'].create_group('run-0001')\n"
        "f.flush()\n"
        "print('ready', flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)


def test_writer_killed_before_swmr_is_recovered_by_repair_or_the_next_reader(tmp_path: Path) -> None:
    """A kill while a run is being created (before SWMR mode) leaves flags even SWMR readers refuse; it made the
    whole store unreadable to bp until someone ran bp store repair."""
    path = tmp_path / "half.h5"
    write_run(path, [make_rollout(0), make_rollout(1)])
    _kill_while_adding_a_run(path)
    copy = tmp_path / "half-copy.h5"
    copy.write_bytes(path.read_bytes())
    with pytest.raises(OSError):  # no HDF5 reader opens it as it is
        h5py.File(path, "r", swmr=True)
    assert repair(path) is True
    with open_store(copy) as store:  # and bp's reader recovers it itself (no writer is alive: the lock is free)
        assert store.recovered
        assert [i.run_id for i in store.runs()] == ["run-0000"]
    with open_store(path) as store:  # the half-created run (no n_complete) is skipped
        assert [i.run_id for i in store.runs()] == ["run-0000"]
        assert store.rollouts(with_trajectories=True) == [make_rollout(0), make_rollout(1)]
    assert write_run(path, [make_rollout(2)]) == "run-0002"


def test_reader_while_writing(tmp_path: Path) -> None:
    path = tmp_path / "live.h5"
    total = 120
    proc = start_writer(path, limit=total, delay=0.003)
    assert proc.stdout is not None
    first = proc.stdout.readline()
    assert first.strip() == "1", proc.stderr.read() if proc.stderr else ""
    lines: list[str] = []
    drain = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)  # type: ignore[arg-type]
    drain.start()
    expected = [make_rollout(i) for i in range(total)]

    # A second writer and a repair are refused while the writer is alive.
    with pytest.raises(StoreError) as exc:
        RolloutStore.create_run(path, **RUN_KW)
    assert_store_error(exc, "another process is writing")
    with pytest.raises(StoreError) as exc:
        repair(path)
    assert_store_error(exc, "still writing")

    counts = []
    long_lived = open_store(path)
    long_counts = []
    while proc.poll() is None and len(counts) < 40:
        with open_store(path) as store:
            info = store.runs()[0]
            back = store.rollouts(with_trajectories=True)
            assert len(back) >= info.n_rollouts  # more may have completed in between: never fewer
            assert back == expected[: len(back)]
            counts.append(len(back))
        long_counts.append(long_lived.runs()[0].n_rollouts)
        time.sleep(0.01)
    assert long_lived.rollouts(with_trajectories=True) == expected[: len(long_lived.rollouts())]
    long_lived.close()
    proc.wait(timeout=30)
    drain.join(timeout=5)
    assert proc.returncode == 0 and lines[-1].strip() == "done"

    assert len(counts) >= 5
    assert counts == sorted(counts) and counts[-1] > counts[0], counts
    assert long_counts == sorted(long_counts) and long_counts[-1] > long_counts[0], long_counts
    with open_store(path) as store:
        (info,) = store.runs()
        assert info.n_rollouts == total and info.closed
        assert store.rollouts(with_trajectories=True) == expected


# ------------------------------------------------------------- bad files
def test_missing_path(tmp_path: Path) -> None:
    with pytest.raises(StoreError) as exc:
        open_store(tmp_path / "nope.h5")
    assert_store_error(exc, "nope.h5", "does not exist")
    with pytest.raises(StoreError) as exc:
        open_store(tmp_path)
    assert_store_error(exc, "not a file")
    with pytest.raises(StoreError) as exc:
        RolloutStore.create_run(tmp_path / "no" / "dir" / "s.h5", **RUN_KW)
    assert_store_error(exc, "does not exist")


def test_not_hdf5(tmp_path: Path) -> None:
    text = tmp_path / "notes.h5"
    text.write_text("just some text, not HDF5\n" * 100)
    with pytest.raises(StoreError) as exc:
        open_store(text)
    assert_store_error(exc, "not an HDF5 file")
    with pytest.raises(StoreError) as exc:
        RolloutStore.create_run(text, **RUN_KW)
    assert_store_error(exc, "not an HDF5 file")
    assert text.read_text().startswith("just some text")
    empty = tmp_path / "empty.h5"
    empty.touch()
    with pytest.raises(StoreError) as exc:
        open_store(empty)
    assert_store_error(exc, "empty")


def test_hdf5_but_not_a_store(tmp_path: Path) -> None:
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["data"] = np.arange(5)
    before = path.read_bytes()
    with pytest.raises(StoreError) as exc:
        open_store(path)
    assert_store_error(exc, "not a beerpong rollout store", "format='beerpong-rollouts'")
    with pytest.raises(StoreError) as exc:
        RolloutStore.create_run(path, **RUN_KW)
    assert_store_error(exc, "not a beerpong rollout store")
    assert path.read_bytes() == before  # never overwritten


def test_newer_schema_version(tmp_path: Path) -> None:
    path = tmp_path / "future.h5"
    write_run(path, [make_rollout(0)])
    with h5py.File(path, "r+") as f:
        f["runs/run-0000"].attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(StoreError) as exc:  # every run is checked on open
        open_store(path)
    assert_store_error(exc, "run-0000", f"schema version {SCHEMA_VERSION + 1}", "upgrade beerpong-core")
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(StoreError) as exc:
        open_store(path)
    assert_store_error(exc, f"schema version {SCHEMA_VERSION + 1}", "upgrade beerpong-core")
    with pytest.raises(StoreError) as exc:
        RolloutStore.create_run(path, **RUN_KW)
    assert_store_error(exc, "upgrade beerpong-core")


def test_parameter_length_mismatch(tmp_path: Path) -> None:
    path = tmp_path / "s.h5"
    with RolloutStore.create_run(path, **RUN_KW) as run:
        run.append(make_rollout(0), iteration=0, sample=0)
        with pytest.raises(StoreError) as exc:
            run.append(make_rollout(1).replace(parameters=np.zeros(7)), iteration=0, sample=1)
        assert_store_error(exc, "7 parameters", "stores 15", "n_params=7")
        run.append(make_rollout(2), iteration=0, sample=2)
    with open_store(path) as store:
        assert store.rollouts(with_trajectories=True) == [make_rollout(0), make_rollout(2)]
    with pytest.raises(StoreError) as exc:
        run.append(make_rollout(3), iteration=0, sample=3)
    assert_store_error(exc, "closed")


def test_bad_metadata(tmp_path: Path) -> None:
    path = tmp_path / "s.h5"
    with pytest.raises(StoreError) as exc:
        RolloutStore.create_run(path, **{**RUN_KW, "learner_params": {"f": object()}})
    assert_store_error(exc, "learner_params", "JSON")
    assert not path.exists()
    with pytest.raises(StoreError) as exc:
        RolloutStore.create_run(path, **{**RUN_KW, "seed": 2**70})
    assert_store_error(exc, "seed")


@pytest.mark.parametrize("fraction", [100, 0.01, 0.1, 0.5, 0.9, 0.99])
def test_a_truncated_copy_is_refused_at_once_by_every_reader(tmp_path, fraction, subprocess_env):
    """Readers open with swmr=True, which skips HDF5's end-of-file check: truncated copies hung `bp store info`,
    `--warm-start` and `bp gp fit` (minutes), or were read silently partial (250 of 300 rollouts)."""
    import subprocess
    import sys

    source = REPO / "datasets" / "run42.h5"
    data = source.read_bytes()
    keep = fraction if fraction > 1 else int(len(data) * fraction)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(data[:keep])
    with pytest.raises(StoreError, match="truncated") as err:
        open_store(cut)
    assert "copy the file again" in err.value.fix
    with pytest.raises(StoreError, match="truncated"):
        repair(cut)
    assert cut.read_bytes() == data[:keep]  # nothing written
    for args in (["store", "info", str(cut)], ["store", "repair", str(cut)]):
        proc = subprocess.run([sys.executable, "-m", "beerpong_core.cli", *args], capture_output=True, text=True,
                              timeout=60, env=subprocess_env)
        assert proc.returncode == 2 and "truncated" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def _corrupted(tmp_path: Path, edit) -> Path:
    """A real store of 5 rollouts (with bounces), then one value changed with h5py as a damaged file would have it."""
    import h5py

    path = tmp_path / "damaged.h5"
    write_run(path, [make_rollout(i) for i in range(5)])
    with h5py.File(path, "r+") as f:
        edit(f["runs/run-0000"], f)
    return path


@pytest.mark.parametrize("value", [1_000_000, -5])
def test_a_damaged_rollout_counter_is_an_error_not_a_count(tmp_path, value):
    """Readers trusted a corrupted n_complete: `bp store info` reported 1,000,000 or -5 rollouts."""
    path = _corrupted(tmp_path, lambda g, f: g["n_complete"].__setitem__(0, value))
    with pytest.raises(StoreError) as err:
        open_store(path)
    assert_store_error(err, "run-0000", "n_complete", str(value))


@pytest.mark.parametrize("value", [0, -1, 1.9, "1"])
def test_a_schema_version_the_format_never_had_is_refused(tmp_path, value):
    path = _corrupted(tmp_path, lambda g, f: f.attrs.__setitem__("schema_version", value))
    with pytest.raises(StoreError) as err:
        open_store(path)
    assert_store_error(err, "schema_version")


@pytest.mark.parametrize("column, value, words", [("status", 200, ("dataset 'status'", "status code 200")),
                                                   ("bounce_start", 10**6, ("bounce table",)),
                                                   ("flags_len", -3, ("flag table",))])
def test_an_impossible_stored_value_is_named_not_a_traceback(tmp_path, column, value, words):
    path = _corrupted(tmp_path, lambda g, f: g[column].__setitem__(2, value))  # an enum takes a code it lacks too
    with open_store(path) as store, pytest.raises(StoreError) as err:
        store.rollouts()
    assert_store_error(err, "run-0000", "rollout 2", *words)
    if column == "status":
        with open_store(path) as store, pytest.raises(StoreError) as err:
            store.arrays()
        assert_store_error(err, "rollout 2", "status code 200")


@pytest.mark.parametrize("change, words", [
    ({"reward": float("nan")}, "reward nan"), ({"reward": float("inf")}, "reward inf"), ({"reward": 42.0}, "reward 42"),
    ({"reward": -1.0}, "reward -1"), ({"cup_position": [0.0, float("nan"), 0.8]}, "cup position"),
    ({"parameters": [float("nan")] * 15}, "non-finite parameters"),
])
def test_an_impossible_rollout_is_refused_with_the_plugin_named_and_the_run_records_why(tmp_path, change, words):
    """The store wrote NaN, inf, 42 and -1 rewards and NaN parameters with status ok."""
    path = tmp_path / "s.h5"
    with pytest.raises(StoreError) as err:
        with RolloutStore.create_run(path, **{**RUN_KW, "simulator": "buggy-sim"}) as run:
            run.append(make_rollout(0), iteration=0, sample=0)
            run.append(make_rollout(1).replace(status="ok", **change), iteration=0, sample=1)
    assert_store_error(err, "buggy-sim", words, "1 earlier rollouts kept")
    with open_store(path) as store:
        (info,) = store.runs()
        assert store.rollouts(with_trajectories=True) == [make_rollout(0)]
    assert not info.closed and "buggy-sim" in info.error  # ended by the error, not finished normally


def test_a_run_ended_by_an_error_records_it_and_an_old_run_reads_without_it(tmp_path):
    path = tmp_path / "s.h5"
    with pytest.raises(RuntimeError):
        with RolloutStore.create_run(path, **RUN_KW) as run:
            run.append(make_rollout(0), iteration=0, sample=0)
            raise RuntimeError("worker 3 died")
    with RolloutStore.create_run(path, **RUN_KW) as run:
        run.append(make_rollout(1), iteration=0, sample=0)
    with h5py.File(path, "r+") as f:  # a run written before the error dataset existed
        del f["runs/run-0001/error"]
    with open_store(path) as store:
        first, second = store.runs()
    assert first.error == "RuntimeError: worker 3 died" and not first.closed and first.n_rollouts == 1
    assert second.error is None and second.closed


@pytest.mark.parametrize("kill", ["while adding a run", "while appending (SWMR)"])
def test_the_next_writer_recovers_a_killed_writers_file_and_appends(tmp_path: Path, kill: str) -> None:
    """After a crash the next writer asked the user to run `bp store repair`; the kernel's lock says nobody writes."""
    path = tmp_path / "crashed.h5"
    write_run(path, [make_rollout(0), make_rollout(1)])
    if kill == "while adding a run":
        _kill_while_adding_a_run(path)
    else:
        proc = start_writer(path, limit=-1)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            with open_store(path) as store:
                if len(store.runs()) == 2 and store.runs()[1].n_rollouts >= 3:
                    break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    with RolloutStore.create_run(path, **RUN_KW) as run:
        assert run.recovered
        run.append(make_rollout(5), iteration=0, sample=0)
    with open_store(path) as store:
        runs = store.runs()
        assert store.rollouts(run="run-0000", with_trajectories=True) == [make_rollout(0), make_rollout(1)]
        assert store.rollouts(run=runs[-1].run_id) == [make_rollout(5).replace(ball_trajectory=None)]
    with h5py.File(path, "r"):  # and plain HDF5 readers open it again
        pass
    with RolloutStore.create_run(path, **RUN_KW) as run:  # a clean file needs no recovery
        assert not run.recovered


def test_a_writer_killed_while_creating_a_store_leaves_no_hidden_file_behind(tmp_path: Path) -> None:
    path = tmp_path / "new.h5"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".new.h5.creating-{dead.pid}"
    stale.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 22000)  # what a writer killed during creation leaves
    living = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    busy = tmp_path / f".new.h5.creating-{living.pid}"  # a writer that is creating the file right now
    busy.write_bytes(b"")
    try:
        write_run(path, [make_rollout(0)])
        assert not stale.exists() and busy.exists()
    finally:
        living.kill()
        living.wait()


def test_append_many_stores_what_appending_one_by_one_stores(tmp_path):
    """A batch written in one append_many reads back exactly as the same rollouts appended one at a time."""
    batch = [make_rollout(i) for i in range(12)]  # every status, bounces, flags, some trajectories
    one, many = tmp_path / "one.h5", tmp_path / "many.h5"
    with RolloutStore.create_run(one, **RUN_KW) as run:
        for k, r in enumerate(batch[:5]):
            run.append(r, iteration=0, sample=k)
        for k, r in enumerate(batch[5:]):
            run.append(r, iteration=1, sample=k)
    with RolloutStore.create_run(many, **RUN_KW) as run:
        run.append_many(batch[:5], iteration=0)
        run.append_many([], iteration=1)
        run.append_many(batch[5:], iteration=1, samples=range(7))
        assert run.n_rollouts == 12
    with open_store(one) as a, open_store(many) as b:
        assert a.rollouts(with_trajectories=True) == b.rollouts(with_trajectories=True) == batch
        for key, value in a.arrays().items():
            other = b.arrays()[key]
            assert np.array_equal(value, other, equal_nan=value.dtype.kind == "f"), key


def test_append_many_writes_nothing_of_a_batch_with_a_bad_rollout(tmp_path):
    path = tmp_path / "s.h5"
    bad = make_rollout(1).replace(reward=1.5)
    with RolloutStore.create_run(path, **RUN_KW) as run:
        run.append_many([make_rollout(0)], iteration=0)
        with pytest.raises(StoreError, match="reward 1.5"):
            run.append_many([make_rollout(2), bad], iteration=1)
        with pytest.raises(ValueError, match="2 rollouts but 1 sample"):
            run.append_many([make_rollout(2), make_rollout(3)], iteration=1, samples=[0])
        assert run.n_rollouts == 1
    with open_store(path) as store:
        assert store.rollouts(with_trajectories=True) == [make_rollout(0)]


# ------------------------------------------------------------- the run's spec
def test_a_runs_spec_is_stored_and_read_back(tmp_path):
    path = tmp_path / "s.h5"
    spec = {"learner": "osp", "learner_settings": {"b": 0.01}, "seed": 3, "warm_start": ["a.h5"], "cup": None}
    write_run(path, [make_rollout(0)], spec=spec)
    write_run(path, [make_rollout(1)])
    with open_store(path) as store:
        with_spec, without = store.runs()
    assert with_spec.metadata["spec"] == spec and without.metadata["spec"] is None
    with h5py.File(path, "r") as f:  # JSON text, absent when not given (so an older reader sees nothing new)
        assert json.loads(f["runs/run-0000"].attrs["spec"]) == spec and "spec" not in f["runs/run-0001"].attrs
    for bad, words in ((["osp"], "spec must be a mapping"), ({"f": object()}, "spec cannot be stored as JSON")):
        with pytest.raises(StoreError) as exc:
            RolloutStore.create_run(tmp_path / "t.h5", **RUN_KW, spec=bad)
        assert_store_error(exc, words)
    assert not (tmp_path / "t.h5").exists()


@pytest.mark.parametrize("value, words", [("[1, 2]", "JSON but not an object"), ("{", "is not JSON"),
                                          (7, "is not a string")])
def test_a_spec_that_is_no_json_object_is_refused(tmp_path, value, words):
    path = _corrupted(tmp_path, lambda g, f: g.attrs.__setitem__("spec", value))
    with pytest.raises(StoreError) as exc:
        open_store(path)
    assert_store_error(exc, "run run-0000", "attribute 'spec'", words)


# ------------------------------------------------------------- checksums
def without_checksums(src: Path, dst: Path) -> None:
    """``src`` as the writer wrote stores before the checksums: the same datasets, chunks and gzip'd trajectory,
    no Fletcher-32, text attributes as variable-length strings."""

    def text(v):
        return v.decode() if isinstance(v, bytes) else v

    with h5py.File(src, "r") as a, h5py.File(dst, "w", libver=("v110", "latest")) as b:
        for k, v in a.attrs.items():
            b.attrs[k] = text(v)
        runs = b.create_group("runs")
        for name, g in a["runs"].items():
            h = runs.create_group(name)
            for k, v in g.attrs.items():
                h.attrs[k] = text(v)
            for dname, ds in g.items():
                gz = {"compression": "gzip", "compression_opts": 4, "shuffle": True} if ds.compression else {}
                new = h.create_dataset(dname, data=ds[()], maxshape=ds.maxshape, chunks=ds.chunks, dtype=ds.dtype, **gz)
                for k, v in ds.attrs.items():
                    new.attrs[k] = text(v)


def test_a_store_written_before_the_checksums_reads_as_before_and_says_it_has_none(tmp_path):
    new, old = tmp_path / "new.h5", tmp_path / "old.h5"
    rollouts = [make_rollout(i) for i in range(6)]
    write_run(new, rollouts, spec={"seed": 1})
    without_checksums(new, old)
    with open_store(new) as a, open_store(old) as b:
        assert [(r.run_id, r.metadata, r.n_rollouts, r.closed) for r in a.runs()] == \
               [(r.run_id, r.metadata, r.n_rollouts, r.closed) for r in b.runs()]
        assert b.rollouts(with_trajectories=True) == rollouts
        assert [r.checksums for r in a.runs()] == [True] and [r.checksums for r in b.runs()] == [False]
    from click.testing import CliRunner

    from beerpong_core.cli import cli

    states = {p: [r["state"]
                  for r in json.loads(CliRunner().invoke(cli, ["store", "info", str(p), "--json"]).stdout)["runs"]]
              for p in (new, old)}
    assert states == {new: ["closed"], old: ["closed, no checksums"]}


def _flip_in_chunk(path: Path, dataset: str, byte: int = 3) -> None:
    """Change one byte of the first chunk of ``dataset`` of run-0000, as a damaged disk or copy would."""
    with h5py.File(path, "r") as f:
        offset = f["runs/run-0000"][dataset].id.get_chunk_info(0).byte_offset
    data = bytearray(path.read_bytes())
    data[offset + byte] ^= 0x10
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("dataset", ["reward", "parameters", "bounces_position", "flags_json", "trajectory"])
def test_a_changed_byte_of_data_is_an_error_naming_run_and_dataset_not_a_number(tmp_path, dataset):
    """Before: a flipped byte read as a cup z of 8e-290, a parameter 0.1449 for 0.1415, an end time of 0.128 s."""
    path, old = tmp_path / "s.h5", tmp_path / "old.h5"
    rollouts = [make_rollout(i) for i in range(6)]
    write_run(path, rollouts)
    without_checksums(path, old)
    _flip_in_chunk(path, dataset)
    with open_store(path) as store, pytest.raises(StoreError) as exc:
        store.rollouts(with_trajectories=True)
    assert_store_error(exc, "run run-0000", f"dataset {dataset!r}", "Fletcher-32 checksum")
    if dataset in ("reward", "parameters"):  # without checksums the same byte is silently another number
        _flip_in_chunk(old, dataset, byte=3 if dataset == "parameters" else 1)
        with open_store(old) as store:
            assert store.rollouts(with_trajectories=True) != rollouts
