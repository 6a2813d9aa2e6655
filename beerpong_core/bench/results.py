"""A bench's summary, computed from its store alone (``bp bench report`` rebuilds it the same way).

Per learner (static, figure 5):

* ``first_success``: per trial, the 1-based rollout of the first success
  (the game's rule on a safe throw: ``success and safe``), None if none;
* ``success_fraction``: the fraction of trials that have succeeded by rollout k, k = 1..max;
* ``reward_mean``, ``reward_q25``, ``reward_q75``: the reward of rollout k over the trials
  that reached k (the paper's figure 5 plots the mean);
* ``final_mean_reward``: per trial, the mean reward of its last 10 rollouts.

Per learner (shifting, figure 6): the same curves over the run, the cup of
every rollout, and the success rate of the first throw after a move in the
first and the second half of the run.
"""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from .spec import BenchSpec, Trial

__all__ = ["TrialRecord", "load_records", "summarise", "environment"]


class TrialRecord:
    """One stored trial: its :class:`Trial`, rewards (n,), safe successes (n,) and cups (n,)."""

    def __init__(self, trial: Trial, rewards: np.ndarray, successes: np.ndarray, cups: np.ndarray,
                 seconds: float | None, run_id: str) -> None:
        self.trial, self.rewards, self.successes, self.cups = trial, rewards, successes, cups
        self.seconds, self.run_id = seconds, run_id

    @property
    def first_success(self) -> int | None:
        hits = np.flatnonzero(self.successes)
        return int(hits[0]) + 1 if hits.size else None


def load_records(store_path: Path) -> list[TrialRecord]:
    """Every closed bench run of the store, sorted by (kind, learner, trial index); a repeated trial keeps its last run."""
    from ..store import open_store

    by_key: dict[str, TrialRecord] = {}
    with open_store(store_path) as store:
        for run in store.runs():
            bench = (run.metadata.get("extra") or {}).get("bench")
            if not run.closed or not bench:
                continue
            trial = Trial.from_dict(bench["trial"])
            rollouts = store.rollouts(run=run.run_id)
            by_key[trial.key] = TrialRecord(
                trial, np.array([r.reward for r in rollouts]), np.array([bool(r.success and r.safe) for r in rollouts]),
                np.array([float(r.cup_position[1]) for r in rollouts]), bench.get("seconds"), run.run_id)
    return sorted(by_key.values(), key=lambda r: (r.trial.kind, r.trial.learner, r.trial.index))


def _curves(records: list[TrialRecord]) -> dict[str, Any]:
    n = max(len(r.rewards) for r in records)
    rewards = np.full((len(records), n), np.nan)  # (trials, rollouts)
    for i, r in enumerate(records):
        rewards[i, : len(r.rewards)] = r.rewards
    counts = np.sum(np.isfinite(rewards), axis=0)
    firsts = [r.first_success for r in records]
    frac = [float(np.mean([f is not None and f <= k for f in firsts])) for k in range(1, n + 1)]
    with np.errstate(all="ignore"):
        mean = np.nanmean(rewards, axis=0)
        q25, q75 = np.nanpercentile(rewards, 25, axis=0), np.nanpercentile(rewards, 75, axis=0)
    return {"rollouts": int(n), "trials_reaching": counts.astype(int).tolist(),
            "reward_mean": np.round(mean, 6).tolist(), "reward_q25": np.round(q25, 6).tolist(),
            "reward_q75": np.round(q75, 6).tolist(), "success_fraction": frac}


def _after_moves(records: list[TrialRecord], every: int) -> dict[str, Any]:
    """Success of the first throw after each move (rollouts every, 2 every, ...), in each half of the run."""
    halves: dict[str, list[bool]] = {"first_half": [], "second_half": []}
    for r in records:
        n = len(r.rewards)
        for k in range(every, n, every):
            halves["first_half" if k < n / 2 else "second_half"].append(bool(r.successes[k]))
    return {h: {"moves": len(v), "first_throw_success_rate": (float(np.mean(v)) if v else None)}
            for h, v in halves.items()}


def summarise(records: list[TrialRecord], spec: BenchSpec) -> dict[str, Any]:
    """The summary of a bench (see the module docstring); per learner, in the spec's learner order."""
    out: dict[str, Any] = {"kind": spec.kind, "trials": spec.trials, "learners": {}}
    for learner in spec.learners:
        mine = [r for r in records if r.trial.learner == learner and r.trial.kind == spec.kind]
        if not mine:
            out["learners"][learner] = {"trials_done": 0}
            continue
        firsts = [r.first_success for r in mine]
        ok = [f for f in firsts if f is not None]
        entry: dict[str, Any] = {
            "trials_done": len(mine),
            "trials": [{"index": r.trial.index, "seed": r.trial.seed, "cup": r.trial.cup, "rollouts": len(r.rewards),
                        "first_success": r.first_success, "successes": int(r.successes.sum()),
                        "final_mean_reward": round(float(np.mean(r.rewards[-10:])), 6)} for r in mine],
            "succeeded": len(ok),
            "first_success_median": float(np.median(ok)) if ok else None,
            "first_success_quartiles": [float(np.percentile(ok, 25)), float(np.percentile(ok, 75))] if ok else None,
            "final_mean_reward": round(float(np.mean([np.mean(r.rewards[-10:]) for r in mine])), 6),
            **_curves(mine),
        }
        if spec.kind == "shifting":
            entry["after_move"] = _after_moves(mine, spec.every)
            entry["cups"] = [np.round(r.cups, 4).tolist() for r in mine]
        out["learners"][learner] = entry
    return out


def environment(command: list[str] | None = None) -> dict[str, Any]:
    """The command, versions, git revision and machine, for the summary."""
    import importlib.metadata as md
    import os

    versions = {}
    for dist in ("beerpong-core", "beerpong-sim-drake", "beerpong-learners", "drake", "numpy", "scipy", "dask",
                 "distributed"):
        try:
            versions[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        rev = None
    return {"command": command, "versions": versions, "git_revision": rev,
            "machine": {"system": platform.system(), "release": platform.release(), "node": platform.node(),
                        "cpus": os.cpu_count(), "python": platform.python_version()}}
