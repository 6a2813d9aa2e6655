"""Running a bench's trials on dask.distributed, every rollout stored by the driver.

* :func:`run_trial` runs on a worker: one whole learning run
  (:class:`~beerpong_core.experiment.Experiment`, no store), with the
  worker's simulator built once and reused (:func:`worker_simulator`).  It
  returns the rollouts with their (iteration, sample) indices.
* :func:`run_bench` is the driver: it starts a ``LocalCluster`` of
  ``workers`` single-threaded worker processes (or connects to
  ``scheduler``), submits the trials not stored yet, and writes each
  finished trial as one run of ``DIR/rollouts.h5``, closed.  Only the driver
  writes the store.  A trial's run is written whole after the trial
  finished, so a killed bench leaves complete runs and at most one
  unclosed run, which ``resume`` runs again.

Workers are started with one BLAS/OpenMP thread: a trial then computes the
same numbers on any worker, and a bench gives the same rollouts, bit for
bit, with any number of workers.
"""

from __future__ import annotations

import itertools

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..errors import ConfigError
from .spec import BenchSpec, Trial

__all__ = ["run_trial", "run_bench", "stored_trials", "BenchProgress", "STORE_NAME", "SPEC_NAME"]

STORE_NAME = "rollouts.h5"
SPEC_NAME = "bench.json"

_SIMULATORS: dict[str, Any] = {}


def worker_simulator(name: str) -> Any:
    """The simulator ``name`` of this process, built once (Drake diagrams are not picklable, and cost ~1 s)."""
    if name not in _SIMULATORS:
        from ..plugins import get_registry

        _SIMULATORS[name] = get_registry().get("simulators", name).factory()
    return _SIMULATORS[name]


class _Recorder:
    """Stands in for a store writer inside a worker: keeps each rollout with its indices."""

    def __init__(self) -> None:
        self.rows: list[tuple[Any, int, int]] = []

    def append(self, rollout, *, iteration: int, sample: int) -> None:
        self.rows.append((rollout, iteration, sample))

    def append_many(self, rollouts, *, iteration: int) -> None:
        self.rows.extend((r, iteration, k) for k, r in enumerate(rollouts))


def run_trial(trial: Trial, simulator: str = "drake") -> dict[str, Any]:
    """One trial, start to end; returns ``{"trial", "rows": [(rollout, iteration, sample)], "metadata", "seconds"}``."""
    from ..experiment import Experiment
    from ..learning import run_learning
    from ..scenarios import ShiftingScenario

    t0 = time.perf_counter()
    sim = worker_simulator(simulator)
    if trial.kind == "static":
        exp = Experiment(learner=trial.learner, simulator=sim, scenario="static", cup=trial.cup, seed=trial.seed,
                         learner_settings=dict(trial.learner_settings), warm_start=trial.warm_start)
    else:
        scenario = ShiftingScenario(cup_range=tuple(sim.cup_range), every=int(trial.every), seed=trial.seed)
        exp = Experiment(learner=trial.learner, simulator=sim, scenario=scenario, seed=trial.seed,
                         learner_settings=dict(trial.learner_settings), warm_start=trial.warm_start)
    exp.build()
    recorder = _Recorder()
    run_learning(exp.simulator_, exp.learner_, exp.scenario_, n_rollouts=trial.n_rollouts, n_updates=trial.n_updates,
                 writer=recorder)
    return {"trial": trial, "rows": recorder.rows, "metadata": exp.metadata(), "seconds": time.perf_counter() - t0}


def stored_trials(store_path: Path) -> dict[str, str]:
    """``trial key -> run id`` of the trials a bench store holds complete (closed runs)."""
    from ..store import open_store

    if not store_path.exists():
        return {}
    done = {}
    with open_store(store_path) as store:
        for run in store.runs():
            bench = (run.metadata.get("extra") or {}).get("bench")
            if run.closed and bench:
                done[Trial.from_dict(bench["trial"]).key] = run.run_id
    return done


def _write_trial(store_path: Path, result: dict[str, Any], spec: BenchSpec) -> str:
    from ..store import RolloutStore

    trial: Trial = result["trial"]
    meta = dict(result["metadata"])
    extra = dict(meta.pop("extra", {}) or {})
    extra["bench"] = {"trial": trial.to_dict(), "spec": spec.fingerprint(), "seconds": round(result["seconds"], 3)}
    with RolloutStore.create_run(store_path, extra=extra, **meta) as writer:
        for iteration, rows in itertools.groupby(result["rows"], key=lambda row: row[1]):  # one write per batch
            rows = list(rows)
            writer.append_many([r for r, _, _ in rows], iteration=iteration, samples=[k for _, _, k in rows])
        return writer.run_id


@dataclass
class BenchProgress:
    """What the progress display is told after each trial."""

    total: int
    done: int = 0
    skipped: int = 0
    started: float = field(default_factory=time.perf_counter)
    per_learner: dict[str, int] = field(default_factory=dict)

    def eta(self) -> float | None:
        ran = self.done - self.skipped
        left = self.total - self.done
        if ran <= 0:
            return None
        return (time.perf_counter() - self.started) / ran * left


def run_bench(spec: BenchSpec, out: Path, *, workers: int = 1, scheduler: str | None = None, resume: bool = False,
              on_trial: Callable[[BenchProgress, Trial, dict | None], None] | None = None) -> BenchProgress:
    """Run every trial of ``spec`` not yet in ``out/rollouts.h5``; returns the progress record at the end."""
    out.mkdir(parents=True, exist_ok=True)
    store_path, spec_path = out / STORE_NAME, out / SPEC_NAME
    if spec_path.exists() or store_path.exists():
        if not resume:
            raise ConfigError(f"{out} holds a bench already", "pass --resume to continue it, or give another --out")
        try:
            stored_spec = json.loads(spec_path.read_text())
        except (OSError, ValueError):
            raise ConfigError(f"{spec_path} is missing or unreadable: cannot tell which bench {out} holds",
                              "give another --out") from None
        if BenchSpec.from_dict(stored_spec).fingerprint() != spec.fingerprint():
            raise ConfigError(f"{out} holds another bench ({stored_spec['kind']}, learners "
                              f"{','.join(stored_spec['learners'])}, {stored_spec['trials']} trials)",
                              "resume it with the same options it was started with, or give another --out")
    else:
        spec_path.write_text(json.dumps(spec.to_dict(), indent=1))
    trials = spec.trials_list()
    done = stored_trials(store_path)
    pending = [t for t in trials if t.key not in done]
    progress = BenchProgress(total=len(trials), done=len(trials) - len(pending), skipped=len(trials) - len(pending))
    for t in trials:
        if t.key in done:
            progress.per_learner[t.learner] = progress.per_learner.get(t.learner, 0) + 1
    if on_trial is not None and progress.skipped:
        on_trial(progress, None, None)
    if not pending:
        return progress
    from ..executors import dask_client

    client, cluster = dask_client(workers, scheduler)
    try:
        from distributed import as_completed

        futures = client.map(run_trial, pending, simulator=spec.simulator, pure=False)
        for future in as_completed(futures):
            result = future.result()
            _write_trial(store_path, result, spec)
            trial = result["trial"]
            progress.done += 1
            progress.per_learner[trial.learner] = progress.per_learner.get(trial.learner, 0) + 1
            if on_trial is not None:
                on_trial(progress, trial, result)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return progress
