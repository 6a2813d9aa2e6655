"""``bp dashboard``: a local web app on live stores (the runs, their learning curves, throws and replays, and
runs compared on one plot), read-only, updated within a second or two of each stored rollout.

::

    from beerpong_core.dashboard import create_app, serve

    serve(["bp-runs/", "bp-bench/fig5"], port=8050)      # what bp dashboard runs
    app = create_app(["bp-runs/osp.h5"])                  # the ASGI app, e.g. for starlette.testclient

It needs the ``dashboard`` extra (``pip install 'beerpong-core[dashboard]'``: Starlette, uvicorn and Plotly);
why these, and what each view shows, is in docs/dashboard.md.  Modules: :mod:`~.data` (the stores read into
plain values), :mod:`~.figures` (the plots as Plotly figure specifications), :mod:`~.app` (the routes).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import ConfigError

__all__ = ["create_app", "serve", "require_extra"]

#: The modules the dashboard needs, and the distributions that bring them.
_NEEDS = {"starlette": "starlette", "uvicorn": "uvicorn", "plotly": "plotly"}


def require_extra() -> None:
    """A ConfigError naming the install command when a module of the ``dashboard`` extra is missing."""
    import importlib.util

    missing = [dist for module, dist in _NEEDS.items() if importlib.util.find_spec(module) is None]
    if missing:
        raise ConfigError(f"bp dashboard needs {', '.join(missing)}, which is not installed",
                          "pip install 'beerpong-core[dashboard]' (or: pip install -e '.[dashboard]' in a checkout)")


def create_app(targets: Sequence[str | Path], *, poll_ms: int = 1000) -> Any:
    """The dashboard's Starlette app on ``targets``: store files, and directories watched for stores."""
    require_extra()
    from .app import create_app as _create

    return _create([Path(t) for t in targets], poll_ms=poll_ms)


def serve(targets: Sequence[str | Path], *, host: str = "127.0.0.1", port: int = 8050, poll_ms: int = 1000,
          on_ready: Any = None) -> None:
    """Serve the dashboard until interrupted (uvicorn); ``on_ready(url)`` is called once it listens."""
    import socket

    app = create_app(targets, poll_ms=poll_ms)
    import uvicorn

    try:
        sock = socket.create_server((host, port))
    except OSError as exc:
        raise ConfigError(f"cannot listen on {host}:{port}: {exc.strerror}",
                          "pick another port (--port 8051), or stop what uses this one") from None
    actual = sock.getsockname()[1]
    config = uvicorn.Config(app, log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    if on_ready is not None:
        on_ready(f"http://{host}:{actual}/")
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
