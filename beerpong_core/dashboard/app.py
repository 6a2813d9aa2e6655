"""The dashboard's web app: a small Starlette (ASGI) app serving one page and its JSON.

Routes (all GET, read-only on the stores):

* ``/``: the page (:file:`page.html`); ``/assets/plotly.min.js``: Plotly's script from the ``plotly``
  package, so the page needs nothing from the internet;
* ``/api/state``: ``{"version", "stores": [overview...], "filters"}``; the page polls it every second and
  reads the rest again when ``version`` (the watched files' sizes and times) changes;
* ``/api/run?store=S&run=R``: one run's rows and its figures (learning curve, d2, side view);
* ``/api/compare?learner=..&cup=..&seed=..&log=1``: every matching run on one plot, per learner;
* ``/api/replay?store=S&run=R&rollout=K``: rollout K (1-based) simulated again with its stored simulator,
  its side view and whether it is the stored throw; ``/replay.html?...``: its Meshcat animation.

A user's mistake or a store that cannot be read is a JSON ``{"error": ...}`` naming it (status 400), an
unexpected failure ``{"error": "internal error: ..."}`` (500, its traceback on the server's stderr): never a
traceback in the page.
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.routing import Route

from ..errors import BeerpongError, ConfigError
from . import data as store_data
from . import figures

__all__ = ["create_app"]


def _simulator_key(metadata: dict[str, Any]) -> str:
    """What tells a run's simulator from another's: its configuration hash (its configuration if it has none)."""
    return str(metadata.get("simulator_config_hash") or metadata.get("simulator_config"))


class _Simulators:
    """Each stored simulator configuration rebuilt once (a Drake simulator costs a second), used one at a time."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # the dictionaries below
        self._sim_lock = threading.Lock()  # building and running simulators: one at a time
        self._simulators: dict[str, tuple[Any, str | None]] = {}
        self._scenes: dict[str, dict[str, Any] | None] = {}
        self._building: set[str] = set()
        self._background = ThreadPoolExecutor(max_workers=1, thread_name_prefix="bp-dashboard-scene")
        self.scenes_ready = 0  # how many scenes were built so far

    def simulator(self, metadata: dict[str, Any]) -> tuple[Any, str | None]:
        from ..stored import simulator_of_run

        key = _simulator_key(metadata)
        with self._sim_lock:
            if key not in self._simulators:
                self._simulators[key] = simulator_of_run(metadata)
            return self._simulators[key]

    def scene(self, metadata: dict[str, Any]) -> dict[str, Any] | None:
        """The table and cup of the run's simulator (its task), or None: when it cannot be rebuilt here, and
        while it is being built (in the background: building Drake's simulator, its import included, takes
        seconds, which the page does not wait for; :attr:`scenes_ready` counts them, and the page's
        version changes with it)."""
        key = _simulator_key(metadata)
        with self._lock:
            if key in self._scenes:
                return self._scenes[key]
            if key in self._building:
                return None
            self._building.add(key)
        # an executor's thread, not a daemon thread: the interpreter waits for it at exit, so a Drake build is
        # never cut off mid-way (which crashes the process)
        self._background.submit(self._build_scene, key, dict(metadata))
        return None

    def warm_up(self, cache: store_data.StoreCache) -> None:
        """Read every watched store, then the first run's views and its scene, in the background: what the page
        asks for first is then ready, or being read, when it asks."""
        def warm() -> None:
            for data in cache.all():
                if data.runs:
                    first = data.runs[0]
                    self.scene(cache.detail(data.path, first["run"])["metadata"])  # queued after this warm-up
                    return

        self._background.submit(_logged(warm))

    def _build_scene(self, key: str, metadata: dict[str, Any]) -> None:
        from ..task import task_of

        scene: dict[str, Any] | None
        try:
            sim, _ = self.simulator(metadata)
            task = task_of(sim)
        except Exception:  # noqa: BLE001  (whatever stops it, the side view is drawn without the scene)
            scene = None
        else:
            cup = task.cup
            scene = {
                "cup": None if cup is None else {"bottom_radius": cup.bottom_radius, "top_radius": cup.top_radius,
                                                 "height": cup.height},
                "table_y": None if task.table_y is None else list(task.table_y),
                "table_height": task.table_height,
            }
        with self._lock:
            self._scenes[key] = scene
            self._building.discard(key)
            self.scenes_ready += 1

    def run_locked(self, fn, *args):
        with self._sim_lock:
            return fn(*args)


def _args(request: Request, *names: str) -> list[str]:
    out = []
    for name in names:
        value = request.query_params.get(name)
        if not value:
            raise ConfigError(f"the request names no {name}", f"add {name}=... to the address")
        out.append(value)
    return out


def _floats(request: Request, name: str) -> list[float]:
    try:
        return [float(v) for v in request.query_params.getlist(name) if v != ""]
    except ValueError:
        raise ConfigError(f"{name} must be numbers", f"e.g. {name}=2.8") from None


def _ints(request: Request, name: str) -> list[int]:
    try:
        return [int(v) for v in request.query_params.getlist(name) if v != ""]
    except ValueError:
        raise ConfigError(f"{name} must be whole numbers", f"e.g. {name}=3") from None


def create_app(targets: Sequence[Path], *, poll_ms: int = 1000) -> Starlette:
    """The dashboard on ``targets`` (store files and directories of stores, watched for new ones)."""
    cache = store_data.StoreCache(targets)
    sims = _Simulators()
    sims.warm_up(cache)  # while the browser starts Plotly, the stores are read
    page = resources.files("beerpong_core.dashboard").joinpath("page.html").read_text(encoding="utf-8")
    page = page.replace("__POLL_MS__", str(int(poll_ms)))

    def index(request: Request) -> Response:
        watched = ", ".join(str(t) for t in cache.targets)
        return HTMLResponse(page.replace("__WATCHED__", _escape(watched)))

    def plotly_js(request: Request) -> Response:
        path = resources.files("plotly").joinpath("package_data", "plotly.min.js")  # the plotly package's own
        return FileResponse(str(path), media_type="application/javascript")

    def state(request: Request) -> Response:
        version = f"{cache.version()}-{sims.scenes_ready}"
        datas = cache.all()
        return JSONResponse({"version": version, "stores": [d.overview() for d in datas],
                             "filters": store_data.filter_values(datas)})

    def run(request: Request) -> Response:
        store, run_id = _args(request, "store", "run")
        detail = cache.detail(cache.find(store), run_id)
        scene = sims.scene(detail["metadata"])
        return JSONResponse({"detail": {k: v for k, v in detail.items() if k != "rollouts"},
                             "rows": [{k: v for k, v in r.items() if k != "path"} for r in detail["rollouts"]],
                             "figures": {"curve": figures.learning_curve(detail), "d2": figures.d2_plot(detail),
                                         "side": figures.side_view(detail, scene)}})

    def compare(request: Request) -> Response:
        groups = store_data.group_curves(cache.all(), learners=request.query_params.getlist("learner"),
                                         cups=_floats(request, "cup"), seeds=_ints(request, "seed"))
        log_x = request.query_params.get("log", "1") != "0"
        return JSONResponse({"figure": figures.comparison(groups, log_x=log_x),
                             "groups": {k: g["runs"] for k, g in groups.items()}})

    def _stored(request: Request) -> tuple[Any, Any, dict[str, Any], int]:
        store, run_id, rollout = _args(request, "store", "run", "rollout")
        try:
            k = int(rollout)
        except ValueError:
            raise ConfigError("rollout must be a whole number", "e.g. rollout=3 (1-based)") from None
        stored, metadata = store_data.stored_row(cache.find(store), run_id, k)
        sim, _ = sims.simulator(metadata)
        return stored, sim, metadata, k

    def replay(request: Request) -> Response:
        from ..comparison import DEFAULT_TOLERANCE
        from ..comparison import compare as compare_rollouts

        stored, sim, metadata, k = _stored(request)
        rollout = sims.run_locked(lambda: sim.simulate(stored.parameters, stored.cup_position,
                                                       record_trajectory=True))
        same = compare_rollouts(stored, rollout, DEFAULT_TOLERANCE)
        row = store_data.rollout_row(rollout, k)
        detail = {"store": request.query_params["store"], "run": request.query_params["run"], "rollouts": [row],
                  "trajectories": True}
        figure = figures.side_view(detail, sims.scene(metadata))
        figure["layout"]["title"]["text"] = f"rollout {k} simulated again: {'the stored throw' if same.same else ''}"\
            f"{'' if same.same else 'differs from the stored throw: ' + '; '.join(same.lines()[:2])}"
        return JSONResponse({"figure": figure, "row": row, "same_as_stored": same.same})

    def replay_html(request: Request) -> Response:
        stored, sim, metadata, k = _stored(request)
        animate = getattr(sim, "animation_html", None)
        if animate is None:
            raise ConfigError(f"simulator {metadata.get('simulator')!r} draws no animation", "use the side view")
        _, html = sims.run_locked(animate, stored.parameters, stored.cup_position)
        return HTMLResponse(html)

    async def user_error(request: Request, exc: Exception) -> Response:
        return JSONResponse({"error": str(exc)}, status_code=400)

    async def internal_error(request: Request, exc: Exception) -> Response:
        traceback.print_exception(exc)
        return JSONResponse({"error": f"internal error: {type(exc).__name__}: {exc}"}, status_code=500)

    routes = [Route("/", index), Route("/assets/plotly.min.js", plotly_js), Route("/api/state", state),
              Route("/api/run", run), Route("/api/compare", compare), Route("/api/replay", replay),
              Route("/replay.html", replay_html)]
    return Starlette(routes=routes, exception_handlers={BeerpongError: user_error, Exception: internal_error})


def _logged(fn):
    """``fn`` for a background thread: a failure is printed on the server's stderr, not lost in a future."""
    def run() -> None:
        try:
            fn()
        except Exception:  # noqa: BLE001  (a warm-up is an optimisation: the request that needs it reads again)
            traceback.print_exc()

    return run


def _escape(text: str) -> str:
    import html

    return html.escape(text)
