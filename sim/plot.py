"""Figures and animations of closed-loop runs.

Everything here draws on :class:`matplotlib.figure.Figure` objects with the Agg canvas, never
through ``pyplot``, so it works on machines without a display. GIFs are written with Pillow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from PIL import Image

from sim.simulate import Result

__all__ = ["plot_errors", "plot_trajectory", "save_gif"]


def _new_axes(ax: Axes | None, figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.figure, ax  # type: ignore[return-value]
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _draw_scene(ax: Axes, result: Result) -> None:
    scenario = result.scenario
    xmin, xmax, ymin, ymax = scenario.bounds
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, ec="0.3", lw=1.0))
    for cx, cy, r in scenario.obstacles:
        ax.add_patch(Circle((cx, cy), r, color="tab:red", alpha=0.35, lw=0))
    period = scenario.period or len(result.refs)
    ref = scenario.references(np.arange(period + 1))
    ax.plot(ref[:, 0], ref[:, 1], "--", color="0.55", lw=1.0, label="reference")
    pad = 0.05 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_trajectory(
    result: Result,
    ax: Axes | None = None,
    arrow_every: int = 8,
    title: str | None = None,
) -> Figure:
    """Draw the reference, the robot's path, headings, obstacles and collisions.

    Parameters
    ----------
    result : Result
        The run to draw.
    ax : Axes, optional
        Axes to draw into; a new figure is made if omitted.
    arrow_every : int
        Draw a heading arrow every this many steps.
    title : str, optional
        Axes title; a one-line summary of the metrics by default.

    Returns
    -------
    Figure
    """
    if arrow_every < 1:
        raise ValueError(f"arrow_every must be >= 1, got {arrow_every!r}")
    fig, ax = _new_axes(ax, (6.0, 6.0))
    _draw_scene(ax, result)
    s = result.states
    ax.plot(s[:, 0], s[:, 1], "-", color="tab:blue", lw=1.4, label="robot")
    a = s[::arrow_every]
    lo = np.minimum(s[:, :2].min(axis=0), [ax.get_xlim()[0], ax.get_ylim()[0]])
    hi = np.maximum(s[:, :2].max(axis=0), [ax.get_xlim()[1], ax.get_ylim()[1]])
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.quiver(
        a[:, 0],
        a[:, 1],
        np.cos(a[:, 2]),
        np.sin(a[:, 2]),
        color="tab:blue",
        scale=25,
        width=0.004,
        alpha=0.8,
    )
    ax.plot(*s[0, :2], "o", color="tab:green", label="start")
    hits = np.flatnonzero(result.scenario.in_collision(s[:, :2]))
    if hits.size:
        ax.plot(s[hits, 0], s[hits, 1], "x", color="red", ms=8, mew=2, label="collision")
    if title is None:
        title = (
            f"error_trans {result.error_trans:.1f}, error_rot {result.error_rot:.1f}, "
            f"collisions {result.collisions}"
        )
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    return fig


def plot_errors(result: Result, title: str | None = None) -> Figure:
    """Position and heading errors (same-time convention) against time.

    Returns
    -------
    Figure
        Two stacked axes: ‖p_k − r_k‖ and |wrap(θ_k − α_k)|, with the clearance.
    """
    fig = Figure(figsize=(7.0, 4.5))
    FigureCanvasAgg(fig)
    ax_p, ax_h = fig.subplots(2, 1, sharex=True)
    t = np.arange(len(result.states)) * result.scenario.dt
    ax_p.plot(t, result.position_errors, color="tab:blue", label="‖p − r‖ [m]")
    ax_p.plot(t, result.clearances, color="tab:red", lw=0.8, label="clearance [m]")
    ax_p.axhline(0.0, color="0.3", lw=0.6)
    ax_p.legend(fontsize=7)
    ax_h.plot(t, result.heading_errors, color="tab:orange", label="|θ − α| [rad]")
    ax_h.set_xlabel("time [s]")
    ax_h.legend(fontsize=7)
    if title:
        ax_p.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def save_gif(
    result: Result,
    path: str | Path,
    stride: int = 2,
    fps: int = 12,
    dpi: int = 70,
) -> Path:
    """Write an animation of the run as a GIF (Pillow; no ffmpeg needed).

    Parameters
    ----------
    result : Result
        The run to animate.
    path : str or Path
        Output file.
    stride : int
        One frame every ``stride`` steps.
    fps : int
        Frames per second.
    dpi : int
        Resolution of the frames.

    Returns
    -------
    Path
        The file written.
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride!r}")
    if fps < 1:
        raise ValueError(f"fps must be >= 1, got {fps!r}")
    path = Path(path)
    fig, ax = _new_axes(None, (5.0, 5.0))
    _draw_scene(ax, result)
    s, refs = result.states, result.refs
    (trail,) = ax.plot([], [], "-", color="tab:blue", lw=1.4)
    (ref_dot,) = ax.plot([], [], "o", color="0.4", ms=5)
    arrow = ax.quiver([s[0, 0]], [s[0, 1]], [1.0], [0.0], color="tab:blue", scale=12, width=0.01)
    label = ax.set_title("", fontsize=9)
    hit = result.scenario.in_collision(s[:, :2])
    canvas = FigureCanvasAgg(fig)
    moving = (trail, ref_dot, arrow, label)
    for artist in moving:
        artist.set_animated(True)
    canvas.draw()  # the static scene once; each frame restores it and draws the moving parts
    background = canvas.copy_from_bbox(fig.bbox)
    frames = []
    for k in range(0, len(s), stride):
        trail.set_data(s[: k + 1, 0], s[: k + 1, 1])
        ref_dot.set_data([refs[k, 0]], [refs[k, 1]])
        arrow.set_offsets([s[k, :2]])
        arrow.set_UVC([np.cos(s[k, 2])], [np.sin(s[k, 2])])
        arrow.set_color("red" if hit[k] else "tab:blue")
        label.set_text(f"t = {k * result.scenario.dt:5.1f} s  (step {k})")
        canvas.restore_region(background)
        for artist in moving:
            fig.draw_artist(artist)
        rgba = np.asarray(canvas.buffer_rgba())
        frames.append(Image.fromarray(rgba[..., :3]).quantize(colors=64))
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return path
