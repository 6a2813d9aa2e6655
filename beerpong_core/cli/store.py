"""``bp store info|best|export|repair``: look into a store, take results out, clear a killed writer's flags."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from ..errors import ConfigError

__all__ = ["store_group"]


@click.group("store")
def store_group() -> None:
    """Inspect, export and repair rollout stores (HDF5)."""


@store_group.command("info")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the runs as one JSON document (each with its spec).")
@click.option("--specs", "spec_lines", is_flag=True, help="Under each run, the bp learn command of its run spec.")
def store_info(path: str, as_json: bool, spec_lines: bool) -> None:
    """List the runs of a store: learner, scenario, cups, size, successes, best reward, simulator hash, state.

    --specs also says how each run was made: the bp learn command of its run spec (bp rerun runs it again).
    """
    import numpy as np

    from ..spec import RunSpec
    from ..store import open_store
    from ..stored import run_state

    rows: list[dict[str, Any]] = []
    with open_store(path) as store:
        for run in store.runs():
            m = run.metadata
            spec, stored = RunSpec.of_run(m, run.n_rollouts)
            a = store.arrays(run=run.run_id)
            cups = sorted({round(float(c), 4) for c in a["cup_position"][:, 1]}) if run.n_rollouts else []
            rows.append({"run": run.run_id, "learner": m.get("learner"), "scenario": m.get("scenario"),
                         "rollouts": run.n_rollouts, "cups": cups, "successes": int(np.sum(a["success"])),
                         "best_reward": float(np.max(a["reward"])) if run.n_rollouts else None,
                         "simulator": m.get("simulator"), "simulator_config_hash": m.get("simulator_config_hash"),
                         "state": run_state(run), "start_time": m.get("start_time"), "spec": spec.to_dict(),
                         "spec_stored": stored, "made_by": spec.command_line()})
            rows[-1]["state"] += "" if run.checksums else ", no checksums"  # a run written before them
    if as_json:
        click.echo(json.dumps({"store": str(path), "runs": rows}))
        return
    header = ("run", "learner", "scenario", "rollouts", "successes", "best", "cups (m)", "simulator", "state")
    table: list[tuple[str, ...]] = []
    for r in rows:
        more = f" (+{len(r['cups']) - 4})" if len(r["cups"]) > 4 else ""
        cup_text = ", ".join(f"{c:g}" for c in r["cups"][:4]) + more
        best = "-" if r["best_reward"] is None else f"{r['best_reward']:.3f}"
        table.append((r["run"], str(r["learner"]), str(r["scenario"]), str(r["rollouts"]), str(r["successes"]), best,
                      cup_text, f"{r['simulator']} {r['simulator_config_hash']}", r["state"]))
    # every column as wide as its longest entry (a plugin's learner, scenario or simulator name may be long)
    widths = [max([len(h)] + [len(row[i]) for row in table]) for i, h in enumerate(header)]
    numbers = {3, 4, 5}  # right-aligned
    for k, row in enumerate([header, *table]):
        click.echo("  ".join(text.rjust(w) if i in numbers else text.ljust(w)
                             for i, (text, w) in enumerate(zip(row, widths, strict=True))).rstrip())
        if k and spec_lines:  # how the run was made: the bp learn command of its spec
            r = rows[k - 1]
            click.echo(f"    {'made by' if r['spec_stored'] else 'described by its metadata as'}: {r['made_by']}")
    click.echo(f"{len(rows)} runs, {sum(r['rollouts'] for r in rows)} rollouts", err=True)


@store_group.command("best")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--run", "run_id", default=None, help="Only this run (run-0001, or 1).")
@click.option("--cup", type=float, default=None, help="Only rollouts thrown at this cup distance (m).")
@click.option("--successes", is_flag=True, help="Only safe successes (the game's rule, within every limit).")
def store_best(path: str, run_id: str | None, cup: float | None, successes: bool) -> None:
    """Print the best stored throw as JSON that bp throw --params takes (parameters, cup, reward, where it is).

    \b
    Examples:
      bp store best bp-runs/osp.h5 > best.json && bp throw --params best.json --cup 2.8
      bp store best datasets/run42.h5 --cup 3.1 --successes
    """
    from ..stored import best_throw

    click.echo(json.dumps(best_throw(path, run_id, cup, successes)))


@store_group.command("export")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--csv", "csv_out", type=click.Path(dir_okay=False), required=True,
              help="CSV file to write: one row per rollout, every per-rollout field a column.")
@click.option("--run", "run_id", default=None, help="Only this run (run-0001, or 1).")
@click.option("--cup", type=float, default=None, help="Only rollouts thrown at this cup distance (m).")
def store_export(path: str, csv_out: str, run_id: str | None, cup: float | None) -> None:
    """Export a store's rollouts as CSV (columns: docs/store-format.md, "Reading").

    \b
    Examples:
      bp store export datasets/run42.h5 --csv run42.csv
      bp store export bp-runs/osp.h5 --run 0 --csv osp.csv
    In Python: open_store(path).to_dataframe() gives the same table as a pandas DataFrame.
    """
    from ..store import open_store
    from ..store.export import write_csv
    from ..stored import run_id as named_run

    if Path(csv_out).resolve() == Path(path).resolve():
        raise ConfigError("--csv names the store itself", "give another file name for the CSV")
    with open_store(path) as store:
        run = named_run(store, path, run_id)
        if cup is not None and not len(store.arrays(run=run, cup=cup)["reward"]):
            raise ConfigError(f"{path!r} holds no rollouts at the cup {cup:g} m" + (f" in {run}" if run else ""),
                              "give a cup the store holds (bp store info lists them), or drop --cup")
        n = write_csv(store, csv_out, run=run, cup=cup)
    click.echo(f"wrote {n} rollouts to {csv_out}")


@store_group.command("repair")
@click.argument("path", type=click.Path(dir_okay=False))
def store_repair(path: str) -> None:
    """Clear the SWMR flags a killed writer leaves, so plain h5py and HDFView open the file."""
    from ..store import repair

    click.echo("repaired" if repair(path) else "nothing to repair")
