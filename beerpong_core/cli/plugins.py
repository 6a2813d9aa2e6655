"""``bp plugins``: every registered simulator, learner, scenario and logger; ``--details``; ``--check`` (the kit);
``bp plugins new`` (a plugin distribution from the template)."""

from __future__ import annotations

import json
import warnings
from typing import Any

import click

from ..errors import BeerpongError, ConfigError

__all__ = ["plugins_cmd"]

_KINDS = ("simulators", "learners", "scenarios", "loggers")


def _registry():
    from ..plugins import get_registry

    return get_registry()


@click.group("plugins", invoke_without_command=True)
@click.option("--json", "as_json", is_flag=True, help="Print the list (or the check results) as JSON.")
@click.option("--details", is_flag=True,
              help="Also list each learner's hyperparameters, capabilities and batch size, "
                   "each scenario's options and what each logger's --log NAME=TARGET takes.")
@click.option("--check", "run_checks", is_flag=True,
              help="Run the conformance checks (beerpong_core.testing) on every installed plugin; exit 1 if one fails.")
@click.option("--only", multiple=True, metavar="NAME", help="With --check: only the plugins of this name (repeatable).")
@click.pass_context
def plugins_cmd(ctx: click.Context, as_json: bool, details: bool, run_checks: bool, only: tuple[str, ...]) -> None:
    """List every registered simulator, learner, scenario and logger, with its distribution and version.

    \b
    Examples:
      bp plugins
      bp plugins --details          what --set and --scenario-set accept
      bp plugins --check            the conformance checks, a line per check
      bp plugins --check --only osp the checks of one plugin
      bp plugins new hill-climb --kind learner   a new plugin distribution to edit
    """
    if ctx.invoked_subcommand is not None:
        if as_json or details or run_checks or only:
            raise ConfigError(f"--json, --details, --check and --only belong to bp plugins, not to "
                              f"bp plugins {ctx.invoked_subcommand}", "give them without the subcommand")
        return
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reg = _registry()
    from ..plugins import Lazy

    if only and not run_checks:
        raise ConfigError("--only goes with --check", "write bp plugins --check --only NAME")
    if run_checks:
        known = {n for kind in _KINDS for n in reg.of(kind)}
        unknown = [n for n in only if n not in known]
        if unknown:
            raise ConfigError(f"no plugin named {', '.join(map(repr, unknown))} is registered",
                              f"use one of: {', '.join(sorted(known))}")
        _run_plugin_checks(reg, as_json, set(only))
        return
    rows = []
    for kind in _KINDS:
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
    for kind in (k[:-1] for k in _KINDS):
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
    from ..plugins import resolve
    from ..settings import type_name

    try:
        obj = resolve(entry.factory)
    except BeerpongError as exc:
        return {"error": exc.problem}
    if kind == "learners":
        import inspect

        defaults = {p.name: p.default for p in list(inspect.signature(obj.__init__).parameters.values())[1:]}
        hyper = {k: {"type": type_name(t), "default": defaults.get(k)}
                 for k, t in dict(getattr(obj, "hyperparameters", {})).items()}
        batch, set_by = _batch_size_of_class(obj)
        return {"error": None, "hyperparameters": hyper, "capabilities": sorted(getattr(obj, "capabilities", ()) or ()),
                "batch_size": batch, "batch_size_set_by": set_by}
    if kind in ("scenarios", "simulators"):
        from ..experiment import option_defaults, scenario_options_of, simulator_options_of

        options = scenario_options_of(obj) if kind == "scenarios" else (simulator_options_of(obj) or {})
        return {"error": None, "options": {k: type_name(t) for k, t in options.items()},
                "option_defaults": option_defaults(obj, options)}
    if kind == "loggers":
        return {"error": None, **_logger_details(obj)}
    return {"error": None}


def _logger_details(obj: Any) -> dict[str, Any]:
    """What ``--log NAME=TARGET`` takes (the logger's ``target_help``, else its doc's first line) and whether the
    libraries it declares in ``requires`` (module -> how to install it) are there, found without importing them."""
    import importlib.util
    import inspect

    def installed(module: str) -> bool:
        try:
            return importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            return False

    target = getattr(obj, "target_help", None) or (inspect.getdoc(obj) or "").split("\n\n")[0].replace("\n", " ")
    requires = dict(getattr(obj, "requires", None) or {})
    return {"target": target,
            "requires": {m: {"installed": installed(m), "install": how} for m, how in requires.items()}}


def _batch_size_of_class(cls: type) -> tuple[int | None, list[str]]:
    """``(size, set_by)``: how many rollouts one ``ask`` of learner class ``cls`` returns with the default
    hyperparameters (None when it is known only after ``setup``), and what it depends on.

    A class attribute (``batch_size = 1``, BaseLearner's default) is the size, whatever the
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
    from ..settings import setting_text

    if row.get("error"):
        return [f"cannot import: {row['error']}"]
    lines = []
    if "hyperparameters" in row:
        lines.append(f"{_batch_size_text(row['batch_size'], row['batch_size_set_by'])}; "
                     f"capabilities: {', '.join(row['capabilities']) or 'none'}")
        lines += [f"--set {k}={v['default']}  ({v['type']})" for k, v in row["hyperparameters"].items()]
    if "target" in row:
        lines += [row["target"]] if row["target"] else []
        lines += [f"needs {m}: {'installed' if r['installed'] else 'not installed (' + r['install'] + ')'}"
                  for m, r in row["requires"].items()]
    if "options" in row:
        defaults = row.get("option_defaults", {})
        option = "--scenario-set" if row["kind"] == "scenario" else "--sim-set"
        lines += [f"{option} {k}={setting_text(defaults[k]) if k in defaults else '...'}  ({t})"
                  for k, t in row["options"].items()] or ["no options"]
    return lines


def _run_plugin_checks(reg, as_json: bool, only: set[str]) -> None:
    from functools import partial

    from ..testing import Check, CheckSkipped, check_entry_resolves, registry_checks

    # a logger is only imported here: running one writes to its tracker (check_logger does, in its author's tests)
    logger_checks = [Check("logger", name, "resolves", partial(check_entry_resolves, entry))
                     for name, entry in sorted(reg.of("loggers").items())]
    checks = [c for c in registry_checks(reg) + logger_checks if not only or c.plugin in only]
    width_kind = max((len(c.kind) for c in checks), default=0)  # columns as wide as their longest entry
    width_plugin = max((len(c.plugin) for c in checks), default=0)
    results: list[dict[str, Any]] = []
    for check in checks:
        result: dict[str, Any] = {"kind": check.kind, "plugin": check.plugin, "check": check.name, "ok": False,
                                  "skipped": False, "error": None}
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


@plugins_cmd.command("new")
@click.argument("name")
@click.option("--kind", type=click.Choice(["learner", "scenario", "simulator"]), required=True,
              help="What the plugin registers.")
@click.option("--dir", "directory", type=click.Path(file_okay=False), default=".", show_default=True,
              help="Where to write the distribution's directory beerpong-NAME/.")
def new_cmd(name: str, kind: str, directory: str) -> None:
    """Write beerpong-NAME/, a plugin distribution of one learner, scenario or simulator, ready to install.

    It holds a pyproject.toml with the entry point, a small working plugin to edit, a README, tests that run the
    conformance kit and a CI example.  Installed as it is (pip install -e beerpong-NAME), bp plugins lists it,
    bp plugins --check passes and bp learn runs it.

    \b
    Examples:
      bp plugins new hill-climb --kind learner
      bp plugins new alternating --kind scenario --dir ~/src
    """
    from ..plugin_template import write_plugin

    root = write_plugin(name, kind, directory)
    click.echo(f"wrote {root}/: pip install -e {root} && bp plugins --check --only {name}")
