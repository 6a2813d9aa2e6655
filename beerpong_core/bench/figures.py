"""PNG figures of a bench summary (matplotlib, headless), chosen by what the summary holds.

A cup that stays (figure 5 of the paper and what it lacks): ``fig5_reward.png``
(mean reward against rollouts, the interquartile band, one colour per
learner; rollouts on a log axis, as FD runs 12x longer than OSP),
``fig5_success.png`` (the fraction of trials that have succeeded by rollout
k) and ``fig5_first_success.png`` (the first-success distribution of each
learner).  A cup that moves within the trials (figure 6; the summary has
``after_move``): ``fig6_shifting.png``, the reward per rollout with the moves
marked (read from the stored cups), and the success rate of the first throw
after a move in each half.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_figures"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colours(names):
    cycle = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf"]
    return {n: cycle[i % len(cycle)] for i, n in enumerate(names)}


def write_figures(summary: dict[str, Any], out: Path) -> list[Path]:
    """Write the figures of ``summary`` into ``out``; returns their paths."""
    plt = _plt()
    learners = {k: v for k, v in summary["learners"].items() if v.get("trials_done")}
    colours = _colours(list(summary["learners"]))
    paths = []
    if not any("after_move" in s for s in learners.values()):
        fig, ax = plt.subplots(figsize=(7, 4.2))
        _reward_curves(ax, learners, colours)
        _finish_axes(ax, "reward (mean; band: 25-75 %)", "Static cup: reward against rollouts (paper, figure 5)")
        paths.append(_save(fig, out / "fig5_reward.png", plt))

        fig, ax = plt.subplots(figsize=(7, 4.2))
        for name, s in learners.items():
            k = np.arange(1, s["rollouts"] + 1)
            ax.step(k, s["success_fraction"], where="post", color=colours[name], label=name)
        _finish_axes(ax, "fraction of trials with a success", "Static cup: trials that have succeeded by rollout k")
        paths.append(_save(fig, out / "fig5_success.png", plt))

        fig, ax = plt.subplots(figsize=(7, 3.6))
        rng = np.random.default_rng(0)
        for i, (name, s) in enumerate(learners.items()):
            firsts = [t["first_success"] for t in s["trials"] if t["first_success"] is not None]
            missed = s["trials_done"] - len(firsts)
            if firsts:
                ax.scatter(firsts, i + rng.uniform(-0.15, 0.15, len(firsts)), color=colours[name], s=18, alpha=0.8)
                ax.plot([np.median(firsts)] * 2, [i - 0.3, i + 0.3], color="black", linewidth=2)
            ax.text(1.0, i + 0.32,
                    f"{len(firsts)}/{s['trials_done']} succeeded" + (f", {missed} never" if missed else ""),
                    fontsize=8)
        ax.set_yticks(range(len(learners)), list(learners))
        ax.set_xscale("log")
        ax.set_xlabel("rollout of the first success (black: median)")
        ax.set_title("Static cup: first successes")
        ax.grid(alpha=0.3, axis="x")
        paths.append(_save(fig, out / "fig5_first_success.png", plt))
    else:
        fig, (ax, bar) = plt.subplots(1, 2, figsize=(10, 4), gridspec_kw={"width_ratios": [3, 1]})
        _reward_curves(ax, learners, colours)
        for m in _moves(learners):
            ax.axvline(m + 0.5, color="grey", linewidth=0.6, alpha=0.5)
        ax.set_xlabel("rollout (grey: the cup moves)")
        ax.set_ylabel("reward (mean; band: 25-75 %)")
        ax.set_ylim(0, 1.02)
        ax.set_title("Shifting cup (paper, figure 6)")
        ax.legend(loc="lower right")
        width = 0.8 / max(1, len(learners))
        for i, (name, s) in enumerate(learners.items()):
            rates = [s["after_move"][h]["first_throw_success_rate"] or 0.0 for h in ("first_half", "second_half")]
            bar.bar(np.arange(2) + i * width, rates, width, color=colours[name], label=name)
        bar.set_xticks(np.arange(2) + 0.4 - width / 2, ["first half", "second half"])
        bar.set_ylim(0, 1.02)
        bar.set_ylabel("first throw after a move: success rate")
        paths.append(_save(fig, out / "fig6_shifting.png", plt))
    return paths


def _moves(learners: dict[str, Any]) -> list[int]:
    """Every 0-based rollout k that is the first throw after a move in some trial (a line at k + 0.5 on the 1-based
    axis: between the rollouts k and k + 1)."""
    from .results import cup_moves

    moves: set[int] = set()
    for s in learners.values():
        for cups in s.get("cups", []):
            moves.update(cup_moves(np.asarray(cups, dtype=float)[:, None]))
    return sorted(moves)


def _reward_curves(ax, learners: dict[str, Any], colours: dict[str, str]) -> None:
    """Each learner's mean reward per rollout with its interquartile band."""
    for name, s in learners.items():
        k = np.arange(1, s["rollouts"] + 1)
        ax.plot(k, s["reward_mean"], color=colours[name], label=f"{name} ({s['trials_done']} trials)")
        ax.fill_between(k, s["reward_q25"], s["reward_q75"], color=colours[name], alpha=0.18, linewidth=0)


def _finish_axes(ax, ylabel: str, title: str) -> None:
    """The static figures' common axes: rollouts on a log scale, a 0-1 quantity, legend and grid."""
    ax.set_xscale("log")
    ax.set_xlabel("rollouts")
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1.02)
    ax.set_title(title)
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
