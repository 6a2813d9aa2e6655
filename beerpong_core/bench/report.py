"""``report.md``: a bench's protocol, table and figures, from the summary; :func:`write_outputs` writes them all.

The report says what the summary holds, whatever the scenario: the protocol
from the bench's spec (scenario, simulator, cups, budgets, settings), a row
per learner (first success, the policy's first success, final reward) and,
when the cup moved within the trials, the first throw after a move.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["write_report", "write_outputs", "load_summary", "SUMMARY_NAME", "REPORT_NAME"]

SUMMARY_NAME = "summary.json"
REPORT_NAME = "report.md"


def _fmt(x: Any) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:g}"
    return str(x)


def _settings(settings: dict[str, Any]) -> str:
    return ", ".join(f"{k}={_fmt(v)}" for k, v in settings.items())


def _protocol(spec: dict[str, Any]) -> list[str]:
    """The bench's protocol in words, from its spec (``BenchSpec.to_dict``)."""
    def named(name: str, settings: dict[str, Any]) -> str:
        return f"`{name}`" + (f" ({_settings(settings)})" if settings else "")

    cups = spec.get("cups")
    if cups == "none":
        where = "each starting where the scenario starts (the simulator's default cup unless it draws its own)"
    elif cups == "random":
        span = spec.get("cup_range")
        where = (f"cups drawn from U[{span[0]:g}, {span[1]:g}] m by seed {spec['seed']}" if span
                 else f"cups drawn from the simulator's cup range by seed {spec['seed']}")
    else:
        where = "cups " + ", ".join(f"{c:g}" for c in cups or ()) + " m in turn"
    budgets = ", ".join(f"{name} {n} {what if n != 1 else what[:-1]}" for name, b in spec["budgets"].items()
                        for what, n in b.items())
    first = spec["seed"] * 1000
    lines = [f"Protocol: {spec['trials']} trials of scenario {named(spec['scenario'], spec['scenario_settings'])} "
             f"on simulator {named(spec['simulator'], spec['simulator_settings'])}, {where}; trial seeds "
             f"{first}-{first + spec['trials'] - 1}; every learner of a trial has the same cup and initialisation "
             f"seed.  Budgets: {budgets}.  A success is the game's rule on a safe throw; the policy's success is the "
             "learner's own policy, thrown without exploration after an update.", ""]
    settings = {k: v for k, v in (spec.get("learner_settings") or {}).items() if v}
    if settings:
        lines += ["Learner settings: " + "; ".join(f"{k} {_settings(v)}" for k, v in settings.items()) + ".", ""]
    if spec.get("warm_start"):
        lines += ["Every trial warm-started from " + ", ".join(f"`{p}`" for p in spec["warm_start"]) + ".", ""]
    return lines


def _quantiles(median: Any, quartiles: Any) -> str:
    return f"{_fmt(median)}{'' if quartiles is None else f' ({_fmt(quartiles[0])}-{_fmt(quartiles[1])})'}"


def _first_throw_rate(half: dict[str, Any]) -> str:
    rate = half["first_throw_success_rate"]
    return "-" if rate is None else f"{rate:.0%} of {half['moves']}"


def write_report(summary: dict[str, Any], figures: list[Path], out: Path) -> Path:
    env = summary.get("environment", {})
    spec = summary.get("spec", {})
    learners = summary["learners"]
    moving = any("after_move" in s for s in learners.values())
    lines = [f"# beerpong bench: {summary['kind']}", ""]
    if env.get("command"):
        lines += ["Command:", "", "```bash", " ".join(env["command"]), "```", ""]
    machine = env.get("machine", {})
    lines += [f"Machine: {machine.get('system')} {machine.get('release')}, {machine.get('cpus')} CPUs, "
              f"Python {machine.get('python')}; beerpong-core {env.get('versions', {}).get('beerpong-core')}, "
              f"git {(_fmt(env.get('git_revision')) or '-')[:12]}.", ""]
    if spec:
        lines += _protocol(spec)
    if moving:
        moves = sum(s["after_move"][h]["moves"] for s in learners.values() if "after_move" in s
                    for h in ("first_half", "second_half"))
        lines += [f"The cup moved within the trials ({moves} moves in all, read from the stored cups): the last "
                  "column is the success rate of the first throw after a move, in the first and the second half of "
                  "the trials' rollouts.", ""]
    header = ("| learner | trials | succeeded | first success: median (quartiles) | policy succeeded | "
              "policy's first success: median (quartiles) | final policy succeeds | final mean reward |")
    if moving:
        header += " first throw after a move: 1st half / 2nd half |"
    columns = header.count("|") - 1
    lines += [header, "|" + " --- |" * columns]
    for name, s in learners.items():
        if not s.get("trials_done"):
            lines.append(f"| {name} | 0 |" + " - |" * (columns - 2))
            continue
        policy = "-" if s.get("policy_succeeded") is None else str(s["policy_succeeded"])
        final = "-" if s.get("policy_final_succeeded") is None else str(s["policy_final_succeeded"])
        row = (f"| {name} | {s['trials_done']} | {s['succeeded']} | "
               f"{_quantiles(s['first_success_median'], s['first_success_quartiles'])} | {policy} | "
               f"{_quantiles(s.get('first_policy_success_median'), s.get('first_policy_success_quartiles'))} | "
               f"{final} | {s['final_mean_reward']:.3f} |")
        if moving:
            a = s["after_move"]
            row += f" {_first_throw_rate(a['first_half'])} / {_first_throw_rate(a['second_half'])} |"
        lines.append(row)
    lines.append("")
    for fig in figures:
        lines += [f"![{fig.stem}]({fig.name})", ""]
    timing = summary.get("timing")
    if timing:
        lines += [f"Wall time: {timing.get('wall_seconds')} s with {timing.get('workers')} worker(s)"
                  f"{' (resumed)' if timing.get('resumed') else ''}.", ""]
    path = out / REPORT_NAME
    path.write_text("\n".join(lines))
    return path


def load_summary(out: Path) -> dict[str, Any]:
    return json.loads((out / SUMMARY_NAME).read_text())


def write_outputs(out: Path, *, timing: dict[str, Any] | None = None,
                  environment: dict[str, Any] | None = None) -> dict[str, Any]:
    """The summary, figures and report of the bench in ``out``, from its store and ``bench.json`` alone; returns the
    summary (also written as ``summary.json``).

    ``timing`` and ``environment`` None (a rebuild, ``bp bench report``): the ones of the summary there was, if any;
    an environment of this process otherwise."""
    from .execute import STORE_NAME, read_spec
    from .figures import write_figures
    from .results import environment as this_environment
    from .results import load_records, summarise

    spec = read_spec(out)
    records = load_records(out / STORE_NAME)
    summary = summarise(records, spec)
    summary["stored_trials"] = len(records)
    summary["spec"] = spec.to_dict()
    previous: dict[str, Any] = {}
    if timing is None and (out / SUMMARY_NAME).is_file():
        try:
            previous = load_summary(out)
        except ValueError:
            previous = {}
    summary["environment"] = environment or previous.get("environment") or this_environment()
    summary["timing"] = timing if timing is not None else previous.get("timing")
    figures = write_figures(summary, out)
    write_report(summary, figures, out)
    (out / SUMMARY_NAME).write_text(json.dumps(summary, indent=1))
    return summary
