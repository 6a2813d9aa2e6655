"""The ``bp`` command line.

Startup stays light: this module imports click and the plugin manager only;
Drake, h5py and scipy are imported inside the commands that need them.
"""

from __future__ import annotations

if __name__ == "__main__":  # python -m beerpong_core.cli: Ctrl-C answered before the imports below (see __main__.py)
    from .__main__ import answer_ctrl_c_while_starting

    answer_ctrl_c_while_starting()

import contextlib
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any, Sequence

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
            with _plugin_warnings_as_lines():
                return super().invoke(ctx)
        except BeerpongError as exc:
            raise UserError(exc) from None

    _plugins_loaded = False

    def _load_plugin_commands(self, show_warnings: bool = True) -> None:
        if BpGroup._plugins_loaded:
            return
        BpGroup._plugins_loaded = True
        from .plugins import get_plugin_manager

        try:
            with _plugin_warnings_as_lines(show_warnings):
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
        self._load_plugin_commands(show_warnings=name != "plugins")  # bp plugins lists the broken ones itself
        command = super().get_command(ctx, name)
        if command is not None:
            _whole_summaries(command)
        return command


@contextlib.contextmanager
def _plugin_warnings_as_lines(show: bool = True):
    """While active, a :class:`~beerpong_core.plugins.PluginWarning` (a plugin skipped as broken) prints as one
    ``warning: ...`` line (``show``) or not at all; Python would add the file and the source line it is attributed
    to, which mean nothing to a user of ``bp``.  Other warnings print as usual."""
    from .plugins import PluginWarning

    previous = warnings.showwarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        if not issubclass(category, PluginWarning):
            previous(message, category, filename, lineno, file, line)
        elif show:
            click.echo(f"warning: {message}", err=True)

    warnings.showwarning = showwarning
    try:
        yield
    finally:
        warnings.showwarning = previous


def _whole_summaries(command: click.Command) -> None:
    """Give ``command`` and its subcommands the whole first sentence of their help as the summary that
    ``--help`` lists (click otherwise cuts it to the terminal's width, mid-phrase, with "...")."""
    if command.short_help is None and command.help:
        first = " ".join(command.help.strip().split("\n\n")[0].split())
        end = first.find(". ")
        command.short_help = first if end < 0 else first[: end + 1]
    for sub in getattr(command, "commands", {}).values():
        _whole_summaries(sub)


@click.group(cls=BpGroup, context_settings=CONTEXT)
@click.version_option(__version__, "-V", "--version", prog_name="bp")
def cli() -> None:
    """beerpong: learn robot throwing skills by policy search.

    \b
    Examples:
      bp throw                              one throw of the paper's initial policy
      bp throw --seed 3 --cup 3.2           another initial policy, another cup
      bp throw --params theta.json --json   a given parameter vector, the whole record as JSON
      bp plugins                            every simulator, learner and scenario installed
      bp learn --plugin osp --cup 2.8       learn a throw (see bp learn --help)
    """


# ---------------------------------------------------------------------------- plugins
@cli.command("plugins")
@click.option("--json", "as_json", is_flag=True, help="Print the list (or the check results) as JSON.")
@click.option("--details", is_flag=True,
              help="Also list each learner's hyperparameters, capabilities and batch size, and each scenario's options.")
@click.option("--check", "run_checks", is_flag=True,
              help="Run the conformance checks (beerpong_core.testing) on every installed plugin; exit 1 if one fails.")
@click.option("--only", multiple=True, metavar="NAME", help="With --check: only the plugins of this name (repeatable).")
def plugins_cmd(as_json: bool, details: bool, run_checks: bool, only: tuple[str, ...]) -> None:
    """List every registered simulator, learner and scenario, with its distribution and version.

    \b
    Examples:
      bp plugins
      bp plugins --details          what --set and --scenario-set accept
      bp plugins --check            the conformance checks, a line per check
      bp plugins --check --only osp the checks of one plugin
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reg = _registry()
    from .plugins import Lazy

    if only and not run_checks:
        raise ConfigError("--only goes with --check", "write bp plugins --check --only NAME")
    if run_checks:
        known = {n for kind in ("simulators", "learners", "scenarios") for n in reg.of(kind)}
        unknown = [n for n in only if n not in known]
        if unknown:
            raise ConfigError(f"no plugin named {', '.join(map(repr, unknown))} is registered",
                              f"use one of: {', '.join(sorted(known))}")
        _run_plugin_checks(reg, as_json, set(only))
        return
    rows = []
    for kind in ("simulators", "learners", "scenarios"):
        for name, e in sorted(reg.of(kind).items()):
            # a Lazy target is looked for without importing it (Lazy.missing); --details imports it, and its
            # error, if any, replaces the quick one
            row = {"kind": kind[:-1], "name": name, "distribution": e.distribution, "version": e.version,
                   "plugin": e.plugin, "description": e.description,
                   "error": e.factory.missing() if isinstance(e.factory, Lazy) else None}
            if details:
                row.update(_plugin_details(kind, e))
            rows.append(row)
    if as_json:
        click.echo(json.dumps({"plugins": rows, "broken": [{"plugin": p, "error": e} for p, e in reg.broken]},
                              indent=1, default=str))
        return
    # columns as wide as their longest entry
    width = {k: max((len(str(r[k])) for r in rows), default=0) for k in ("name", "distribution", "version")}
    indent = " " * (4 + width["name"])
    for kind in ("simulator", "learner", "scenario"):
        click.echo(f"{kind}s:")
        for r in (r for r in rows if r["kind"] == kind):
            click.echo(f"  {r['name']:<{width['name']}}  {r['distribution']:<{width['distribution']}}  "
                       f"{r['version']:<{width['version']}}  {r['description']}".rstrip())
            for line in _detail_lines(r) if details else [f"cannot import: {r['error']}"] if r["error"] else []:
                click.echo(f"{indent}{line}")
        if not any(r["kind"] == kind for r in rows):
            click.echo("  (none installed)")
    for plugin, err in reg.broken:
        click.echo(f"broken plugin {plugin!r}: {err}", err=True)
    for r in (r for r in rows if r["error"]):
        click.echo(f"broken {r['kind']} {r['name']!r} (plugin {r['plugin']!r}, {r['distribution']} {r['version']}): "
                   f"cannot import: {r['error']}\n  fix: install what it needs, or fix the name in the plugin's "
                   f"registration (bp plugins --check --only {r['name']})", err=True)
    for w in caught:
        if "beerpong plugin" not in str(w.message):
            click.echo(f"warning: {w.message}", err=True)


def _plugin_details(kind: str, entry) -> dict[str, Any]:
    """What ``bp plugins --details`` shows of one entry (imports it); an import failure is reported, not raised."""
    from .learning import type_name
    from .plugins import resolve

    try:
        obj = resolve(entry.factory)
    except BeerpongError as exc:
        return {"error": exc.problem}
    if kind == "learners":
        import inspect

        defaults = {p.name: p.default for p in list(inspect.signature(obj.__init__).parameters.values())[1:]}
        hyper = {k: {"type": type_name(t), "default": defaults.get(k)} for k, t in dict(getattr(obj, "hyperparameters", {})).items()}
        batch, set_by = _batch_size_of_class(obj)
        return {"error": None, "hyperparameters": hyper, "capabilities": sorted(getattr(obj, "capabilities", ()) or ()),
                "batch_size": batch, "batch_size_set_by": set_by}
    if kind == "scenarios":
        from .experiment import scenario_options_of

        import inspect

        options = scenario_options_of(obj)
        try:  # an option's default is the factory's keyword default (only the options given are passed)
            params = inspect.signature(obj).parameters
        except (TypeError, ValueError):
            params = {}
        defaults = {k: params[k].default for k in options
                    if k in params and params[k].default is not inspect.Parameter.empty}
        return {"error": None, "options": {k: type_name(t) for k, t in options.items()}, "option_defaults": defaults}
    return {"error": None}


def _batch_size_of_class(cls: type) -> tuple[int | None, list[str]]:
    """``(size, set_by)``: how many rollouts one ``ask`` of learner class ``cls`` returns with the default
    hyperparameters (None when it is known only after ``setup``), and what it depends on.

    A class attribute (``batch_size: ClassVar[int] = 1``, BaseLearner's default) is the size, whatever the
    hyperparameters.  A property is read from an instance built with the defaults; what it depends on are the
    hyperparameters and learned state (``n_params_``) its getter reads.
    """
    import inspect

    declared = inspect.getattr_static(cls, "batch_size", 1)
    if isinstance(declared, int) and not isinstance(declared, bool):
        return declared, []
    names = set(getattr(getattr(getattr(declared, "fget", None), "__code__", None), "co_names", ()))
    set_by = [h for h in dict(getattr(cls, "hyperparameters", {}) or {}) if h in names]
    if "n_params_" in names:
        set_by.append("the number of parameters")
    elif any(n.endswith("_") and not n.startswith("__") for n in names):
        set_by.append("its learned state")
    try:
        size = cls().batch_size
    except Exception:  # noqa: BLE001 - known after setup only (cmaes with popsize 0), or no defaults
        size = None
    return (size if isinstance(size, int) and not isinstance(size, bool) else None), set_by


def _batch_size_text(size: int | None, set_by: list[str]) -> str:
    depends = " and ".join([", ".join(set_by[:-1]), set_by[-1]] if len(set_by) > 1 else set_by)
    if size is None:
        return f"batch size set by {depends} (known after setup)" if depends else "batch size known after setup"
    return f"batch size {size} with the defaults (set by {depends})" if depends else f"batch size {size}"


def _detail_lines(row: dict[str, Any]) -> list[str]:
    if row.get("error"):
        return [f"cannot import: {row['error']}"]
    lines = []
    if "hyperparameters" in row:
        lines.append(f"{_batch_size_text(row['batch_size'], row['batch_size_set_by'])}; "
                     f"capabilities: {', '.join(row['capabilities']) or 'none'}")
        lines += [f"--set {k}={v['default']}  ({v['type']})" for k, v in row["hyperparameters"].items()]
    if "options" in row:
        defaults = row.get("option_defaults", {})
        lines += [f"--scenario-set {k}={defaults.get(k, '...')}  ({t})" for k, t in row["options"].items()] \
            or ["no options"]
    return lines


def _run_plugin_checks(reg, as_json: bool, only: set[str]) -> None:
    from .testing import CheckSkipped, registry_checks

    checks = [c for c in registry_checks(reg) if not only or c.plugin in only]
    width_kind = max((len(c.kind) for c in checks), default=0)  # columns as wide as their longest entry
    width_plugin = max((len(c.plugin) for c in checks), default=0)
    results = []
    for check in checks:
        result = {"kind": check.kind, "plugin": check.plugin, "check": check.name, "ok": False, "skipped": False,
                  "error": None}
        try:
            check()
            result["ok"] = True
        except CheckSkipped as exc:  # one it depends on failed, and says why
            result.update(skipped=True, error=str(exc))
        except AssertionError as exc:
            result["error"] = str(exc)
        except Exception as exc:  # noqa: BLE001 - a crashing plugin is a failed check, not a crashed bp
            result["error"] = f"raised {type(exc).__name__}: {exc}"
        results.append(result)
        if not as_json:
            r = result
            click.echo(f"{'ok  ' if r['ok'] else 'skip' if r['skipped'] else 'FAIL'}  {r['kind']:<{width_kind}}  "
                       f"{r['plugin']:<{width_plugin}}  {r['check']}" + ("" if r["ok"] else f"\n      {r['error']}"))
    failed = [r for r in results if not r["ok"] and not r["skipped"]]
    skipped = sum(r["skipped"] for r in results)
    if as_json:
        click.echo(json.dumps({"checks": results, "failed": len(failed), "skipped": skipped}, indent=1))
    else:
        click.echo(f"{sum(r['ok'] for r in results)} of {len(results)} checks passed"
                   + (f", {skipped} skipped (a check they depend on failed)" if skipped else ""), err=True)
    if failed or reg.broken:
        for plugin, err in reg.broken:
            click.echo(f"broken plugin {plugin!r}: {err}", err=True)
        raise SystemExit(1)


# ------------------------------------------------------------------------------ throw
def load_parameters(path: str, n_params: int) -> Any:
    """Parameters from a file: a JSON list, a JSON object with ``parameters``, or whitespace-separated numbers."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"parameter file {path!r} does not exist", "give the path of a JSON or text file")
    if p.is_dir():
        raise ConfigError(f"parameter file {path!r} is a directory", "give the path of a JSON or text file")
    try:
        text = p.read_bytes()[:1_000_000].decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path!r} is not a text file (byte {exc.start} is not UTF-8)",
                          f'write {n_params} numbers as JSON, e.g. [1.25, 1.2, 0.0, ...]') from None
    except OSError as exc:
        raise ConfigError(f"cannot read {path!r}: {exc.strerror or exc}", "check the path and its permissions") from None
    if not text.strip():
        raise ConfigError(f"parameter file {path!r} is empty", f"write {n_params} numbers, e.g. [1.25, 1.2, 0.0, ...]")
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        try:
            data = [float(x) for x in text.replace(",", " ").split()]
        except ValueError:
            raise ConfigError(f"{path!r} is neither JSON nor a list of numbers",
                              f'write {n_params} numbers, e.g. [1.25, 1.2, 0.0, ...] or {{"parameters": [...]}}') from None
    if isinstance(data, dict) and "parameters" not in data and isinstance(data.get("throws"), list):
        return data  # a list of throws (datasets/known_good.json): the caller picks one by its cup
    if isinstance(data, dict):
        if "parameters" not in data:
            raise ConfigError(f"{path!r} holds a JSON object without a 'parameters' key",
                              'write {"parameters": [...]} or a plain JSON list')
        if "cup" in data:
            return data  # bp store best's record: the caller takes its cup too
        data = data["parameters"]
    return data


def _pick_throw(data: dict, path: str, cup: float | None) -> tuple[Any, float, str]:
    """``(parameters, cup, label)`` of the entry of a ``{"throws": [...]}`` file for ``cup`` (the first without one)."""
    throws = [t for t in data["throws"] if isinstance(t, dict) and "parameters" in t]
    if not throws:
        raise ConfigError(f"{path!r} lists no throws with 'parameters'", 'write {"throws": [{"parameters": [...]}]}')
    if cup is None:
        t = throws[0]
        return t["parameters"], float(t.get("cup_distance", 0.0)) or None, f"{path}, entry 0"
    for i, t in enumerate(throws):
        if "cup_distance" in t and abs(float(t["cup_distance"]) - cup) < 1e-6:
            return t["parameters"], cup, f"{path}, entry {i}"
    cups = ", ".join(f"{float(t['cup_distance']):g}" for t in throws if "cup_distance" in t)
    raise ConfigError(f"{path!r} has no throw for the cup at {cup:g} m", f"use --cup with one of: {cups}")


def make_simulator(name: str, options: dict[str, Any] | None = None):
    from .plugins import call_factory

    return call_factory(_registry().get("simulators", name), options, given_as="simulator option")


@cli.command("throw")
@click.option("--params", "params_file", type=click.Path(dir_okay=False), default=None,
              help="File with the 15 parameters: a JSON list, {\"parameters\": [...]} (bp store best), "
                   "{\"throws\": [...]} (datasets/known_good.json, the entry for --cup), or numbers.")
@click.option("--seed", "init_seed", type=int, default=None,
              help="The paper's random initial policy with this seed: the one bp learn --seed starts from "
                   "(0 when neither --params nor --from is given).")
@click.option("--init-seed", "old_init_seed", type=int, default=None, hidden=True,
              help="Deprecated spelling of --seed.")
@click.option("--cup", type=float, default=None, show_default="the simulator's default cup",
              help="Cup distance from the robot (m).")
@click.option("--sim", "sim_name", default="drake", show_default=True, help="Registered simulator to use.")
@click.option("--trajectory", is_flag=True, help="Also record the sampled ball trajectory (in --json output).")
@click.option("--json", "as_json", is_flag=True, help="Print the whole rollout record as JSON.")
@click.option("--from", "from_store", default=None, metavar="STORE[:RUN[:ROW]]",
              help="A stored throw: the best of the store (or of RUN), or row ROW of RUN; at its cup unless --cup.")
def throw_cmd(params_file: str | None, init_seed: int | None, old_init_seed: int | None, cup: float | None,
              sim_name: str, trajectory: bool, as_json: bool, from_store: str | None) -> None:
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

    if old_init_seed is not None:
        click.echo("warning: --init-seed is deprecated; use --seed (the same seed bp learn --seed takes)", err=True)
        if init_seed is not None:
            raise ConfigError("--seed and --init-seed both given", "use --seed")
        init_seed = old_init_seed
    if from_store is not None:
        if params_file is not None or init_seed is not None:
            raise ConfigError("--from goes without --params and --seed", "use one of them")
        stored = _stored_throw(from_store)
        params_file = None
        init_seed = None

    if params_file is not None and init_seed is not None:
        raise ConfigError("--params and --seed both given", "use one of them")
    sim = make_simulator(sim_name)
    if from_store is not None:
        params, source = stored[0].parameters, stored[1]
        cup = float(stored[0].cup_position[1]) if cup is None else cup
    elif params_file is not None:
        params = load_parameters(params_file, sim.n_params)
        source = params_file
        if isinstance(params, dict) and "throws" in params:  # {"throws": [...]}: the entry for --cup
            params, file_cup, source = _pick_throw(params, params_file, cup)
            cup = file_cup if cup is None else cup
        elif isinstance(params, dict):  # {"parameters": [...], "cup": C} (bp store best): its cup by default
            file_cup = params.get("cup")
            params = params["parameters"]
            if cup is None and isinstance(file_cup, (int, float)) and not isinstance(file_cup, bool):
                cup = float(file_cup)
                source = f"{params_file} (its cup, {cup:g} m)"
    else:
        seed = 0 if init_seed is None else init_seed
        params = sim.initial_parameters(np.random.default_rng(seed))
        source = f"paper initialisation, seed {seed}"
    arr = _validate_cli_params(params, sim.n_params)
    _check_bounds(sim, arr)
    cup_distance = sim.default_cup if cup is None else cup
    rollout = sim.simulate(arr, sim.cup_position(cup_distance), record_trajectory=trajectory)
    if as_json:
        click.echo(json.dumps(rollout.to_dict()))
        return
    click.echo(f"parameters    {source}")
    click.echo(rollout.summary())


def _named_run(store, path: str, run_text: str | None, what: str = "") -> str | None:
    """The run id ``run_text`` names ("run-0002" or "2"), checked to be in ``store``; None when none is named."""
    if run_text is None:
        return None
    wanted = f"run-{int(run_text):04d}" if run_text.isdigit() else run_text
    runs = [r.run_id for r in store.runs()]
    if wanted not in runs:
        raise ConfigError(f"{what}{path!r} has no run {run_text!r}", f"use one of: {', '.join(runs)}")
    return wanted


def _stored_rows(store, run_id: str | None) -> list[tuple[str, int, Any]]:
    """``(run id, row within its run, rollout)`` of every stored rollout, or of run ``run_id``'s only."""
    return [(info.run_id, row, r) for info in store.runs() if run_id in (None, info.run_id)
            for row, r in enumerate(store.rollouts(run=info.run_id))]


def _best_row(rows: list[tuple[str, int, Any]]) -> tuple[str, int, Any]:
    """The row with the highest reward (the first of equals)."""
    return max(rows, key=lambda row: row[2].reward)


def _stored_throw(spec: str):
    """``(rollout, label)`` for ``STORE[:RUN[:ROW]]``: the best rollout of the store or run, or the given row."""
    path, rest = spec, []
    if not Path(spec).exists():
        path = spec.split(":", 1)[0]
        for k in (1, 2):  # STORE:RUN, then STORE:RUN:ROW (a path may hold colons itself)
            head, *tail = spec.rsplit(":", k)
            if Path(head).exists():
                path, rest = head, tail
                break
    run = rest[0] if rest else None
    row = rest[1] if len(rest) > 1 else None
    if not Path(path).exists():
        raise ConfigError(f"--from {spec!r}: no store at {path!r}", "write --from STORE[:RUN[:ROW]], e.g. --from runs.h5:1:0")
    rollout, label, _ = stored_rollout(path, run, row, f"--from {spec!r}: ")
    return rollout, label


def stored_rollout(path: str, run: str | None, row: str | None, what: str = "") -> tuple[Any, str, dict]:
    """``(rollout, label, run metadata)``: row ``row`` of ``run``, or the best rollout of the run (or store)."""
    from .store import open_store

    with open_store(path) as store:
        wanted = _named_run(store, path, run, what)
        rows = _stored_rows(store, wanted)
        metadata = {info.run_id: dict(info.metadata) for info in store.runs()}
    if not rows:
        raise ConfigError(f"{what}{path!r} holds no rollouts" + (f" in {wanted}" if wanted else ""),
                          "record rollouts first (bp learn --out FILE)")
    if row is not None:
        if not str(row).isdigit() or int(row) >= len(rows):
            raise ConfigError(f"{what}row {row!r} is not one of {wanted or 'the store'}'s rows 0-{len(rows) - 1}",
                              "give a row number within the run" if wanted else "name a run too (--run)")
        rid, _, rollout = rows[int(row)]
        return rollout, f"{path}, {rid} row {row}", metadata[rid]
    rid, best_row, best = _best_row(rows)
    return best, f"{path}, {rid} row {best_row}, the best throw {'of ' + wanted if wanted else 'stored'} " \
                 f"(reward {best.reward:.4f})", metadata[rid]


def simulator_of_run(metadata: dict):
    """The simulator a stored run was recorded with, rebuilt from its stored configuration."""
    from .executors import SimulatorSpec
    from .store.layout import config_hash

    spec = SimulatorSpec.of_run(metadata)
    name = spec.name
    from .plugins import call_factory

    entry = _registry().get("simulators", name)
    try:
        sim = call_factory(entry, spec.options, given_as="stored option")
    except BeerpongError as exc:
        raise ConfigError(f"simulator {name!r} cannot be rebuilt from the run's stored configuration: {exc.problem}",
                          "install the simulator version the run was recorded with (bp store info names it)") from None
    stored = metadata.get("simulator_config_hash")
    if stored and config_hash(sim.config()) != stored:
        click.echo(f"warning: simulator {name!r} rebuilt from the stored configuration hashes "
                   f"{config_hash(sim.config())}, the run {stored}: this version of it differs", err=True)
    return sim


def _check_bounds(sim, arr) -> None:
    """A clean error for parameters outside the simulator's bounds (a user's file; a learner never gives them)."""
    import numpy as np

    low, high = sim.parameter_bounds()
    outside = np.flatnonzero((arr < low) | (arr > high))
    if outside.size:
        i = int(outside[0])
        raise ConfigError(f"parameter {i} = {arr[i]:g} is outside the simulator's bounds [{low[i]:g}, {high[i]:g}]"
                          + (f" (and {outside.size - 1} more)" if outside.size > 1 else ""),
                          "give parameters within the bounds a learner searches (bp plugins lists the simulator)")


def _validate_cli_params(params: Any, n: int):
    import numpy as np

    if isinstance(params, (list, tuple)):
        wrong = [i for i, x in enumerate(params) if isinstance(x, bool) or not isinstance(x, (int, float))]
        if wrong:
            raise ConfigError(f"parameters {wrong} are not numbers (e.g. {params[wrong[0]]!r})",
                              f"give {n} numbers, without quotes: [1.25, 1.2, 0.0, ...]")
    try:
        arr = np.asarray(params, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError("the parameters are not numbers (or too large for a float)", f"give {n} numbers") from None
    if arr.shape != (n,):
        raise ConfigError(f"expected {n} parameters, got shape {arr.shape}",
                          f"give {n} numbers laid out as [goals (3), weights of joint 1, 2, 3 (4 each)]")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"parameters {np.flatnonzero(~np.isfinite(arr)).tolist()} are not finite",
                          "replace NaN/inf with finite numbers")
    return arr


# ------------------------------------------------------------------------------ learn
def _default_out(learner: str) -> Path:
    import datetime

    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("bp-runs") / f"{learner}-{stamp}.h5"


def load_warm_start(paths: Sequence[str], sim_hash: str, allow_mixed: bool, n_params: int | None = None) -> list:
    """Kept for callers of beerpong 0.1: :func:`beerpong_core.experiment.load_warm_start`."""
    from .experiment import load_warm_start as load

    return load(paths, sim_hash, allow_mixed, n_params)


@cli.command("learn")
@click.option("--plugin", "learner_name", required=True, help="Learner to run (bp plugins lists them): fd, power, osp, ...")
@click.option("--scenario", "scenario_name", default="static", show_default=True, help="static, shifting, ...")
@click.option("--cup", type=float, default=None, show_default="the simulator's default cup", help="Cup distance (m).")
@click.option("--scenario-set", "scenario_settings", multiple=True, metavar="KEY=VALUE",
              help="Scenario option (repeatable), e.g. --scenario-set every=5 for shifting.")
@click.option("--every", type=int, default=None, hidden=True, help="Deprecated: --scenario-set every=N.")
@click.option("--rollouts", "n_rollouts", type=int, default=None, show_default="100 unless --updates",
              help="Stop after N rollouts.")
@click.option("--updates", "n_updates", type=int, default=None, help="Stop after N learner updates.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the initial policy, the learner and the scenario.")
@click.option("-o", "--out", type=click.Path(dir_okay=False), default=None,
              show_default="bp-runs/LEARNER-TIME.h5",
              help="HDF5 store for every rollout (appended to as a new run if it exists).")
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE", help="Learner hyperparameter (repeatable).")
@click.option("--warm-start", "warm", multiple=True, type=click.Path(dir_okay=False),
              help="Stored rollouts to start from (repeatable); same simulator configuration required.")
@click.option("--allow-mixed-sim", is_flag=True, help="Accept warm-start data from other simulator configurations.")
@click.option("--model", "model", type=click.Path(dir_okay=False), default=None,
              help="Start from a model file, for learners that take one (bp plugins --details).")
@click.option("--gp", "gp_model", type=click.Path(dir_okay=False), default=None, hidden=True,
              help="Deprecated: --model.")
@click.option("--sim", "sim_name", default="drake", show_default=True, help="Registered simulator.")
@click.option("--workers", type=int, default=1, show_default=True,
              help="Evaluate a learner's batches on N local dask worker processes (FD, PoWER; results unchanged).")
@click.option("--trajectories", is_flag=True, help="Store the ball trajectory of every rollout.")
@click.option("--json", "as_json", is_flag=True, help="Print the final summary as one JSON object.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
def learn_cmd(learner_name: str, scenario_name: str, cup: float | None, scenario_settings: tuple[str, ...],
              every: int | None, n_rollouts: int | None, n_updates: int | None, seed: int, out: str | None,
              settings: tuple[str, ...], warm: tuple[str, ...], allow_mixed_sim: bool, model: str | None,
              gp_model: str | None, sim_name: str, workers: int, trajectories: bool, as_json: bool,
              quiet: bool) -> None:
    """Learn a throw: run a learner against the simulator, storing every rollout as it finishes.

    \b
    Examples:
      bp learn --plugin osp --cup 2.8 --rollouts 40
      bp learn --plugin power --cup 2.8 --out bp-runs/power.h5 --set n_samples=10
      bp learn --plugin osp --warm-start datasets/run42.h5 --cup 3.1 --rollouts 10
      bp learn --plugin osp --scenario shifting --scenario-set every=10 --rollouts 100 --seed 3
      bp learn --plugin fd --updates 20 --workers 2 --json --quiet
    """
    from .experiment import Experiment

    if n_rollouts is not None and n_updates is not None:
        raise ConfigError("--rollouts and --updates both given", "use one of them")
    if n_rollouts is None and n_updates is None:
        n_rollouts = 100
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}", "use --workers 1 (serial) or more")
    cores = os.cpu_count() or 1
    if workers > cores:
        click.echo(f"warning: --workers {workers} on a machine with {cores} cores: using {cores} "
                   "(more processes than cores only slow every one of them)", err=True)
        workers = cores
    for name, value in (("--rollouts", n_rollouts), ("--updates", n_updates)):
        if value is not None and value < 1:
            raise ConfigError(f"{name} must be at least 1, got {value}", f"use {name} N with N >= 1")
    if seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {seed}", "use --seed 0, 1, 2, ...")
    if gp_model is not None:
        if model is not None:
            raise ConfigError("--gp and --model both given", "use --model (--gp is its old name)")
        click.echo("warning: --gp is deprecated; use --model", err=True)
        model = gp_model
    scenario_items = list(scenario_settings)
    if every is not None:
        click.echo(f"warning: --every is deprecated; use --scenario-set every={every}", err=True)
        scenario_items.append(f"every={every}")
    exp = Experiment(learner=learner_name, simulator=sim_name, scenario=scenario_name, cup=cup, seed=seed,
                     learner_settings=list(settings), scenario_settings=scenario_items, warm_start=warm,
                     allow_mixed_sim=allow_mixed_sim, model=model, workers=workers, record_trajectory=trajectories)
    exp.build()
    model_note = getattr(exp.learner_, "model_summary_", "") or (f"model: {model}" if model else "")
    if model is not None and not quiet:
        click.echo(model_note, err=True)
    if (warm or model) and not quiet and getattr(exp.learner_, "fit_cache_", None) is not None:
        what = f"{len(exp.prior_)} rollouts from {len(warm)} file(s)" if warm else "the model file's rollouts"
        click.echo(f"warm start: {what}; fitting the models on them before the first throw "
                   "(a few seconds unless the fits are cached)...", err=True)
    elif warm and not quiet:
        click.echo(f"warm start: {len(exp.prior_)} rollouts from {len(warm)} file(s)", err=True)
    out_path = Path(out) if out is not None else _default_out(learner_name)
    total = exp.total_rollouts(n_rollouts, n_updates)
    from .progress import ProgressLines

    # on a terminal click's bar; elsewhere (a pipe, a file) the bar prints its label only, and these lines say more
    progress = ProgressLines(total, f"{learner_name} on {sim_name}", stream=sys.stderr, quiet=quiet)
    state: dict[str, Any] = {"last": 0.0}

    def on_open(writer) -> None:
        if writer.recovered:
            click.echo(f"recovered {out_path}: its last writer stopped without closing it (killed, or its disk "
                       f"full); every rollout it stored is kept, and this run is added as {writer.run_id}", err=True)

    def status(_) -> str:
        text = f"best {progress.best or 0.0:.3f} last {state['last']:.3f} successes {progress.successes}"
        eta = progress.eta()
        return text if eta is None else f"{text}  ETA {eta}"

    # click's own ETA extrapolates the first rollouts, which carry the start-up (OSP's first model fits): ours
    # is the rate of the last 30 s (progress.ETA_WINDOW), shown from the third rollout on
    with click.progressbar(length=total, label=f"{learner_name} on {sim_name}", file=sys.stderr if not quiet else _Null(),
                           show_eta=False, show_pos=True, item_show_func=status) as bar:
        def on_rollout(k: int, r) -> None:
            state["last"] = r.reward
            progress.rollout(r)
            bar.update(1, r)

        result = exp.run(n_rollouts=n_rollouts, n_updates=n_updates, out=out_path, on_rollout=on_rollout,
                         on_open=on_open)
    run_id = result.run_id
    summary = {"learner": learner_name, "scenario": scenario_name, "cup": exp.cup_distance_, "seed": seed,
               "out": str(out_path), "run": run_id, **result.summary()}
    warm_note = getattr(exp.learner_, "warm_start_summary_", "") if (warm or model) else ""
    if warm:
        summary["warm_start"] = {"stored": len(exp.prior_), "note": warm_note}
    if model:
        summary["model"] = {"path": model, "note": model_note}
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
        if warm_note:
            click.echo(f"warm start: {warm_note}")
        click.echo(f"stored in {out_path} ({run_id})")
    if result.interrupted:
        import signal

        signum = result.stop_signal or signal.SIGINT
        if signum != signal.SIGINT:
            click.echo(f"stopped by {signal.Signals(signum).name}; the run is closed, every finished rollout stored",
                       err=True)
        raise SystemExit(128 + int(signum))


def _run_state(run) -> str:
    if run.closed:
        return "closed"
    if run.error:
        return f"ended by an error ({run.error})"
    return "not closed (killed or still running)"


class _Null:
    def write(self, *_: Any) -> None:
        pass

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


# ------------------------------------------------------------------------------ store
@cli.group("store")
def store_group() -> None:
    """Inspect, export and repair rollout stores (HDF5)."""


@store_group.command("info")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the runs as one JSON document.")
def store_info(path: str, as_json: bool) -> None:
    """List the runs of a store: learner, scenario, cups, size, successes, best reward, simulator hash, state."""
    import numpy as np

    from .store import open_store

    rows = []
    with open_store(path) as store:
        for run in store.runs():
            m = run.metadata
            a = store.arrays(run=run.run_id)
            cups = sorted({round(float(c), 4) for c in a["cup_position"][:, 1]}) if run.n_rollouts else []
            rows.append({"run": run.run_id, "learner": m.get("learner"), "scenario": m.get("scenario"),
                         "rollouts": run.n_rollouts, "cups": cups, "successes": int(np.sum(a["success"])),
                         "best_reward": float(np.max(a["reward"])) if run.n_rollouts else None,
                         "simulator": m.get("simulator"), "simulator_config_hash": m.get("simulator_config_hash"),
                         "state": _run_state(run), "start_time": m.get("start_time")})
    if as_json:
        click.echo(json.dumps({"store": str(path), "runs": rows}))
        return
    header = ("run", "learner", "scenario", "rollouts", "successes", "best", "cups (m)", "simulator", "state")
    table = []
    for r in rows:
        cups = ", ".join(f"{c:g}" for c in r["cups"][:4]) + (f" (+{len(r['cups']) - 4})" if len(r["cups"]) > 4 else "")
        best = "-" if r["best_reward"] is None else f"{r['best_reward']:.3f}"
        table.append((r["run"], str(r["learner"]), str(r["scenario"]), str(r["rollouts"]), str(r["successes"]), best,
                      cups, f"{r['simulator']} {r['simulator_config_hash']}", r["state"]))
    # every column as wide as its longest entry (a plugin's learner, scenario or simulator name may be long)
    widths = [max([len(h)] + [len(row[i]) for row in table]) for i, h in enumerate(header)]
    numbers = {3, 4, 5}  # right-aligned
    for row in [header, *table]:
        click.echo("  ".join(text.rjust(w) if i in numbers else text.ljust(w)
                             for i, (text, w) in enumerate(zip(row, widths))).rstrip())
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
    from .store import open_store

    import numpy as np

    from .store.reader import StoreReader

    with open_store(path) as store:
        rows = _stored_rows(store, _named_run(store, path, run_id))
    # the row stays the rollout's row within its run (what bp throw --from STORE:RUN:ROW takes), whatever the filters;
    # the cup is matched as the store's own cup filter matches it
    at_cup = StoreReader._cup_mask(np.array([float(r.cup_position[1]) for _, _, r in rows]), cup)  # (n,)
    rows = [row for row, keep in zip(rows, at_cup) if keep and (not successes or (row[2].success and row[2].safe))]
    best = _best_row(rows) if rows else None
    if best is None:
        what = " safe successes" if successes else " rollouts"
        raise ConfigError(f"{path!r} holds no{what}" + (f" at the cup {cup:g} m" if cup is not None else "")
                          + (f" in {run_id}" if run_id else ""), "drop a filter, or record rollouts first")
    rid, row, r = best
    click.echo(json.dumps({"parameters": [float(x) for x in r.parameters], "cup": float(r.cup_position[1]),
                           "reward": float(r.reward), "success": bool(r.success and r.safe), "d2": float(r.d2),
                           "store": str(path), "run": rid, "row": row}))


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
    from .store import open_store
    from .store.export import write_csv

    if Path(csv_out).resolve() == Path(path).resolve():
        raise ConfigError("--csv names the store itself", "give another file name for the CSV")
    with open_store(path) as store:
        n = write_csv(store, csv_out, run=_named_run(store, path, run_id), cup=cup)
    click.echo(f"wrote {n} rollouts to {csv_out}")


@store_group.command("repair")
@click.argument("path", type=click.Path(dir_okay=False))
def store_repair(path: str) -> None:
    """Clear the SWMR flags a killed writer leaves, so plain h5py and HDFView open the file."""
    from .store import repair

    click.echo("repaired" if repair(path) else "nothing to repair")


# ------------------------------------------------------------------------------ bench
from .bench.cli import bench_group  # noqa: E402  (click only: the bench machinery loads inside its commands)

cli.add_command(bench_group)
from .cli_views import plot_cmd, replay_cmd  # noqa: E402  (click only: they load what they need inside)

cli.add_command(replay_cmd)
cli.add_command(plot_cmd)

__all__ = ["cli", "main", "plot_cmd", "replay_cmd"]


# ------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``bp`` script.

    Ctrl-C before a command's own handling is in place (while pydrake is imported, say) can surface as
    click's "Aborted!" or as an ImportError from an extension module whose initialisation it interrupted;
    either way the user pressed Ctrl-C: say "(interrupted)" and exit 130, as a shell expects.
    """
    import signal

    pressed = []

    def on_sigint(signum, frame):
        pressed.append(signum)
        raise KeyboardInterrupt

    on_sigint.beerpong_pressed = pressed  # type: ignore[attr-defined]  # a press swallowed by a finaliser still
    # stops the run before its first batch (learning._StopFlag reads this)

    from .__main__ import replaceable_sigint_handler

    if replaceable_sigint_handler():
        signal.signal(signal.SIGINT, on_sigint)
    try:
        cli.main(args=argv, prog_name="bp", standalone_mode=False)
    except click.exceptions.Exit as exc:
        raise SystemExit(exc.exit_code) from None
    except click.ClickException as exc:
        if pressed:  # Ctrl-C inside an import that a plugin's factory turned into an error (pydrake's, say)
            _exit_interrupted()
        exc.show()
        from .store import exit_after_write_failure, write_failed

        if write_failed():  # a full disk: HDF5 cannot close the file; its finished rows are on disk already
            exit_after_write_failure(exc.exit_code)
        raise SystemExit(exc.exit_code) from None
    except (KeyboardInterrupt, click.exceptions.Abort):
        _exit_interrupted()
    except Exception:
        if pressed:
            _exit_interrupted()
        raise


def _exit_interrupted() -> None:
    """Say so and exit 130 now: no run is open here (a run's own handler ends it cleanly), and a normal
    shutdown after an interrupted extension import sometimes dies of the SIGINT after all (measured: 2 in 8)."""
    click.echo("(interrupted)", err=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
