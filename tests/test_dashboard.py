"""``bp dashboard``: real stores read into the views, the app over HTTP, and the page in headless Chromium
while a real ``bp learn`` writes the store it watches.

The browser is Debian's ``chromium`` (``.ci/run`` installs it), driven by Playwright; the page must load
nothing from outside the dashboard's own server.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from beerpong_core.cli import cli
from beerpong_core.store import open_store
from beerpong_core.testing import assert_user_error

pytest.importorskip("starlette")
pytest.importorskip("plotly")

from starlette.testclient import TestClient

from beerpong_core.dashboard import create_app
from beerpong_core.dashboard.data import StoreData, group_curves, read_store, run_detail

REPO = Path(__file__).resolve().parents[1]
RUN42 = REPO / "datasets" / "run42.h5"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_overview_counts_what_the_store_holds():
    data = read_store(RUN42)
    assert data.error is None and not data.being_written
    with open_store(RUN42) as store:
        infos = store.runs()
        assert [r["run"] for r in data.runs] == [i.run_id for i in infos]
        for row, info in zip(data.runs, infos, strict=True):
            rollouts = store.rollouts(run=info.run_id)
            successes = [k + 1 for k, r in enumerate(rollouts) if r.success and r.safe]
            assert row["rollouts"] == len(rollouts) == info.n_rollouts
            assert row["successes"] == len(successes)
            assert row["first_success"] == (successes[0] if successes else None)
            assert row["best_reward"] == max(r.reward for r in rollouts)
            assert row["learner"] == info.metadata["learner"] and row["seed"] == info.metadata["seed"]
            assert row["status"] == "done"
            assert row["cups"] == sorted({round(float(r.cup_position[1]), 3) for r in rollouts})


def test_the_comparison_is_the_runs_quartiles_per_rollout():
    data = read_store(RUN42)
    groups = group_curves([data])
    with open_store(RUN42) as store:
        runs = [[r.reward for r in store.rollouts(run=i.run_id)] for i in store.runs()]
    n = max(map(len, runs))
    table = np.full((len(runs), n), np.nan)  # (runs, rollouts)
    for i, rewards in enumerate(runs):
        table[i, : len(rewards)] = rewards
    (only,) = groups.values()
    assert only["runs"] == len(runs)
    for k in (0, n // 2, n - 1):
        column = table[:, k][np.isfinite(table[:, k])]
        assert only["median"][k] == pytest.approx(np.median(column), abs=1e-5)
        assert only["q25"][k] == pytest.approx(np.percentile(column, 25), abs=1e-5)
        assert only["reached"][k] == column.size
    # filters: a seed no run has selects nothing; every run's own seed selects it alone
    assert group_curves([data], seeds=[-1]) == {}
    first = data.runs[0]
    assert group_curves([data], seeds=[first["seed"]])[first["learner"]]["runs"] == 1


@given(st.lists(st.lists(st.floats(0, 1), min_size=1, max_size=30), min_size=1, max_size=8))
@settings(max_examples=60, deadline=None)
def test_the_bands_are_numpys_quantiles_of_the_runs_that_reached_each_rollout(rewards):
    """Runs of any lengths: per rollout the quartiles of the runs that reached it (np.nanpercentile's)."""
    data = StoreData(Path("s.h5"))
    for i, r in enumerate(rewards):
        data.runs.append({"run": f"run-{i:04d}", "learner": "x", "seed": i})
        data.columns[f"run-{i:04d}"] = {"reward": np.array(r), "success": np.array(r) > 0.9,
                                        "cup": np.full(len(r), 2.8)}
    (group,) = group_curves([data]).values()
    table = np.full((len(rewards), max(map(len, rewards))), np.nan)  # (runs, rollouts)
    for i, r in enumerate(rewards):
        table[i, : len(r)] = r
    for key, q in (("q25", 25), ("median", 50), ("q75", 75)):
        assert np.allclose(np.array(group[key], dtype=float), np.nanpercentile(table, q, axis=0), atol=1e-5)
    firsts = [next((k + 1 for k, x in enumerate(r) if x > 0.9), None) for r in rewards]
    assert group["succeeded_by"] == [np.mean([f is not None and f <= k for f in firsts]) for k in group["k"]]
    assert group["moves"] == []  # one cup throughout


def test_the_comparison_marks_where_a_shifting_cup_moves():
    data = StoreData(Path("s.h5"))
    for i, every in enumerate((3, 5)):
        data.runs.append({"run": f"run-{i:04d}", "learner": "x", "seed": i})
        cups = 2.0 + 0.1 * (np.arange(12) // every)  # (12,) a new cup every `every` rollouts
        data.columns[f"run-{i:04d}"] = {"reward": np.full(12, 0.5), "success": np.zeros(12, bool), "cup": cups}
    (group,) = group_curves([data]).values()
    assert group["moves"] == [4, 6, 7, 10, 11]  # 1-based: the first throw at each new cup of either run
    from beerpong_core.dashboard.figures import comparison

    lines = comparison(group_curves([data]))["layout"]["shapes"]
    assert [line["x0"] for line in lines] == [3.5, 5.5, 6.5, 9.5, 10.5]


def test_the_side_view_path_flies_through_release_and_every_bounce():
    """Without stored trajectories the path is the free flight through the stored events: it starts at the
    release, and its parabola from the release velocity comes down where the first bounce was stored."""
    detail = run_detail(RUN42, "run-0002")
    with open_store(RUN42) as store:
        rollouts = store.rollouts(run="run-0002")
    checked = 0
    for row, r in zip(detail["rollouts"], rollouts, strict=True):
        if not row.get("path") or not r.bounces:
            continue
        ys, zs = (np.asarray(v) for v in row["path"])  # (m,) each
        assert ys[0] == pytest.approx(r.release_position[1], abs=1e-4)
        assert zs[0] == pytest.approx(r.release_position[2], abs=1e-4)
        for b in r.bounces:  # every bounce is a point of the path
            assert np.min(np.hypot(ys - b.position[1], zs - b.position[2])) < 0.01
        # the first segment is the ballistic flight from the stored release velocity (25 points)
        assert ys[24] == pytest.approx(r.bounces[0].position[1], abs=0.01)
        assert zs[24] == pytest.approx(r.bounces[0].position[2], abs=0.01)
        checked += 1
    assert checked > 10


def test_the_api_answers_and_names_every_user_error():
    client = TestClient(create_app([RUN42]))
    page = client.get("/")
    assert page.status_code == 200 and ' src="/assets/plotly.min.js"' in page.text
    assert "https://" not in page.text and "http://" not in page.text  # nothing from the internet
    assert client.get("/assets/plotly.min.js").status_code == 200
    state = client.get("/api/state").json()
    assert [s["path"] for s in state["stores"]] == [str(RUN42)] and len(state["stores"][0]["runs"]) == 6
    assert state["version"] == client.get("/api/state").json()["version"]  # unchanged file, unchanged version
    run = client.get("/api/run", params={"store": str(RUN42), "run": "run-0001"}).json()
    assert len(run["rows"]) == 50 and set(run["figures"]) == {"curve", "d2", "side"}
    assert run["figures"]["curve"]["data"][0]["y"] == [r["reward"] for r in run["rows"]]
    compare = client.get("/api/compare", params={"learner": "osp", "log": "1"}).json()
    assert compare["groups"] == {"osp": 6} and compare["figure"]["layout"]["xaxis"]["type"] == "log"
    for url, params, fragment in [
        ("/api/run", {"store": "elsewhere.h5", "run": "run-0001"}, "not a watched store"),
        ("/api/run", {"store": str(RUN42)}, "names no run"),
        ("/api/run", {"store": str(RUN42), "run": "run-0099"}, "has no run 'run-0099'"),
        ("/api/replay", {"store": str(RUN42), "run": "run-0001", "rollout": "x"}, "whole number"),
        ("/api/replay", {"store": str(RUN42), "run": "run-0001", "rollout": "51"}, "pick one of 1-50"),
        ("/api/compare", {"cup": "far"}, "must be numbers"),
    ]:
        answer = client.get(url, params=params)
        assert answer.status_code == 400, (url, params, answer.text)
        assert fragment in answer.json()["error"] and "Traceback" not in answer.text


_KILLED_WRITER = """
import os, signal, sys
import numpy as np
from beerpong_core.rollout import Rollout
from beerpong_core.store import RolloutStore
path, where = sys.argv[1], sys.argv[2]
if where == "creating":  # killed while adding a run: HDF5's flags set outside SWMR mode (needs a repair)
    import beerpong_core.store.writer as writer
    original = writer._create_run_group
    def make_then_die(*args, **kwargs):
        original(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGKILL)
    writer._create_run_group = make_then_die
with RolloutStore.create_run(path, learner="x", learner_params={}, scenario="static", scenario_config={},
                             simulator="toy", simulator_config={}, seed=0) as run:
    for i in range(3):
        run.append(Rollout(parameters=np.full(15, 0.1 * i), cup_position=np.array([0.0, 2.8, 0.8]), reward=0.5),
                   iteration=i, sample=0)
    os.kill(os.getpid(), signal.SIGKILL)
"""


def _killed_writer(path: Path, where: str) -> None:
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(path), where], capture_output=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()


def test_damaged_killed_and_foreign_files_show_their_error_and_are_never_written(tmp_path, not_stores):
    watched = tmp_path / "watched"
    watched.mkdir()
    shutil.copy(RUN42, watched / "good.h5")
    truncated = watched / "truncated.h5"
    truncated.write_bytes(RUN42.read_bytes()[: RUN42.stat().st_size // 2])
    for name in ("text", "foreign", "empty"):
        shutil.copy(not_stores[name][0], watched / f"{name}.h5")
    _killed_writer(watched / "killed.h5", "appending")
    shutil.copy(RUN42, watched / "creating.h5")
    _killed_writer(watched / "creating.h5", "creating")
    before = {p.name: _digest(p) for p in watched.iterdir()}
    client = TestClient(create_app([watched]))
    answer = client.get("/api/state")
    assert answer.status_code == 200, answer.text
    stores = {Path(s["path"]).name: s for s in answer.json()["stores"]}
    assert stores["good.h5"]["error"] is None and len(stores["good.h5"]["runs"]) == 6
    for name, fragment in [("truncated.h5", "truncated"), ("text.h5", "not an HDF5 file"),
                           ("foreign.h5", "not a beerpong rollout store"), ("empty.h5", "empty")]:
        assert fragment in stores[name]["error"], (name, stores[name]["error"])
    killed = stores["killed.h5"]
    assert killed["error"] is None, killed["error"]
    assert killed["runs"][0]["rollouts"] == 3 and killed["runs"][0]["status"].startswith("stopped")
    assert "repair" in stores["creating.h5"]["error"]  # a writer killed while adding a run: shown, not repaired
    assert {p.name: _digest(p) for p in watched.iterdir()} == before  # read-only, every file as it was


def test_the_command_line_errors_are_clean(tmp_path):
    runner = CliRunner()
    assert_user_error(runner.invoke(cli, ["dashboard", str(tmp_path / "missing")]), "does not exist")
    assert_user_error(runner.invoke(cli, ["dashboard"]), "Missing argument")
    with socket.create_server(("127.0.0.1", 0)) as busy:
        port = busy.getsockname()[1]
        assert_user_error(runner.invoke(cli, ["dashboard", str(RUN42), "--port", str(port)]),
                          f"cannot listen on 127.0.0.1:{port}", "--port")


def _chromium() -> str:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed: .ci/run installs Debian's chromium package")
        pytest.skip("headless Chromium is not installed (apt-get install chromium)")
    return browser


def _start_dashboard(directory: Path, env: dict[str, str]) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(["bp", "dashboard", str(directory), "--port", "0", "--poll", "500"], env=env,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    found = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
    assert found, line
    return proc, found.group(1)


@pytest.mark.slow
@pytest.mark.drake
def test_a_live_bp_learn_is_watched_in_headless_chromium(tmp_path, subprocess_env):
    pytest.importorskip("pydrake")
    playwright = pytest.importorskip("playwright.sync_api")
    browser_path = _chromium()
    watched = tmp_path / "runs"
    watched.mkdir()
    dashboard, url = _start_dashboard(watched, subprocess_env)
    learner = None
    try:
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=browser_path, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1300, "height": 1500})
            requests: list[str] = []
            problems: list[str] = []
            page.on("request", lambda r: requests.append(r.url))
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.goto(url)
            page.wait_for_function("document.getElementById('status').dataset.version !== undefined")
            assert page.evaluate("document.getElementById('runs').dataset.rollouts") == "0"  # nothing stored yet
            learner = subprocess.Popen(["bp", "learn", "--plugin", "osp", "--rollouts", "24", "--quiet",
                                        "--out", str(watched / "live.h5")], env=subprocess_env,
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
            seen: list[int] = []  # the rollouts the page showed, in order, without a reload
            deadline = time.monotonic() + 240
            while time.monotonic() < deadline:
                n = int(page.evaluate("document.getElementById('runs').dataset.rollouts || '0'"))
                if not seen or n != seen[-1]:
                    seen.append(n)
                if n == 24:
                    break
                time.sleep(0.1)
            out, err = learner.communicate(timeout=120)
            assert learner.returncode == 0, err.decode()
            assert seen[-1] == 24, (seen, err.decode())
            assert len([n for n in seen if 0 < n < 24]) >= 3, seen  # rollouts appeared while the run was live
            # the new store's run was selected and its plots drawn, with every rollout
            page.wait_for_function("document.getElementById('curve').dataset.points === '24'", timeout=20_000)
            for plot in ("curve", "d2", "side", "compare"):
                assert page.locator(f"#{plot} .main-svg").count() >= 1, plot
            assert int(page.evaluate("document.getElementById('side').dataset.traces")) == 24
            page.wait_for_function("document.querySelector('#runs td.live-run') === null")  # the run is done
            assert "done" in page.inner_text("#runs tbody")
            # one rollout simulated again from the page: the stored throw, and its 3-D animation served
            page.evaluate("replay(3)")
            page.wait_for_function("document.getElementById('replay-info').textContent.includes('stored')",
                                   timeout=60_000)
            assert "the same as stored" in page.inner_text("#replay-info")
            href = page.locator("#replay-info a").get_attribute("href")
            animation = page.request.get(url.rstrip("/") + href)
            assert animation.ok and "meshcat" in animation.text().lower()
            shot = tmp_path / "dashboard.png"
            page.screenshot(path=str(shot), full_page=True)
            browser.close()
        assert not problems, problems
        assert all(r.startswith(url) for r in requests), [r for r in requests if not r.startswith(url)]
        import matplotlib.image

        rgb = matplotlib.image.imread(shot)[..., :3]  # (h, w, 3) in [0, 1]
        blue = (rgb[..., 2] > 0.6) & (rgb[..., 0] < 0.3) & (rgb[..., 1] > 0.35) & (rgb[..., 1] < 0.6)
        brown = (rgb[..., 0] - rgb[..., 2] > 0.25) & (rgb[..., 0] > rgb[..., 1]) & (rgb[..., 1] > rgb[..., 2])
        assert blue.sum() > 200, "no learning curve line in the screenshot"
        assert brown.sum() > 500, "no table in the side view"
    finally:
        for proc in (learner, dashboard):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(timeout=30)


@pytest.mark.slow
@pytest.mark.drake
def test_a_bench_directory_is_compared_per_learner_on_one_plot(tmp_path, subprocess_env):
    pytest.importorskip("pydrake")
    out = tmp_path / "bench"
    res = subprocess.run(["bp", "bench", "run", "--learners", "osp,power", "--trials", "2", "--budget-rollouts", "10",
                          "--cups", "2.8", "--cups", "3.2", "--workers", "1", "--out", str(out), "--quiet"],
                         capture_output=True, text=True, env=subprocess_env, timeout=600)
    assert res.returncode == 0, res.stderr
    client = TestClient(create_app([tmp_path]))
    (store,) = client.get("/api/state").json()["stores"]
    assert store["path"] == str(out / "rollouts.h5") and len(store["runs"]) == 4
    assert {r["made"] for r in store["runs"]} == {f"bp bench trial {name} #{i}" for name in ("osp", "power")
                                                  for i in (0, 1)}
    both = client.get("/api/compare").json()
    assert both["groups"] == {"osp": 2, "power": 2}
    names = [t["name"] for t in both["figure"]["data"] if t.get("name")]
    assert "osp (2 runs)" in names and "power (2 runs)" in names
    assert client.get("/api/compare", params={"learner": "power"}).json()["groups"] == {"power": 2}
    assert client.get("/api/compare", params={"cup": "3.2"}).json()["groups"] == {"osp": 1, "power": 1}
