"""The dashboard's plots as Plotly figure specifications (``{"data": [...], "layout": {...}}``, plain dicts).

They are built here, in Python, from :mod:`~beerpong_core.dashboard.data`'s values, so that what a plot shows
is tested without a browser; the page hands each to ``Plotly.react`` as it is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["learning_curve", "d2_plot", "side_view", "comparison", "COLOURS"]

#: One colour per learner, in order (Plotly's default sequence).
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")
_SUCCESS, _MISS = "#2ca02c", "#7f7f7f"


def _layout(title: str, xtitle: str, ytitle: str, **more: Any) -> dict[str, Any]:
    layout = {"title": {"text": title, "font": {"size": 14}}, "margin": {"l": 55, "r": 15, "t": 40, "b": 45},
              "xaxis": {"title": {"text": xtitle}}, "yaxis": {"title": {"text": ytitle}}, "hovermode": "closest",
              "legend": {"orientation": "h", "y": -0.2}, "uirevision": "keep"}  # zoom survives live updates
    layout.update(more)
    return layout


def _hover(r: Mapping[str, Any]) -> str:
    bounces = ", ".join(r["bounces"]) or "none"
    d2 = "-" if r["d2"] is None else f"{r['d2']:.3f} m"
    reward = "-" if r["reward"] is None else f"{r['reward']:.4f}"
    outcome = "success" if r["success"] else ("in the cup, beyond a limit" if r["game_success"] else "no success")
    return (f"rollout {r['k']}<br>reward {reward}<br>{outcome}<br>status {r['status']}<br>d2 {d2}, "
            f"cup {r['cup']:.3f} m<br>bounces: {bounces}")


def _moves(rows: Sequence[Mapping[str, Any]]) -> list[int]:
    """The rollout numbers whose cup differs from the rollout's before."""
    return [r["k"] for prev, r in zip(rows, rows[1:], strict=False) if r["cup"] != prev["cup"]]


def _move_lines(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    return [{"type": "line", "xref": "x", "yref": "paper", "x0": k - 0.5, "x1": k - 0.5, "y0": 0, "y1": 1,
             "line": {"color": "#999", "width": 1, "dash": "dot"}} for k in _moves(rows)]


def learning_curve(detail: Mapping[str, Any]) -> dict[str, Any]:
    """Reward per rollout (green: a success), the best so far, and dotted lines where the cup moves."""
    rows = detail["rollouts"]
    ks = [r["k"] for r in rows]
    rewards = [r["reward"] for r in rows]
    best: list[float | None] = []
    top = None
    for x in rewards:
        top = x if top is None or (x is not None and x > top) else top
        best.append(top)
    data = [
        {"type": "scatter", "mode": "markers", "name": "reward", "x": ks, "y": rewards,
         "marker": {"color": [_SUCCESS if r["success"] else _MISS for r in rows], "size": 7},
         "text": [_hover(r) for r in rows], "hoverinfo": "text"},
        {"type": "scatter", "mode": "lines", "name": "best so far", "x": ks, "y": best,
         "line": {"color": "#1f77b4", "shape": "hv"}, "hoverinfo": "skip"},
    ]
    n_success = sum(r["success"] for r in rows)
    title = f"{detail['store']} {detail['run']}: {detail['learner']}, {len(rows)} rollouts, {n_success} successes"
    return {"data": data, "layout": _layout(title, "rollout", "reward (green: success)", yaxis={
        "title": {"text": "reward (green: success)"}, "range": [-0.02, 1.02]}, shapes=_move_lines(rows))}


def d2_plot(detail: Mapping[str, Any]) -> dict[str, Any]:
    """d2 (where the second bounce is, along the distance axis) per rollout, against the cup's distance."""
    rows = detail["rollouts"]
    ks = [r["k"] for r in rows]
    data = [
        {"type": "scatter", "mode": "lines", "name": "cup (target)", "x": ks, "y": [r["cup"] for r in rows],
         "line": {"color": "#d62728", "shape": "hv"}, "hoverinfo": "skip"},
        {"type": "scatter", "mode": "markers", "name": "d2", "x": ks, "y": [r["d2"] for r in rows],
         "marker": {"color": [_SUCCESS if r["success"] else _MISS for r in rows], "size": 7},
         "text": [_hover(r) for r in rows], "hoverinfo": "text"},
    ]
    return {"data": data, "layout": _layout("d2 against the cup", "rollout", "distance y (m)",
                                             shapes=_move_lines(rows))}


def side_view(detail: Mapping[str, Any], scene: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ball's paths (y-z) of the run's last throws, coloured by rollout, with the table and the cups.

    ``scene``: ``{"cup": {"bottom_radius", "top_radius", "height"} | None, "table_y": [near, far] | None,
    "table_height": float | None}`` from the simulator's task, or None (the cups are then vertical lines)."""
    rows = [r for r in detail["rollouts"] if r.get("path")]
    n = max(1, len(detail["rollouts"]))
    data: list[dict[str, Any]] = []
    for r in rows:
        ys, zs = r["path"]
        frac = (r["k"] - 1) / max(1, n - 1)
        colour = _SUCCESS if r["success"] else f"rgba({int(40 + 180 * frac)}, {int(80 + 60 * frac)}, "\
                                                f"{int(200 - 150 * frac)}, 0.55)"
        data.append({"type": "scatter", "mode": "lines", "x": ys, "y": zs, "showlegend": False,
                     "line": {"color": colour, "width": 2 if r["success"] else 1},
                     "hovertemplate": _hover(r).replace("%", "%%") + "<extra></extra>", "name": f"rollout {r['k']}"})
    shapes: list[dict[str, Any]] = []
    scene = scene or {}
    if scene.get("table_y") and scene.get("table_height") is not None:
        near, far = scene["table_y"]
        h = scene["table_height"]
        shapes.append({"type": "rect", "x0": near, "x1": far, "y0": h - 0.04, "y1": h, "fillcolor": "#8c5a33",
                       "line": {"width": 0}, "layer": "below"})
    cup = scene.get("cup")
    z0 = scene.get("table_height") or 0.0
    for c in sorted({r["cup"] for r in detail["rollouts"]}):
        if cup:
            rb, rt, h = cup["bottom_radius"], cup["top_radius"], cup["height"]
            shapes.append({"type": "path", "path": f"M {c - rt} {z0 + h} L {c - rb} {z0} L {c + rb} {z0} "
                                                   f"L {c + rt} {z0 + h}", "line": {"color": "#d62728", "width": 2}})
        else:
            shapes.append({"type": "line", "x0": c, "x1": c, "yref": "paper", "y0": 0, "y1": 1,
                           "line": {"color": "#d62728", "dash": "dash"}})
    how = ("stored trajectories" if detail.get("trajectories") else
           "flights through the stored events: parabolas between release and bounces")
    ys_all = [y for r in rows for y in r["path"][0]] + [r["cup"] for r in detail["rollouts"]]
    if scene.get("table_y"):
        ys_all.extend(scene["table_y"])
    xaxis: dict[str, Any] = {"title": {"text": "distance from the robot, y (m)"}, "zeroline": False}
    if ys_all:
        xaxis["range"] = [min(ys_all) - 0.2, max(ys_all) + 0.2]
    return {"data": data, "layout": _layout(f"side view of the last {len(rows)} throws ({how})",
                                             "distance from the robot, y (m)", "height, z (m)",
                                             shapes=shapes, xaxis=xaxis,
                                             yaxis={"title": {"text": "height, z (m)"}, "zeroline": False})}


def comparison(groups: Mapping[str, Mapping[str, Any]], *, log_x: bool = True) -> dict[str, Any]:
    """Per learner the median reward per rollout with its interquartile band, over the runs of each group."""
    data: list[dict[str, Any]] = []
    for i, (name, g) in enumerate(groups.items()):
        colour = COLOURS[i % len(COLOURS)]
        data.append({"type": "scatter", "mode": "lines", "x": g["k"], "y": g["q25"], "line": {"width": 0},
                     "showlegend": False, "hoverinfo": "skip", "legendgroup": name})
        data.append({"type": "scatter", "mode": "lines", "x": g["k"], "y": g["q75"], "fill": "tonexty",
                     "fillcolor": _rgba(colour, 0.2), "line": {"width": 0}, "showlegend": False,
                     "hoverinfo": "skip", "legendgroup": name})
        data.append({"type": "scatter", "mode": "lines", "x": g["k"], "y": g["median"], "line": {"color": colour},
                     "name": f"{name} ({g['runs']} runs)", "legendgroup": name,
                     "customdata": g["reached"],
                     "hovertemplate": f"{name}<br>rollout %{{x}}<br>median reward %{{y:.3f}}"
                                      "<br>runs reaching it: %{customdata}<extra></extra>"})
        data.append({"type": "scatter", "mode": "lines", "x": g["k"], "y": g["succeeded_by"], "yaxis": "y2",
                     "line": {"color": colour, "dash": "dot", "shape": "hv"}, "name": f"{name}: succeeded by k",
                     "legendgroup": name,
                     "hovertemplate": f"{name}<br>rollout %{{x}}<br>runs succeeded by then %{{y:.0%}}<extra></extra>"})
    moves = sorted({k for g in groups.values() for k in g.get("moves", ())})
    shapes = [{"type": "line", "xref": "x", "yref": "paper", "x0": k - 0.5, "x1": k - 0.5, "y0": 0.42, "y1": 1,
               "line": {"color": "#999", "width": 1, "dash": "dot"}} for k in moves]
    layout = _layout("runs compared: median reward (band: 25-75 %) and runs that have succeeded by rollout k"
                     + (" (dotted: the cup moves)" if moves else ""),
                     "rollouts", "reward",
                     xaxis={"title": {"text": "rollouts"}, "type": "log" if log_x else "linear", "anchor": "y2"},
                     yaxis={"title": {"text": "reward (median, band 25-75 %)"}, "range": [-0.02, 1.02],
                            "domain": [0.42, 1.0]},
                     yaxis2={"title": {"text": "succeeded by k"}, "range": [-0.02, 1.02], "domain": [0.0, 0.33]},
                     shapes=shapes)
    return {"data": data, "layout": layout}


def _rgba(hex_colour: str, alpha: float) -> str:
    r, g, b = (int(hex_colour[i: i + 2], 16) for i in (1, 3, 5))
    return f"rgba({r}, {g}, {b}, {alpha})"
