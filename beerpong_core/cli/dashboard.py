"""``bp dashboard``: the web app on live stores (imported only when the command runs)."""

from __future__ import annotations

import click

__all__ = ["dashboard_cmd"]


@click.command("dashboard")
@click.argument("targets", nargs=-1, required=True, metavar="STORE|DIR ...",
                type=click.Path(exists=True, file_okay=True, dir_okay=True))
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on (127.0.0.1: this machine only; 0.0.0.0: every network it is on).")
@click.option("--port", type=click.IntRange(0, 65535), default=8050, show_default=True,
              help="Port to listen on (0: any free one, printed).")
@click.option("--poll", "poll_ms", type=click.IntRange(200, 60000), default=1000, show_default=True,
              help="How often the page asks for news (ms).")
@click.option("--open", "open_browser", is_flag=True, help="Open the page in the default browser.")
def dashboard_cmd(targets: tuple[str, ...], host: str, port: int, poll_ms: int, open_browser: bool) -> None:
    """Watch stores in the browser as they are written: runs, learning curves, throws, replays, comparisons.

    Each TARGET is a store, or a directory whose stores (*.h5, at any depth) are shown, new ones as they
    appear.  Read-only: a store a killed writer left is shown as such, not repaired.  Needs the dashboard
    extra: pip install 'beerpong-core[dashboard]'.

    \b
    Examples:
      bp dashboard bp-runs/                      every store of bp learn's default directory
      bp dashboard bp-bench/fig5 bp-bench/fig6   two benches, compared on one plot
      bp dashboard bp-runs/osp.h5 --port 8051
    """
    from ..dashboard import serve

    def ready(url: str) -> None:
        click.echo(f"bp dashboard on {url} (Ctrl-C stops it)", err=True)
        if open_browser:
            import webbrowser

            webbrowser.open(url)

    serve(list(targets), host=host, port=port, poll_ms=poll_ms, on_ready=ready)
