"""Executors evaluate a batch of parameter vectors with a simulator, in order.

* :class:`SerialExecutor`: in this process (the default).
* :class:`ProcessExecutor`: in N local worker processes; each builds its own
  simulator once (Drake systems cannot be pickled) from a
  :class:`SimulatorSpec` and reuses it.  Results come back in the order asked,
  and are identical to the serial ones because the simulator is
  deterministic.

A dask.distributed executor only has to provide the same ``map`` method
(``map(params (n, P), cups (n, 3), record_trajectory, stop) -> list[Rollout]``);
no learner knows which executor runs its samples.  ``stop`` is a callable
checked between rollouts: when it turns true, ``map`` may return the
rollouts finished so far (a prefix of the batch).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from .errors import BeerpongError
from .rollout import Rollout

__all__ = ["SimulatorSpec", "Executor", "SerialExecutor", "ProcessExecutor", "ExecutorError", "make_executor"]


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

    def build(self):
        from .plugins import get_registry

        return get_registry().get("simulators", self.name).factory(**self.options)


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
        for p, c in zip(params, cups):
            if stop is not None and stop():
                break
            out.append(self.simulator.simulate(p, c, record_trajectory=record_trajectory))
        return out

    def close(self) -> None:
        pass


_worker_sim: Any = None


def _init_worker(spec: SimulatorSpec) -> None:
    global _worker_sim
    _worker_sim = spec.build()


def _simulate_one(args: tuple[np.ndarray, np.ndarray, bool]) -> Rollout:
    params, cup, record = args
    return _worker_sim.simulate(params, cup, record_trajectory=record)


class ProcessExecutor:
    """Evaluates batches in ``n_workers`` processes (spawned, each with its own simulator)."""

    def __init__(self, spec: SimulatorSpec, n_workers: int) -> None:
        self.spec = spec
        self.n_workers = int(n_workers)
        ctx = multiprocessing.get_context("spawn")
        self._pool = cf.ProcessPoolExecutor(self.n_workers, mp_context=ctx, initializer=_init_worker,
                                            initargs=(spec,))

    def map(self, params: np.ndarray, cups: np.ndarray, record_trajectory: bool = False,
            stop: Callable[[], bool] | None = None) -> list[Rollout]:
        jobs = [(np.asarray(p), np.asarray(c), record_trajectory) for p, c in zip(params, cups)]
        out: list[Rollout] = []
        try:
            futures = [self._pool.submit(_simulate_one, job) for job in jobs]
            for fut in futures:  # in order; after a stop, keep what has finished and drop the rest
                if stop is not None and stop() and not fut.done():
                    break
                out.append(fut.result())
        except cf.process.BrokenProcessPool:
            lost = len(jobs) - len(out)
            raise ExecutorError(
                f"a worker process died (killed, or out of memory) while simulating a batch of {len(jobs)}: the "
                f"{lost} rollouts of that batch not yet returned are lost; the run ends here, every rollout "
                "returned before is stored",
                "run again (with fewer --workers if memory is short); a new run can be added to the same file",
                partial=out,
            ) from None
        for fut in futures[len(out):]:
            fut.cancel()
        return out

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def make_executor(spec: SimulatorSpec, simulator, workers: int) -> SerialExecutor | ProcessExecutor:
    return SerialExecutor(simulator) if workers <= 1 else ProcessExecutor(spec, workers)
