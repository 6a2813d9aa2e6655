"""Running a bench's trials on dask.distributed, every rollout stored by the driver.

* :func:`run_trial` runs on a worker: one whole learning run, the trial's
  :class:`~beerpong_core.spec.RunSpec` (:attr:`Trial.spec`) run by
  :class:`~beerpong_core.experiment.Experiment` into no store, with the
  worker's simulator built once and reused.  After every update it also
  throws the learner's own policy (``theta_``, without exploration noise, not
  a rollout of the run: :class:`_PolicyProbe`) until that succeeds.  It
  returns the rollouts with their (iteration, sample) indices.
* :func:`run_bench` is the driver: it starts a ``LocalCluster`` of
  ``workers`` single-threaded worker processes (or connects to
  ``scheduler``), asks a worker for the simulator's cup range (the trials'
  random cups come from it unless the bench gives one; given cups are checked
  against it), submits the trials not stored yet, and writes each finished
  trial as one run of ``DIR/rollouts.h5``, closed, with its record in the
  run's ``extra["bench"]`` (the trial, the bench's fingerprint, its seconds
  and its policy's first success).  Only the driver writes the store.  A
  trial's run is written whole after the trial finished, so a killed bench
  leaves complete runs and at most one unclosed run, which ``resume`` runs
  again.  SIGINT, SIGTERM and SIGHUP stop it with the cluster closed
  (:class:`_StopSignals`, :class:`BenchStopped`).
* Progress within trials: with ``run_bench(progress=...)`` each worker
  reports every batch as a dask event (``log_event``), which the driver
  counts for ``bp bench``'s progress lines off a terminal
  (:mod:`beerpong_core.progress`).

Workers are started with one BLAS/OpenMP thread: a trial then computes the
same numbers on any worker, and a bench gives the same rollouts, bit for
bit, with any number of workers.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BeerpongError, ConfigError
from .spec import BenchSpec, Trial

__all__ = ["run_trial", "run_bench", "check_out", "read_spec", "trial_rollouts", "simulator_cup_range", "stored_trials",
           "BenchProgress", "BenchStopped", "STORE_NAME", "SPEC_NAME"]

STORE_NAME = "rollouts.h5"
SPEC_NAME = "bench.json"


class _Recorder:
    """Stands in for a store writer inside a worker: keeps each rollout with its indices.

    With ``topic``, each batch is also reported to the driver as a dask event (:func:`_batch_event`), which
    the progress lines of a bench count (``run_bench(progress=...)``).
    """

    def __init__(self, trial_key: str = "", topic: str | None = None) -> None:
        self.rows: list[tuple[Any, int, int]] = []
        self.trial_key = trial_key
        self.topic = topic

    def append(self, rollout, *, iteration: int, sample: int) -> None:
        self.rows.append((rollout, iteration, sample))
        self._report([rollout])

    def append_many(self, rollouts, *, iteration: int) -> None:
        self.rows.extend((r, iteration, k) for k, r in enumerate(rollouts))
        self._report(rollouts)

    def _report(self, rollouts) -> None:
        if self.topic is not None and rollouts:
            from distributed import get_worker

            get_worker().log_event(self.topic, _batch_event(self.trial_key, rollouts))


def _batch_event(trial_key: str, rollouts) -> dict[str, Any]:
    """What a worker tells the driver of a batch: its trial, how many rollouts, safe successes, best reward."""
    return {"trial": trial_key, "n": len(rollouts), "successes": sum(bool(r.success and r.safe) for r in rollouts),
            "best": max(float(r.reward) for r in rollouts)}


def trial_rollouts(trials: list[Trial]) -> list[int]:
    """How many rollouts each trial throws: its budget of rollouts, or its updates times its learner's batch size
    (read from the learner set up on the simulator, as a trial sets it up: it may depend on the task)."""
    from ..experiment import Experiment, batch_size_of

    sizes: dict[str, int] = {}
    out = []
    for t in trials:
        what, n = t.spec.budget
        if what == "rollouts":
            out.append(int(n))
            continue
        key = json.dumps([t.spec.learner, dict(t.spec.learner_settings), t.spec.simulator,
                          dict(t.spec.simulator_settings)], sort_keys=True, default=str)
        if key not in sizes:
            exp = Experiment(t.spec.replace(warm_start=()), reuse_simulator=True).build()
            sizes[key] = batch_size_of(exp.learner_)
        out.append(int(n) * sizes[key])
    return out


def simulator_cup_range(name: str, settings: dict[str, Any]) -> tuple[float, float]:
    """The cup range (m) of the registered simulator ``name`` with ``settings`` (run on a worker, which keeps the
    simulator for its trials)."""
    from ..experiment import build_simulator

    low, high = build_simulator(name, settings, cached=True).cup_range
    return float(low), float(high)


class _PolicyProbe:
    """``Experiment.run``'s ``until``: after every update, whether the learner's own policy succeeds (never ends the
    run).

    The policy is the learner's ``theta_``, thrown without exploration noise at the cup of the batch just told,
    not counted as a rollout of the run (a simulator's throw leaves no state behind, so the run's rollouts are the
    same).  :attr:`first` is the number of rollouts thrown when it first succeeded (a safe success), the paper's
    "successful movement": for a sampling learner (FD, PoWER) the first successful rollout may be a lucky
    exploration sample.  :attr:`final` is whether the policy after the last update succeeds (None before one):
    what the learner learned.  When ``theta_`` is the last rollout's parameters (OSP's plans) that rollout says;
    a policy already thrown at the same cup is not thrown again.  A learner without a ``theta_`` of the policy's
    shape is not measured (:attr:`measured` False).
    """

    def __init__(self, experiment: Any) -> None:
        self.experiment = experiment
        self.first: int | None = None
        self.final: bool | None = None
        self.measured = True
        self._thrown: tuple[bytes, bytes, bool] | None = None  # (theta, cup, success) of the last policy thrown

    def __call__(self, result: Any) -> bool:
        if not self.measured or not result.rollouts:
            return False
        from ..learner import policy_parameters

        sim = self.experiment.simulator_
        theta = policy_parameters(self.experiment.learner_, sim.n_params)
        if theta is None:
            self.measured = False
            return False
        last = result.rollouts[-1]
        cup = np.asarray(last.cup_position, dtype=float)  # (3,)
        if np.array_equal(theta, last.parameters):
            ok = bool(last.success and last.safe)
        elif self._thrown is not None and self._thrown[:2] == (theta.tobytes(), cup.tobytes()):
            ok = self._thrown[2]
        else:
            policy = sim.simulate(np.array(theta, dtype=float), cup.copy())
            ok = bool(policy.success and policy.safe)
            self._thrown = (theta.tobytes(), cup.tobytes(), ok)
        self.final = ok
        if ok and self.first is None:
            self.first = len(result.rollouts)
        return False


def run_trial(trial: Trial, progress_topic: str | None = None) -> dict[str, Any]:
    """One trial, start to end; returns ``{"trial", "rows": [(rollout, iteration, sample)], "metadata", "seconds",
    "policy": {"measured", "first_success", "final_success"}}``.

    With ``progress_topic``, every batch is reported as a dask event of that topic as it finishes."""
    from ..experiment import Experiment

    t0 = time.perf_counter()
    exp = Experiment(trial.spec, reuse_simulator=True)
    recorder = _Recorder(trial.key, progress_topic)
    probe = _PolicyProbe(exp)
    exp.run(writer=recorder, until=probe)
    return {"trial": trial, "rows": recorder.rows, "metadata": exp.metadata(), "seconds": time.perf_counter() - t0,
            "policy": {"measured": probe.measured, "first_success": probe.first, "final_success": probe.final}}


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
    extra["bench"] = {"trial": trial.to_dict(), "spec": spec.fingerprint(), "seconds": round(result["seconds"], 3),
                      "policy": dict(result["policy"])}
    with RolloutStore.create_run(store_path, extra=extra, **meta) as writer:
        for iteration, group in itertools.groupby(result["rows"], key=lambda row: row[1]):  # one write per batch
            rows = list(group)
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


def check_out(spec: BenchSpec, out: Path, resume: bool) -> BenchSpec | None:
    """The bench ``out`` holds already, to resume (None: ``out`` holds none; a new bench starts there); a
    :class:`ConfigError` when it cannot take ``spec``: it holds a bench and ``resume`` is off, or another bench, or
    (``resume``) none at all.

    The stored protocol is the one the bench ran: its random cups' range resolved (:meth:`BenchSpec.resolved`); a
    ``spec`` that leaves the range to the simulator matches it with that range."""
    store_path, spec_path = out / STORE_NAME, out / SPEC_NAME
    if not (spec_path.exists() or store_path.exists()):
        if resume:
            what = f"holds no bench to continue (no {SPEC_NAME}, no {STORE_NAME})" if out.is_dir() else "does not exist"
            raise ConfigError(f"--resume: {out} {what}",
                              "drop --resume to start a new bench there, or give the --out of the stopped bench")
        return None
    if not resume:
        raise ConfigError(f"{out} holds a bench already", "pass --resume to continue it, or give another --out")
    stored = read_spec(out)
    mine = spec.resolved(stored.cup_range) if spec.needs_cup_range and stored.cup_range is not None else spec
    if stored.fingerprint() != mine.fingerprint():
        raise ConfigError(f"{out} holds another bench ({stored.describe()})",
                          "resume it with the same options it was started with, or give another --out")
    return stored


def read_spec(out: Path) -> BenchSpec:
    """The protocol of the bench in ``out`` (its ``bench.json``); a :class:`ConfigError` if there is none to read."""
    spec_path = out / SPEC_NAME
    try:
        stored = json.loads(spec_path.read_text())
    except (OSError, ValueError):
        raise ConfigError(f"{spec_path} is missing or unreadable: cannot tell which bench {out} holds",
                          "give another --out") from None
    try:
        return BenchSpec.from_dict(stored)
    except (BeerpongError, TypeError, ValueError) as exc:
        raise ConfigError(f"{spec_path}: {getattr(exc, 'problem', exc)}",
                          "run the bench again with this version of beerpong, into another --out") from None


def run_bench(spec: BenchSpec, out: Path, *, workers: int = 1, scheduler: str | None = None, resume: bool = False,
              on_trial: Callable[[BenchProgress, Trial | None, dict | None], None] | None = None,
              progress: Callable[[int], Any] | None = None) -> BenchProgress:
    """Run every trial of ``spec`` not yet in ``out/rollouts.h5``; returns the progress record at the end.

    ``progress(total)``, if given, makes a counter of the ``total`` rollouts the pending trials throw
    (a :class:`~beerpong_core.progress.ProgressLines`), whose ``add(n, successes, best)`` is told of every
    batch as a worker finishes it (from dask's event thread).  SIGINT, SIGTERM and SIGHUP stop the bench
    cleanly (:class:`_StopSignals`): the cluster closed, every finished trial stored, then
    :class:`BenchStopped`.  A new bench's ``bench.json`` is written once the cluster has checked its cups.
    """
    store_path = out / STORE_NAME
    stored = check_out(spec, out, resume)
    record = BenchProgress(total=len(spec.learners) * spec.trials)
    if stored is not None:
        spec = stored
        done = stored_trials(store_path)
        trials = spec.trials_list()
        for t in trials:
            if t.key in done:
                record.per_learner[t.learner] = record.per_learner.get(t.learner, 0) + 1
        record.done = record.skipped = sum(record.per_learner.values())
        if on_trial is not None and record.skipped:
            on_trial(record, None, None)
        if record.done == record.total:
            return record
    from ..executors import dask_client

    signals = _StopSignals()
    with signals:
        try:
            client, cluster = dask_client(workers, scheduler)  # a signal meanwhile stops the bench once it is up
            try:
                if stored is None:
                    spec = _start(client, spec, out, signals)
                    done = {}
                pending = [t for t in spec.trials_list() if t.key not in done]
                _run_trials(client, spec, pending, store_path, record, on_trial, progress, signals)
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
        except _Stop:
            pass
    if signals.signum is not None and record.done < record.total:
        raise BenchStopped(signals.signum, record)
    return record


def _start(client, spec: BenchSpec, out: Path, signals: _StopSignals) -> BenchSpec:
    """A new bench in ``out``: its cups checked against the simulator's cup range (asked of a worker), the range its
    random cups come from resolved, ``bench.json`` written.  Returns the resolved spec."""
    if spec.cups != "none":
        future = client.submit(simulator_cup_range, spec.simulator, dict(spec.simulator_settings), pure=False)
        with signals.waiting():
            low, high = future.result()
        given = list(spec.cups) if isinstance(spec.cups, tuple) else list(spec.cup_range or ())
        outside = [c for c in given if not low - 1e-9 <= c <= high + 1e-9]
        if outside:
            what = "--cups" if isinstance(spec.cups, tuple) else "the random cups' range"
            raise ConfigError(f"{what} {', '.join(f'{c:g}' for c in outside)} m: outside the simulator's cup range "
                              f"[{low:g}, {high:g}] m", f"give cups within [{low:g}, {high:g}] m, or --cups random")
        spec = spec.resolved((low, high))
    out.mkdir(parents=True, exist_ok=True)
    (out / SPEC_NAME).write_text(json.dumps(spec.to_dict(), indent=1))
    return spec


def _run_trials(client, spec: BenchSpec, pending: list[Trial], store_path: Path, record: BenchProgress, on_trial,
                progress, signals: _StopSignals) -> None:
    """Submit ``pending`` to ``client`` and store each trial as it finishes (see :func:`run_bench`)."""
    from distributed import as_completed

    counter = topic = totals = None
    if progress is not None:
        import uuid

        topic = f"bp-bench-progress-{uuid.uuid4().hex}"
        counter = _RolloutCounter(progress)
        client.subscribe_topic(topic, counter.on_event)  # before the trials: the scheduler forwards their events
        totals = client.submit(trial_rollouts, pending, pure=False)  # first in the queue
    futures = client.map(run_trial, pending, progress_topic=topic, pure=False)
    if totals is not None and counter is not None:
        with signals.waiting():
            total = sum(totals.result())
        counter.start(total)
    finished = as_completed(futures)
    while True:
        with signals.waiting():  # a signal while the trials run stops the bench at once
            future = next(finished, None)
        if future is None:
            break
        result = future.result()
        _write_trial(store_path, result, spec)
        trial = result["trial"]
        record.done += 1
        record.per_learner[trial.learner] = record.per_learner.get(trial.learner, 0) + 1
        if counter is not None:
            counter.trial_done(trial.key, [r for r, _, _ in result["rows"]])
        if on_trial is not None:
            on_trial(record, trial, result)


class _RolloutCounter:
    """The bench's rollouts for ``progress`` (a :class:`~beerpong_core.progress.ProgressLines` factory), counted
    from the workers' batch events (dask's event thread) and made exact by each finished trial's rows (an event
    may arrive after its trial's result; it is then ignored)."""

    def __init__(self, make: Callable[[int], Any]) -> None:
        self._make = make
        self._progress: Any = None
        self._early: list[tuple[int, int, float | None]] = []  # counts that came before the total was known
        self._counted: dict[str, list[int]] = {}  # trial key -> [rollouts, successes] counted
        self._final: set[str] = set()
        self._lock = threading.Lock()

    def start(self, total: int) -> None:
        with self._lock:
            self._progress = self._make(total)
            for n, successes, best in self._early:
                self._progress.add(n, successes, best)
            self._early = []

    def on_event(self, event) -> None:
        _, msg = event  # (the scheduler's timestamp, what the worker logged)
        with self._lock:
            if msg["trial"] in self._final:
                return
            counted = self._counted.setdefault(msg["trial"], [0, 0])
            counted[0] += msg["n"]
            counted[1] += msg["successes"]
            self._add(msg["n"], msg["successes"], msg["best"])

    def trial_done(self, key: str, rollouts: list) -> None:
        with self._lock:
            counted = self._counted.get(key, [0, 0])
            self._final.add(key)
            successes = sum(bool(r.success and r.safe) for r in rollouts)
            best = max((float(r.reward) for r in rollouts), default=None)
            self._add(len(rollouts) - counted[0], successes - counted[1], best)

    def _add(self, n: int, successes: int, best: float | None) -> None:
        if self._progress is None:
            self._early.append((n, successes, best))
        else:
            self._progress.add(n, successes, best)


class BenchStopped(Exception):
    """SIGINT, SIGTERM or SIGHUP (``signum``) stopped a bench: its cluster closed, its finished trials stored
    (``progress``); ``resume`` continues it."""

    def __init__(self, signum: int, progress: BenchProgress) -> None:
        super().__init__(f"stopped by signal {signum} after {progress.done} of {progress.total} trials")
        self.signum = signum
        self.progress = progress


class _Stop(Exception):
    """Raised by :class:`_StopSignals` in the main thread to leave a wait."""


class _StopSignals:
    """SIGINT, SIGTERM and SIGHUP stop a bench with its dask cluster closed.

    A signal's default ending (SIGTERM, SIGHUP) or a ``KeyboardInterrupt`` raised while the ``LocalCluster``
    starts killed the driver with the cluster open: its worker processes went with it, but the
    multiprocessing semaphores the cluster's processes use were never released, and Python's
    resource tracker said so as the driver died ("There appear to be 12 leaked semaphore objects", 6 per
    worker).  Here a signal is noted; inside :meth:`waiting` (the driver waiting for a trial) it raises
    :class:`_Stop` at once, elsewhere (the cluster starting, a trial being stored, the cluster closing) at the
    next wait, so the cluster is always closed.  Only installed in the main thread.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._armed = False
        self._handling: Any = None

    def _handler(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum
        if self._armed:
            self._armed = False
            raise _Stop

    @contextmanager
    def waiting(self):
        if self.signum is not None:
            raise _Stop
        self._armed = True
        try:
            yield
        finally:
            self._armed = False

    def __enter__(self) -> _StopSignals:
        from ..stop_signals import handling

        self._handling = handling(self._handler)
        self._handling.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._handling.__exit__(*exc)
