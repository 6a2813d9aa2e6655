"""The ``bp`` command line: a thin layer over the library, one module per command group.

=================  =========================================================
module             commands
=================  =========================================================
``app``            the ``bp`` group, error handling, :func:`main`
``plugins``        ``bp plugins`` (listing, ``--details``, ``--check``)
``throw``          ``bp throw``
``learn``          ``bp learn``, ``bp rerun``
``store``          ``bp store info|best|export|repair``
``views``          ``bp replay``, ``bp plot``
``bench``          ``bp bench static|shifting|report``
=================  =========================================================

The commands parse options, call the library and print; whatever they share
lives in the library (:mod:`beerpong_core.stored`, :mod:`beerpong_core.parameters`,
:mod:`beerpong_core.experiment`), and nothing outside this package imports it.
Plugins add commands through ``bp_register_commands`` (the learners' ``bp gp``).

This module stays empty of imports: ``python -m beerpong_core.cli`` imports it
before its ``__main__`` answers Ctrl-C (:mod:`beerpong_core.__main__`), and
``cli`` and ``main`` are looked up in :mod:`.app` on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the type checker's view of what __getattr__ gives
    from .app import cli, main

__all__ = ["cli", "main"]


def __getattr__(name: str) -> Any:
    if name in ("cli", "main"):
        from . import app

        return getattr(app, name)
    raise AttributeError(f"module 'beerpong_core.cli' has no attribute {name!r}")
