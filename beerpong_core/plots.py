"""Figures of throws and runs (matplotlib, drawn off-screen).

- :func:`side_view`: ball paths in the plane of the throw (distance ``y``
  against height ``z``) with the table, the cup and every bounce marked, like
  the paper's Fig. 3.
- :func:`learning_curve`: one run's reward per rollout, the best so far, its
  successes and cup moves, and where each second bounce came down against the
  cup it was aimed at.

Both take rollout records only (and a :class:`~beerpong_core.task.Task` for the
scene), so they work for any simulator; ``bp replay --png`` and ``bp plot``
call them.  Each returns the ``Figure``; :func:`save` writes it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .rollout import Rollout
from .task import Task

__all__ = ["draw_scene", "learning_curve", "save", "side_view", "to_rgb_array"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def side_view(rollouts: Sequence[Rollout], task: Task, *, title: str | None = None, labels: Sequence[str] | None = None,
              cups: Sequence[np.ndarray] = (), order: Sequence[int] | np.ndarray | None = None):
    """Ball paths (``ball_trajectory`` of each rollout) in the y-z plane, with table, cup and bounces.

    The cups drawn are the rollouts' and ``cups`` (positions (3,) more, e.g. the cup of a throw not yet made).
    Several rollouts are coloured by their order, which a colour bar keys: ``order`` gives each one's number
    (its rollout number in the run, say; default 1, 2, ...).
    """
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.2), layout="constrained")
    axis = task.distance_axis
    cmap = plt.get_cmap("viridis")
    many = len(rollouts) > 1
    numbers = np.arange(1, len(rollouts) + 1) if order is None else np.asarray(order, dtype=float)  # (n,)
    norm = Normalize(float(numbers.min()), float(max(numbers.max(), numbers.min() + 1))) if many else None
    ys: list[float] = []
    for i, r in enumerate(rollouts):
        colour = cmap(norm(numbers[i])) if norm is not None else "tab:orange"
        label = labels[i] if labels is not None else None
        if r.ball_trajectory is not None and len(r.ball_trajectory):
            traj = np.asarray(r.ball_trajectory, dtype=float)  # (n, 4) [t, x, y, z]
            ax.plot(traj[:, 1 + axis], traj[:, 3], color=colour, lw=1.0 if many else 1.6, alpha=0.6 if many else 1.0,
                    label=label)
            ys.extend([traj[:, 1 + axis].min(), traj[:, 1 + axis].max()])
        if np.all(np.isfinite(r.release_position)):
            ax.plot(r.release_position[axis], r.release_position[2], "o", color=colour, ms=4)
        for k, b in enumerate(r.bounces):
            ax.plot(b.position[axis], b.position[2], "x", color="tab:blue" if not many else colour, ms=7, mew=1.5)
            if not many:
                ax.annotate(f"{k + 1}", (b.position[axis], b.position[2]), textcoords="offset points", xytext=(0, 6),
                            ha="center", fontsize=8, color="tab:blue")
    ys.extend(draw_scene(ax, task, [r.cup_position for r in rollouts] + [np.asarray(c, dtype=float) for c in cups]))
    _finish_axes(ax, task, ys, title=title, legend=labels is not None)
    if many:
        bar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.9, pad=0.01)
        bar.set_label("rollout (order in the run)" if order is not None else "rollout (order)", fontsize=9)
        bar.ax.tick_params(labelsize=8)
        bar.ax.yaxis.get_major_locator().set_params(integer=True)
    return fig


def draw_scene(ax, task: Task, cup_positions: Sequence[np.ndarray]) -> list[float]:
    """The table and a cup at each of ``cup_positions`` ((3,) each; one cup per distance) on ``ax``.

    Returns the distances (``y``) they span, for the axis limits.
    """
    axis = task.distance_axis
    ys: list[float] = []
    standing: dict[float, float] = {}  # cup distance (rounded) -> its inner bottom's height
    for position in cup_positions:
        standing.setdefault(round(float(position[axis]), 4), float(position[2]))
    for cup_y, z0 in sorted(standing.items()):
        _draw_cup(ax, task, cup_y, z0)
        ys.append(cup_y)
    if task.table_y is not None and task.table_height is not None:
        near, far = task.table_y
        ax.fill_between([near, far], task.table_height - 0.04, task.table_height, color="#8c5a33", alpha=0.8,
                        lw=0, label="table")
        ys.extend([near, far])
    return ys


def _finish_axes(ax, task: Task, ys: Sequence[float], *, title: str | None, legend: bool) -> None:
    """The side view's labels, equal scales, grid, ``y`` limits around ``ys``, title and legend."""
    ax.set_xlabel("distance from the robot, y (m)")
    ax.set_ylabel("height, z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    if ys:
        ax.set_xlim(min(ys) - 0.2, max(ys) + 0.2)
    if title:
        ax.set_title(title, fontsize=10)
    if legend or task.table_y is not None:
        ax.legend(loc="upper right", fontsize=8)


def _draw_cup(ax, task: Task, cup_y: float, z0: float) -> None:
    """The cup's inner outline (a trapezoid) standing on the table at ``cup_y``; ``z0`` its inner bottom."""
    if task.cup is None:
        ax.axvline(cup_y, color="tab:red", lw=1, ls="--")
        return
    rb, rt, h = task.cup.bottom_radius, task.cup.top_radius, task.cup.height
    ax.plot([cup_y - rt, cup_y - rb, cup_y + rb, cup_y + rt], [z0 + h, z0, z0, z0 + h], color="tab:red", lw=2,
            label=None)


def to_rgb_array(fig) -> np.ndarray:
    """The figure rendered as an image (h, w, 3) of uint8, and closed."""
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()  # (h, w, 3)
    _pyplot().close(fig)
    return image


def learning_curve(rollouts: Sequence[Rollout], *, title: str | None = None, target_axis: int = 1):
    """Reward per rollout, best so far, successes, cup moves; below, each throw's d2 against its cup."""
    plt = _pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, layout="constrained",
                                      gridspec_kw={"height_ratios": [3, 2]})
    k = np.arange(1, len(rollouts) + 1)  # (n,) rollout numbers, from 1
    reward = np.array([r.reward for r in rollouts], dtype=float)  # (n,)
    success = np.array([r.success and r.safe for r in rollouts], dtype=bool)  # (n,)
    cup = np.array([float(r.cup_position[target_axis]) for r in rollouts])  # (n,)
    d2 = np.array([r.d2 for r in rollouts], dtype=float)  # (n,) NaN: fewer than two bounces
    moves = k[1:][np.abs(np.diff(cup)) > 1e-9] if len(k) > 1 else np.array([], dtype=int)
    top.plot(k, reward, ".", color="0.45", ms=5, label="reward")
    top.plot(k[success], reward[success], "o", color="tab:green", ms=6, label=f"success ({int(success.sum())})")
    top.plot(k, _best_so_far(reward, cup), "-", color="tab:blue", lw=1.5, label="best so far (this cup)")
    for m in moves:
        for ax in (top, bottom):
            ax.axvline(m - 0.5, color="tab:red", lw=0.8, ls="--")
    top.set_ylabel("reward")
    top.set_ylim(-0.03, 1.03)
    top.grid(alpha=0.3)
    top.legend(loc="lower right", fontsize=8)
    bottom.step(k, cup, where="mid", color="tab:red", lw=1.2, label="cup (target)")
    bottom.plot(k, d2, ".", color="tab:purple", ms=5, label="second bounce, d2")
    bottom.set_ylabel("distance y (m)")
    bottom.set_xlabel("rollout")
    bottom.grid(alpha=0.3)
    bottom.legend(loc="lower right", fontsize=8)
    if len(moves):
        top.plot([], [], color="tab:red", lw=0.8, ls="--", label="cup moved")
        top.legend(loc="lower right", fontsize=8)
    first = int(k[success][0]) if success.any() else None
    heading = title or ""
    heading += ("; " if heading else "") + (f"first success at rollout {first}" if first else "no success")
    top.set_title(heading, fontsize=10)
    return fig


def _best_so_far(reward: np.ndarray, cup: np.ndarray) -> np.ndarray:
    """(n,) running maximum of ``reward``, restarted where the cup moves."""
    best = np.empty_like(reward)
    current = -math.inf
    for i, r in enumerate(reward):
        if i and abs(cup[i] - cup[i - 1]) > 1e-9:
            current = -math.inf
        current = max(current, r)
        best[i] = current
    return best


def save(fig, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` (PNG, or what the suffix names) and close it."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
