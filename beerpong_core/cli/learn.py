"""``bp learn`` (a run spec from the flags, run and stored) and ``bp rerun`` (a stored run's spec run again)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, TextIO, cast

import click

from .options import simulator_options

__all__ = ["learn_cmd", "rerun_cmd", "spec_of_flags", "LOG_HELP"]

LOG_HELP = ("Log {what} to an experiment tracker (repeatable): mlflow (MLFLOW_TRACKING_URI, else ./mlflow.db; "
            "mlflow=URI another store), tensorboard (event files in bp-runs/tensorboard; tensorboard=DIR another "
            "directory), or a plugin's logger (bp plugins lists them).")


def _default_out(learner: str) -> Path:
    import datetime

    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("bp-runs") / f"{learner}-{stamp}.h5"


@click.command("learn")
@click.option("--plugin", "learner_name", required=True,
              help="Learner to run (bp plugins lists them): fd, power, osp, ...")
@click.option("--scenario", "scenario_name", default="static", show_default=True, help="static, shifting, ...")
@click.option("--cup", type=float, default=None, show_default="the simulator's default cup", help="Cup distance (m).")
@click.option("--scenario-set", "scenario_settings", multiple=True, metavar="KEY=VALUE",
              help="Scenario option (repeatable), e.g. --scenario-set every=5 for shifting.")
@click.option("--rollouts", "n_rollouts", type=int, default=None, show_default="100 unless --updates",
              help="Stop after N rollouts.")
@click.option("--updates", "n_updates", type=int, default=None, help="Stop after N learner updates.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seeds the initial policy, the learner and the scenario.")
@click.option("-o", "--out", type=click.Path(dir_okay=False), default=None,
              show_default="bp-runs/LEARNER-TIME.h5",
              help="HDF5 store for every rollout (appended to as a new run if it exists).")
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE", help="Learner hyperparameter (repeatable).")
@click.option("--warm-start", "warm", multiple=True, type=click.Path(dir_okay=False),
              help="Stored rollouts to start from (repeatable); same simulator configuration required.")
@click.option("--allow-mixed-sim", is_flag=True, help="Accept warm-start data from other simulator configurations.")
@click.option("--model", "model", type=click.Path(dir_okay=False), default=None,
              help="Start from a model file, for learners that take one (bp plugins --details).")
@simulator_options
@click.option("--workers", type=int, default=1, show_default=True,
              help="Evaluate a learner's batches on N local dask worker processes (FD, PoWER; results unchanged).")
@click.option("--trajectories", is_flag=True, help="Store the ball trajectory of every rollout.")
@click.option("--log", "log", multiple=True, metavar="NAME[=TARGET]", help=LOG_HELP.format(what="the run"))
@click.option("--json", "as_json", is_flag=True, help="Print the final summary as one JSON object.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
def learn_cmd(learner_name: str, scenario_name: str, cup: float | None, scenario_settings: tuple[str, ...],
              n_rollouts: int | None, n_updates: int | None, seed: int, out: str | None,
              settings: tuple[str, ...], warm: tuple[str, ...], allow_mixed_sim: bool, model: str | None,
              sim_name: str, sim_settings: tuple[str, ...], workers: int, trajectories: bool, log: tuple[str, ...],
              as_json: bool, quiet: bool) -> None:
    """Learn a throw: run a learner against the simulator, storing every rollout as it finishes.

    \b
    Examples:
      bp learn --plugin osp --cup 2.8 --rollouts 40
      bp learn --plugin power --cup 2.8 --out bp-runs/power.h5 --set n_samples=10
      bp learn --plugin osp --warm-start datasets/run42.h5 --cup 3.1 --rollouts 10
      bp learn --plugin osp --scenario shifting --scenario-set every=10 --rollouts 100 --seed 3
      bp learn --plugin fd --updates 20 --workers 2 --json --quiet
      bp learn --plugin osp --rollouts 40 --log mlflow --log tensorboard=bp-runs/tb
    """
    from ..executors import usable_workers
    from ..experiment import Experiment
    from ..loggers.tracking import Tracking, check_log_options, open_tracking

    workers, too_many = usable_workers(workers)
    if too_many:
        click.echo(f"warning: {too_many}", err=True)
    spec = spec_of_flags(learner_name=learner_name, settings=settings, sim_name=sim_name, sim_settings=sim_settings,
                         scenario_name=scenario_name, scenario_settings=scenario_settings, cup=cup, seed=seed,
                         n_rollouts=n_rollouts, n_updates=n_updates, warm=warm, allow_mixed_sim=allow_mixed_sim,
                         model=model, workers=workers, trajectories=trajectories)
    check_log_options(log)  # a misspelt logger is refused before anything is built
    exp = Experiment(spec).build()
    note = exp.learner_.summary() if hasattr(exp.learner_, "summary") else ""
    if (warm or model) and not quiet:
        what = (f"warm start: {len(exp.prior_)} rollouts from {len(warm)} file(s)" if warm
                else f"model: {model}")
        click.echo(what + (f"; {note}" if note else ""), err=True)
    out_path = Path(out) if out is not None else _default_out(learner_name)
    total = exp.total_rollouts()
    from ..progress import ProgressLines

    tracking = open_tracking(log) if log else Tracking()  # before the progress lines: MLflow takes seconds to start
    # on a terminal click's bar; elsewhere (a pipe, a file) the bar prints its label only, and these lines say more
    progress = ProgressLines(total, f"{learner_name} on {sim_name}", stream=sys.stderr, quiet=quiet)
    state: dict[str, Any] = {"last": 0.0, "tracked": None}

    def on_open(writer) -> None:
        if writer.recovered:
            click.echo(f"recovered {out_path}: its last writer stopped without closing it (killed, or its disk "
                       f"full); every rollout it stored is kept, and this run is added as {writer.run_id}", err=True)
        if tracking:
            from ..loggers.tracking import learn_params

            state["tracked"] = tracking.start(f"{out_path.stem}-{writer.run_id}",
                                              learn_params(exp.spec_, store=out_path.resolve(), run_id=writer.run_id))

    def status(_) -> str:
        text = f"best {progress.best or 0.0:.3f} last {state['last']:.3f} successes {progress.successes}"
        eta = progress.eta()
        return text if eta is None else f"{text}  ETA {eta}"

    # click's own ETA extrapolates the first rollouts, which carry the start-up (OSP's first model fits): ours
    # is the rate of the last 30 s (progress.ETA_WINDOW), shown from the third rollout on
    with click.progressbar(length=total, label=f"{learner_name} on {sim_name}",
                           file=sys.stderr if not quiet else cast(TextIO, _Null()),  # written and flushed only
                           show_eta=False, show_pos=True, item_show_func=status) as bar:
        def on_rollout(k: int, r) -> None:
            state["last"] = r.reward
            progress.rollout(r)
            bar.update(1, r)
            if state["tracked"] is not None:
                state["tracked"].rollout(k + 1, r)

        try:
            result = exp.run(out=out_path, on_rollout=on_rollout, on_open=on_open)
        except BaseException as exc:
            if state["tracked"] is not None:
                state["tracked"].end("killed" if isinstance(exc, KeyboardInterrupt) else "failed")
            tracking.close()
            raise
    run_id = result.run_id
    from ..learner import policy_parameters

    policy = policy_parameters(exp.learner_, exp.simulator_.n_params)
    summary = {"learner": learner_name, "scenario": scenario_name, "cup": exp.cup_distance_, "seed": seed,
               "out": str(out_path), "run": run_id, **result.summary(),
               "policy_parameters": None if policy is None else [float(x) for x in policy]}
    note = exp.learner_.summary() if (warm or model) and hasattr(exp.learner_, "summary") else ""
    if warm:
        summary["warm_start"] = {"stored": len(exp.prior_), "note": note}
    if model:
        summary["model"] = {"path": model, "note": note}
    if state["tracked"] is not None:
        _log_learn_run(state["tracked"], exp, result, summary, out_path)
    tracking.close()
    if as_json:
        click.echo(json.dumps(summary))
    else:
        first = summary["first_success"]
        updates, n = summary["updates"], summary["rollouts"]
        click.echo(f"{n} rollout{'s' if n != 1 else ''}, {updates} update{'s' if updates != 1 else ''} in "
                   f"{summary['seconds']:.1f} s{' (interrupted)' if result.interrupted else ''}")
        first_at = f", the first at rollout {first}" if first else ""
        click.echo(f"successes {summary['successes']} of {n}{first_at} ({summary['safe_successes']} within every "
                   "joint and torque limit)")
        if summary["saturated"]:
            click.echo(f"torque: {summary['saturated']} of {summary['rollouts']} throws asked a motor for more than "
                       "its limit before release (clipped; see docs/scene.md, 'Torque limits')")
        click.echo(f"reward best {summary['best_reward']:.4f}; mean {summary['initial_mean_reward']:.4f} over the "
                   f"first 10, {summary['final_mean_reward']:.4f} over the last 10")
        click.echo("  (the reward rates how close the ball came to the cup; a success is the ball in the cup by the "
                   "game's rule: a throw that comes down a few cm short, against the cup's wall, scores about 0.9 "
                   "and is no success)")
        why = result.why_no_reward()
        if why:
            click.echo(why)
        if summary["best_parameters"] is not None:
            click.echo(f"best parameters: {json.dumps([round(x, 6) for x in summary['best_parameters']])}")
        if summary["policy_parameters"] is not None:  # what the learner would throw next, without exploration
            click.echo(f"policy parameters: {json.dumps([round(x, 6) for x in summary['policy_parameters']])}")
        if note:
            click.echo(f"{'warm start' if warm else 'model'}: {note}")
        click.echo(f"stored in {out_path} ({run_id})")
    if result.interrupted:
        import signal

        signum = result.stop_signal or signal.SIGINT
        if signum != signal.SIGINT:
            click.echo(f"stopped by {signal.Signals(signum).name}; the run is closed, every finished rollout stored",
                       err=True)
        raise SystemExit(128 + int(signum))


def _log_learn_run(tracked, exp, result, summary: dict[str, Any], out_path: Path) -> None:
    """The end of a ``bp learn`` run in its loggers (``beerpong_core.loggers.tracking`` says what it logs)."""
    import tempfile
    import warnings

    from ..loggers.tracking import LoggerWarning, learning_curve_png

    texts = {"summary.json": json.dumps(summary, indent=1), "command": exp.spec_.command_line(),
             "learner": exp.learner_.summary() if hasattr(exp.learner_, "summary") else ""}
    with tempfile.TemporaryDirectory(prefix="bp-learn-") as tmp:
        curve = None
        try:
            curve = learning_curve_png(result.rollouts, Path(tmp) / "learning_curve.png",
                                       title=f"{exp.spec_.learner} on {exp.spec_.simulator}, {out_path.name}:"
                                             f"{result.run_id}")
        except Exception as exc:  # noqa: BLE001 - a figure the run does not need: the rest is logged
            warnings.warn(f"the learning curve was not drawn for the loggers: {type(exc).__name__}: {exc}",
                          LoggerWarning, stacklevel=1)
        tracked.finish("killed" if result.interrupted else "finished", summary=result.summary(),
                       step=len(result.rollouts), texts=texts, artifacts=[out_path, *([curve] if curve else [])])
    for label, where in tracked.where():
        click.echo(f"logged to {label}: {where}", err=True)


def spec_of_flags(*, learner_name: str, settings=(), sim_name: str = "drake", sim_settings=(),
                  scenario_name: str = "static", scenario_settings=(), cup: float | None = None, seed: int = 0,
                  n_rollouts: int | None = None, n_updates: int | None = None, warm=(), allow_mixed_sim: bool = False,
                  model: str | None = None, workers: int = 1, trajectories: bool = False, **_: Any):
    """The :class:`~beerpong_core.spec.RunSpec` ``bp learn``'s flags give (its paths made absolute); the other
    flags (``**_``: output, JSON, quiet) are not part of the run."""
    from ..spec import RunSpec, settings_from_pairs

    return RunSpec(learner=learner_name, learner_settings=settings_from_pairs(settings, "learner_settings"),
                   simulator=sim_name, simulator_settings=settings_from_pairs(sim_settings, "simulator_settings"),
                   scenario=scenario_name,
                   scenario_settings=settings_from_pairs(scenario_settings, "scenario_settings"), cup=cup, seed=seed,
                   rollouts=n_rollouts, updates=n_updates, warm_start=tuple(warm), allow_mixed_sim=allow_mixed_sim,
                   model=model, workers=workers, record_trajectory=trajectories).with_paths_resolved()


class _Null:
    def write(self, *_: Any) -> None:
        pass

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


@click.command("rerun")
@click.argument("source", metavar="STORE[:RUN]")
@click.option("-o", "--out", type=click.Path(dir_okay=False), required=True,
              help="HDF5 store for the rerun's rollouts (a new run each; appended to if it exists).")
@click.option("--tolerance", type=click.FloatRange(min=0.0), default=None, show_default="1e-4",
              help="Numbers within this of the stored ones (absolute up to 1, relative above) count as the same; "
                   "the outcome (status, success, bounces) must be identical.")
@click.option("--workers", type=click.IntRange(min=1), default=None, show_default="the stored run's",
              help="Throw each batch on N local dask worker processes (the rollouts are the same).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document: a record per rerun run.")
@click.option("-q", "--quiet", is_flag=True, help="No progress lines.")
def rerun_cmd(source: str, out: str, tolerance: float | None, workers: int | None, as_json: bool,
              quiet: bool) -> None:
    """Run a stored run again from its spec and say whether every rollout is the same as stored.

    The spec is the one the run was stored with (bp store info shows it); a run recorded before runs carried
    one is rerun from its metadata.  On the machine that recorded it the rerun is the same bit for bit; on
    another the last bits of a float can differ, and the comparison gives the largest difference per field
    and every changed outcome.  Exit status 1 when a rerun is not the same within --tolerance.

    \b
    Examples:
      bp rerun bp-runs/osp.h5 --out bp-runs/again.h5          every run of the store
      bp rerun datasets/run42.h5:2 --out bp-runs/run42-2.h5   one run
    """
    from ..comparison import DEFAULT_TOLERANCE
    from ..executors import usable_workers
    from ..progress import ProgressLines
    from ..rerun import rerun
    from ..stored import parse_ref

    path, run, _ = parse_ref(source, option="bp rerun", rows_allowed=False)
    if workers is not None:
        workers, too_many = usable_workers(workers)
        if too_many:
            click.echo(f"warning: {too_many}", err=True)
    progress: dict[str, Any] = {}

    def on_start(label: str, spec, total: int) -> None:
        if not quiet:
            click.echo(f"rerunning {label}: {spec.learner} on {spec.simulator}, {spec.scenario}, seed {spec.seed}, "
                       f"{total} rollouts", err=True)
        progress["lines"] = ProgressLines(total, label, stream=sys.stderr, quiet=quiet)

    results = rerun(path, run, out=out, tolerance=DEFAULT_TOLERANCE if tolerance is None else tolerance,
                    workers=workers, on_start=on_start, on_rollout=lambda k, r: progress["lines"].rollout(r))
    if as_json:
        click.echo(json.dumps({"source": path, "out": out, "reruns": [r.to_dict() for r in results]}))
    else:
        for r in results:
            how = "its stored spec" if r.spec_stored else "the spec its metadata describe (stored before specs were)"
            click.echo(f"{r.source} rerun as {r.out}:{r.run_id} from {how}, {r.n_stored} rollouts"
                       + (" (the stored run ended early: rerun for as many)" if r.shortened else ""))
            if r.simulator_note:
                click.echo(f"  note: {r.simulator_note}")
            for line in r.comparison.lines()[: 1 + 12]:
                click.echo(f"  {line}")
    if not all(r.comparison.same for r in results):
        raise SystemExit(1)
