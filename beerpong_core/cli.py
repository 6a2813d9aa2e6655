"""The ``bp`` command line.

Startup stays light: this module imports click and the plugin manager only;
Drake, h5py and scipy are imported inside the commands that need them.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import click

from . import __version__
from .errors import BeerpongError, ConfigError

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


def _registry():
    from .plugins import get_registry

    return get_registry()


class UserError(click.ClickException):
    """A :class:`BeerpongError` shown the click way: one message, the fix, exit status 2."""

    exit_code = 2

    def __init__(self, error: BeerpongError) -> None:
        super().__init__(error.problem)
        self.fix = error.fix

    def show(self, file: Any = None) -> None:
        click.echo(f"Error: {self.message}", err=True)
        if self.fix:
            click.echo(f"  fix: {self.fix}", err=True)


class BpGroup(click.Group):
    """Adds the plugins' commands (``bp_register_commands``) the first time commands are listed or resolved,
    and turns :class:`BeerpongError` into a clean message (never a traceback)."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except BeerpongError as exc:
            raise UserError(exc) from None

    _plugins_loaded = False

    def _load_plugin_commands(self) -> None:
        if BpGroup._plugins_loaded:
            return
        BpGroup._plugins_loaded = True
        from .plugins import get_plugin_manager

        try:
            pm = get_plugin_manager()
        except BeerpongError as exc:
            click.echo(f"warning: {exc}", err=True)
            return
        for impl in pm.hook.bp_register_commands.get_hookimpls():
            try:
                impl.function(self)
            except Exception as exc:  # a broken plugin must not break the CLI
                click.echo(f"warning: plugin {pm.get_name(impl.plugin)!r} failed to add its commands: "
                           f"{type(exc).__name__}: {exc}", err=True)

    def list_commands(self, ctx: click.Context) -> list[str]:
        self._load_plugin_commands()
        return super().list_commands(ctx)

    def get_command(self, ctx: click.Context, name: str):
        self._load_plugin_commands()
        return super().get_command(ctx, name)


@click.group(cls=BpGroup, context_settings=CONTEXT)
@click.version_option(__version__, "-V", "--version", prog_name="bp")
def cli() -> None:
    """beerpong: learn robot throwing skills by policy search.

    \b
    Examples:
      bp throw                              one throw of the paper's initial policy
      bp throw --init-seed 3 --cup 3.2      another initial policy, another cup
      bp throw --params theta.json --json   a given parameter vector, the whole record as JSON
      bp plugins                            every simulator, learner and scenario installed
      bp learn --plugin osp --cup 2.8       learn a throw (see bp learn --help)
    """


# ---------------------------------------------------------------------------- plugins
@cli.command("plugins")
@click.option("--json", "as_json", is_flag=True, help="Print the list as JSON.")
def plugins_cmd(as_json: bool) -> None:
    """List every registered simulator, learner and scenario, with its distribution and version."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reg = _registry()
    rows = []
    for kind in ("simulators", "learners", "scenarios"):
        for name, e in sorted(reg.of(kind).items()):
            rows.append({"kind": kind[:-1], "name": name, "distribution": e.distribution, "version": e.version,
                         "plugin": e.plugin, "description": e.description})
    if as_json:
        click.echo(json.dumps({"plugins": rows, "broken": [{"plugin": p, "error": e} for p, e in reg.broken]},
                              indent=1))
        return
    for kind in ("simulator", "learner", "scenario"):
        click.echo(f"{kind}s:")
        for r in (r for r in rows if r["kind"] == kind):
            click.echo(f"  {r['name']:<10} {r['distribution']} {r['version']:<8} {r['description']}")
        if not any(r["kind"] == kind for r in rows):
            click.echo("  (none installed)")
    for plugin, err in reg.broken:
        click.echo(f"broken plugin {plugin!r}: {err}", err=True)
    for w in caught:
        if "beerpong plugin" not in str(w.message):
            click.echo(f"warning: {w.message}", err=True)


# ------------------------------------------------------------------------------ throw
def load_parameters(path: str, n_params: int) -> Any:
    """Parameters from a file: a JSON list, a JSON object with ``parameters``, or whitespace-separated numbers."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"parameter file {path!r} does not exist", "give the path of a JSON or text file")
    text = p.read_text()
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        try:
            data = [float(x) for x in text.replace(",", " ").split()]
        except ValueError:
            raise ConfigError(f"{path!r} is neither JSON nor a list of numbers",
                              f'write {n_params} numbers, e.g. [1.25, 1.2, 0.0, ...] or {{"parameters": [...]}}') from None
    if isinstance(data, dict):
        if "parameters" not in data:
            raise ConfigError(f"{path!r} holds a JSON object without a 'parameters' key",
                              'write {"parameters": [...]} or a plain JSON list')
        data = data["parameters"]
    return data


def make_simulator(name: str, options: dict[str, Any] | None = None):
    entry = _registry().get("simulators", name)
    try:
        return entry.factory(**(options or {}))
    except TypeError as exc:
        raise ConfigError(f"bad option for simulator {name!r}: {exc}", "check the option names") from None


@cli.command("throw")
@click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
              help="File with the 15 parameters (JSON list, {\"parameters\": [...]}, or numbers).")
@click.option("--init-seed", type=int, default=None,
              help="Use the paper's random initialisation with this seed (default 0 when --params is not given).")
@click.option("--cup", type=float, default=None, help="Cup distance from the robot (m); default: the simulator's.")
@click.option("--sim", "sim_name", default="drake", show_default=True, help="Registered simulator to use.")
@click.option("--trajectory", is_flag=True, help="Also record the sampled ball trajectory (in --json output).")
@click.option("--json", "as_json", is_flag=True, help="Print the whole rollout record as JSON.")
def throw_cmd(params_file: str | None, init_seed: int | None, cup: float | None, sim_name: str,
              trajectory: bool, as_json: bool) -> None:
    """Simulate one throw and report release, bounces, d2, reward and success.

    \b
    Examples:
      bp throw
      bp throw --init-seed 7 --cup 3.0
      bp throw --params theta.json --json > rollout.json
    """
    import numpy as np

    if params_file is not None and init_seed is not None:
        raise ConfigError("--params and --init-seed both given", "use one of them")
    sim = make_simulator(sim_name)
    if params_file is not None:
        params = load_parameters(params_file, sim.n_params)
        source = params_file
    else:
        seed = 0 if init_seed is None else init_seed
        params = sim.initial_parameters(np.random.default_rng(seed))
        source = f"paper initialisation, seed {seed}"
    arr = _validate_cli_params(params, sim.n_params)
    cup_distance = sim.default_cup if cup is None else cup
    rollout = sim.simulate(arr, sim.cup_position(cup_distance), record_trajectory=trajectory)
    if as_json:
        click.echo(json.dumps(rollout.to_dict()))
        return
    click.echo(f"parameters    {source}")
    click.echo(rollout.summary())


def _validate_cli_params(params: Any, n: int):
    import numpy as np

    try:
        arr = np.asarray(params, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError("the parameters are not numbers", f"give {n} numbers") from None
    if arr.shape != (n,):
        raise ConfigError(f"expected {n} parameters, got shape {arr.shape}",
                          f"give {n} numbers laid out as [goals (3), weights of joint 1, 2, 3 (4 each)]")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"parameters {np.flatnonzero(~np.isfinite(arr)).tolist()} are not finite",
                          "replace NaN/inf with finite numbers")
    return arr


# ------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``bp`` script."""
    cli.main(args=argv, prog_name="bp")


if __name__ == "__main__":  # pragma: no cover
    main()
