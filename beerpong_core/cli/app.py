"""The ``bp`` group: its commands, the plugins' commands, errors without tracebacks, and :func:`main`.

Startup stays light: this module imports click and the command modules, which
import only click; the library (numpy, h5py, Drake) is imported inside the
commands that need it.
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from typing import Any

import click

from .. import __version__
from ..errors import BeerpongError

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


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
            with _warnings_as_lines():
                return super().invoke(ctx)
        except BeerpongError as exc:
            raise UserError(exc) from None

    _plugins_loaded = False

    def _load_plugin_commands(self, show_warnings: bool = True) -> None:
        if BpGroup._plugins_loaded:
            return
        BpGroup._plugins_loaded = True
        from ..plugins import get_plugin_manager

        try:
            with _warnings_as_lines(show_warnings):
                pm = get_plugin_manager()
        except BeerpongError as exc:
            click.echo(f"warning: {exc}", err=True)
            return
        for impl in pm.hook.bp_register_commands.get_hookimpls():
            try:
                impl.function(self)
            except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the CLI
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
def _warnings_as_lines(show: bool = True):
    """While active, a :class:`~beerpong_core.errors.BeerpongWarning` (a plugin skipped as broken, a worker
    process replaced) prints as one ``warning: ...`` line (``show``) or not at all; Python would add the file and
    the source line it is attributed to, which mean nothing to a user of ``bp``.  Other warnings print as usual."""
    from ..errors import BeerpongWarning

    previous = warnings.showwarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        if not issubclass(category, BeerpongWarning):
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



def _add_commands() -> None:
    from .bench import bench_group
    from .dashboard import dashboard_cmd
    from .learn import learn_cmd, rerun_cmd
    from .plugins import plugins_cmd
    from .store import store_group
    from .throw import throw_cmd
    from .views import plot_cmd, replay_cmd

    for command in (plugins_cmd, throw_cmd, learn_cmd, rerun_cmd, store_group, bench_group, replay_cmd, plot_cmd,
                    dashboard_cmd):
        cli.add_command(command)


_add_commands()

__all__ = ["cli", "main", "UserError", "CONTEXT"]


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

    from ..__main__ import replaceable_sigint_handler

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
        from ..store import exit_after_write_failure, write_failed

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


