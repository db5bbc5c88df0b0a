"""Figures and animations of closed-loop runs.

Everything here draws on :class:`matplotlib.figure.Figure` objects with the Agg canvas, never
through ``pyplot``, so it works on machines without a display. GIFs are written with Pillow.
"""

from __future__ import annotations

import itertools
import os
import platform
import stat
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from PIL import Image

from sim.lab.evaluation import Evaluation
from sim.scenario import MAX_STEP_INDEX, MAX_STEPS, Scenario
from sim.simulate import Result
from sim.validation import (
    check_instance,
    check_int,
    check_path,
    check_writable_folder,
    file_kind,
)

__all__ = [
    "TRAIL_STEPS",
    "draw_scene",
    "move_obstacles",
    "plot_error_boxes",
    "plot_errors",
    "plot_grid",
    "plot_timing",
    "plot_trajectory",
    "save_gif",
]

#: The error metrics of :func:`plot_error_boxes`, one panel each.
ERROR_METRICS = ("error_trans", "course_error_trans", "error_rot", "course_error_rot")


def _check_result(result: Result) -> None:
    check_instance("result", result, Result, "a sim.Result")


def _check_evaluations(evaluations: Mapping[str, Evaluation]) -> dict[str, Evaluation]:
    if not isinstance(evaluations, Mapping) or not evaluations:
        raise TypeError(
            f"evaluations must be a non-empty mapping of label to sim.Evaluation, "
            f"got {evaluations!r}"
        )
    for label, ev in evaluations.items():
        if not isinstance(ev, Evaluation):
            raise TypeError(f"evaluations[{label!r}] must be a sim.Evaluation, got {ev!r}")
    return dict(evaluations)


def _check_output(path, suffix: str, what: str) -> Path:
    """``path`` checked as a file this module can write, before anything is drawn.

    A ``TypeError`` unless it is a str or a path-like object; a ``ValueError`` naming the
    file unless it ends in ``suffix`` (any case), its folder exists, is a folder and is
    writable, and the file itself, if it exists, is a regular file that can be written.
    Nothing is created or changed.
    """
    path = check_path(path)
    shown = repr(str(path))
    if path.suffix.lower() != suffix:
        raise ValueError(
            f"path must end in {suffix} (the {what} is a {suffix[1:].upper()}), got {shown}"
        )
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        mode = None
    except (OSError, ValueError) as exc:  # under a file, a loop, a NUL byte, ...
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ValueError(f"path {shown}: cannot write the {what}: {reason}") from None
    if mode is not None and not stat.S_ISREG(mode):
        raise ValueError(f"path {shown}: cannot write the {what}: it is {file_kind(mode)}")
    check_writable_folder(path.parent, f"path {shown}")
    if mode is not None:
        try:  # an existing file: opened for appending, which changes nothing in it
            with open(path, "ab"):
                pass
        except OSError as exc:
            reason = exc.strerror or str(exc)
            raise ValueError(f"path {shown}: cannot write the {what}: {reason}") from None
    return path


def _new_axes(ax: Axes | None, figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.figure, ax  # type: ignore[return-value]
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


#: Steps of a moving obstacle's past drawn as its faded trail by :func:`draw_scene`.
TRAIL_STEPS = 20


def draw_scene(
    ax: Axes,
    scenario: Scenario,
    steps: int | None = None,
    labels: bool = True,
    step: int | None = None,
    trail: int = TRAIL_STEPS,
) -> list:
    """Draw ``scenario``'s free space into ``ax``: the one scene drawer of the toolkit.

    The box, the obstacles, the reference (one period, or ``steps`` steps — the scenario's by
    default — when it is not periodic) dashed, equal axes with a 5 % margin. Used by every
    plot, the GIF, :meth:`sim.TrackingEnv.render` and ``docs/scenarios/draw.py``.

    Moving obstacles are drawn where they are at ``step`` (step 0 by default), in purple,
    with a faded trail of their centres over the ``trail`` steps before (default
    :data:`TRAIL_STEPS`; 0: none) and a dotted outline where they were at its start.

    Returns
    -------
    list
        The moving obstacles' artists, per obstacle a (disc, trail, outline) triple (empty when
        nothing moves): :func:`move_obstacles` moves them to another step.

    Raises
    ------
    ValueError
        For a ``step`` or ``trail`` that is not an int in the range of :func:`move_obstacles`
        (also a ``TypeError``), before anything is drawn.
    """
    step, trail = _step_and_trail(0 if step is None else step, trail)
    xmin, xmax, ymin, ymax = scenario.bounds
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, ec="0.3", lw=1.0))
    for cx, cy, r in scenario.obstacles:
        ax.add_patch(Circle((cx, cy), r, color="tab:red", alpha=0.35, lw=0))
    artists = []
    for obstacle in scenario.moving_obstacles:
        disc = Circle((0.0, 0.0), obstacle.radius, color="tab:purple", alpha=0.45, lw=0)
        ghost = Circle((0.0, 0.0), obstacle.radius, fill=False, ec="tab:purple", ls=":", lw=0.8)
        ghost.set_alpha(0.5)
        ax.add_patch(ghost)
        ax.add_patch(disc)
        (line,) = ax.plot([], [], "-", color="tab:purple", alpha=0.3, lw=2.0)
        artists.append((disc, line, ghost))
    move_obstacles(artists, scenario, step, trail)
    n = scenario.period or (scenario.steps if steps is None else steps)
    ref = scenario.references(np.arange(n + 1))
    ax.plot(ref[:, 0], ref[:, 1], "--", color="0.55", lw=1.0, label="reference")
    pad = 0.05 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    if labels:
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    return artists


def _step_and_trail(step, trail) -> tuple[int, int]:
    """``step`` and ``trail`` checked: ints in [0, 2**62] and [0, MAX_STEPS]."""
    return check_int("step", step, 0, MAX_STEP_INDEX), check_int("trail", trail, 0, MAX_STEPS)


def move_obstacles(artists: list, scenario: Scenario, step: int, trail: int = TRAIL_STEPS) -> None:
    """Move the moving obstacles' artists of :func:`draw_scene` to step ``step``.

    Each disc is centred where its obstacle is at ``step``, its trail line runs through its
    centres over the ``trail`` steps before, and its outline marks where it was ``trail``
    steps before (at step 0 until then).

    Raises
    ------
    ValueError
        If ``step`` is not an int in [0, :data:`sim.scenario.MAX_STEP_INDEX`] or ``trail``
        not an int in [0, :data:`sim.scenario.MAX_STEPS`] (also a ``TypeError`` for a
        wrong type).
    """
    step, trail = _step_and_trail(step, trail)
    if not artists:
        return
    k = np.arange(max(0, step - trail), step + 1)
    discs = scenario.obstacles_at(k)[:, len(scenario.obstacles) :]
    for j, (disc, line, ghost) in enumerate(artists):
        disc.set_center(tuple(discs[-1, j, :2]))
        ghost.set_center(tuple(discs[0, j, :2]))
        line.set_data(discs[:, j, 0], discs[:, j, 1])


def plot_trajectory(
    result: Result,
    ax: Axes | None = None,
    arrow_every: int = 8,
    title: str | None = None,
) -> Figure:
    """Draw the reference, the robot's path, headings, obstacles and collisions.

    Moving obstacles are drawn where they are at the step of the run's smallest clearance
    (with their trail before it), the robot's position then circled.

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
    _check_result(result)
    arrow_every = check_int("arrow_every", arrow_every, 1)
    fig, ax = _new_axes(ax, (6.0, 6.0))
    # moving obstacles drawn where they are at the run's closest approach, with their trail
    closest = result.min_clearance_step if result.scenario.moving_obstacles else None
    draw_scene(ax, result.scenario, len(result.refs), step=closest)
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
    if closest is not None:
        ax.plot(*s[closest, :2], "o", mfc="none", mec="tab:purple", ms=10, label=f"step {closest}")
    hits = np.flatnonzero(result.collision_mask)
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
    _check_result(result)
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
        Output file, ending in ``.gif``; checked before any frame is drawn.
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

    Raises
    ------
    ValueError
        Naming the file, before anything is drawn, if ``path`` does not end in ``.gif``,
        is a folder or not a regular file, lies in a folder that does not exist or cannot
        be written, or is a file that cannot be written; or if writing fails (a full disk).
    TypeError
        If ``path`` is not a str or a path-like object, or ``result`` not a sim.Result.
    """
    _check_result(result)
    stride = check_int("stride", stride, 1)
    fps = check_int("fps", fps, 1, 100)
    dpi = check_int("dpi", dpi, 10, 1000)
    path = _check_output(path, ".gif", "animation")
    fig, ax = _new_axes(None, (5.0, 5.0))
    obstacles = draw_scene(ax, result.scenario, len(result.refs))
    s, refs = result.states, result.refs
    (trail,) = ax.plot([], [], "-", color="tab:blue", lw=1.4)
    (ref_dot,) = ax.plot([], [], "o", color="0.4", ms=5)
    arrow = ax.quiver([s[0, 0]], [s[0, 1]], [1.0], [0.0], color="tab:blue", scale=12, width=0.01)
    label = ax.set_title("", fontsize=9)
    hit = result.collision_mask
    canvas = FigureCanvasAgg(fig)
    moving = (trail, ref_dot, arrow, label, *(a for parts in obstacles for a in parts))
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
        move_obstacles(obstacles, result.scenario, k)
        canvas.restore_region(background)
        for artist in moving:
            fig.draw_artist(artist)
        rgba = np.asarray(canvas.buffer_rgba())
        frames.append(Image.fromarray(rgba[..., :3]).quantize(colors=64))
    try:
        frames[0].save(
            path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0
        )
    except OSError as exc:  # e.g. the disk filled up, or the folder went away meanwhile
        reason = exc.strerror or str(exc)
        raise ValueError(f"path {str(path)!r}: cannot write the animation: {reason}") from None
    return path


def plot_error_boxes(
    evaluations: Mapping[str, Evaluation], metrics: Sequence[str] = ERROR_METRICS
) -> Figure:
    """Box plots of the per-seed errors of each controller, one panel per metric.

    Parameters
    ----------
    evaluations : mapping of label to Evaluation
    metrics : sequence of str
        Metrics of the Evaluations, one panel each.
    """
    evaluations = _check_evaluations(evaluations)
    fig = Figure(figsize=(4.0 * len(metrics), 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(1, len(metrics)))
    labels = list(evaluations)
    for ax, metric in zip(axes, metrics):
        data = [evaluations[name].values(metric) for name in labels]
        ax.boxplot(data, tick_labels=labels, showmeans=True)
        ax.set_title(metric)
        ax.grid(axis="y", alpha=0.3)
    n = {ev.n_runs for ev in evaluations.values()}
    fig.suptitle(f"errors over {'/'.join(map(str, sorted(n)))} noise seeds (box: quartiles)")
    return fig


def plot_timing(evaluations: Mapping[str, Evaluation]) -> Figure:
    """Bars of the median ms per control step, with the p95 and p99 marked (log scale)."""
    evaluations = _check_evaluations(evaluations)
    fig = Figure(figsize=(6.0, 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    labels = list(evaluations)
    x = np.arange(len(labels))
    median = np.array([evaluations[n].timing["median_ms"] for n in labels])
    p95 = np.array([evaluations[n].timing["p95_ms"] for n in labels])
    p99 = np.array([evaluations[n].timing["p99_ms"] for n in labels])
    ax.bar(x, median, color="tab:blue", label="median")
    ax.scatter(x, p95, marker="_", s=400, color="tab:orange", label="p95", zorder=3)
    ax.scatter(x, p99, marker="_", s=400, color="tab:red", label="p99", zorder=3)
    for xi, m in zip(x, median):
        ax.annotate(f"{m:.3g}", (xi, m), ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, labels)
    ax.set_yscale("log")
    ax.set_ylabel("ms per control step")
    ax.set_title(f"time per step ({platform.machine()}, {os.cpu_count()} CPUs)")
    ax.legend()
    ax.grid(axis="y", alpha=0.3, which="both")
    return fig


def plot_grid(
    axes: Sequence[tuple[str, Sequence]],
    error: np.ndarray,
    rate: np.ndarray,
    title: str = "",
) -> Figure:
    """Two heat maps over a two-parameter grid: mean error_trans and collision rate.

    Parameters
    ----------
    axes : two (name, values) pairs
        The grid's rows (first) and columns (second).
    error, rate : ndarray, shape (len(rows), len(columns))
        Mean error_trans and collision rate of each cell; the values are written in.
    title : str
        The figure's title.
    """
    if len(axes) != 2:
        raise ValueError(f"axes must be two (name, values) pairs, got {len(axes)}")
    (n1, v1), (n2, v2) = axes
    error = np.asarray(error, dtype=float)
    rate = np.asarray(rate, dtype=float)
    for name, data in (("error", error), ("rate", rate)):
        if data.shape != (len(v1), len(v2)):
            raise ValueError(
                f"{name} must have shape ({len(v1)}, {len(v2)}) of the grid, got {data.shape}"
            )
    fig = Figure(figsize=(10.0, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    panels = fig.subplots(1, 2)
    for ax, data, label, cmap, fmt in (
        (panels[0], error, "mean error_trans", "viridis", "{:.1f}"),
        (panels[1], rate, "collision rate", "Reds", "{:.0%}"),
    ):
        limits = (0.0, 1.0) if label == "collision rate" else (None, None)
        im = ax.imshow(
            data, origin="lower", cmap=cmap, aspect="auto", vmin=limits[0], vmax=limits[1]
        )
        ax.set_xticks(range(len(v2)), [str(v) for v in v2])
        ax.set_yticks(range(len(v1)), [str(v) for v in v1])
        ax.set_xlabel(n2)
        ax.set_ylabel(n1)
        ax.set_title(label)
        fig.colorbar(im, ax=ax)
        for i, j in itertools.product(range(len(v1)), range(len(v2))):
            r, g, b, _ = im.cmap(im.norm(data[i, j]))
            ink = "k" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "w"  # readable on the cell
            ax.text(j, i, fmt.format(data[i, j]), ha="center", va="center", color=ink, fontsize=8)
    if title:
        fig.suptitle(title)
    return fig
