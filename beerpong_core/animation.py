"""One throw's side view, animated: a GIF, or an MP4 where ffmpeg is installed (``bp replay --gif``).

The scene is :func:`beerpong_core.plots.side_view`'s (distance ``y`` against
height ``z``: the table, the cup, the release point) with the ball's path
growing frame by frame from its release, the ball as a marker
(:data:`BALL_COLOUR`), each bounce marked as it happens and the simulated time
in a corner.  A rollout records the ball's path only
(``Rollout.ball_trajectory``), so the arm is not drawn: ``bp replay --html``
animates it in 3-D.

A frame is drawn every ``1 / fps`` s of simulated time and shown for as long:
the animation plays in real time, and a GIF holds its last frame
:data:`HOLD_SECONDS` longer before it loops.  A GIF keeps each frame's delay
in hundredths of a second, so 25 fps (the default) and 50 fps play exactly and
another rate is rounded there.  matplotlib's ``FuncAnimation`` draws the
frames; its ``PillowWriter`` writes a GIF (Pillow comes with matplotlib; here
with one palette of :data:`GIF_COLOURS` for every frame), its ``FFMpegWriter``
an MP4.  What does not move (axes, labels, table, cup) is drawn once, as the
figure's background image, and each frame draws only what moves: the same
pixels as drawing everything, a few times quicker.

This module imports matplotlib, numpy and Pillow only when it draws, so ``bp``
reads its constants at start-up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import ConfigError

if TYPE_CHECKING:
    import numpy as np
    from matplotlib.animation import PillowWriter
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from PIL import Image

    from .rollout import Rollout
    from .task import Task

__all__ = ["ANIMATION_SUFFIXES", "AnimationFile", "BALL_COLOUR", "DEFAULT_FPS", "GIF_COLOURS", "HOLD_SECONDS",
           "MAX_FPS", "PATH_COLOUR", "check_animation_name", "frame_times", "save_throw_animation"]

#: File name suffix -> the matplotlib movie writer that writes it.
ANIMATION_SUFFIXES = {".gif": "pillow", ".mp4": "ffmpeg"}
#: Frames per second of simulated time (and of playing: the animation runs in real time).
DEFAULT_FPS = 25
#: The highest rate: a GIF's shortest delay browsers keep is 2/100 s.
MAX_FPS = 50
#: How much longer a GIF shows its last frame before it loops (s).
HOLD_SECONDS = 1.0
#: The ball's path, as in the side view.
PATH_COLOUR = "tab:orange"
#: The ball: a colour nothing else in the scene has.
BALL_COLOUR = "tab:purple"
#: Colours in a GIF's palette, one palette for all its frames.
GIF_COLOURS = 64
#: The figure's size (inches) and resolution (dots per inch): 720 x 324 pixels, both even as H.264 needs them
#: (else matplotlib's FFMpegWriter would resize the figure under its frozen background).
FIGSIZE = (8.0, 3.6)
DPI = 90


@dataclass(frozen=True)
class AnimationFile:
    """What :func:`save_throw_animation` wrote: ``frames`` drawn at ``fps``, over ``seconds`` of the ball's flight."""

    path: Path
    frames: int
    fps: int
    seconds: float


def check_animation_name(path: str | Path, option: str) -> str:
    """The matplotlib writer for ``path`` (``"pillow"`` or ``"ffmpeg"``), else a :class:`ConfigError` with the fix.

    The name must end in one of :data:`ANIMATION_SUFFIXES`; an MP4 needs the ``ffmpeg`` program.  ``option``
    names what gave the name (``--gif``) in the message.
    """
    suffix = Path(path).suffix.lower()
    writer = ANIMATION_SUFFIXES.get(suffix)
    if writer is None:
        raise ConfigError(f"{option} {str(path)!r}: an animation is written as {' or '.join(ANIMATION_SUFFIXES)}",
                          f"give {option} a name ending .gif (or .mp4 where ffmpeg is installed)")
    if writer != "pillow":
        from matplotlib import animation

        if not animation.writers.is_available(writer):
            raise ConfigError(f"{option} {str(path)!r}: an MP4 is written by ffmpeg, which matplotlib does not find",
                              "install ffmpeg (apt-get install ffmpeg, or conda install ffmpeg), or write a .gif")
    return writer


def frame_times(start: float, end: float, fps: int) -> np.ndarray:
    """(k,) the simulated times drawn (s): every ``1 / fps`` s from ``start``, and ``end`` last."""
    import numpy as np

    n = math.floor((end - start) * fps + 1e-9)
    times = start + np.arange(n + 1) / fps  # (n + 1,)
    return times if times[-1] >= end - 1e-9 else np.append(times, end)


def save_throw_animation(rollout: Rollout, task: Task, path: str | Path, *, fps: int = DEFAULT_FPS,
                         title: str | None = None) -> AnimationFile:
    """Write the side view of ``rollout``'s flight, animated, to ``path`` (.gif, or .mp4 where ffmpeg is).

    ``rollout`` needs its ``ball_trajectory`` (``simulate(..., record_trajectory=True)``); a throw without
    one (the ball never released) is a :class:`ConfigError`, as are a bad name and ``fps`` outside 1 to
    :data:`MAX_FPS`.
    """
    import numpy as np
    from matplotlib import animation

    from .plots import _finish_axes, _pyplot, draw_scene

    writer_name = check_animation_name(path, "the animation")
    if not 1 <= fps <= MAX_FPS:
        raise ConfigError(f"fps {fps}: an animation is drawn at 1 to {MAX_FPS} frames per second",
                          f"use the default, {DEFAULT_FPS}")
    traj = None if rollout.ball_trajectory is None else np.asarray(rollout.ball_trajectory, dtype=float)  # (n, 4)
    if traj is None or len(traj) < 2:
        raise ConfigError(f"the throw has no ball flight to animate (status {rollout.status!r})",
                          "simulate it with record_trajectory=True; a throw that never released the ball "
                          "has none: draw it with --png or --html")
    axis = task.distance_axis
    t, y, z = traj[:, 0], traj[:, 1 + axis], traj[:, 3]  # (n,) each: s, m, m
    times = frame_times(float(t[0]), float(t[-1]), fps)  # (k,)
    drawn = np.maximum(np.searchsorted(t, times, side="right"), 1)  # (k,) samples shown: those with t <= the frame's
    bounces = [(b.time, float(b.position[axis]), float(b.position[2])) for b in rollout.bounces]  # (time, y, z)

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI, layout="constrained")
    ys = draw_scene(ax, task, [rollout.cup_position]) + [float(y.min()), float(y.max())]
    if np.all(np.isfinite(rollout.release_position)):
        ax.plot(rollout.release_position[axis], rollout.release_position[2], "o", color=PATH_COLOUR, ms=4)
    (path_line,) = ax.plot([], [], color=PATH_COLOUR, lw=1.6)
    (ball,) = ax.plot([], [], "o", color=BALL_COLOUR, ms=7, zorder=5)
    (marks,) = ax.plot([], [], "x", color="tab:blue", ms=7, mew=1.5, zorder=4)
    numbers = [ax.annotate(f"{k + 1}", (by, bz), textcoords="offset points", xytext=(0, 6), ha="center", fontsize=8,
                           color="tab:blue", visible=False) for k, (_, by, bz) in enumerate(bounces)]
    clock = ax.text(0.01, 0.96, "", transform=ax.transAxes, ha="left", va="top", fontsize=9, family="monospace")
    _finish_axes(ax, task, ys, title=title, legend=False)
    heights = [float(z.min()), float(z.max())]  # the flight's, the table's and the cup rim's (m)
    if task.table_height is not None:
        heights.append(task.table_height - 0.04)
    if task.cup is not None:
        heights.append(float(rollout.cup_position[2]) + task.cup.height)
    ax.set_aspect("auto")
    for _ in range(2):  # lay out, fit the limits to the axes' box, lay out again with their tick labels
        fig.canvas.draw()
        _fit_limits(ax, (min(ys) - 0.2, max(ys) + 0.2), (min(heights) - 0.1, max(heights) + 0.1))
    fig.set_layout_engine(None)  # laid out once: from frame to frame only the throw moves
    ax.set_aspect("equal", adjustable="datalim")  # (the limits fit it already)
    _freeze_background(fig, ax, [path_line, ball, marks, clock, *numbers])

    def draw(k: int):
        n = int(drawn[k])
        path_line.set_data(y[:n], z[:n])
        ball.set_data([y[n - 1]], [z[n - 1]])
        seen = [b for b in bounces if b[0] <= times[k]]
        marks.set_data([b[1] for b in seen], [b[2] for b in seen])
        for i, number in enumerate(numbers):
            number.set_visible(i < len(seen))
        clock.set_text(f"t = {times[k]:.2f} s")
        return [path_line, ball, marks, clock, *numbers]

    anim = animation.FuncAnimation(fig, draw, frames=len(times), interval=1000 / fps, repeat=False,
                                   cache_frame_data=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = _gif_writer(fps, HOLD_SECONDS) if writer_name == "pillow" else animation.FFMpegWriter(fps=fps)
    try:
        anim.save(path, writer=writer, dpi=DPI)
    finally:
        plt.close(fig)
    return AnimationFile(path=path, frames=len(times), fps=fps, seconds=float(t[-1] - t[0]))


def _freeze_background(fig: Figure, ax: Axes, moving: list[Artist]) -> None:
    """Draw ``fig`` once and keep the picture as its background image, every artist but the ``moving`` hidden.

    A frame then draws that image and the moving artists only, not every tick label again (a few times
    quicker), and whatever does not move is the same pixels in every frame.  The figure keeps its size,
    resolution and the axes' limits, so the moving artists land where they would have been drawn.
    """
    from io import BytesIO

    import numpy as np

    raw = BytesIO()
    fig.savefig(raw, format="rgba", dpi=fig.dpi)  # as the movie writers grab a frame
    width, height = fig.canvas.get_width_height()
    background = np.frombuffer(raw.getbuffer(), dtype=np.uint8).reshape(height, width, 4)  # (h, w, 4) row 0 on top
    keep = {id(a) for a in moving}
    for artist in [*ax.get_children(), *fig.get_children()]:
        if id(artist) not in keep and artist is not ax:
            artist.set_visible(False)
    ax.set_axis_off()  # (its spines, ticks and face: axes skip them when off)
    fig.figimage(background, xo=0, yo=0, origin="upper", zorder=-1)


def _fit_limits(ax: Axes, x_range: tuple[float, float], y_range: tuple[float, float]) -> None:
    """Limits holding both ranges with equal scales on ``ax`` as laid out: the range with room to spare widened."""
    box = ax.get_window_extent()  # pixels
    ratio = box.width / box.height
    (x0, x1), (y0, y1) = x_range, y_range
    width, height = x1 - x0, y1 - y0
    if width / height < ratio:
        pad = (height * ratio - width) / 2
        x0, x1 = x0 - pad, x1 + pad
    else:
        pad = (width / ratio - height) / 2
        y0, y1 = y0 - pad, y1 + pad
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)


def _gif_writer(fps: int, hold: float) -> PillowWriter:
    """matplotlib's ``PillowWriter`` with one palette for every frame (:func:`_palette`), the last frame held
    ``hold`` s longer.

    One palette keeps each colour the same from frame to frame, the file small and the writing quick (Pillow
    would quantise every frame anew).
    """
    from matplotlib.animation import PillowWriter
    from PIL import Image

    class GifWriter(PillowWriter):
        def finish(self) -> None:
            frames = getattr(self, "_frames", None)  # the images PillowWriter.grab_frame collected
            if not frames or any(f.mode != "RGB" for f in frames):  # kept elsewhere, or with transparency
                super().finish()
                return
            palette = _palette(frames[-1])
            indexed = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
            step = 1000 / self.fps
            durations = [round(step)] * (len(frames) - 1) + [round(step + 1000 * hold)]  # ms
            indexed[0].save(self.outfile, save_all=True, append_images=indexed[1:], duration=durations, loop=0)

    return GifWriter(fps=fps)


def _palette(last: Image.Image) -> Image.Image:
    """A ``P`` image whose palette is the scene's plain colours exactly, then the last frame's commonest others.

    ``last`` (RGB) shows the whole path and every bounce; its :data:`GIF_COLOURS` less the plain ones are the
    antialiased edges and the table.  The ball's few pixels keep their colour (a median cut alone merges them).
    """
    from matplotlib.colors import to_rgb
    from PIL import Image

    plain = [round(255 * v) for c in ("white", "black", BALL_COLOUR, PATH_COLOUR, "tab:red", "tab:blue")
             for v in to_rgb(c)]  # (6 * 3,) r, g, b of each
    others = last.quantize(colors=GIF_COLOURS - len(plain) // 3, method=Image.Quantize.MEDIANCUT)
    palette = Image.new("P", (1, 1))
    palette.putpalette(plain + (others.getpalette() or [])[: 3 * GIF_COLOURS - len(plain)])
    return palette
