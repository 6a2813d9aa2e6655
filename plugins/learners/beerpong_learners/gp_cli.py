"""The ``bp gp`` command group (added by this distribution through ``bp_register_commands``)."""

from __future__ import annotations

import click


@click.group("gp")
def gp_group() -> None:
    """Fit and inspect the OSP forward model (GP of d2) offline."""
