"""``bp throw``: one throw, of the paper's initial policy, a parameter file or a stored rollout."""

from __future__ import annotations

import json

import click

from ..errors import ConfigError
from .options import simulator_options

__all__ = ["throw_cmd"]


@click.command("throw")
@click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
              help="File with the parameters: a JSON list, {\"parameters\": [...]} (bp store best), "
                   "{\"throws\": [...]} (datasets/known_good.json, the entry for --cup), or numbers.")
@click.option("--seed", "init_seed", type=click.IntRange(min=0), default=None,
              help="The paper's random initial policy with this seed: the one bp learn --seed starts from "
                   "(0 when neither --params nor --from is given).")
@click.option("--cup", type=float, default=None, show_default="the simulator's default cup",
              help="Cup distance from the robot (m).")
@simulator_options
@click.option("--trajectory", is_flag=True, help="Also record the sampled ball trajectory (in --json output).")
@click.option("--json", "as_json", is_flag=True, help="Print the whole rollout record as JSON.")
@click.option("--from", "from_store", default=None, metavar="STORE[:RUN[:ROW]]",
              help="A stored throw: the best of the store (or of RUN), or row ROW of RUN; at its cup unless --cup.")
def throw_cmd(params_file: str | None, init_seed: int | None, cup: float | None, sim_name: str,
              sim_settings: tuple[str, ...], trajectory: bool, as_json: bool, from_store: str | None) -> None:
    """Simulate one throw and report release, bounces, d2, reward and success.

    \b
    Examples:
      bp throw
      bp throw --seed 7 --cup 3.0
      bp throw --params theta.json --json > rollout.json
      bp throw --from bp-runs/osp.h5                 the best throw of a store, at its cup
      bp throw --from datasets/run42.h5:2:45         row 45 of run-0002
    """
    import numpy as np

    from ..experiment import build_simulator
    from ..parameters import as_parameters, check_bounds, throw_from_file
    from ..stored import parse_ref, stored_rollout

    if from_store is not None and (params_file is not None or init_seed is not None):
        raise ConfigError("--from goes without --params and --seed", "use one of them")
    if params_file is not None and init_seed is not None:
        raise ConfigError("--params and --seed both given", "use one of them")
    sim = build_simulator(sim_name, list(sim_settings))
    if from_store is not None:
        path, run, row = parse_ref(from_store)
        rollout, source, _ = stored_rollout(path, run, row, f"--from {from_store!r}: ")
        params = as_parameters(rollout.parameters, sim.n_params)
        check_bounds(sim, params)
        cup = float(rollout.cup_position[1]) if cup is None else cup
    elif params_file is not None:
        params, cup, source = throw_from_file(params_file, sim.n_params, cup)
        check_bounds(sim, params)
    else:
        seed = 0 if init_seed is None else init_seed
        params = sim.initial_parameters(np.random.default_rng(seed))
        source = f"paper initialisation, seed {seed}"
    cup_distance = sim.default_cup if cup is None else cup
    rollout = sim.simulate(params, sim.cup_position(cup_distance), record_trajectory=trajectory)
    if as_json:
        click.echo(json.dumps(rollout.to_dict()))
        return
    click.echo(f"parameters    {source}")
    click.echo(rollout.summary())
