"""A bench's summary, computed from its store alone (``bp bench report`` rebuilds it the same way).

Per learner, whatever the scenario:

* ``first_success``: per trial, the 1-based rollout of the first success
  (the game's rule on a safe throw: ``success and safe``), None if none;
* ``first_policy_success``: per trial, the rollouts thrown when the learner's
  own policy (``theta_`` without exploration noise, after an update) first
  succeeded, None if it did not (``policy_measured`` False: the learner has
  no ``theta_`` to throw);
* ``final_policy_success``: per trial, whether the learner's policy after its last update succeeds (None when
  not measured, as in benches stored before it was); ``policy_final_succeeded`` counts them;
* ``success_fraction``: the fraction of trials that have succeeded by rollout k, k = 1..max;
* ``reward_mean``, ``reward_q25``, ``reward_q75``: the reward of rollout k over the trials
  that reached k (the paper's figure 5 plots the mean);
* ``final_mean_reward``: per trial, the mean reward of its last 10 rollouts.

When the cup moves within the trials (read from the stored cup positions:
a move is a rollout whose cup differs from the rollout's before it), also
the cup of every rollout (``cups``) and the success rate of the first throw
after a move in the first and the second half of the run (``after_move``),
as the paper's figure 6 has them.
"""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from .spec import BenchSpec, Trial

__all__ = ["TrialRecord", "load_records", "summarise", "environment", "cup_moves"]


class TrialRecord:
    """One stored trial: its :class:`Trial`, rewards (n,), safe successes (n,), cup distances (n,) and cup
    positions (n, 3), and what its bench record says (seconds, the policy's first success)."""

    def __init__(self, trial: Trial, rewards: np.ndarray, successes: np.ndarray, cups: np.ndarray,
                 seconds: float | None, run_id: str, positions: np.ndarray | None = None,
                 policy: dict[str, Any] | None = None) -> None:
        self.trial, self.rewards, self.successes, self.cups = trial, rewards, successes, cups
        self.positions = positions if positions is not None else cups[:, None]  # (n, 3)
        self.seconds, self.run_id = seconds, run_id
        self.policy = dict(policy or {})

    @property
    def first_success(self) -> int | None:
        hits = np.flatnonzero(self.successes)
        return int(hits[0]) + 1 if hits.size else None

    @property
    def first_policy_success(self) -> int | None:
        first = self.policy.get("first_success")
        return None if first is None else int(first)

    @property
    def final_policy_success(self) -> bool | None:
        final = self.policy.get("final_success")
        return None if final is None else bool(final)

    @property
    def policy_measured(self) -> bool:
        return bool(self.policy.get("measured"))

    @property
    def moves(self) -> list[int]:
        """The 0-based rollouts whose cup differs from the one before (the first throws after a move)."""
        return cup_moves(self.positions)


def cup_moves(positions: np.ndarray) -> list[int]:
    """``k`` for every row ``k`` of ``positions`` (n, d) that differs from row ``k - 1``."""
    p = np.asarray(positions, dtype=float)
    if len(p) < 2:
        return []
    changed = np.any(p[1:] != p[:-1], axis=tuple(range(1, p.ndim)))  # (n - 1,)
    return [int(k) + 1 for k in np.flatnonzero(changed)]


def load_records(store_path: Path) -> list[TrialRecord]:
    """Every closed bench run of the store, sorted by (learner, trial index); a repeated trial keeps its last run."""
    from ..store import open_store

    by_key: dict[str, TrialRecord] = {}
    with open_store(store_path) as store:
        for run in store.runs():
            bench = (run.metadata.get("extra") or {}).get("bench")
            if not run.closed or not bench:
                continue
            trial = Trial.from_dict(bench["trial"])
            rollouts = store.rollouts(run=run.run_id)
            positions = (np.array([np.asarray(r.cup_position, dtype=float) for r in rollouts]) if rollouts
                         else np.zeros((0, 3)))  # (n, 3)
            by_key[trial.key] = TrialRecord(
                trial, np.array([r.reward for r in rollouts]), np.array([bool(r.success and r.safe) for r in rollouts]),
                np.array([float(r.cup_position[1]) for r in rollouts]), bench.get("seconds"), run.run_id,
                positions=positions, policy=bench.get("policy"))
    return sorted(by_key.values(), key=lambda r: (r.trial.learner, r.trial.index))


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


def _after_moves(records: list[TrialRecord]) -> dict[str, Any]:
    """Success of the first throw after each move of the cup, in each half of the run."""
    halves: dict[str, list[bool]] = {"first_half": [], "second_half": []}
    for r in records:
        n = len(r.rewards)
        for k in r.moves:
            halves["first_half" if k < n / 2 else "second_half"].append(bool(r.successes[k]))
    return {h: {"moves": len(v), "first_throw_success_rate": (float(np.mean(v)) if v else None)}
            for h, v in halves.items()}


def _median_quartiles(values: list[int]) -> tuple[float | None, list[float] | None]:
    if not values:
        return None, None
    return float(np.median(values)), [float(np.percentile(values, 25)), float(np.percentile(values, 75))]


def summarise(records: list[TrialRecord], spec: BenchSpec) -> dict[str, Any]:
    """The summary of a bench (see the module docstring); per learner, in the spec's learner order."""
    out: dict[str, Any] = {"kind": spec.scenario, "trials": spec.trials, "learners": {}}
    moving = any(r.moves for r in records)  # the cup moves within the trials: figure 6's statistics
    for learner in spec.learners:
        mine = [r for r in records if r.trial.learner == learner]
        if not mine:
            out["learners"][learner] = {"trials_done": 0}
            continue
        ok = [f for f in (r.first_success for r in mine) if f is not None]
        median, quartiles = _median_quartiles(ok)
        measured = all(r.policy_measured for r in mine)
        policy_ok = [f for f in (r.first_policy_success for r in mine) if f is not None]
        policy_median, policy_quartiles = _median_quartiles(policy_ok)
        entry: dict[str, Any] = {
            "trials_done": len(mine),
            "trials": [{"index": r.trial.index, "seed": r.trial.seed, "cup": r.trial.cup, "rollouts": len(r.rewards),
                        "first_success": r.first_success, "successes": int(r.successes.sum()),
                        "final_mean_reward": round(float(np.mean(r.rewards[-10:])), 6),
                        "first_policy_success": r.first_policy_success,
                        "final_policy_success": r.final_policy_success} for r in mine],
            "succeeded": len(ok),
            "first_success_median": median,
            "first_success_quartiles": quartiles,
            "final_mean_reward": round(float(np.mean([np.mean(r.rewards[-10:]) for r in mine])), 6),
            "policy_measured": measured,
            "policy_succeeded": len(policy_ok) if measured else None,
            "policy_final_succeeded": (sum(bool(r.final_policy_success) for r in mine)
                                       if measured and all(r.final_policy_success is not None for r in mine)
                                       else None),
            "first_policy_success_median": policy_median,
            "first_policy_success_quartiles": policy_quartiles,
            **_curves(mine),
        }
        if moving:
            entry["after_move"] = _after_moves(mine)
            entry["cups"] = [np.round(r.cups, 4).tolist() for r in mine]
        out["learners"][learner] = entry
    return out


def environment(command: list[str] | None = None) -> dict[str, Any]:
    """The command, versions, git revision and machine, for the summary (and any measurement's record)."""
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
