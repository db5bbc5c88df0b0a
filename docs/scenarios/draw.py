"""Draw every registered scenario (reference, obstacles, x0) into ``docs/scenarios/NAME.png``.

Moving obstacles are drawn where they are at step 0, with the path of their centre over
the run dotted (purple).

python docs/scenarios/draw.py [--out docs/scenarios] [NAME ...]
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import sim
from sim.lab.cli import ArgumentParser, output_dir, run_main, scenario_name

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def draw(scenario: sim.Scenario) -> Figure:
    """A figure of ``scenario``: box, obstacles, one period of the reference, x0."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    fig = Figure(figsize=(5.0, 5.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    xmin, xmax, ymin, ymax = scenario.bounds
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, ec="0.3"))
    for cx, cy, r in scenario.obstacles:
        ax.add_patch(Circle((cx, cy), r, color="tab:red", alpha=0.4, lw=0))
    n = scenario.period or scenario.steps
    ref = scenario.references(np.arange(n + 1))
    ax.plot(ref[:, 0], ref[:, 1], "-", color="0.45", lw=1.2, label="reference")
    every = max(1, n // 12)
    ax.quiver(
        ref[:-1:every, 0],
        ref[:-1:every, 1],
        np.cos(ref[:-1:every, 2]),
        np.sin(ref[:-1:every, 2]),
        color="0.45",
        scale=25,
        width=0.004,
    )
    if scenario.moving_obstacles:
        track = scenario.obstacles_at(np.arange(scenario.steps + 1))[:, len(scenario.obstacles) :]
        for j, obstacle in enumerate(scenario.moving_obstacles):
            label = "moving obstacle (its path)" if j == 0 else None
            ax.plot(track[:, j, 0], track[:, j, 1], ":", color="tab:purple", lw=1.0, label=label)
            centre = tuple(track[0, j, :2])
            ax.add_patch(Circle(centre, obstacle.radius, color="tab:purple", alpha=0.45, lw=0))
    points = getattr(scenario.reference, "points", None)
    if points is not None:
        ax.plot(points[:, 0], points[:, 1], "s", color="0.2", ms=4, label="waypoints")
    x0 = scenario.x0
    ax.plot(*x0[:2], "o", color="tab:blue", label="x0")
    ax.arrow(
        x0[0],
        x0[1],
        0.4 * np.cos(x0[2]),
        0.4 * np.sin(x0[2]),
        color="tab:blue",
        width=0.03,
        length_includes_head=True,
    )
    pad = 0.05 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    period = "open path" if scenario.period is None else f"period {scenario.period} steps"
    moving = f" + {len(scenario.moving_obstacles)} moving" if scenario.moving_obstacles else ""
    ax.set_title(
        f"{scenario.name}: {period}, {len(scenario.obstacles)} obstacles{moving}", fontsize=10
    )
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "names", nargs="*", type=scenario_name, help="registered scenarios (default: all)"
    )
    parser.add_argument(
        "--out",
        type=output_dir,
        default=str(Path(__file__).parent),
        help="output folder (created if missing; default: this script's folder)",
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.names or sim.list_scenarios():
        path = args.out / f"{name}.png"
        draw(sim.make_scenario(name)).savefig(path, dpi=100)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
