"""Executors evaluate a batch of parameter vectors with a simulator, in order.

* :class:`SerialExecutor`: in this process (the default).
* :class:`DaskExecutor`: on dask.distributed, N local worker processes (a
  ``LocalCluster``) or an existing cluster; each worker builds its own
  simulator once (Drake systems cannot be pickled) from a
  :class:`SimulatorSpec` and reuses it.  Results come back in the order asked,
  and are identical to the serial ones because the simulator is
  deterministic.

An executor provides ``map(params (n, P), cups (n, 3), record_trajectory,
stop) -> list[Rollout]``; no learner knows which executor runs its samples.  ``stop`` is a callable
checked between rollouts: when it turns true, ``map`` may return the
rollouts finished so far (a prefix of the batch).
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .errors import BeerpongError, BeerpongWarning, ConfigError
from .rollout import Rollout

__all__ = ["SimulatorSpec", "Executor", "SerialExecutor", "DaskExecutor", "ExecutorError", "WorkerLostWarning",
           "make_executor", "usable_workers"]


def usable_workers(n: int) -> tuple[int, str | None]:
    """``(workers, warning)``: ``n`` local worker processes, at most the machine's cores (with a warning saying so;
    None when ``n`` fits): more processes than cores only slow every one of them."""
    import os

    cores = os.cpu_count() or 1
    if n <= cores:
        return n, None
    return cores, (f"--workers {n} on a machine with {cores} cores: using {cores} "
                   "(more processes than cores only slow every one of them)")


class WorkerLostWarning(BeerpongWarning):
    """A worker process died and dask replaced it; its rollouts were thrown again (nothing is lost)."""


class ExecutorError(BeerpongError):
    """A batch could not be evaluated (a worker process died); ``partial`` holds the rollouts it returned first."""

    def __init__(self, problem: str, fix: str | None = None, partial: list[Rollout] | None = None) -> None:
        super().__init__(problem, fix)
        self.partial = list(partial or [])


@dataclass(frozen=True)
class SimulatorSpec:
    """How to build a simulator in any process: its registered name and options."""

    name: str
    options: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def of_run(cls, metadata: dict[str, Any]) -> SimulatorSpec:
        """The simulator a stored run was recorded with: its metadata's ``simulator`` and ``simulator_config``."""
        return cls(str(metadata.get("simulator", "drake")), dict(metadata.get("simulator_config") or {}))

    def build(self, cached: bool = False):
        """The simulator (:func:`beerpong_core.experiment.build_simulator`); ``cached``: this process's, built once."""
        from .experiment import build_simulator

        return build_simulator(self.name, self.options, cached=cached)


class Executor(Protocol):
    def map(self, params: np.ndarray, cups: np.ndarray, record_trajectory: bool = False,
            stop: Callable[[], bool] | None = None) -> list[Rollout]:
        ...

    def close(self) -> None:
        ...


class SerialExecutor:
    def __init__(self, simulator) -> None:
        self.simulator = simulator

    def map(self, params: np.ndarray, cups: np.ndarray, record_trajectory: bool = False,
            stop: Callable[[], bool] | None = None) -> list[Rollout]:
        out = []
        for p, c in zip(params, cups, strict=True):
            if stop is not None and stop():
                break
            out.append(self.simulator.simulate(p, c, record_trajectory=record_trajectory))
        return out

    def close(self) -> None:
        pass


#: Guided chunking (see :func:`chunk_bounds`): each task takes this fraction of the rollouts not yet
#: handed out divided by the workers, so a batch is cut into a few long tasks first and single rollouts last.
GUIDED_FRACTION = 0.5


def chunk_bounds(n: int, n_workers: int, fraction: float = GUIDED_FRACTION) -> list[tuple[int, int]]:
    """``[(start, stop)]``: ``n`` rollouts cut into tasks of decreasing size (guided self-scheduling).

    A task takes ``ceil(fraction * left / n_workers)`` of the ``left``
    rollouts not yet assigned, at least one: for 20 rollouts on 2 workers,
    5, 4, 3, 2, 2, 1, 1, 1, 1.  Why: a batch is a barrier (the learner needs
    all of it) and a throw costs 10 to 300 ms (a ball that lands in the cup
    is integrated until it settles), so a few equal chunks leave one worker
    idle while the other finishes an expensive one; one task per rollout
    balances best but pays dask's overhead (measured here: 2.5 ms a task,
    10 ms a batch) 20 times.  The small tasks at the end fill the gaps.
    """
    import math

    bounds, start = [], 0
    while start < n:
        size = max(1, math.ceil(fraction * (n - start) / max(1, n_workers)))
        bounds.append((start, min(n, start + size)))
        start += size
    return bounds

def _worker_simulator(spec: SimulatorSpec) -> Any:
    """This worker process's simulator for ``spec``, built once and reused (Drake systems cannot be pickled)."""
    return spec.build(cached=True)


def _simulate_chunk(spec: SimulatorSpec, params: np.ndarray, cups: np.ndarray, record: bool) -> list[Rollout]:
    sim = _worker_simulator(spec)
    return [sim.simulate(p, c, record_trajectory=record) for p, c in zip(params, cups, strict=True)]


def _build_on_worker(spec: SimulatorSpec) -> str:
    _worker_simulator(spec)
    return "ready"


#: Environment of every local worker process: one thread per numerical library, so that a computation
#: gives the same numbers on any worker (and a worker does not compete with the others for the cores).
SINGLE_THREADED = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: dask's own bookkeeping in a local worker, turned down for tasks that compute for tens of milliseconds
#: under the GIL: its statistical profiler (a stack sample every 10 ms), the event loop's 20 ms tick and the
#: 0.1-0.5 s resource monitors.  Measured here (2 workers, 100 FD throws each): a worker threw at 65 ms a
#: rollout with these settings and at 75-89 ms without them, against 58-61 ms for a plain process.
QUIET_DASK = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
}
#: The local cluster's scheduler hands a worker its next task only when it is free (dask's default, 1.1,
#: gives a one-thread worker two at a time): a batch's last, short tasks then go to whichever worker
#: finishes first instead of waiting behind a long one (measured, FD's 20 batches of 20 on 2 workers: a
#: worker idle at the end of a batch for 0.8-1.0 s in all against 1.3 s).
SCHEDULING = {"distributed.scheduler.worker-saturation": 1.0}
#: :data:`QUIET_DASK` as the environment variables dask reads in a new process
QUIET_WORKERS = {"DASK_" + k.upper().replace(".", "__").replace("-", "_"): str(v) for k, v in QUIET_DASK.items()}


@contextmanager
def _workers_ignore_sigint():
    """SIGINT blocked in this thread while the local cluster starts: the threads it starts (its event loop, which
    spawns the worker processes) and the workers inherit the blocked mask, and keep it.

    A Ctrl-C at a terminal goes to every process of the foreground group, the workers too: one that was
    starting died of it ("Nanny failed to start" or "Fatal Python error: init_import_site", tracebacks, the
    cluster left open), one that was throwing printed a KeyboardInterrupt traceback.  The driver alone handles
    Ctrl-C: it stops the run or the bench and closes the cluster, which ends the workers (with SIGTERM).  A
    Ctrl-C that comes while the workers start is not lost (ignoring SIGINT instead, SIG_IGN, lost it: the
    bench ran on); the bench defers it until the cluster is up (``bench.execute._StopSignals``).  POSIX only."""
    import signal

    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    from multiprocessing import resource_tracker

    # started now, before the mask: started by the cluster's loop thread, it unblocks SIGINT there (bpo-33613's
    # SIG_UNBLOCK after spawning the tracker), and every worker would take Ctrl-C again
    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def dask_client(n_workers: int, scheduler: str | None = None):
    """``(client, cluster)``: on ``scheduler`` if given (cluster None), else a new ``LocalCluster``.

    The local cluster has ``n_workers`` single-threaded worker processes
    (:data:`SINGLE_THREADED`) with dask's bookkeeping turned down
    (:data:`QUIET_DASK`), a scheduler that gives a worker one task at a time
    (:data:`SCHEDULING`), no dashboard, and its scheduler on a free port
    (8787 may be another cluster's).  An existing cluster keeps its own
    configuration.
    """
    import os

    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError("this needs dask.distributed", "pip install 'dask[distributed]'") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except ValueError as exc:  # not an address dask can parse
            raise ConfigError(f"--scheduler {scheduler!r} is not a dask scheduler address ({exc})",
                              "give the address `dask scheduler` prints, e.g. --scheduler tcp://HOST:8786") from None
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"cannot reach the dask scheduler at {scheduler}: {exc}",
                              "start one with `dask scheduler` and workers with `dask worker ADDRESS`, "
                              "or drop --scheduler to use a local cluster") from None
    environment = {**SINGLE_THREADED, **QUIET_WORKERS}
    saved = {k: os.environ.get(k) for k in environment}
    os.environ.update(environment)  # the worker processes inherit it
    try:
        import dask

        with dask.config.set({**QUIET_DASK, **SCHEDULING}), _workers_ignore_sigint():
            # (the scheduler runs in this process: dask's settings are read as it starts)
            cluster = LocalCluster(n_workers=int(n_workers), threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=40)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return Client(cluster), cluster


class DaskExecutor:
    """Evaluates batches on dask.distributed: a ``LocalCluster`` of ``n_workers`` one-thread processes, or
    ``scheduler``.

    Each worker builds the simulator once (at start, before the first batch)
    and reuses it.  A batch is cut into tasks of decreasing size
    (:func:`chunk_bounds`), handed to the workers one at a time as they free
    up (dask's queuing, :data:`SCHEDULING`); the rollouts come back in the
    order asked.  A worker that dies is replaced and its chunk run again
    (dask's own recovery, up to 3 times per chunk); a chunk that kills
    workers every time ends the run with :class:`ExecutorError`, the
    rollouts returned before it kept.
    """

    def __init__(self, spec: SimulatorSpec, n_workers: int, scheduler: str | None = None) -> None:
        self.spec = spec
        self.n_workers = int(n_workers)
        self._client, self._cluster = dask_client(self.n_workers, scheduler)
        self._client.run(_build_on_worker, spec)  # every worker builds its simulator now, not in the first batch
        self._previous_batch: list = []
        self._known_workers = set(self._client.scheduler_info().get("workers", {}))

    def map(self, params: np.ndarray, cups: np.ndarray, record_trajectory: bool = False,
            stop: Callable[[], bool] | None = None) -> list[Rollout]:
        from distributed import KilledWorker, as_completed

        params, cups = np.asarray(params), np.asarray(cups)
        n = len(params)
        if n == 0:
            return []
        bounds = chunk_bounds(n, self._workers())
        futures = self._client.map(_simulate_chunk, [self.spec] * len(bounds), [params[a:b] for a, b in bounds],
                                   [cups[a:b] for a, b in bounds], [record_trajectory] * len(bounds),
                                   pure=False)  # one message to the scheduler for the whole batch
        # the last batch's futures are released only now: releasing them sends the scheduler a message, and the
        # client's next message (this batch) then waits out its 10 ms batching interval (measured: 14 ms from
        # submitting a batch to its first task starting, 4.7 ms this way)
        self._previous_batch = futures
        done: dict[str, list[Rollout]] = {}
        out: list[Rollout] = []
        try:
            # results fetched as they finish, in the background (one round trip a result costs 2-3 ms here)
            for fut, chunk in as_completed(futures, with_results=True):
                done[fut.key] = chunk
                if stop is not None and stop():
                    break
            out = _in_order(futures, done)
        except KilledWorker:
            out = _in_order(futures, done)
            raise ExecutorError(
                f"a chunk of a batch of {n} rollouts killed the dask workers that ran it, again and again (out "
                f"of memory, or a crash in the simulator): the {n - len(out)} rollouts of that batch not yet "
                "returned are lost; the run ends here, every rollout returned before is stored",
                "run again (with fewer --workers if memory is short); a new run can be added to the same file",
                partial=out,
            ) from None
        finally:
            for fut in futures:
                if not fut.done():
                    fut.cancel()
        self._say_if_a_worker_died()
        return out

    def _say_if_a_worker_died(self) -> None:
        """A :class:`WorkerLostWarning` when a worker the run had is gone (dask replaced it and ran its tasks again)."""
        now = set(self._client.scheduler_info().get("workers", {}))  # the client's view, no round trip
        lost = self._known_workers - now
        self._known_workers = now
        if lost and now:
            import warnings

            warnings.warn(f"{len(lost)} dask worker process{'es' if len(lost) > 1 else ''} died during the run "
                          "(killed, or out of memory); dask started another and ran its rollouts again: every "
                          "rollout is kept, the same as without the loss", WorkerLostWarning, stacklevel=2)

    def _workers(self) -> int:
        """Workers now (an existing cluster may have more or fewer than asked for)."""
        known = len(self._client.scheduler_info().get("workers", {}))  # the client's cached view, no round trip
        return known or self.n_workers

    def close(self) -> None:
        self._previous_batch = []
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


def _in_order(futures: list, done: dict[str, list[Rollout]]) -> list[Rollout]:
    """The rollouts of the chunks finished so far, in the order asked, up to the first chunk not finished."""
    out: list[Rollout] = []
    for fut in futures:
        if fut.key not in done:
            break
        out.extend(done[fut.key])
    return out


def make_executor(spec: SimulatorSpec | None, simulator, workers: int,
                  scheduler: str | None = None) -> SerialExecutor | DaskExecutor:
    """Serial for one worker, else a :class:`DaskExecutor` (on ``scheduler`` if given)."""
    if workers <= 1 and not scheduler:
        return SerialExecutor(simulator)
    assert spec is not None, "the workers build their simulators from its spec"
    return DaskExecutor(spec, workers, scheduler)
