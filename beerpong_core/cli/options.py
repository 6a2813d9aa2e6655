"""Options several commands take, written once."""

from __future__ import annotations

import click

__all__ = ["simulator_options", "SIM_SET_HELP"]

SIM_SET_HELP = "Simulator setting (repeatable), e.g. --sim-set air_drag=true (bp plugins --details lists them)."


def simulator_options(f):
    """``--sim NAME`` and ``--sim-set KEY=VALUE`` (repeatable): the registered simulator and its settings."""
    f = click.option("--sim-set", "sim_settings", multiple=True, metavar="KEY=VALUE", help=SIM_SET_HELP)(f)
    return click.option("--sim", "sim_name", default="drake", show_default=True, help="Registered simulator.")(f)
