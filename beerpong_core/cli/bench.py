"""``bp bench run`` (any registered learners, scenario and simulator), its presets ``bp bench static`` and ``bp bench
shifting`` (the paper's figures 5 and 6), and ``bp bench report``.

Only click is imported here; the bench machinery is imported inside the commands.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import click

from ..errors import ConfigError
from .learn import LOG_HELP
from .options import simulator_options

__all__ = ["bench_group"]


@click.group("bench")
def bench_group() -> None:
    """Benchmark learners: many seeded learning runs on dask.distributed, a store, figures and a report.

    \b
    Examples:
      bp bench static --quick                          a 3-minute miniature of the paper's figure 5
      bp bench static --out bp-bench/fig5              the paper's protocol: 20 trials, FD, PoWER, OSP
      bp bench shifting --trials 10 --out bp-bench/fig6
      bp bench run --learners osp,cmaes --scenario static --cups 2.2 --cups 3.4 --trials 10 --budget-rollouts 100
      bp bench static --resume --out bp-bench/fig5     continue a bench that was stopped
      bp bench report bp-bench/fig5                    figures and report.md again, from the store alone
      bp bench static --quick --log mlflow             the bench a run in MLflow, each trial a run inside it
    """


def _shared(f):
    """The options of every bench: trials, seed, learner settings, output, cluster, display."""
    options = [
        click.option("--seed", type=int, default=0, show_default=True,
                     help="Seeds the cups and every trial's initialisation (trial i: seed * 1000 + i)."),
        click.option("--set", "settings", multiple=True, metavar="LEARNER.KEY=VALUE",
                     help="A learner hyperparameter for every trial, e.g. --set power.std_scale=0.025 (repeatable)."),
        click.option("-o", "--out", type=click.Path(file_okay=False), default=None,
                     show_default="bp-bench/SCENARIO-TIME",
                     help="Directory for rollouts.h5, summary.json, the figures and report.md."),
        click.option("--workers", type=int, default=None, show_default="the machine's cores",
                     help="Local dask workers."),
        click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
                     help="Use this dask scheduler's workers instead."),
        click.option("--resume", is_flag=True, help="Continue the bench in --out: run only the trials not stored yet."),
        click.option("-q", "--quiet", is_flag=True, help="No progress lines."),
        click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON document on stdout."),
        click.option("--log", "log", multiple=True, metavar="NAME[=TARGET]",
                     help=LOG_HELP.format(what="the bench (a run, each trial a run inside it)")),
    ]
    for option in reversed(options):
        f = option(f)
    return f


def _preset(f):
    """The options of the paper's presets besides the shared ones."""
    options = [
        click.option("--learners", default=None, show_default="fd,power,osp static, osp shifting",
                     help="Comma-separated registered learners (bp plugins)."),
        click.option("--trials", type=int, default=None, show_default="20 static, 10 shifting; fewer with --quick",
                     help="Trials (learning runs per learner)."),
        click.option("--quick", is_flag=True,
                     help="A miniature of the protocol (static: 6 trials, short budgets; shifting: 2), "
                          "minutes at most."),
    ]
    f = _shared(f)
    for option in reversed(options):
        f = option(f)
    return f


_CUPS_HELP = ("Cup distances (m) for the trials in turn (repeatable), 'random': each trial's cup drawn from {range} "
              "by the seed, or 'none': the scenario's own start.")
_WARM_HELP = "Stored rollouts every trial starts from (repeatable; learners with the warm_start capability)."


@bench_group.command("run")
@click.option("--learners", required=True, help="Comma-separated registered learners (bp plugins).")
@click.option("--scenario", "scenario_name", default="static", show_default=True,
              help="Registered scenario (bp plugins): static, shifting, ...")
@click.option("--scenario-set", "scenario_settings", multiple=True, metavar="KEY=VALUE",
              help="Scenario option for every trial (repeatable), e.g. --scenario-set every=5 for shifting.")
@simulator_options
@click.option("--trials", type=int, default=20, show_default=True, help="Trials (learning runs per learner).")
@click.option("--cups", multiple=True, metavar="C|random|none", show_default="random",
              help=_CUPS_HELP.format(range="U[--cup-range]"))
@click.option("--cup-range", default=None, metavar="LOW:HIGH", show_default="the simulator's cup range",
              help="The range random cups are drawn from (m).")
@click.option("--budget-updates", "budget_updates", multiple=True, metavar="[LEARNER=]N",
              help="Updates per trial for a learner, or for every learner not named otherwise (repeatable).")
@click.option("--budget-rollouts", "budget_rollouts", multiple=True, metavar="[LEARNER=]N",
              help="Rollouts per trial for a learner, or for every learner not named otherwise (repeatable).  "
                   "A learner given no budget: the paper's updates (fd 30, power 30, osp 50), else 30 updates.")
@click.option("--warm-start", "warm", multiple=True, type=click.Path(dir_okay=False), help=_WARM_HELP)
@_shared
def run_cmd(learners, scenario_name, scenario_settings, sim_name, sim_settings, trials, cups, cup_range,
            budget_updates, budget_rollouts, warm, seed, settings, out, workers, scheduler, resume, quiet,
            as_json, log) -> None:
    """Benchmark registered learners on a registered scenario and simulator.

    Every learner gets the same trials: trial i has the seed seed * 1000 + i and a cup (given, drawn from the
    seed, or the scenario's own).  The report reads what happened from the store: a cup that moves within the
    trials gets the paper's figure 6 (the first throw after a move), else figure 5's three figures.
    """
    from ..bench.spec import BenchSpec
    from ..experiment import typed_settings

    names = _learners(learners, ())
    spec = BenchSpec(learners=names, trials=trials, scenario=scenario_name,
                     scenario_settings=typed_settings("scenarios", scenario_name, list(scenario_settings)),
                     simulator=sim_name, simulator_settings=typed_settings("simulators", sim_name, list(sim_settings)),
                     cups=_cups(cups), cup_range=_cup_range(cup_range), seed=seed,
                     budgets=_budgets(names, updates=budget_updates, rollouts=budget_rollouts),
                     learner_settings=_learner_settings(settings, names), warm_start=_warm_start(warm))
    _run(spec, out, workers, scheduler, resume, quiet, as_json, log)


@bench_group.command("static")
@_preset
@click.option("--cups", multiple=True, metavar="C|random", show_default="random",
              help=_CUPS_HELP.format(range="U[2, 3.7] m"))
@click.option("--budget-updates", "budgets", multiple=True, metavar="LEARNER=N",
              show_default="fd=30, power=30, osp=50: the paper's", help="Updates per trial for a learner (repeatable).")
def static_cmd(learners, trials, quick, seed, settings, out, workers, scheduler, resume, quiet, as_json, log, cups,
               budgets) -> None:
    """The paper's figure 5: every learner on the same random cups and initialisations.

    Defaults to the paper's section 3.2 protocol: 20 trials, each with a cup drawn from U[2, 3.7] m,
    FD and PoWER 30 parameter updates, OSP 50 iterations.  The preset of bp bench run --scenario static.
    """
    from ..bench.spec import paper_static, quick_spec

    names = _learners(learners, ("fd", "power", "osp"))
    extra: dict[str, Any] = {"learner_settings": _learner_settings(settings, names)}
    chosen = _cups(cups)
    if chosen != "random":
        extra["cups"] = chosen
    if budgets:
        extra["budget_updates"] = {name: b["updates"] for name, b in _budgets(names, updates=budgets).items()}
    if trials is not None:
        extra["trials"] = trials
    spec = quick_spec("static", names, seed, **extra) if quick else paper_static(names, seed=seed, **extra)
    _run(spec, out, workers, scheduler, resume, quiet, as_json, log)


@bench_group.command("shifting")
@_preset
@click.option("--every", type=int, default=10, show_default=True, help="The cup moves every N rollouts.")
@click.option("--rollouts", type=int, default=100, show_default=True, help="Rollouts per trial.")
@click.option("--warm-start", "warm", multiple=True, type=click.Path(dir_okay=False), help=_WARM_HELP)
def shifting_cmd(learners, trials, quick, seed, settings, out, workers, scheduler, resume, quiet, as_json, log,
                 every, rollouts, warm) -> None:
    """The paper's figure 6: the cup moves to a new U[2, 3.7] m distance every N rollouts.

    The preset of bp bench run --scenario shifting --scenario-set every=N --scenario-set draw_first=true
    --cups none --budget-rollouts N.
    """
    from ..bench.spec import paper_shifting, quick_spec

    names = _learners(learners, ("osp",))
    extra: dict[str, Any] = {"learner_settings": _learner_settings(settings, names), "warm_start": _warm_start(warm)}
    if trials is not None:
        extra["trials"] = trials
    if quick:
        spec = quick_spec("shifting", names, seed, **extra)
    else:
        spec = paper_shifting(names, seed=seed, every=every, rollouts=rollouts, **extra)
    _run(spec, out, workers, scheduler, resume, quiet, as_json, log)


@bench_group.command("report")
@click.argument("directory", type=click.Path(file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON document on stdout.")
def report_cmd(directory: str, as_json: bool) -> None:
    """Rebuild summary.json, the figures and report.md of a bench from its store alone."""
    import json

    from ..bench.execute import SPEC_NAME, STORE_NAME
    from ..bench.report import REPORT_NAME, SUMMARY_NAME, write_outputs

    out = Path(directory)
    if not (out / STORE_NAME).is_file() or not (out / SPEC_NAME).is_file():
        raise ConfigError(f"{directory} holds no bench ({STORE_NAME} and {SPEC_NAME} expected)",
                          "give the --out directory of a bp bench run")
    summary = write_outputs(out)
    if as_json:
        click.echo(json.dumps(summary))
    else:
        click.echo(f"rebuilt {out / SUMMARY_NAME} and {out / REPORT_NAME} from {summary['stored_trials']} "
                   "stored trials")


# --------------------------------------------------------------------------------------------- helpers
def _learners(text: str | None, default: tuple[str, ...]) -> tuple[str, ...]:
    from ..plugins import get_registry

    names = tuple(n.strip() for n in text.split(",") if n.strip()) if text else default
    if not names:
        raise ConfigError("no learners named", "give --learners fd,power,osp (bp plugins lists them)")
    reg = get_registry()
    for n in names:
        reg.get("learners", n)  # a clear error for a name that is not registered
    return names


def _learner_settings(items, names) -> dict[str, dict[str, Any]]:
    from ..experiment import typed_settings

    grouped: dict[str, list[str]] = {}
    for item in items:
        learner, dot, rest = item.partition(".")
        if not dot or learner not in names:
            raise ConfigError(f"--set {item!r} does not start with one of the bench's learners ({', '.join(names)})",
                              "write --set LEARNER.KEY=VALUE, e.g. --set power.std_scale=0.025")
        grouped.setdefault(learner, []).append(rest)
    return {learner: typed_settings("learners", learner, rest) for learner, rest in grouped.items()}


def _cups(values: tuple[str, ...]) -> tuple[float, ...] | str:
    """``--cups`` values: distances in metres, or the one word ``random`` or ``none``."""
    words = [v.strip().lower() for v in values]
    if not values or words == ["random"]:
        return "random"
    if words == ["none"]:
        return "none"
    try:
        return tuple(float(v) for v in values)
    except ValueError:
        bad = next(v for v in values if not _is_number(v))
        raise ConfigError(f"--cups {bad!r} is not a distance in metres (nor, given alone, 'random' or 'none')",
                          "write --cups 2.5 --cups 3.1 (repeatable), --cups random or --cups none") from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _cup_range(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    low, sep, high = text.replace(",", ":").partition(":")
    if not sep or not _is_number(low) or not _is_number(high):
        raise ConfigError(f"--cup-range {text!r} is not LOW:HIGH", "write e.g. --cup-range 2.2:3.4")
    return float(low), float(high)


def _budgets(names: tuple[str, ...], **given: tuple[str, ...]) -> dict[str, dict[str, int]]:
    """``--budget-updates`` and ``--budget-rollouts`` (``given``: updates=..., rollouts=...): learner -> its budget.

    ``LEARNER=N`` budgets one learner, a bare ``N`` every learner no ``LEARNER=N`` names; a learner budgeted twice
    is a mistake."""
    named: dict[str, dict[str, int]] = {}
    every: dict[str, int] = {}
    for what, items in given.items():
        for item in items:
            name, eq, value = item.rpartition("=")
            name = name.strip()
            try:
                n = int(value)
            except ValueError:
                raise ConfigError(f"--budget-{what} {item!r} is not LEARNER=N or N",
                                  f"write e.g. --budget-{what} osp=50") from None
            if eq and not name:
                raise ConfigError(f"--budget-{what} {item!r} is not LEARNER=N or N",
                                  f"write e.g. --budget-{what} osp=50")
            if not eq:
                if every:
                    raise ConfigError(f"two budgets for every learner: --budget-{what} {item} and "
                                      f"--budget-{next(iter(every))} {next(iter(every.values()))}", "give one")
                every[what] = n
                continue
            if name in named:
                raise ConfigError(f"{name!r} is budgeted twice (--budget-{what} {item})",
                                  "give each learner one budget")
            named[name] = {what: n}
    for what, n in every.items():
        for name in names:
            named.setdefault(name, {what: n})
    return named


def _warm_start(paths: tuple[str, ...]) -> tuple[str, ...]:
    for path in paths:
        if not Path(path).is_file():
            raise ConfigError(f"--warm-start {path!r} does not exist", "give the path of a rollout store")
    return tuple(str(Path(p).resolve()) for p in paths)


def _run(spec, out: str | None, workers: int | None, scheduler: str | None, resume: bool, quiet: bool,
         as_json: bool, log: tuple[str, ...] = ()) -> None:
    import datetime
    import json

    from ..bench.execute import BenchStopped, check_out, run_bench
    from ..bench.report import REPORT_NAME, write_outputs
    from ..bench.results import environment
    from ..executors import usable_workers
    from ..loggers.tracking import Tracking, check_log_options, open_tracking
    from ..progress import ProgressLines, is_terminal

    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}", "use --workers 1 or more")
    if scheduler is None:  # a cluster of one's own takes what it has; local workers are capped at the cores
        workers, too_many = usable_workers(workers)
        if too_many:
            click.echo(f"warning: {too_many}", err=True)
    if out is None:
        if resume:
            raise ConfigError("--resume needs --out", "give the directory of the bench to continue")
        out = str(Path("bp-bench") / f"{spec.scenario}-{datetime.datetime.now():%Y%m%d-%H%M%S}")
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out!r} is a file", "give a directory")
    stored = check_out(spec, out_dir, resume)  # a mistake in one line, before anything starts or is printed
    check_log_options(log)
    t0 = time.perf_counter()
    env = environment(["bp", *sys.argv[1:]])  # the code this bench runs is the code installed now, not when it ends
    tracking = open_tracking(log) if log else Tracking()
    tracked = None
    if tracking:
        from ..loggers.tracking import spec_params

        tracked = tracking.start(out_dir.resolve().name, {**spec_params((stored or spec).to_dict()),
                                                          "out": str(out_dir.resolve()), "resumed": resume})

    def on_trial(progress, trial, result) -> None:
        if tracked is not None and trial is not None:
            from ..loggers.tracking import log_trial

            log_trial(tracking, tracked, result)
        if quiet:
            return
        counts = "  ".join(f"{k} {progress.per_learner.get(k, 0)}/{spec.trials}" for k in spec.learners)
        if trial is None:
            click.echo(f"resuming {out_dir}: {progress.skipped} of {progress.total} trials already stored", err=True)
            return
        firsts = [i + 1 for i, (r, _, _) in enumerate(result["rows"]) if r.success and r.safe]
        eta = progress.eta()
        where = f"cup {trial.cup:.2f} m" if trial.cup is not None else f"{trial.spec.scenario}'s cups"
        click.echo(f"[{progress.done:>{len(str(progress.total))}}/{progress.total}] {trial.learner} "
                   f"trial {trial.index} ({where}): first success {firsts[0] if firsts else 'none'} "
                   f"of {len(result['rows'])}, "
                   f"{result['seconds']:.1f} s   {counts}"
                   + (f"   ETA {_duration(eta)}" if eta is not None else ""), err=True)

    if not quiet:
        where = scheduler or f"a local dask cluster of {workers} worker(s)"
        click.echo(f"bench {spec.scenario}: {spec.trials} trials x {len(spec.learners)} learners on {where}; "
                   f"writing {out_dir}", err=True)
    # a line per trial everywhere; on a pipe or a file (no terminal to watch) also the rollouts as the workers throw
    # them, every 10 s or tenth of the bench (beerpong_core.progress): a trial can take minutes
    lines = None if quiet or is_terminal(sys.stderr) else (
        lambda total: ProgressLines(total, f"bench {spec.scenario}", stream=sys.stderr))
    try:
        progress = run_bench(spec, out_dir, workers=workers, scheduler=scheduler, resume=resume, on_trial=on_trial,
                             progress=lines)
        timing = {"wall_seconds": round(time.perf_counter() - t0, 2), "workers": None if scheduler else workers,
                  "scheduler": scheduler, "resumed": progress.skipped > 0}
        summary = write_outputs(out_dir, timing=timing, environment=env)
    except BaseException as exc:
        if tracked is not None:
            from ..loggers.tracking import bench_artifacts

            interrupted = isinstance(exc, (BenchStopped, KeyboardInterrupt))
            tracked.finish("killed" if interrupted else "failed", artifacts=bench_artifacts(out_dir))
        tracking.close()
        if not isinstance(exc, BenchStopped):
            raise
        import signal

        name = signal.Signals(exc.signum).name
        click.echo(f"{'(interrupted)' if exc.signum == signal.SIGINT else 'stopped by ' + name}: "
                   f"{exc.progress.done} of {exc.progress.total} trials stored in {out_dir}, the cluster "
                   f"closed; continue with the same command and --resume", err=True)
        raise SystemExit(128 + int(exc.signum)) from None
    if tracked is not None:
        from ..loggers.tracking import bench_artifacts, bench_metrics

        tracked.metrics(bench_metrics(summary), progress.done)
        tracked.finish("finished", artifacts=bench_artifacts(out_dir))
        tracking.close()
        for label, where in tracked.where():
            click.echo(f"logged to {label}: {where}", err=True)
    if as_json:
        click.echo(json.dumps(summary))
        return
    for name, s in summary["learners"].items():
        if s.get("trials_done"):
            policy = ("" if s.get("policy_succeeded") is None else
                      f"; policy succeeded in {s['policy_succeeded']}, median {s['first_policy_success_median']}")
            click.echo(f"{name:<8} {s['succeeded']}/{s['trials_done']} trials succeeded; first success median "
                       f"{s['first_success_median']}{policy}; final mean reward {s['final_mean_reward']:.3f}")
    click.echo(f"report: {out_dir / REPORT_NAME}  ({timing['wall_seconds']:.0f} s)")


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"
