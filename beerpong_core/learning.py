"""The learning loop: learner x simulator x scenario, every rollout stored as it finishes.

::

    result = run_learning(sim, learner, scenario, n_rollouts=100, writer=run_writer,
                          executor=SerialExecutor(sim), on_rollout=print)

Batches and cups:

* A batch is thrown at one cup: the cup passed to ``ask``, the scenario's
  cup for the batch's first rollout (rollouts are counted over the whole run,
  0-based).  "The true position is always given to the robot before each
  rollout" (section 1.3): the cup moves between batches, never inside one.
  With a batch learner the cup therefore moves at the first batch boundary
  at or after the scenario's move (FD's batches of 20 under ``shifting``
  with ``every=10``: a new cup every batch, at rollouts 0, 20, 40, ...).
* Every evaluated rollout is told.  The last batch, cut to the requested
  number of rollouts, and a batch cut short by Ctrl-C or a stop signal are
  told as the prefix that was evaluated, so ``tell`` may receive fewer
  rollouts than were asked for (the conformance kit checks that learners
  accept it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ConfigError
from .executors import ExecutorError
from .rollout import Rollout

__all__ = ["LearnResult", "run_learning"]


@dataclass
class LearnResult:
    rollouts: list[Rollout] = field(default_factory=list)
    n_updates: int = 0
    seconds: float = 0.0
    interrupted: bool = False
    stop_signal: int | None = None  # the signal that stopped the run (SIGINT for Ctrl-C), if one did

    @property
    def first_success(self) -> int | None:
        """1-based index of the first successful rollout, or None."""
        return next((i + 1 for i, r in enumerate(self.rollouts) if r.success), None)

    def summary(self, last: int = 10) -> dict[str, Any]:
        rewards = np.array([r.reward for r in self.rollouts])
        return {
            "rollouts": len(self.rollouts),
            "updates": self.n_updates,
            "successes": int(sum(r.success for r in self.rollouts)),
            "safe_successes": int(sum(r.success and r.safe for r in self.rollouts)),
            "saturated": int(sum(r.saturated for r in self.rollouts)),
            "first_success": self.first_success,
            "best_reward": float(rewards.max()) if rewards.size else None,
            "initial_mean_reward": float(rewards[:last].mean()) if rewards.size else None,
            "final_mean_reward": float(rewards[-last:].mean()) if rewards.size else None,
            "seconds": round(self.seconds, 3),
            "interrupted": self.interrupted,
            "best_parameters": (None if not self.rollouts else
                                [float(x) for x in max(self.rollouts, key=lambda r: r.reward).parameters]),
            "statuses": _counts(r.status for r in self.rollouts),
            "bounces": _counts(_bounce_class(r) for r in self.rollouts),
        }

    def why_no_reward(self) -> str | None:
        """When every reward is (nearly) 0, below 1e-4, what the throws did, in words (None otherwise)."""
        if not self.rollouts or any(r.reward >= 1e-4 for r in self.rollouts):
            return None
        n = len(self.rollouts)
        counts = self.summary()["bounces"]
        parts = [f"{k} {_BOUNCE_WORDS.get(c, c)}" for c, k in sorted(counts.items(), key=lambda item: -item[1])]
        if set(counts) == {"2+"}:
            return (f"every one of the {n} throws scored below 1e-4: all bounced twice, table first, but the second "
                    "bounce came down far from the cup (the reward falls off within centimetres)")
        return (f"every one of the {n} throws scored below 1e-4 ({', '.join(parts)}): the paper's reward needs a "
                "first bounce on the table and a second bounce near the cup")


_BOUNCE_WORDS = {"no_release": "never released the ball", "0": "never bounced", "1": "bounced once",
                 "not_table_first": "touched something else before the table", "2+": "bounced twice or more"}


def _bounce_class(r: Rollout) -> str:
    if not r.released:
        return "no_release"
    if r.n_bounces >= 1 and r.bounces[0].body != "table":
        return "not_table_first"
    return "2+" if r.n_bounces >= 2 else str(r.n_bounces)


def _counts(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in items:
        out[item] = out.get(item, 0) + 1
    return out


def run_learning(simulator, learner, scenario, *, n_rollouts: int | None = None, n_updates: int | None = None,
                 writer=None, executor=None, on_rollout: Callable[[int, Rollout], None] | None = None,
                 record_trajectory: bool = False,
                 until: Callable[[LearnResult], bool] | None = None) -> LearnResult:
    """Run until ``n_rollouts`` rollouts or ``n_updates`` learner updates (whichever is given).

    ``until(result)``, checked after every batch, ends the run early when it
    returns true (benchmarks stop at the first success this way).

    Every batch is appended to ``writer`` (a store ``RunWriter``, one
    ``append_many``) the moment it returns, before the learner is told, so an
    interruption at any point leaves every finished batch stored.  ``KeyboardInterrupt`` ends
    the run cleanly with ``interrupted=True``.
    """
    if (n_rollouts is None) == (n_updates is None):
        raise ConfigError("give exactly one of a number of rollouts or of updates", "use --rollouts N or --updates N")
    limit = n_rollouts if n_rollouts is not None else n_updates
    if limit is None or limit < 1:
        raise ConfigError(f"the run length must be at least 1, got {limit}")
    if executor is None:
        from .executors import SerialExecutor

        executor = SerialExecutor(simulator)
    result = LearnResult()
    t0 = time.perf_counter()
    k = 0
    stop = _StopFlag()

    def keep(rollouts: list[Rollout]) -> None:
        if writer is not None and rollouts:  # the batch in one write: all of it stored, or (killed) none
            if hasattr(writer, "append_many"):
                writer.append_many(rollouts, iteration=result.n_updates)
            else:  # a writer of one's own with append only
                for j, r in enumerate(rollouts):
                    writer.append(r, iteration=result.n_updates, sample=j)
        for j, r in enumerate(rollouts):
            result.rollouts.append(r)
            if on_rollout is not None:
                on_rollout(k + j, r)

    def one_batch() -> bool:
        """Run one ask/evaluate/store/tell round; False when the run is complete."""
        nonlocal k
        if n_rollouts is not None and k >= n_rollouts:
            return False
        if n_updates is not None and result.n_updates >= n_updates:
            return False
        cup = simulator.cup_position(scenario.cup_distance(k))  # (3,): the batch's one cup
        asked = np.asarray(learner.ask(cup))  # (n_batch, P)
        if asked.ndim != 2 or asked.shape[0] < 1:
            from .errors import PluginError

            raise PluginError(f"learner {getattr(learner, 'name', type(learner).__name__)!r}: ask() returned an "
                              f"array of shape {asked.shape}; a batch is (n_batch >= 1, n_params)",
                              "fix the learner (beerpong_core.testing.check_learner finds this)")
        # the last batch is cut to the requested number of rollouts (and its prefix told, as any other batch)
        batch = asked if n_rollouts is None else asked[: n_rollouts - k]
        cups = np.repeat(cup[None, :], len(batch), axis=0)  # (n, 3)
        try:
            rollouts = executor.map(batch, cups, record_trajectory, lambda: stop.set)  # in order; a prefix on Ctrl-C
        except ExecutorError as exc:  # a worker died: store what it returned first, then end the run with the error
            keep(exc.partial)
            raise
        keep(rollouts)
        k += len(rollouts)
        if rollouts:
            learner.tell(rollouts)
            result.n_updates += 1
        return not (until is not None and until(result))

    try:
        with stop:
            while not stop.set and one_batch():
                pass
    except KeyboardInterrupt:
        stop.set = True
    result.interrupted = stop.set
    result.stop_signal = stop.signum if stop.set else None
    result.seconds = time.perf_counter() - t0
    return result


class _StopFlag:
    """Turns SIGINT (Ctrl-C), SIGTERM and SIGHUP into a flag the loop checks between batches.

    SIGTERM is what ``timeout``, systemd, Slurm and ``docker stop`` send, SIGHUP
    what a closed terminal sends: each stops the run as Ctrl-C does, the batch
    in flight finished and stored, the run closed (``signum`` says which
    arrived; ``bp learn`` exits with 128 + it).  A plain ``KeyboardInterrupt``
    can be swallowed when it arrives inside a callback Python runs without
    propagating exceptions (h5py's weakref finalisers, measured: 2 in 30
    interrupts lost); a flag cannot be.  A second signal while a batch is
    still running interrupts it at once.  Only installed in the main thread,
    and not for a signal ignored from the start (``nohup``'s SIGHUP:
    :mod:`beerpong_core.stop_signals`).
    """

    def __init__(self) -> None:
        self.set = False
        self.signum: int | None = None
        self._handling: Any = None

    def _handler(self, signum, frame) -> None:
        if self.set:
            raise KeyboardInterrupt
        self.set = True
        self.signum = signum

    def __enter__(self) -> _StopFlag:
        import signal

        from .stop_signals import handling

        self._handling = handling(self._handler)
        previous = self._handling.__enter__()
        # a Ctrl-C the CLI's handler saw before the run, whose KeyboardInterrupt a finaliser swallowed
        pressed = getattr(previous.get(signal.SIGINT), "beerpong_pressed", None)
        if pressed:
            self.set, self.signum = True, pressed[-1]
        return self

    def __exit__(self, *exc) -> None:
        self._handling.__exit__(*exc)
