"""Reading damaged and hostile stores (issue 24): never a hang, never a silently wrong number, bounded memory,
never a traceback.

Real stores written by the writer in ``tmp_path``, damaged as a disk, a copy or a hostile author would damage
them, then read in real subprocesses with a time limit (a hang inside HDF5 ignores Python's signals) and, for
the crafted stores, under an address-space limit (``resource.setrlimit``): every read is the original or one
``StoreError`` naming the run and the dataset.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from beerpong_core.rollout import Rollout
from beerpong_core.store import RolloutStore, open_store

REPO = Path(__file__).resolve().parents[1]
RUN42 = REPO / "datasets" / "run42.h5"
KW = dict(learner="osp", learner_params={"b": 0.01}, scenario="static", scenario_config={"cup": 2.0},
          simulator="drake", simulator_config={"dt": 0.001}, seed=42)
MEMORY_LIMIT = 1 << 30  # bytes of address space for every reading child: "under 1 GB"


def real_rollouts(n: int) -> list[Rollout]:
    """The first ``n`` rollouts of run42.h5 (real simulator rollouts: bounces, flags, every status it met)."""
    with open_store(RUN42) as store:
        return store.rollouts(run=0)[:n]


def small_store(path: Path) -> Path:
    """Two runs: 12 real rollouts (closed), and 4 more with trajectories ended by an error."""
    rollouts = real_rollouts(12)
    with RolloutStore.create_run(path, **KW, spec={"learner": "osp", "seed": 42}) as run:
        for i, r in enumerate(rollouts):
            run.append(r, iteration=i, sample=0)
    rng = np.random.default_rng(0)
    with pytest.raises(RuntimeError):
        with RolloutStore.create_run(path, **{**KW, "seed": 43}) as run:
            run.append_many([r.replace(ball_trajectory=rng.normal(size=(20, 4)).astype(np.float32))
                             for r in rollouts[:4]], iteration=0)
            raise RuntimeError("worker 1 died")
    return path


# The child reads a store as bp does and prints one line: SAME (as the original), ERROR <problem>, or what went
# wrong.  The flip child loops over many offsets; SIGALRM's default action ends it if a read hangs.
READ = r"""
import hashlib, json, os, signal, sys
from beerpong_core.errors import StoreError
from beerpong_core.store import open_store
from beerpong_core.store.lock import _WriterLock


def digest(path):
    with open_store(path) as s:
        swmr = getattr(s, "_swmr", None)  # (getattr: the same child runs against older readers, to see them fail)
        runs = [(r.run_id, r.n_rollouts, r.closed, r.error, getattr(r, "checksums", None), r.metadata)
                for r in s.runs()]
        rows = [r.to_dict() for r in s.rollouts(with_trajectories=True)]
        arrays = {k: [v.dtype.str, v.shape, v.tolist()] for k, v in s.arrays().items()}
        table = s.table()
    text = json.dumps([runs, rows, arrays, table], sort_keys=True, default=str)
    return swmr, hashlib.sha256(text.encode()).hexdigest()


def outcome(path, original):
    try:
        swmr, d = digest(path)
        return ("SAME" if d == original else "DIFFERENT") + (" swmr" if swmr else "")
    except StoreError as err:
        assert err.fix and "\n" not in err.problem, err
        return "ERROR " + err.problem
    except BaseException as exc:
        return f"RAISED {type(exc).__name__}: {exc}".replace("\n", " ")
"""

FLIPS = READ + r"""
import numpy as np

source, work, seed, n, hold = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "hold"
data = open(source, "rb").read()
original = digest(source)[1]
rng = np.random.default_rng(seed)
offsets = rng.choice(len(data), size=n, replace=False)
xors = rng.integers(1, 256, size=n)
for k, (offset, x) in enumerate(zip(offsets.tolist(), xors.tolist())):
    copy = os.path.join(work, f"flip{k}.h5")
    damaged = bytearray(data)
    damaged[offset] ^= x
    with open(copy, "wb") as fh:
        fh.write(damaged)
    lock = _WriterLock(copy)
    if hold:  # as a live writer would: readers then open in SWMR mode
        lock.acquire()
    print(f"{offset} START", flush=True)
    signal.alarm(10)
    print(f"{offset} {outcome(copy, original)}", flush=True)
    signal.alarm(0)
    lock.release()
    os.unlink(copy)
print("DONE", flush=True)
"""


def run_flips(source: Path, work: Path, seed: int, n: int, hold: bool) -> dict[str, list[str]]:
    proc = subprocess.run([sys.executable, "-c", FLIPS, str(source), str(work), str(seed), str(n),
                           "hold" if hold else "free"], capture_output=True, text=True, timeout=600)
    lines = proc.stdout.splitlines()
    started = [line.split()[0] for line in lines if line.endswith(" START")]
    assert proc.returncode == 0 and lines and lines[-1] == "DONE", (
        f"the reading child ended with {proc.returncode} at offset {started[-1] if started else '?'} "
        f"(-14: a read hung for 10 s; -11: a segfault): {proc.stderr[-2000:]}")
    outcomes: dict[str, list[str]] = {}
    for line in lines[:-1]:
        offset, what = line.split(" ", 1)
        if what != "START":
            outcomes.setdefault(what.split()[0], []).append(f"{offset}: {what}")
    return outcomes


@pytest.mark.slow
def test_random_byte_flips_read_as_the_original_or_as_one_error(tmp_path):
    """Before: 8 of 140 reads of flipped run42.h5 copies were silently different numbers, 25 hung for good."""
    source = small_store(tmp_path / "small.h5")
    outcomes = run_flips(source, tmp_path, seed=24, n=240, hold=False)
    assert set(outcomes) <= {"SAME", "ERROR"}, {k: v[:5] for k, v in outcomes.items() if k not in ("SAME", "ERROR")}
    assert len(outcomes.get("ERROR", [])) > 100 and outcomes.get("SAME")  # the checksums see almost every byte


@pytest.mark.slow
def test_random_byte_flips_of_a_store_a_writer_holds_are_errors_within_seconds_not_hangs(tmp_path):
    """A reader of a store a writer holds opens it in SWMR mode, where HDF5 retried a bad checksum 100 times with
    doubling sleeps (2**100 ns): the hangs at 0 % CPU.  With the attempts capped every read answers."""
    source = small_store(tmp_path / "small.h5")
    outcomes = run_flips(source, tmp_path, seed=7, n=60, hold=True)
    assert set(outcomes) <= {"SAME", "ERROR"}, {k: v[:5] for k, v in outcomes.items() if k not in ("SAME", "ERROR")}
    assert all(line.endswith("swmr") for line in outcomes.get("SAME", []))  # read as a live writer's file


SWMR_READ = READ + r"""
import time
path = sys.argv[1]
t = time.monotonic()
print(outcome(path, ""), round(time.monotonic() - t, 2), flush=True)
"""


def test_a_bad_metadata_checksum_in_swmr_mode_is_an_error_within_a_second(tmp_path):
    """The hang itself: a store a writer holds, one byte of a dataset's object header changed.  Without the cap
    on HDF5's metadata read attempts the reading child sleeps for ever (this test then fails by its timeout)."""
    from beerpong_core.store.lock import _WriterLock

    path = small_store(tmp_path / "s.h5")
    data = bytearray(path.read_bytes())
    headers = [i for i in range(len(data) - 4) if data[i:i + 4] == b"OHDR"]
    data[headers[-1] + 7] ^= 0x20  # inside the last object header: a dataset's, read when its rows are
    path.write_bytes(bytes(data))
    lock = _WriterLock(path)
    lock.acquire()  # a writer holds the store: the reader must use SWMR
    try:
        proc = subprocess.run([sys.executable, "-c", SWMR_READ, str(path)], capture_output=True, text=True,
                              timeout=20)
    finally:
        lock.release()
    assert proc.returncode == 0, proc.stderr
    what, seconds = proc.stdout.strip().rsplit(" ", 1)
    assert what.startswith("ERROR ") and "checksum" in what and float(seconds) < 1.0, proc.stdout


# ------------------------------------------------------------------------------- crafted stores
def crafted_base(path: Path) -> Path:
    """One run of 10 real rollouts, all status ok (about 94 KB), closed: what every crafted store starts from."""
    rollouts = [r.replace(status="ok") for r in real_rollouts(10)]
    with RolloutStore.create_run(path, **KW) as run:
        for i, r in enumerate(rollouts):
            run.append(r, iteration=i, sample=0)
    return path


def _replace(group: h5py.Group, name: str, **kwargs) -> None:
    del group[name]
    group.create_dataset(name, **kwargs)


def _other_file(tmp: Path) -> Path:
    other = tmp / "other.h5"
    with h5py.File(other, "w") as f:
        f["data"] = np.full(10, 0.5)
    return other


def _external_storage(g, tmp):  # its bytes are /etc/passwd: read as floats, best reward 1.4e279
    _replace(g, "reward", shape=(10,), dtype="f8", external=[("/etc/passwd", 0, 80)])


def _external_link(g, tmp):
    del g["reward"]
    g["reward"] = h5py.ExternalLink(str(_other_file(tmp)), "/data")


def _external_run(g, tmp):  # another file's run read as this store's
    other = tmp / "other-store.h5"
    crafted_base(other)
    g.file["runs"]["run-0001"] = h5py.ExternalLink(str(other), "/runs/run-0000")


def _soft_link(g, tmp):
    del g["reward"]
    g["reward"] = h5py.SoftLink("/runs/run-0000/delta")


def _virtual(g, tmp):
    layout = h5py.VirtualLayout(shape=(10,), dtype="f8", maxshape=(None,))
    layout[:] = h5py.VirtualSource(str(_other_file(tmp)), "data", shape=(10,))
    del g["reward"]
    g.create_virtual_dataset("reward", layout)


def _set(name, row, value, column=None):
    def edit(g, tmp):
        if column is None:
            g[name][row] = value
        else:
            g[name][row, column] = value
    return edit


def _parameters_of(columns):
    def edit(g, tmp):
        data = g["parameters"][:, 0] if columns is None else g["parameters"][:, :columns]
        _replace(g, "parameters", data=data, maxshape=(None,) + data.shape[1:], chunks=True)
    return edit


def _attr(name, value):
    def edit(g, tmp):
        g.attrs[name] = value
    return edit


def _reward_as(dtype):
    def edit(g, tmp):
        _replace(g, "reward", data=np.array(["0.5"] * 10, dtype=dtype), maxshape=(None,), chunks=True)
    return edit


def _empty_counter(g, tmp):
    _replace(g, "n_complete", shape=(0,), maxshape=(1,), chunks=(1,), dtype="i8")


def _claims_2gb(g, tmp):  # a 94 KB file whose error dataset claims 2 GB: 5.8 GB of memory, then a MemoryError
    g["error"].resize(2_000_000_000, axis=0)
    g["closed"][0] = 2


def _claims_2e8_rows(g, tmp):  # asked for 22.4 GiB
    for name, ds in g.items():
        if ds.shape[0] == 10 and name not in ("n_complete", "closed"):
            ds.resize(200_000_000, axis=0)
    g["n_complete"][0] = 200_000_000


def _big_chunks(g, tmp):
    _replace(g, "delta", data=g["delta"][:], maxshape=(None,), chunks=(1_000_000,))


def _contiguous(g, tmp):
    _replace(g, "delta", data=g["delta"][:])


def _huge_attribute(g, tmp):  # a fixed-length text of 5 MB (the writer's JSON texts are a few KB)
    g.attrs["learner_params"] = np.bytes_(b"{" + b" " * 5_000_000 + b"}")


def _unknown_status(g, tmp):
    g["status"].attrs["codes"] = json.dumps(["ok", "exploded"])
    g["status"][3] = 1


CRAFTED = {
    "external storage (/etc/passwd)": (_external_storage, ("dataset 'reward'", "outside the file", "/etc/passwd")),
    "external link": (_external_link, ("member 'reward'", "external link")),
    "a run that is an external link": (_external_run, ("run run-0001", "external link")),
    "soft link": (_soft_link, ("member 'reward'", "soft link")),
    "virtual dataset": (_virtual, ("dataset 'reward'", "virtual dataset")),
    "NaN reward": (_set("reward", 3, np.nan), ("dataset 'reward'", "rollout 3", "reward nan")),
    "reward 7.0": (_set("reward", 3, 7.0), ("dataset 'reward'", "rollout 3", "reward 7.0", "[0, 1]")),
    "infinite parameters": (_set("parameters", 2, np.inf, 4), ("dataset 'parameters'", "rollout 2", "non-finite")),
    "3-column parameters": (_parameters_of(3), ("dataset 'parameters'", "shape is (10, 3)", "n_params is 15")),
    "1-D parameters": (_parameters_of(None), ("dataset 'parameters'", "shape is (10,)")),
    "empty n_complete": (_empty_counter, ("dataset 'n_complete'", "shape is (0,)", "not (1,)")),
    "extra='[1,2,3]'": (_attr("extra", "[1,2,3]"), ("attribute 'extra'", "not an object")),
    "n_params='abc'": (_attr("n_params", "abc"), ("attribute 'n_params'", "'abc' is not an integer")),
    "string reward": (_reward_as("S8"), ("dataset 'reward'", "dtype is |S8", "not f8")),
    "variable-length reward": (_reward_as(h5py.string_dtype()), ("dataset 'reward'", "dtype is object", "not f8")),
    "a dataset claiming 2 GB": (_claims_2gb, ("dataset 'error'", "2,000,000,000", "more than a file of")),
    "a run claiming 2e8 rows": (_claims_2e8_rows, ("run run-0000", "200,000,000 rows", "more than a file of")),
    "8 MB chunks": (_big_chunks, ("dataset 'delta'", "chunks claim 8,000,000 bytes")),
    "an unchunked dataset": (_contiguous, ("dataset 'delta'", "not chunked")),
    "a 5 MB attribute": (_huge_attribute, ("attribute 'learner_params'", "claims 5,000,002 bytes")),
    "a status this version does not know": (_unknown_status, ("dataset 'status'", "'exploded'", "does not know")),
    "closed = 7": (_set("closed", 0, 7), ("dataset 'closed'", "holds 7")),
}

CRAFTED_READ = READ + r"""
import resource
path, csv, limit = sys.argv[1], sys.argv[2], int(sys.argv[3])
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
signal.alarm(10)
print("library", outcome(path, "").replace("DIFFERENT", "READ"), flush=True)  # READ: no error
from click.testing import CliRunner
from beerpong_core.cli import cli
for args in (["store", "info", path], ["store", "best", path], ["store", "export", path, "--csv", csv]):
    result = CliRunner().invoke(cli, args)
    out = [line for line in result.output.splitlines() if line.strip()]
    if result.exit_code == 0 and result.exception is None:
        what = "CLEAN"
    elif isinstance(result.exception, SystemExit) and result.exit_code == 2 and len(out) == 2 \
            and out[0].startswith("Error: ") and out[1].startswith("  fix: ") and "Traceback" not in result.output:
        what = "ONE-LINE-ERROR"
    else:
        what = f"OTHER {result.exit_code} {result.exception!r} {out[:3]}"
    print(args[1], what, flush=True)
"""


@pytest.mark.parametrize("case", list(CRAFTED))
def test_a_crafted_store_is_one_error_within_seconds_and_a_gigabyte(tmp_path, case):
    edit, words = CRAFTED[case]
    path = crafted_base(tmp_path / "crafted.h5")
    with h5py.File(path, "r+") as f:
        edit(f["runs/run-0000"], tmp_path)
    if "claiming" in case:
        assert path.stat().st_size < 120_000  # the file is small, what it claims is not
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", CRAFTED_READ, str(path), str(tmp_path / "x.csv"), str(MEMORY_LIMIT)],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, f"ended with {proc.returncode} (-14: more than 10 s): {proc.stderr[-2000:]}"
    assert time.monotonic() - start < 15
    lines = dict(line.split(" ", 1) for line in proc.stdout.splitlines())
    assert lines["library"].startswith("ERROR "), lines["library"]
    for w in ("crafted.h5", *words):
        assert w in lines["library"], (w, lines["library"])
    assert {k: v for k, v in lines.items() if k != "library"} == dict.fromkeys(("info", "best", "export"),
                                                                                "ONE-LINE-ERROR"), lines
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.csv.part").exists()


def test_the_crafted_base_store_itself_reads(tmp_path):
    """The control: the undamaged base store reads in the same child, under the same limits."""
    path = crafted_base(tmp_path / "crafted.h5")
    proc = subprocess.run([sys.executable, "-c", CRAFTED_READ, str(path), str(tmp_path / "x.csv"), str(MEMORY_LIMIT)],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    lines = dict(line.split(" ", 1) for line in proc.stdout.splitlines())
    assert lines == {"library": "READ", "info": "CLEAN", "best": "CLEAN", "export": "CLEAN"}, lines


def test_runs_as_an_external_link_is_refused(tmp_path):
    path, other = crafted_base(tmp_path / "s.h5"), crafted_base(tmp_path / "other.h5")
    with h5py.File(path, "r+") as f:
        del f["runs"]
        f["runs"] = h5py.ExternalLink(str(other), "/runs")
    from beerpong_core.errors import StoreError

    with pytest.raises(StoreError, match="/runs is a link to elsewhere"):
        open_store(path)


FILL_THE_DISK = r"""
import resource, sys
import numpy as np
from beerpong_core.errors import StoreError
from beerpong_core.rollout import Rollout
from beerpong_core.store import RolloutStore, exit_after_write_failure
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))  # a full disk for this process (Python ignores SIGXFSZ)
run = RolloutStore.create_run(sys.argv[1], learner="x", learner_params={}, scenario="s", scenario_config={},
                              simulator="toy", simulator_config={}, seed=0)
try:
    for k in range(10_000):
        run.append_many([Rollout(parameters=np.full(15, float(i)), cup_position=[0.0, 2.8, 0.8], reward=0.5)
                         for i in range(20 * k, 20 * k + 20)], iteration=k)
except StoreError as err:
    print(run.n_rollouts, flush=True)
    exit_after_write_failure(2)
"""


def test_a_store_whose_writer_hit_a_full_disk_is_read_as_it_is_not_repaired(tmp_path):
    """A file its writer's failed last write left shorter than its superblock says opens plainly as 'truncated':
    the reader took that for a killed writer's and repaired it, so the next writer saw nothing to recover."""
    from beerpong_core.store.files import _superblock_flags

    path = tmp_path / "full.h5"
    proc = subprocess.run([sys.executable, "-c", FILL_THE_DISK, str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    stored = int(proc.stdout)
    before = path.read_bytes()
    assert _superblock_flags(path) & 1 and stored > 100
    with open_store(path) as store:
        assert not store.recovered and store.runs()[0].n_rollouts == stored
        assert [int(r.parameters[0]) for r in store.rollouts()] == list(range(stored))
    assert path.read_bytes() == before  # reading wrote nothing
    with RolloutStore.create_run(path, **KW) as run:  # the next writer recovers it (with room now)
        assert run.recovered
