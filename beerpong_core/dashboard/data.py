"""What the dashboard shows, read from the watched stores: plain, JSON-ready values.

Every store is opened, read and closed again on each look (never held open: a
writer adding a run needs the file to itself for a moment), read-only
(``open_store(..., recover=False)``: a file a killed writer left is shown as
such, never repaired), and read again only when its size or modification time
changed (:class:`StoreCache`).  A store that cannot be read is shown with the
store's own error (problem and fix), never an exception.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BeerpongError
from ..rollout import safe_columns

__all__ = ["StoreCache", "StoreData", "store_paths", "read_store", "run_detail", "rollout_row", "stored_row",
           "side_path", "finite_or_none", "group_curves", "filter_values", "STORE_SUFFIXES"]

#: Files in a watched directory that are taken for stores.
STORE_SUFFIXES = (".h5", ".hdf5")

#: The most throws of one run drawn in its side view (the last ones).
MAX_THROWS_DRAWN = 100


def store_paths(targets: Iterable[Path]) -> list[Path]:
    """The stores to show: each target file itself, and every ``*.h5`` / ``*.hdf5`` under each target directory
    (recursively), in order, each once."""
    out: dict[Path, None] = {}
    for target in targets:
        if target.is_dir():
            for p in sorted(target.rglob("*")):
                if p.suffix in STORE_SUFFIXES and p.is_file():
                    out[p] = None
        else:
            out[target] = None
    return list(out)


def _file_state(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size


@dataclass
class StoreData:
    """One look at a store: its runs (JSON-ready rows) and the per-rollout columns the views plot."""

    path: Path
    error: str | None = None  # the store's own error (problem, fix) when it cannot be read
    being_written: bool = False
    runs: list[dict[str, Any]] = field(default_factory=list)
    # run id -> {"reward", "success", "cup"}: (n,) arrays of the run's rollouts in order
    columns: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def overview(self) -> dict[str, Any]:
        return {"path": str(self.path), "error": self.error, "being_written": self.being_written, "runs": self.runs}


def _status(info: Any, being_written: bool) -> str:
    if info.closed:
        return "done"
    if info.error:
        return f"ended by an error: {info.error}"
    return "live" if being_written else "stopped (interrupted or killed; every stored rollout kept)"


def _how_made(metadata: dict[str, Any]) -> str:
    bench = (metadata.get("extra") or {}).get("bench")
    if bench:
        trial = bench.get("trial") or {}
        learner = (trial.get("spec") or {}).get("learner") or metadata.get("learner", "?")
        return f"bp bench trial {learner} #{trial.get('index', '?')}"
    if metadata.get("spec"):
        return "bp learn (its spec stored: bp rerun)"
    return "recorded before runs stored their spec"


def read_store(path: Path) -> StoreData:
    """Read the runs of the store at ``path`` (see the module docstring)."""
    from ..store import open_store

    data = StoreData(path)
    try:
        with open_store(path, wait=1.0, recover=False) as store:
            data.being_written = store.being_written
            infos = store.runs()
            arrays = store.arrays()
    except BeerpongError as exc:
        data.error = str(exc)
        return data
    runs = arrays["run"]  # (N,) int, the number in each rollout's run id
    safe = safe_columns(arrays["status"], arrays["peak_torque_ratio"])  # (N,) Rollout.safe
    for info in infos:
        number = int(info.run_id.rsplit("-", 1)[-1])
        rows = np.flatnonzero(runs == number)[: info.n_rollouts]  # (n,)
        reward = arrays["reward"][rows]
        success = arrays["success"][rows] & safe[rows]  # what the benches count: a safe success
        cup = arrays["cup_position"][rows, 1]
        data.columns[info.run_id] = {"reward": reward, "success": success, "cup": cup}
        hits = np.flatnonzero(success)
        md = info.metadata
        cups = sorted({round(float(c), 3) for c in cup})
        data.runs.append({
            "store": str(path), "run": info.run_id, "learner": md.get("learner"), "simulator": md.get("simulator"),
            "scenario": md.get("scenario"), "seed": md.get("seed"), "cups": cups[:8], "n_cups": len(cups),
            "rollouts": int(info.n_rollouts), "successes": int(success.sum()),
            "first_success": int(hits[0]) + 1 if hits.size else None,
            "best_reward": float(np.max(reward)) if reward.size else None,
            "status": _status(info, data.being_written), "made": _how_made(md),
            "started": md.get("start_time"),
        })
    return data


class StoreCache:
    """The watched targets (files and directories), each store read again only when its file changed."""

    def __init__(self, targets: Sequence[Path]) -> None:
        self.targets = [Path(t) for t in targets]
        self._lock = threading.Lock()
        self._data: dict[Path, tuple[tuple[int, int] | None, StoreData]] = {}
        self._details: dict[tuple[Path, str], tuple[tuple[int, int] | None, dict[str, Any]]] = {}
        self._readers: dict[Any, threading.Lock] = {}  # one per store and per run: who reads it now

    def paths(self) -> list[Path]:
        return store_paths(self.targets)

    def version(self) -> str:
        """A token that changes when a watched store is added, removed or written to."""
        text = repr([(str(p), _file_state(p)) for p in self.paths()])
        return hashlib.sha1(text.encode()).hexdigest()[:16]

    def _reading(self, key: Any) -> threading.Lock:
        with self._lock:
            return self._readers.setdefault(key, threading.Lock())

    def get(self, path: Path) -> StoreData:
        """:func:`read_store` of ``path``, read again only when its file changed; one read at a time per store
        (a second caller waits for the first's result)."""
        with self._reading(path):
            state = _file_state(path)
            cached = self._data.get(path)
            if cached is not None and cached[0] == state and state is not None:
                return cached[1]
            # the state from before the read: a store written to while it is read is read again next time
            data = read_store(path) if state is not None else StoreData(path, error=f"{path} does not exist")
            self._data[path] = (state, data)
            return data

    def detail(self, path: Path, run_id: str) -> dict[str, Any]:
        """:func:`run_detail`, read again only when the store's file changed; one read at a time per run."""
        with self._reading((path, run_id)):
            state = _file_state(path)
            cached = self._details.get((path, run_id))
            if cached is not None and cached[0] == state and state is not None:
                return cached[1]
            detail = run_detail(path, run_id)
            self._details[(path, run_id)] = (state, detail)
            return detail

    def all(self) -> list[StoreData]:
        return [self.get(p) for p in self.paths()]

    def find(self, store: str) -> Path:
        """The watched store named ``store`` (as the overview names it), or a ConfigError."""
        from ..errors import ConfigError

        for p in self.paths():
            if str(p) == store:
                return p
        raise ConfigError(f"{store!r} is not a watched store", "pick a store the dashboard lists")


def run_detail(path: Path, run_id: str, gravity: float = 9.81) -> dict[str, Any]:
    """One run's rollouts for its views: per rollout its reward, success, d2, cup, status, bounces, and the
    ball's path in the side view (y-z): its stored trajectory if the run stored them, else the flight through
    the stored events (release, each bounce, the end), a parabola under ``gravity`` between each two
    (exact for a free flight; the path after the last bounce is a straight line to where the ball ended)."""
    from ..store import open_store

    with open_store(path, wait=1.0, recover=False) as store:
        info = next((r for r in store.runs() if r.run_id == run_id), None)
        if info is None:
            from ..errors import ConfigError

            raise ConfigError(f"{path} has no run {run_id!r}", "pick a run the dashboard lists")
        rollouts = store.rollouts(run=run_id, with_trajectories=True)
    out: dict[str, Any] = {"store": str(path), "run": run_id, "learner": info.metadata.get("learner"),
                           "metadata": info.metadata, "rollouts": [],
                           "trajectories": any(r.ball_trajectory is not None and len(r.ball_trajectory)
                                               for r in rollouts)}
    first_drawn = max(0, len(rollouts) - MAX_THROWS_DRAWN)
    out["rollouts"] = [rollout_row(r, k + 1, with_path=k >= first_drawn, gravity=gravity)
                       for k, r in enumerate(rollouts)]
    return out


def rollout_row(r: Any, k: int, *, with_path: bool = True, gravity: float = 9.81) -> dict[str, Any]:
    """What the views show of rollout number ``k`` (1-based): its numbers, outcome, bounces and side-view path."""
    row: dict[str, Any] = {
        "k": k, "reward": finite_or_none(r.reward), "success": bool(r.success and r.safe),
        "game_success": bool(r.success), "safe": bool(r.safe), "d2": finite_or_none(r.d2),
        "cup": float(r.cup_position[1]), "status": r.status,
        "bounces": [f"{b.body} {b.position[1]:.2f} m" for b in r.bounces],
    }
    if with_path:
        row["path"] = side_path(r, gravity)
    return row


def stored_row(path: Path, run_id: str, k: int) -> tuple[Any, dict[str, Any]]:
    """``(rollout, run metadata)``: rollout ``k`` (1-based) of ``run_id``, read without writing to the file."""
    from ..errors import ConfigError
    from ..store import open_store

    with open_store(path, wait=1.0, recover=False) as store:
        info = next((r for r in store.runs() if r.run_id == run_id), None)
        if info is None:
            raise ConfigError(f"{path} has no run {run_id!r}", "pick a run the dashboard lists")
        if not 1 <= k <= info.n_rollouts:
            raise ConfigError(f"{run_id} of {path} has no rollout {k}", f"pick one of 1-{info.n_rollouts}")
        rollouts = store.rollouts(run=run_id)
    return rollouts[k - 1], dict(info.metadata)


def finite_or_none(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def side_path(r: Any, gravity: float) -> list[list[float]] | None:
    """``[[y...], [z...]]``: the ball's path in the side view (see :func:`run_detail`)."""
    if r.ball_trajectory is not None and len(r.ball_trajectory):
        traj = np.asarray(r.ball_trajectory, dtype=float)  # (n, 4) [t, x, y, z]
        traj = traj[np.unique(np.r_[np.arange(0, len(traj), 10), len(traj) - 1])]  # every 10th row and the last
        return [np.round(traj[:, 2], 4).tolist(), np.round(traj[:, 3], 4).tolist()]
    if not np.isfinite(r.release_time):
        return None
    ys: list[float] = []
    zs: list[float] = []
    t0, p0 = float(r.release_time), np.asarray(r.release_position, float)
    v0: np.ndarray | None = np.asarray(r.release_velocity, float)  # (3,): known at release only
    for b in r.bounces:
        dt = float(b.time) - t0
        if dt > 0:
            tau = np.linspace(0.0, dt, 25)  # (25,): a bounce every 25 points
            v = v0 if v0 is not None else (np.asarray(b.position) - p0) / dt + np.array([0, 0, 0.5 * gravity * dt])
            y = p0[1] + v[1] * tau
            z = p0[2] + v[2] * tau - 0.5 * gravity * tau**2
            ys.extend(np.round(y, 4).tolist())
            zs.extend(np.round(z, 4).tolist())
        t0, p0, v0 = float(b.time), np.asarray(b.position, float), None
    if np.all(np.isfinite(r.final_position)):
        ys.append(round(float(r.final_position[1]), 4))
        zs.append(round(float(r.final_position[2]), 4))
    return [ys, zs] if ys else None


def group_curves(datas: Sequence[StoreData], *, learners: Sequence[str] = (), cups: Sequence[float] = (),
                 seeds: Sequence[int] = ()) -> dict[str, Any]:
    """The runs of ``datas`` that pass the filters (empty: all), grouped by learner: per rollout k the median
    and quartiles of the reward over the runs that reached k, and the fraction of runs that have succeeded by k
    (the paper's figures 5 and 6 as bands), and the rollouts (1-based) that are the first after a move of the
    cup in some run.  A run's cup for the filter is its first rollout's."""
    groups: dict[str, list[dict[str, np.ndarray]]] = {}
    for data in datas:
        for run in data.runs:
            cols = data.columns.get(run["run"])
            if cols is None or not cols["reward"].size:
                continue
            if learners and run["learner"] not in learners:
                continue
            if seeds and run["seed"] not in seeds:
                continue
            if cups and round(float(cols["cup"][0]), 3) not in {round(float(c), 3) for c in cups}:
                continue
            groups.setdefault(str(run["learner"]), []).append(cols)
    out: dict[str, Any] = {}
    for name, runs in groups.items():
        n = max(c["reward"].size for c in runs)
        rewards = np.full((len(runs), n), np.nan)  # (runs, rollouts)
        for i, c in enumerate(runs):
            rewards[i, : c["reward"].size] = c["reward"]
        firsts = [int(np.flatnonzero(c["success"])[0]) + 1 if c["success"].any() else None for c in runs]
        reached = np.sum(np.isfinite(rewards), axis=0)  # (rollouts,)
        q25, median, q75 = _column_quantiles(rewards, reached, (0.25, 0.5, 0.75))
        ks = np.arange(1, n + 1)
        first = np.array([np.inf if f is None else f for f in firsts])  # (runs,)
        out[name] = {
            "runs": len(runs), "k": ks.tolist(), "reached": reached.astype(int).tolist(),
            "q25": _rounded(q25), "median": _rounded(median), "q75": _rounded(q75),
            "succeeded_by": np.mean(first[:, None] <= ks[None, :], axis=0).tolist(),
            "first_success": firsts,
            # the first throws after the cup moved, in any run (a shifting cup: the paper's figure 6's lines)
            "moves": sorted({int(k) + 1 for c in runs for k in np.flatnonzero(np.diff(c["cup"]) != 0) + 1}),
        }
    return out


def _column_quantiles(values: np.ndarray, counts: np.ndarray, qs: Sequence[float]) -> list[np.ndarray]:
    """Per column of ``values`` (runs, k), NaN where a run did not reach k, the quantiles ``qs`` of its finite
    values (numpy's default, linear interpolation), NaN for an empty column: ``np.nanpercentile`` in one pass
    over the sorted columns (it loops over columns: 0.2 s for 500 rollouts of 40 runs, this 2 ms)."""
    ordered = np.sort(values, axis=0)  # (runs, k), NaN last
    cols = np.arange(values.shape[1])  # (k,)
    out = []
    for q in qs:
        pos = np.maximum(counts - 1, 0) * q  # (k,)
        lo, hi = np.floor(pos).astype(int), np.ceil(pos).astype(int)
        a, b = ordered[lo, cols], ordered[hi, cols]
        with np.errstate(invalid="ignore"):
            value = a + (b - a) * (pos - lo)
        out.append(np.where(counts > 0, value, np.nan))
    return out


def _rounded(values: np.ndarray) -> list[float | None]:
    return [None if not np.isfinite(v) else round(float(v), 5) for v in values]


def filter_values(datas: Sequence[StoreData]) -> dict[str, list[Any]]:
    """Every learner, first cup and seed of the readable runs: what the comparison can be filtered by."""
    learners, cups, seeds = set(), set(), set()
    for data in datas:
        for run in data.runs:
            cols = data.columns.get(run["run"])
            if cols is None or not cols["cup"].size:
                continue
            learners.add(str(run["learner"]))
            cups.add(round(float(cols["cup"][0]), 3))
            if run["seed"] is not None:
                seeds.add(int(run["seed"]))
    return {"learners": sorted(learners), "cups": sorted(cups), "seeds": sorted(seeds)}
