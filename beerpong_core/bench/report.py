"""``report.md``: a bench's figures and its table, from the summary."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["write_report"]


def _fmt(x: Any) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:g}"
    return str(x)


def write_report(summary: dict[str, Any], figures: list[Path], out: Path) -> Path:
    env = summary.get("environment", {})
    spec = summary.get("spec", {})
    lines = [f"# beerpong bench: {summary['kind']}", ""]
    if env.get("command"):
        lines += ["Command:", "", "```bash", " ".join(env["command"]), "```", ""]
    machine = env.get("machine", {})
    lines += [f"Machine: {machine.get('system')} {machine.get('release')}, {machine.get('cpus')} CPUs, "
              f"Python {machine.get('python')}; beerpong-core {env.get('versions', {}).get('beerpong-core')}, "
              f"git {(_fmt(env.get('git_revision')) or '-')[:12]}.", ""]
    if spec:
        if summary["kind"] == "static":
            cups = "U[%g, %g] m from seed %d" % (spec["cup_range"][0], spec["cup_range"][1], spec["seed"]) \
                if not spec.get("cups") else ", ".join(map(str, spec["cups"]))
            lines += [f"Protocol: {spec['trials']} trials, cups {cups}; every learner of a trial has the same cup and "
                      "initialisation seed.  A success is the game's rule on a safe throw.", ""]
        else:
            lines += [f"Protocol: {spec['trials']} trials of {spec['rollouts']} rollouts, a new cup U[2, 3.7] m every "
                      f"{spec['every']} rollouts.", ""]
    header = "| learner | trials | succeeded | first success: median (quartiles) | final mean reward |"
    if summary["kind"] == "shifting":
        header += " first throw after a move: 1st half / 2nd half |"
    lines += [header, "|" + " --- |" * (header.count("|") - 1)]
    for name, s in summary["learners"].items():
        if not s.get("trials_done"):
            lines.append(f"| {name} | 0 | - | - | - |")
            continue
        q = s["first_success_quartiles"]
        row = (f"| {name} | {s['trials_done']} | {s['succeeded']} | {_fmt(s['first_success_median'])}"
               f"{'' if q is None else f' ({_fmt(q[0])}-{_fmt(q[1])})'} | {s['final_mean_reward']:.3f} |")
        if summary["kind"] == "shifting":
            a = s["after_move"]
            rate = lambda h: "-" if a[h]["first_throw_success_rate"] is None else \
                f"{a[h]['first_throw_success_rate']:.0%} of {a[h]['moves']}"
            row += f" {rate('first_half')} / {rate('second_half')} |"
        lines.append(row)
    lines.append("")
    for fig in figures:
        lines += [f"![{fig.stem}]({fig.name})", ""]
    timing = summary.get("timing")
    if timing:
        lines += [f"Wall time: {timing.get('wall_seconds')} s with {timing.get('workers')} worker(s)"
                  f"{' (resumed)' if timing.get('resumed') else ''}.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def load_summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text())
