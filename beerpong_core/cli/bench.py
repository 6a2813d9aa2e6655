"""``bp bench static``, ``bp bench shifting`` and ``bp bench report``: the paper's figures, one command each.

Only click is imported here; the bench machinery is imported inside the commands.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import click

from ..errors import ConfigError

__all__ = ["bench_group"]


@click.group("bench")
def bench_group() -> None:
    """Reproduce the paper's figures: many seeded learning runs on dask.distributed, a store, figures and a report.

    \b
    Examples:
      bp bench static --quick                          a 3-minute miniature of figure 5
      bp bench static --out bp-bench/fig5              the paper's protocol: 20 trials, FD, PoWER, OSP
      bp bench shifting --trials 10 --out bp-bench/fig6
      bp bench static --resume --out bp-bench/fig5     continue a bench that was stopped
      bp bench report bp-bench/fig5                    figures and report.md again, from the store alone
    """


def _common(f):
    options = [
        click.option("--learners", default=None, show_default="fd,power,osp static, osp shifting",
                     help="Comma-separated registered learners (bp plugins)."),
        click.option("--trials", type=int, default=None, show_default="20 static, 10 shifting; fewer with --quick",
                     help="Trials (learning runs per learner)."),
        click.option("--seed", type=int, default=0, show_default=True, help="Seeds the cups and every trial's initialisation."),
        click.option("--set", "settings", multiple=True, metavar="LEARNER.KEY=VALUE",
                     help="A learner hyperparameter for every trial, e.g. --set power.std_scale=0.025 (repeatable)."),
        click.option("-o", "--out", type=click.Path(file_okay=False), default=None,
                     show_default="bp-bench/KIND-TIME",
                     help="Directory for rollouts.h5, summary.json, the figures and report.md."),
        click.option("--workers", type=int, default=None, show_default="the machine's cores", help="Local dask workers."),
        click.option("--scheduler", default=None, metavar="tcp://HOST:PORT", help="Use this dask scheduler's workers instead."),
        click.option("--resume", is_flag=True, help="Continue the bench in --out: run only the trials not stored yet."),
        click.option("--quick", is_flag=True, help="A miniature of the protocol (static: 6 trials, short budgets; shifting: 2), minutes at most."),
        click.option("-q", "--quiet", is_flag=True, help="No progress lines."),
        click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON document on stdout."),
    ]
    for option in reversed(options):
        f = option(f)
    return f


def _cups(values: tuple[str, ...]) -> tuple[float, ...] | None:
    """``--cups`` values: distances in metres, or the one word ``random`` (None)."""
    if not values or [v.strip().lower() for v in values] == ["random"]:
        return None
    try:
        return tuple(float(v) for v in values)
    except ValueError:
        bad = next(v for v in values if not _is_number(v))
        raise ConfigError(f"--cups {bad!r} is neither a distance in metres nor 'random'",
                          "write --cups 2.5 --cups 3.1 (repeatable), or --cups random") from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@bench_group.command("static")
@_common
@click.option("--cups", multiple=True, metavar="C|random", show_default="random",
              help="Cup distances (m) for the trials in turn (repeatable), or 'random': each trial's cup from "
                   "U[2, 3.7] m, drawn from the seed.")
@click.option("--budget-updates", "budgets", multiple=True, metavar="LEARNER=N",
              show_default="fd=30, power=30, osp=50: the paper's", help="Updates per trial for a learner (repeatable).")
def static_cmd(learners, trials, seed, settings, out, workers, scheduler, resume, quick, quiet, as_json, cups, budgets) -> None:
    """The paper's figure 5: every learner on the same random cups and initialisations.

    Defaults to the paper's section 3.2 protocol: 20 trials, each with a cup drawn from U[2, 3.7] m,
    FD and PoWER 30 parameter updates, OSP 50 iterations.
    """
    from ..bench.spec import BenchSpec, quick_spec

    names = _learners(learners, ("fd", "power", "osp"))
    extra = {"learner_settings": _learner_settings(settings, names)}
    cups = _cups(cups)
    if cups:
        extra["cups"] = cups
    if budgets:
        extra["budget_updates"] = _budgets(budgets)
    if trials is not None:
        extra["trials"] = trials
    spec = quick_spec("static", names, seed, **extra) if quick else BenchSpec(kind="static", learners=names, seed=seed,
                                                                           **{"trials": 20, **extra})
    _run(spec, out, workers, scheduler, resume, quiet, as_json)


@bench_group.command("shifting")
@_common
@click.option("--every", type=int, default=10, show_default=True, help="The cup moves every N rollouts.")
@click.option("--rollouts", type=int, default=100, show_default=True, help="Rollouts per trial.")
@click.option("--warm-start", "warm", multiple=True, type=click.Path(dir_okay=False),
              help="Stored rollouts every trial starts from (repeatable; learners with the warm_start capability).")
def shifting_cmd(learners, trials, seed, settings, out, workers, scheduler, resume, quick, quiet, as_json, every,
                 rollouts, warm) -> None:
    """The paper's figure 6: the cup moves to a new U[2, 3.7] m distance every N rollouts."""
    from ..bench.spec import BenchSpec, quick_spec

    names = _learners(learners, ("osp",))
    for path in warm:
        if not Path(path).is_file():
            raise ConfigError(f"--warm-start {path!r} does not exist", "give the path of a rollout store")
    extra: dict[str, Any] = {"learner_settings": _learner_settings(settings, names),
                             "warm_start": tuple(str(Path(p).resolve()) for p in warm)}
    if trials is not None:
        extra["trials"] = trials
    if quick:
        spec = quick_spec("shifting", names, seed, **extra)
    else:
        spec = BenchSpec(kind="shifting", learners=names, seed=seed, every=every, rollouts=rollouts,
                         **{"trials": 10, **extra})
    _run(spec, out, workers, scheduler, resume, quiet, as_json)


@bench_group.command("report")
@click.argument("directory", type=click.Path(file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON document on stdout.")
def report_cmd(directory: str, as_json: bool) -> None:
    """Rebuild summary.json, the figures and report.md of a bench from its store alone."""
    from ..bench.execute import SPEC_NAME, STORE_NAME

    out = Path(directory)
    if not (out / STORE_NAME).is_file() or not (out / SPEC_NAME).is_file():
        raise ConfigError(f"{directory} holds no bench ({STORE_NAME} and {SPEC_NAME} expected)",
                          "give the --out directory of a bp bench run")
    summary = _finish(out, None, as_json, timing=None)
    if not as_json:
        click.echo(f"rebuilt {out / 'summary.json'} and {out / 'report.md'} from {summary['stored_trials']} stored trials")


# --------------------------------------------------------------------------------------------- helpers
def _learners(text: str | None, default: tuple[str, ...]) -> tuple[str, ...]:
    from ..plugins import get_registry

    names = tuple(n.strip() for n in text.split(",") if n.strip()) if text else default
    reg = get_registry()
    for n in names:
        reg.get("learners", n)  # a clear error for a name that is not registered
    return names


def _learner_settings(items, names) -> dict[str, dict[str, Any]]:
    from ..experiment import Experiment
    from ..settings import parse_settings

    grouped: dict[str, list[str]] = {}
    for item in items:
        learner, dot, rest = item.partition(".")
        if not dot or learner not in names:
            raise ConfigError(f"--set {item!r} does not start with one of the bench's learners ({', '.join(names)})",
                              "write --set LEARNER.KEY=VALUE, e.g. --set power.std_scale=0.025")
        grouped.setdefault(learner, []).append(rest)
    return {learner: parse_settings(rest, Experiment.learner_class(learner).hyperparameters, f"learner {learner!r}")
            for learner, rest in grouped.items()}


def _budgets(items) -> dict[str, int]:
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        try:
            out[name.strip()] = int(value)
        except ValueError:
            raise ConfigError(f"--budget-updates {item!r} is not LEARNER=N", "write e.g. --budget-updates osp=50") from None
        if not eq:
            raise ConfigError(f"--budget-updates {item!r} is not LEARNER=N", "write e.g. --budget-updates osp=50")
    return out


def _run(spec, out: str | None, workers: int | None, scheduler: str | None, resume: bool, quiet: bool,
         as_json: bool) -> None:
    import datetime

    from ..progress import ProgressLines, is_terminal
    from ..bench.execute import BenchStopped, check_out, run_bench

    from ..executors import usable_workers

    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}", "use --workers 1 or more")
    if scheduler is None:  # a cluster of one's own takes what it has; local workers are capped at the cores
        workers, too_many = usable_workers(workers)
        if too_many:
            click.echo(f"warning: {too_many}", err=True)
    _check_cups(spec)
    if out is None:
        if resume:
            raise ConfigError("--resume needs --out", "give the directory of the bench to continue")
        out = str(Path("bp-bench") / f"{spec.kind}-{datetime.datetime.now():%Y%m%d-%H%M%S}")
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out!r} is a file", "give a directory")
    check_out(spec, out_dir, resume)  # a mistake in one line, before anything starts or is printed
    t0 = time.perf_counter()
    env = _environment()  # the code this bench runs is the code installed now, not when it ends

    def on_trial(progress, trial, result) -> None:
        if quiet:
            return
        counts = "  ".join(f"{k} {progress.per_learner.get(k, 0)}/{spec.trials}" for k in spec.learners)
        if trial is None:
            click.echo(f"resuming {out_dir}: {progress.skipped} of {progress.total} trials already stored", err=True)
            return
        firsts = [i + 1 for i, (r, _, _) in enumerate(result["rows"]) if r.success and r.safe]
        eta = progress.eta()
        where = f"cup {trial.cup:.2f} m" if trial.cup is not None else "shifting cup"
        click.echo(f"[{progress.done:>{len(str(progress.total))}}/{progress.total}] {trial.learner} trial {trial.index} "
                   f"({where}): first success {firsts[0] if firsts else 'none'} of {len(result['rows'])}, "
                   f"{result['seconds']:.1f} s   {counts}"
                   + (f"   ETA {_duration(eta)}" if eta is not None else ""), err=True)

    if not quiet:
        where = scheduler or f"a local dask cluster of {workers} worker(s)"
        click.echo(f"bench {spec.kind}: {spec.trials} trials x {len(spec.learners)} learners on {where}; "
                   f"writing {out_dir}", err=True)
    # a line per trial everywhere; on a pipe or a file (no terminal to watch) also the rollouts as the workers throw
    # them, every 10 s or tenth of the bench (beerpong_core.progress): a trial can take minutes
    lines = None if quiet or is_terminal(sys.stderr) else (
        lambda total: ProgressLines(total, f"bench {spec.kind}", stream=sys.stderr))
    try:
        progress = run_bench(spec, out_dir, workers=workers, scheduler=scheduler, resume=resume, on_trial=on_trial,
                             progress=lines)
    except BenchStopped as stopped:
        import signal

        name = signal.Signals(stopped.signum).name
        click.echo(f"{'(interrupted)' if stopped.signum == signal.SIGINT else 'stopped by ' + name}: "
                   f"{stopped.progress.done} of {stopped.progress.total} trials stored in {out_dir}, the cluster "
                   f"closed; continue with the same command and --resume", err=True)
        raise SystemExit(128 + int(stopped.signum)) from None
    timing = {"wall_seconds": round(time.perf_counter() - t0, 2), "workers": None if scheduler else workers,
              "scheduler": scheduler, "resumed": progress.skipped > 0}
    summary = _finish(out_dir, spec, as_json, timing, env)
    if not as_json:
        for name, s in summary["learners"].items():
            if s.get("trials_done"):
                click.echo(f"{name:<8} {s['succeeded']}/{s['trials_done']} trials succeeded; first success median "
                           f"{s['first_success_median']}; final mean reward {s['final_mean_reward']:.3f}")
        click.echo(f"report: {out_dir / 'report.md'}  ({timing['wall_seconds']:.0f} s)")


def _check_cups(spec) -> None:
    """Every trial's cup (``--cups``) within the simulator's cup range: a mistake before any worker starts."""
    if not spec.cups:
        return
    from ..experiment import build_simulator

    low, high = build_simulator(spec.simulator).cup_range
    outside = [c for c in spec.cups if not low <= c <= high]
    if outside:
        raise ConfigError(f"--cups {', '.join(f'{c:g}' for c in outside)} m: outside the simulator's cup range "
                          f"[{low:g}, {high:g}] m", f"give cups within [{low:g}, {high:g}] m, or --cups random")


def _environment() -> dict[str, Any]:
    from ..bench.results import environment

    return environment(["bp", *sys.argv[1:]])


def _finish(out: Path, spec, as_json: bool, timing: dict | None, env: dict | None = None) -> dict[str, Any]:
    """Summary, figures and report from the store (``spec`` None: read from the bench's directory)."""
    from ..bench.execute import SPEC_NAME, STORE_NAME
    from ..bench.figures import write_figures
    from ..bench.report import write_report
    from ..bench.results import environment, load_records, summarise
    from ..bench.spec import BenchSpec

    if spec is None:
        spec = BenchSpec.from_dict(json.loads((out / SPEC_NAME).read_text()))
    records = load_records(out / STORE_NAME)
    summary = summarise(records, spec)
    summary["stored_trials"] = len(records)
    summary["spec"] = spec.to_dict()
    previous = {}
    if timing is None and (out / "summary.json").is_file():
        try:
            previous = json.loads((out / "summary.json").read_text())
        except ValueError:
            previous = {}
    summary["environment"] = env or previous.get("environment") or environment(["bp", *sys.argv[1:]])
    summary["timing"] = timing if timing is not None else previous.get("timing")
    figures = write_figures(summary, out, every=spec.every if spec.kind == "shifting" else None)
    write_report(summary, figures, out)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if as_json:
        click.echo(json.dumps(summary))
    return summary


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"
