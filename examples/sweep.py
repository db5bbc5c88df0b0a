"""Sweep two controller parameters over a grid and map the mean error and the collision rate.

Every (parameter pair, seed) run goes through :func:`sim.evaluate_many`, so with
``--workers ray`` the whole grid fans out as one batch of Ray tasks (on the cluster at
``RAY_ADDRESS`` if set). Saves a heat map of mean ``error_trans`` and of the collision rate
(``sweep.png``), the grid as JSON (``sweep.json``) and a markdown table (``sweep.md``).

Examples
--------
    python examples/sweep.py                                    # CEC: horizon x q
    python examples/sweep.py --grid horizon=5,8,12,16 --grid Q_scale=0.5,1,2,4 --workers 2
    python examples/sweep.py --controller nlp --grid horizon=5,9,13 --grid gamma=0.6,0.9
    python examples/sweep.py --controller p --grid k_v=0.3,0.55,0.8 --grid k_w=0.5,1,1.5
    RAY_ADDRESS=auto python examples/sweep.py --seeds 100 --workers ray

A parameter named ``<name>_scale`` multiplies the controller's default ``<name>`` (for
example ``Q_scale=2`` doubles the default position weight).
"""

from __future__ import annotations

import argparse
import inspect
import itertools
import json
import sys
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import sim
from sim.cli import add_scenario_argument, parse_steps, parse_workers, scenario_from_args
from sim.evaluate import jsonable

DEFAULT_GRIDS = {
    "cec": ["horizon=5,8,12,16", "q=0.05,0.1,0.3,1.0"],
    "nlp": ["horizon=5,8,13,16", "q=0.35,0.7,1.4,2.8"],
    "p": ["k_v=0.3,0.55,0.8,1.0", "k_w=0.5,1.0,1.5,2.0"],
}


def controller_class(name: str) -> type:
    """The controller class for ``name`` ("cec", "nlp" or "p")."""
    if name == "p":
        return sim.PController
    if name == "nlp":
        from mpc.nlp import NLP

        return NLP
    if name == "cec":
        import mpc

        if not hasattr(mpc, "CEC"):
            raise ImportError("mpc.CEC is not built yet; try --controller p or nlp")
        return mpc.CEC
    raise ValueError(f"controller must be 'cec', 'nlp' or 'p', got {name!r}")


def parse_axis(text: str) -> tuple[str, list]:
    """``"name=v1,v2,..."`` to (name, values); ints stay ints."""
    name, sep, values = text.partition("=")
    if not sep or not name or not values:
        raise argparse.ArgumentTypeError(f"--grid must look like name=v1,v2,..., got {text!r}")
    out: list = []
    for v in values.split(","):
        try:
            num = float(v)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--grid {name}: not a number: {v!r}") from None
        out.append(int(num) if num.is_integer() and "." not in v else num)
    return name.strip(), out


def resolve_params(cls: type, params: dict) -> dict:
    """Turn ``<name>_scale`` entries into scaled copies of ``cls``'s default ``<name>``."""
    signature = inspect.signature(cls)
    out = {}
    for key, value in params.items():
        if key.endswith("_scale"):
            base_name = key[: -len("_scale")]
            if base_name not in signature.parameters:
                raise ValueError(f"{cls.__name__} has no parameter {base_name!r} to scale")
            base = signature.parameters[base_name].default
            if base is inspect.Parameter.empty or base is None:
                raise ValueError(f"{cls.__name__}.{base_name} has no numeric default to scale")
            out[base_name] = value * np.asarray(base, dtype=float)
        else:
            if key not in signature.parameters:
                raise ValueError(f"{cls.__name__} has no parameter {key!r}")
            out[key] = value
    return out


def grid_factories(
    cls: type, scenario: sim.Scenario, axes: list[tuple[str, list]]
) -> dict[str, tuple[dict, Callable]]:
    """Label to (grid point, picklable factory) for every point of the two-axis grid."""
    (n1, v1), (n2, v2) = axes
    out = {}
    for a, b in itertools.product(v1, v2):
        point = {n1: a, n2: b}
        label = f"{n1}={a}, {n2}={b}"
        out[label] = (point, partial(cls, scenario, **resolve_params(cls, point)))
    return out


def plot_heatmaps(axes: list[tuple[str, list]], error: np.ndarray, rate: np.ndarray, path, title):
    """Two heat maps over the grid: mean error_trans and collision rate, values written in."""
    (n1, v1), (n2, v2) = axes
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
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", choices=sorted(DEFAULT_GRIDS), default="cec")
    parser.add_argument(
        "--grid",
        type=parse_axis,
        action="append",
        help="an axis name=v1,v2,... (give exactly two; defaults depend on --controller)",
    )
    parser.add_argument("--seeds", type=int, default=10, help="noise seeds 0..N-1 (default 10)")
    parser.add_argument(
        "--steps", type=parse_steps, default=None, help="control steps (default 240)"
    )
    parser.add_argument("--workers", type=parse_workers, default=None, help="1, an int, or 'ray'")
    parser.add_argument("--out", type=Path, default=Path("sweep_out"), help="output folder")
    add_scenario_argument(parser)
    args = parser.parse_args(argv)
    axes = args.grid or [parse_axis(t) for t in DEFAULT_GRIDS[args.controller]]
    if len(axes) != 2:
        parser.error(f"give exactly two --grid axes, got {len(axes)}")
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    scenario = scenario_from_args(args)
    try:
        cls = controller_class(args.controller)
        grid = grid_factories(cls, scenario, axes)
    except (ImportError, ValueError) as exc:
        print(f"cannot sweep: {exc}", file=sys.stderr)
        return 2

    evs = sim.evaluate_many(
        {label: make for label, (_, make) in grid.items()},
        scenario,
        seeds=range(args.seeds),
        workers=args.workers,
    )
    (n1, v1), (n2, v2) = axes
    error = np.empty((len(v1), len(v2)))
    rate = np.empty_like(error)
    cells = []
    for (label, (point, _)), ev in zip(grid.items(), evs.values()):
        i, j = v1.index(point[n1]), v2.index(point[n2])
        error[i, j] = ev.stats["error_trans"].mean
        rate[i, j] = ev.collision_rate
        cells.append(
            {
                "params": point,
                "label": label,
                "error_trans": vars(ev.stats["error_trans"]),
                "course_error_trans": vars(ev.stats["course_error_trans"]),
                "collision_rate": ev.collision_rate,
                "min_clearance": ev.stats["min_clearance"].min,
                "timing": ev.timing,
            }
        )
    table = sim.markdown_table(evs)
    print(table)
    best = min(cells, key=lambda c: (c["collision_rate"], c["error_trans"]["mean"]))
    print(f"best (fewest collisions, then lowest mean error_trans): {best['label']}")

    args.out.mkdir(parents=True, exist_ok=True)
    title = f"{cls.__name__} on {scenario.name}: {args.seeds} seeds x {scenario.steps} steps"
    plot_heatmaps(axes, error, rate, args.out / "sweep.png", title)
    payload = {
        "controller": args.controller,
        "axes": {n1: v1, n2: v2},
        "seeds": args.seeds,
        "steps": scenario.steps,
        "workers": str(args.workers or 1),
        "wall_time_s": next(iter(evs.values())).wall_time_s,
        "mean_error_trans": error.tolist(),
        "collision_rate": rate.tolist(),
        "cells": cells,
        "best": best["label"],
    }
    (args.out / "sweep.json").write_text(json.dumps(jsonable(payload), indent=1))
    (args.out / "sweep.md").write_text(table)
    print(f"saved {args.out}/sweep.png, sweep.json, sweep.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
