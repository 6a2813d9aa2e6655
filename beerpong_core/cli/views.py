"""``bp replay`` and ``bp plot``: look at a throw and at a run.

``bp replay`` re-simulates one throw (a stored rollout, or parameters from a
file) with the simulator its run was recorded with, says whether the result
equals the stored record, and draws it: ``--html`` a self-contained 3-D
animation (for simulators with ``animation_html``, the Drake one: Meshcat),
``--png`` a side view, ``--gif`` the side view animated (a GIF, or an MP4
where ffmpeg is installed: :mod:`beerpong_core.animation`).  ``bp plot``
draws a run's learning curve, or (``--throws``) its throws.
"""

from __future__ import annotations

import json
from pathlib import Path

import click
from click.core import ParameterSource

from ..animation import DEFAULT_FPS, MAX_FPS
from ..comparison import DEFAULT_TOLERANCE, compare
from ..errors import ConfigError
from .options import SIM_SET_HELP

__all__ = ["replay_cmd", "plot_cmd"]


@click.command("replay")
@click.argument("store", required=False, type=click.Path(dir_okay=False))
@click.option("--run", "run_id", default=None, show_default="the run of the store's best throw",
              help="The run (run-0002, or 2).")
@click.option("--rollout", "row", type=int, default=None, help="Row of the rollout within its run (0 = the first).")
@click.option("--best", is_flag=True, help="The best throw of the run (or store); the default without --rollout.")
@click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
              help="Replay these parameters instead of a stored throw (a file bp throw --params takes).")
@click.option("--cup", type=float, default=None,
              show_default="the file's cup, else the simulator's default",
              help="Cup distance (m) to throw at (a stored throw at another cup is not compared).")
@click.option("--sim", "sim_name", default="drake", show_default=True, help="Simulator for --params.")
@click.option("--sim-set", "sim_settings", multiple=True, metavar="KEY=VALUE", help=f"With --params: {SIM_SET_HELP}")
@click.option("--html", "html_out", type=click.Path(dir_okay=False), default=None,
              help="Write a self-contained 3-D animation (opens offline in a browser).")
@click.option("--png", "png_out", type=click.Path(dir_okay=False), default=None,
              help="Write a side view (y-z) of the ball's path, the table, the cup and every bounce.")
@click.option("--gif", "gif_out", type=click.Path(dir_okay=False), default=None,
              help="Write the side view animated: a GIF (OUT.gif), or an MP4 (OUT.mp4) where ffmpeg is installed.")
@click.option("--fps", type=click.IntRange(1, MAX_FPS), default=DEFAULT_FPS, show_default=True,
              help="With --gif: frames per second of simulated time (the animation plays in real time; "
                   "a GIF plays 25 and 50 exactly, another rate rounded to 1/100 s a frame).")
@click.option("--tolerance", type=click.FloatRange(min=0.0), default=DEFAULT_TOLERANCE, show_default=True,
              help="Numbers within this of the stored ones (absolute up to 1, relative above) count as the same; "
                   "the outcome (status, success, bounces) must be identical.")
@click.option("--json", "as_json", is_flag=True, help="Print the re-simulated record and the comparison as JSON.")
def replay_cmd(store: str | None, run_id: str | None, row: int | None, best: bool, params_file: str | None,
               cup: float | None, sim_name: str, sim_settings: tuple[str, ...], html_out: str | None,
               png_out: str | None, gif_out: str | None, fps: int, tolerance: float, as_json: bool) -> None:
    """Re-simulate one throw, compare it with the stored rollout, and draw it.

    On the machine that recorded the store the replay is the same bit for bit; on another machine the last bits
    of a float can differ (the CPU's SIMD and BLAS paths), so the comparison gives the largest difference per
    field and whether the outcome changed: within --tolerance with the same outcome is the same throw.

    \b
    Examples:
      bp replay bp-runs/osp.h5 --html throw.html          the store's best throw, animated
      bp replay datasets/run42.h5 --run 2 --rollout 45 --png throw.png
      bp replay datasets/run42.h5 --gif throw.gif         the side view animated, for slides
      bp replay --params best.json --html throw.html      parameters from bp store best
    """
    from ..experiment import build_simulator
    from ..parameters import as_parameters, check_bounds, throw_from_file
    from ..stored import simulator_of_run, stored_rollout

    if png_out is not None:
        _check_figure_name(png_out, "--png")
    if gif_out is not None:
        from ..animation import check_animation_name

        check_animation_name(gif_out, "--gif")
    elif click.get_current_context().get_parameter_source("fps") is not ParameterSource.DEFAULT:
        raise ConfigError("--fps goes with --gif", "add --gif OUT.gif, or drop --fps")
    stored = None
    if store is not None:
        if params_file is not None:
            raise ConfigError("a STORE and --params both given", "replay a stored throw or a parameter file, not both")
        if best and row is not None:
            raise ConfigError("--best and --rollout both given", "use one of them")
        if row is not None and run_id is None:
            raise ConfigError("--rollout needs --run",
                              "name the run too: --run 2 --rollout 45 (bp store info lists runs)")
        if sim_settings:
            raise ConfigError("--sim-set goes with --params", "a stored throw is replayed with its run's simulator")
        stored, source, metadata = stored_rollout(store, run_id, None if row is None else str(row))
        sim, warning = simulator_of_run(metadata)
        if warning:
            click.echo(f"warning: {warning}", err=True)
        params = stored.parameters
        cup_distance = float(stored.cup_position[1]) if cup is None else cup
    elif params_file is not None:
        if run_id is not None or row is not None or best:
            raise ConfigError("--run, --rollout and --best select a stored throw", "give a STORE, or drop them")
        sim = build_simulator(sim_name, list(sim_settings))
        params, file_cup, source = throw_from_file(params_file, sim.n_params, cup)
        cup_distance = sim.default_cup if file_cup is None else file_cup
    else:
        raise ConfigError("nothing to replay", "give a STORE (bp replay bp-runs/osp.h5) or --params FILE")
    arr = as_parameters(params, sim.n_params)
    if stored is None:
        check_bounds(sim, arr)
    cup_position = sim.cup_position(cup_distance)
    html = None
    if html_out is not None:
        animate = getattr(sim, "animation_html", None)
        if animate is None:
            raise ConfigError(f"simulator {getattr(sim, 'name', sim_name)!r} draws no animation (no animation_html)",
                              "use --png for a side view, or the drake simulator")
        rollout, html = _quiet_drake(animate, arr, cup_position)
    else:
        rollout = sim.simulate(arr, cup_position, record_trajectory=True)
    comparison = None
    if stored is not None and cup is None:
        comparison = compare(stored, rollout, tolerance)
    written = []
    title = (f"{source}\nreward {rollout.reward:.3f}, d2 {rollout.d2:.3f} m, cup {cup_distance:g} m, "
             f"{len(rollout.bounces)} bounces, {'success' if rollout.success else 'no success'}")
    if gif_out is not None:  # first: a throw without a flight to animate is an error before anything is written
        from ..animation import save_throw_animation
        from ..task import task_of

        save_throw_animation(rollout, task_of(sim), gif_out, fps=fps, title=title)
        written.append(gif_out)
    if html is not None:
        assert html_out is not None  # the animation is drawn for --html only
        Path(html_out).parent.mkdir(parents=True, exist_ok=True)
        Path(html_out).write_text(html, encoding="utf-8")
        written.append(html_out)
    if png_out is not None:
        from .. import plots
        from ..task import task_of

        plots.save(plots.side_view([rollout], task_of(sim), title=title), png_out)
        written.append(png_out)
    if as_json:
        click.echo(json.dumps({"source": source, "rollout": rollout.to_dict(),
                               "same_as_stored": None if comparison is None else comparison.same,
                               "comparison": None if comparison is None else comparison.to_dict(),
                               "written": written}))
        return
    click.echo(f"throw         {source}")
    click.echo(rollout.summary())
    if stored is not None and cup is not None:
        click.echo(f"compared      not compared: replayed at the cup {cup:g} m, stored at {stored.cup_position[1]:g} m")
    elif comparison is not None:
        first, *rest = comparison.lines()
        click.echo(f"compared      {first}")
        for line in rest:
            click.echo(f"                {line}")
        if not comparison.same and stored is not None:  # (a comparison is with a stored throw)
            for line in stored.differences(rollout):
                click.echo(f"                {line}  (stored -> replayed)")
    for path in written:
        click.echo(f"wrote         {path}")
    if not written:
        click.echo("(--html FILE for a 3-D animation, --png FILE for a side view, --gif FILE for it animated)",
                   err=True)


#: What a figure may be written as (matplotlib's formats that need nothing more than matplotlib itself).
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def _check_figure_name(path: str, option: str) -> None:
    """A figure's file name must say a format matplotlib writes (else: its ValueError, a traceback)."""
    if Path(path).suffix.lower() not in FIGURE_SUFFIXES:
        raise ConfigError(f"{option} {path!r}: a figure is written as {', '.join(FIGURE_SUFFIXES)}",
                          f"give {option} a name ending .png (or another of those)")


def _quiet_drake(fn, *args):
    """Call ``fn`` with Drake's INFO log lines (Meshcat's "listening at ...") held back."""
    import logging

    log = logging.getLogger("drake")
    level = log.level
    log.setLevel(logging.WARNING)
    try:
        return fn(*args)
    finally:
        log.setLevel(level)


@click.command("plot")
@click.argument("store", type=click.Path(dir_okay=False))
@click.option("--run", "run_id", default=None, show_default="the store's last run", help="The run (run-0002, or 2).")
@click.option("-o", "--out", "out", type=click.Path(dir_okay=False), default=None,
              show_default="bp-runs/STORE-RUN.png", help="PNG to write.")
@click.option("--throws", is_flag=True,
              help="Overlay the run's throws in a side view instead (re-simulated when the store kept no paths).")
@click.option("--max-throws", type=click.IntRange(min=1), default=200, show_default=True,
              help="With --throws: at most this many, evenly spaced over the run.")
def plot_cmd(store: str, run_id: str | None, out: str | None, throws: bool, max_throws: int) -> None:
    """Plot a run: reward per rollout, best so far, successes, cup moves, and d2 against the cup.

    \b
    Examples:
      bp plot bp-runs/osp.h5                       writes bp-runs/osp-run-0000.png (the last run)
      bp plot datasets/run42.h5 --run 3 --throws -o throws.png
    """
    import numpy as np

    from .. import plots
    from ..store import open_store
    from ..stored import rows as stored_rows
    from ..stored import run_id as named_run
    from ..stored import simulator_of_run

    with open_store(store) as s:
        runs = s.runs()
        if not runs:
            raise ConfigError(f"{store!r} holds no runs", "record rollouts first (bp learn --out FILE)")
        wanted = named_run(s, store, run_id) or runs[-1].run_id
        info = next(r for r in runs if r.run_id == wanted)
        rollouts = [r for _, _, r in stored_rows(s, wanted)]
    if not rollouts:
        raise ConfigError(f"{wanted} of {store!r} holds no rollouts", "plot another run (bp store info lists them)")
    m = info.metadata
    title = f"{Path(store).name} {wanted}: {m.get('learner')}, {m.get('scenario')}, {len(rollouts)} rollouts"
    out = out or str(Path("bp-runs") / f"{Path(store).stem}-{wanted}{'-throws' if throws else ''}.png")
    _check_figure_name(out, "-o")
    if throws:
        from ..task import task_of

        sim, warning = simulator_of_run(dict(m))
        if warning:
            click.echo(f"warning: {warning}", err=True)
        pick = np.unique(np.linspace(0, len(rollouts) - 1, min(max_throws, len(rollouts))).round().astype(int))
        chosen = [rollouts[i] for i in pick]
        missing = [r for r in chosen if r.ball_trajectory is None]
        if missing:
            click.echo(f"re-simulating {len(missing)} throws for their paths...", err=True)
        from ..progress import ProgressLines

        progress = ProgressLines(len(missing), "re-simulating")  # lines only when stderr is not a terminal
        drawn = []
        for r in chosen:
            if r.ball_trajectory is None:
                r = sim.simulate(r.parameters, r.cup_position, record_trajectory=True)
                progress.rollout(r)
            drawn.append(r)
        fig = plots.side_view(drawn, task_of(sim), title=title + (f" ({len(drawn)} drawn)" if len(drawn) > 1 else ""),
                              order=pick + 1)  # the colour bar's numbers: rollouts of the run, from 1
    else:
        fig = plots.learning_curve(rollouts, title=title)
    plots.save(fig, out)
    click.echo(f"wrote {out}")
