"""``bp replay`` and ``bp plot``: real stores, the real Drake simulator, real PNG and HTML files.

The HTML animation is loaded in headless Chromium (Debian's ``chromium``,
which ``.ci/run`` installs) and its screenshot must show the scene: the
table's brown and the cup's red are drawn only when WebGL rendered it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from beerpong_core.cli import cli
from beerpong_core.comparison import DEFAULT_TOLERANCE
from beerpong_core.rollout import Rollout
from beerpong_core.store import open_store
from beerpong_core.testing import assert_user_error

pytestmark = pytest.mark.drake

REPO = Path(__file__).resolve().parents[1]
RUN42 = REPO / "datasets" / "run42.h5"


def bp(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def _png(path: Path) -> np.ndarray:
    import matplotlib.image

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return matplotlib.image.imread(path)  # (h, w, 3 or 4) floats in [0, 1]


@pytest.fixture(scope="module")
def shifting_store(tmp_path_factory):
    """A real PoWER run against a cup moved every 5 rollouts, stored through the experiment."""
    pytest.importorskip("pydrake")
    from beerpong_core.experiment import Experiment

    path = tmp_path_factory.mktemp("replay") / "shift.h5"
    Experiment(learner="power", scenario="shifting", scenario_settings={"every": 5}, seed=3, rollouts=12).run(
        out=str(path))
    return path


@pytest.mark.shipped_data
def test_replay_of_a_stored_rollout_equals_it_and_draws_it(tmp_path):
    result = bp("replay", RUN42, "--run", 1, "--rollout", 28, "--png", tmp_path / "side.png", "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    # recorded on another machine: the same within the tolerance (bit for bit on the machine that recorded it)
    comparison = out["comparison"]
    assert out["same_as_stored"] is True and comparison["same"] and comparison["outcome_changes"] == []
    assert comparison["tolerance"] == DEFAULT_TOLERANCE
    assert all(d["absolute"] <= DEFAULT_TOLERANCE for d in comparison["largest_differences"].values())
    assert "run-0001 row 28" in out["source"]
    replayed = Rollout.from_dict(out["rollout"])
    with open_store(RUN42) as store:
        stored = store.rollouts(run="run-0001")[28]
    assert comparison["identical"] == (stored.differences(replayed) == [])
    assert replayed.ball_trajectory is not None and len(replayed.ball_trajectory) > 100
    image = _png(tmp_path / "side.png")
    assert image.shape[0] > 300 and image.shape[1] > 600
    # the path is drawn in orange and the cup in red: both colours are in the picture
    rgb = image[..., :3]
    orange = (rgb[..., 0] > 0.9) & (rgb[..., 1] > 0.4) & (rgb[..., 1] < 0.65) & (rgb[..., 2] < 0.25)
    red = (rgb[..., 0] > 0.7) & (rgb[..., 1] < 0.25) & (rgb[..., 2] < 0.25)
    assert orange.sum() > 200 and red.sum() > 20


def test_replay_at_another_cup_is_not_compared():
    result = bp("replay", RUN42, "--run", 1, "--rollout", 28, "--cup", 3.0)
    assert result.exit_code == 0, result.output
    assert "not compared" in result.output and "3 m" in result.output


def _stored_changed(path: Path, run: int, row: int, **changes) -> Path:
    """A store at ``path`` holding run42's rollout ``run:row`` with ``changes``, under run42's simulator."""
    from beerpong_core.store import RolloutStore

    with open_store(RUN42) as store:
        info = store.runs()[run]
        original = store.rollouts(run=info.run_id)[row]
    m = info.metadata
    with RolloutStore.create_run(path, learner="osp", learner_params={}, scenario="static", scenario_config={},
                                 simulator=m["simulator"], simulator_config=m["simulator_config"], seed=0) as writer:
        writer.append(original.replace(**{k: f(original) if callable(f) else f for k, f in changes.items()}),
                      iteration=0, sample=0)
    return path


def test_replay_says_what_differs_from_a_changed_record(tmp_path, drake_sim):
    forged = _stored_changed(tmp_path / "forged.h5", 1, 28, reward=0.5, success=False)
    result = bp("replay", forged)
    assert result.exit_code == 0, result.output
    assert "the rollout differs from the stored: 1 outcome change; reward beyond 0.0001" in result.output
    assert "reward: 0.5 -> 0.96" in result.output and "success: False -> True" in result.output


@pytest.mark.shipped_data
def test_replay_within_the_tolerance_is_the_same_throw_and_beyond_it_is_not(tmp_path):
    """Another machine's last bits: a stored rollout 1e-8 off in its reward is the same throw within 1e-4,
    with the largest difference named; with --tolerance 1e-12 it differs, the outcome still the same."""
    nudged = _stored_changed(tmp_path / "nudged.h5", 2, 45, reward=lambda r: r.reward + 1e-8)
    text = bp("replay", nudged)
    assert text.exit_code == 0, text.output
    assert "the rollout the same as stored within 0.0001: outcome identical, largest difference" in text.output
    out = json.loads(bp("replay", nudged, "--json").output)
    assert out["same_as_stored"] is True and out["comparison"]["identical"] is False
    assert out["comparison"]["largest_differences"]["reward"]["absolute"] == pytest.approx(1e-8, rel=0.1)
    strict = json.loads(bp("replay", nudged, "--json", "--tolerance", "1e-12").output)
    assert strict["same_as_stored"] is False and strict["comparison"]["outcome_same"] is True
    assert "beyond 1e-12" in bp("replay", nudged, "--tolerance", "1e-12").output
    assert_user_error(bp("replay", nudged, "--tolerance", "-1"), "--tolerance")


def test_replay_html_is_self_contained_and_renders_in_chromium(tmp_path):
    page = tmp_path / "throw.html"
    result = bp("replay", RUN42, "--best", "--html", page)
    assert result.exit_code == 0, result.output
    assert "Meshcat listening" not in result.output
    html = page.read_text()
    assert "<script src=" not in html  # the viewer is embedded: the page opens offline
    assert "meshcat" in html.lower()
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed: .ci/run installs Debian's chromium package")
        pytest.skip("headless Chromium is not installed (apt-get install chromium)")
    shot = tmp_path / "shot.png"
    subprocess.run([browser, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                    "--window-size=1000,600", "--timeout=8000", f"--screenshot={shot}", page.as_uri()],
                   check=True, capture_output=True, timeout=120)
    rgb = _png(shot)[..., :3]
    # the lit table is brown (r > g > b, far from the grey background); the cup is red
    brown = (rgb[..., 0] - rgb[..., 2] > 0.25) & (rgb[..., 1] > rgb[..., 2]) & (rgb[..., 0] > rgb[..., 1])
    red = (rgb[..., 0] > 0.6) & (rgb[..., 1] < 0.2) & (rgb[..., 2] < 0.2)
    assert brown.mean() > 0.05, f"only {brown.mean():.1%} of the screenshot is table"
    assert red.sum() > 10, "no cup in the screenshot"


def _gif_frames(path: Path) -> tuple[list[np.ndarray], list[int]]:
    """The GIF's frames, (h, w, 3) uint8 each, and their delays (ms), read back with Pillow."""
    from PIL import Image, ImageSequence

    assert path.read_bytes()[:6] == b"GIF89a"
    with Image.open(path) as gif:
        frames = [(np.asarray(f.convert("RGB")), int(f.info["duration"])) for f in ImageSequence.Iterator(gif)]
    return [f for f, _ in frames], [d for _, d in frames]


def _ball_centre(frame: np.ndarray) -> np.ndarray:
    """(2,) the mean (column, row) of the pixels in the ball's colour (matplotlib's tab:purple, 148, 103, 189)."""
    from beerpong_core.animation import BALL_COLOUR

    assert BALL_COLOUR == "tab:purple"
    near = np.abs(frame.astype(int) - (148, 103, 189)).max(axis=-1) < 30  # (h, w)
    assert near.sum() > 15, "no ball in the frame"
    rows, cols = np.nonzero(near)
    return np.array([cols.mean(), rows.mean()])


def test_replay_gif_animates_the_side_view(tmp_path):
    """The store's best throw as a GIF: the path grows, the ball moves from the release to the cup, every frame
    differs (the clock runs), 1/25 s a frame and the last held a second more; small."""
    out = tmp_path / "throw.gif"
    result = bp("replay", RUN42, "--gif", out)
    assert result.exit_code == 0, result.output
    assert f"wrote         {out}" in result.output
    frames, delays = _gif_frames(out)
    assert len(frames) > 10  # the flight from release (0.26 s) to its end (1.63 s): 36 frames at 25 fps
    assert len({f.tobytes() for f in frames}) == len(frames)  # every frame differs from every other
    assert delays[:-1] == [40] * (len(frames) - 1) and delays[-1] == 1040
    assert frames[0].shape[:2] == (324, 720)
    start, end = _ball_centre(frames[0]), _ball_centre(frames[-1])
    assert end[0] - start[0] > 200  # from the release (y 0.8 m) to the cup (y 2.35 m): to the right
    assert end[1] > start[1] + 50  # and down: from 1.42 m to the cup's floor (0.86 m), rows counted downwards
    orange = [((f[..., 0] > 230) & (f[..., 1] > 100) & (f[..., 1] < 160) & (f[..., 2] < 60)).sum() for f in frames]
    assert orange[0] < orange[len(frames) // 2] < orange[-1]  # the path grows
    assert np.array_equal(frames[0][:20], frames[-1][:20])  # the title: what does not move stays put
    assert out.stat().st_size < 100_000  # one palette of 64 colours: about 35 KB
    slower = tmp_path / "slower.gif"
    assert bp("replay", RUN42, "--gif", slower, "--fps", 10).exit_code == 0
    frames, delays = _gif_frames(slower)
    assert len(frames) == 15 and delays[:-1] == [100] * 14  # 0.26 s, 0.36 s, ..., 1.56 s and the end, 1.63 s


def test_replay_gif_and_mp4_user_errors(tmp_path):
    assert_user_error(bp("replay", RUN42, "--gif", tmp_path / "throw.avi"), "--gif", ".gif or .mp4")
    assert_user_error(bp("replay", RUN42, "--gif", tmp_path / "throw"), "a name ending .gif")
    assert_user_error(bp("replay", RUN42, "--fps", 10), "--fps goes with --gif")
    assert_user_error(bp("replay", RUN42, "--gif", tmp_path / "t.gif", "--fps", 51), "--fps")
    mp4 = tmp_path / "throw.mp4"
    if shutil.which("ffmpeg") is None:
        assert_user_error(bp("replay", RUN42, "--gif", mp4), "ffmpeg", "install ffmpeg", "write a .gif")
        assert not mp4.exists()
    else:
        result = bp("replay", RUN42, "--gif", mp4, "--fps", 10)
        assert result.exit_code == 0, result.output
        assert mp4.read_bytes()[4:8] == b"ftyp" and mp4.stat().st_size > 1000


def test_an_animation_of_a_throw_without_a_flight_is_a_user_error(tmp_path):
    from beerpong_core.animation import save_throw_animation
    from beerpong_core.errors import ConfigError
    from beerpong_core.task import Task

    held = Rollout(parameters=np.zeros(15), cup_position=[0, 2.0, 0.8], reward=0.0, status="no_release")
    task = Task(n_params=15, parameter_names=tuple(f"p{i}" for i in range(15)), bounds=(-np.ones(15), np.ones(15)),
                cup_range=(2.0, 3.7), default_cup=2.5)
    with pytest.raises(ConfigError, match="no ball flight to animate"):
        save_throw_animation(held, task, tmp_path / "held.gif")
    assert not (tmp_path / "held.gif").exists()


def test_animation_frame_times_end_at_the_flights_end():
    from beerpong_core.animation import frame_times

    assert frame_times(0.26, 1.63, 10).round(6).tolist() == [round(0.26 + k / 10, 6) for k in range(14)] + [1.63]
    assert frame_times(0.0, 1.0, 25).tolist() == (np.arange(26) / 25).tolist()  # the end falls on a frame


@pytest.mark.shipped_data
def test_replay_params_file_from_store_best(tmp_path):
    best = bp("store", "best", RUN42, "--cup", 2.7)
    assert best.exit_code == 0, best.output
    (tmp_path / "best.json").write_text(best.output)
    result = bp("replay", "--params", tmp_path / "best.json", "--png", tmp_path / "b.png")
    assert result.exit_code == 0, result.output
    assert "its cup, 2.7 m" in result.output and (tmp_path / "b.png").exists()
    known = bp("replay", "--params", REPO / "datasets" / "known_good.json", "--json")
    assert known.exit_code == 0, known.output


def test_replay_user_errors(tmp_path, not_stores):
    assert_user_error(bp("replay"), "nothing to replay", "--params")
    assert_user_error(bp("replay", RUN42, "--rollout", 3), "--rollout needs --run")
    assert_user_error(bp("replay", RUN42, "--run", 9), "no run '9'")
    assert_user_error(bp("replay", RUN42, "--run", 1, "--rollout", 999), "not one of run-0001's rows 0-49")
    assert_user_error(bp("replay", RUN42, "--params", tmp_path / "x.json"), "both given")
    assert_user_error(bp("replay", "--params", tmp_path / "x.json"), "does not exist")
    (tmp_path / "far.json").write_text(json.dumps([9.0] * 15))
    assert_user_error(bp("replay", "--params", tmp_path / "far.json"), "outside the simulator's bounds")
    assert_user_error(bp("replay", "--run", 1, "--params", REPO / "datasets" / "known_good.json"), "select a stored")
    for path, fragment in not_stores.values():
        assert_user_error(bp("replay", path), fragment)
        assert_user_error(bp("plot", path), fragment)


def test_plot_learning_curve_of_a_shifting_run(shifting_store, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "curve.png"
    result = bp("plot", shifting_store, "-o", out)
    assert result.exit_code == 0, result.output
    image = _png(out)
    assert image.shape[1] >= 900
    # the default name: in bp-runs/, never next to the store (datasets/ is tracked)
    result = bp("plot", shifting_store, "--run", 0)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "bp-runs" / "shift-run-0000.png").exists()


def test_plot_throws_resimulates_paths(shifting_store, tmp_path):
    out = tmp_path / "throws.png"
    result = bp("plot", shifting_store, "--throws", "--max-throws", 4, "-o", out)
    assert result.exit_code == 0, result.output
    assert "re-simulating 4 throws" in result.output
    _png(out)


def _colour_bar_column(image: np.ndarray) -> np.ndarray | None:
    """Indices into viridis (0-255) down the column of the image's right 15 % richest in viridis's colours, if one
    holds them over half the image's height (a colour bar; the paths are drawn translucent, off viridis's curve)."""
    import matplotlib

    lut = np.asarray(matplotlib.colormaps["viridis"](np.linspace(0, 1, 256)))[:, :3]  # (256, 3)
    right = image[:, int(image.shape[1] * 0.85):, :3]  # (h, w', 3)
    distance = np.linalg.norm(right[..., None, :] - lut, axis=-1)  # (h, w', 256)
    on_curve = distance.min(axis=-1) < 0.02  # (h, w')
    column = int(on_curve.sum(axis=0).argmax())
    if on_curve[:, column].sum() < 0.5 * image.shape[0]:
        return None
    return distance[on_curve[:, column], column].argmin(axis=-1)


def test_plot_throws_off_a_terminal_prints_progress_and_keys_the_colours(shifting_store, tmp_path, subprocess_env):
    """bp plot --throws as a subprocess, stderr a pipe: a line as the throws are re-simulated; its figure says
    "colour: rollout order" no more, a colour bar says which colour is which rollout."""
    import sys

    out = tmp_path / "throws.png"
    result = subprocess.run([sys.executable, "-m", "beerpong_core.cli", "plot", str(shifting_store), "--throws",
                             "--max-throws", "4", "-o", str(out)], capture_output=True, text=True, env=subprocess_env,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("re-simulating: ")]
    assert lines and lines[-1].startswith("re-simulating: 4/4 rollouts (100 %) in ") and len(lines) <= 4, result.stderr
    assert "best reward" in lines[-1] and "success" in lines[-1]
    shades = _colour_bar_column(_png(out))
    assert shades is not None, "no colour bar"
    assert shades.min() < 20 and shades.max() > 235  # the whole of viridis, from the first rollout to the last


def test_best_so_far_restarts_at_each_move():
    from beerpong_core.plots import _best_so_far

    reward = np.array([0.1, 0.5, 0.2, 0.3, 0.1, 0.9])
    cup = np.array([2.0, 2.0, 2.0, 3.0, 3.0, 3.0])
    assert _best_so_far(reward, cup).tolist() == [0.1, 0.5, 0.5, 0.3, 0.3, 0.9]


def test_rollout_differences():
    a = Rollout(parameters=np.zeros(15), cup_position=[0, 2.0, 0.8], reward=0.25)
    assert a.differences(a.replace()) == []
    assert a.differences(a.replace(reward=0.5, status="no_release")) == ["reward: 0.25 -> 0.5",
                                                                          "status: 'ok' -> 'no_release'"]
    assert a.differences(a.replace(ball_trajectory=np.zeros((2, 4)))) == []
    assert a.differences(a.replace(ball_trajectory=np.zeros((2, 4))), ignore=()) != []
