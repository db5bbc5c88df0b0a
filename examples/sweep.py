"""Sweep two controller parameters over a grid and map the mean error and the collision rate.

Every (parameter pair, seed) run goes through :func:`sim.evaluate_many`, so with
``--workers ray`` the whole grid fans out as one batch of Ray tasks (on the cluster at
``RAY_ADDRESS`` if set). Saves a heat map of mean ``error_trans`` and of the collision rate
(``sweep.png``), the grid as JSON (``sweep.json``) and a markdown table (``sweep.md``).

Examples
--------
    python examples/sweep.py --out /tmp/sweep                   # CEC: horizon x q
    python examples/sweep.py --grid horizon=5,8,12,16 --grid Q_scale=0.5,1,2,4 --workers 2 \
        --out /tmp/sweep-q
    python examples/sweep.py --controller nlp --grid horizon=5,9,13 --grid gamma=0.6,0.9 \
        --out /tmp/sweep-nlp
    python examples/sweep.py --controller p --grid k_v=0.3,0.55,0.8 --grid k_w=0.5,1,1.5 \
        --out /tmp/sweep-p
    python examples/sweep.py --grid gap_backoff=true,false,none --grid horizon=9,15 \
        --scenario random-22 --out /tmp/sweep-cap                # a switch: true/false/none
    RAY_ADDRESS=auto python examples/sweep.py --seeds 100 --workers ray --out /tmp/sweep

``--out`` is required: nothing is written to the working folder unless asked. A parameter
named ``<name>_scale`` multiplies the controller's default ``<name>`` (for example
``Q_scale=2`` doubles the default position weight), so it cannot be swept together with
``<name>``. Every grid point's controller is built once before any run, so a value the
controller refuses (out of its settings' range: ``q=1e308``) is reported at once.
"""

from __future__ import annotations

import argparse
import inspect
import itertools
import json
import math
import sys
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

import sim
import sim.lab.controllers as catalogue
from sim.lab.cli import (
    ArgumentParser,
    add_scenario_argument,
    add_seeds_option,
    add_steps_option,
    blame,
    controller_name,
    output_dir_for,
    parse_float,
    parse_int,
    parse_workers,
    run_main,
    scenario_from_args,
)
from sim.lab.evaluation import jsonable

DEFAULT_GRIDS = {
    "cec": ["horizon=5,8,12,16", "q=0.05,0.1,0.3,1.0"],
    "nlp": ["horizon=5,8,13,16", "q=0.21,0.42,0.84,1.68"],  # the seed's 0.35-2.8, times γ
    "p": ["k_v=0.3,0.55,0.8,1.0", "k_w=0.5,1.0,1.5,2.0"],
}
OUTPUTS = ("sweep.png", "sweep.json", "sweep.md")


def _not_sweepable() -> list[str]:
    """Catalogue names without constructor parameters to sweep (built by a factory: gpi)."""
    return [
        n for n in catalogue.list_controllers()
        if catalogue.controller_spec(n).factory_entry_point is not None
    ]  # fmt: skip


def controller_class(name: str) -> type:
    """The class (entry point) of the controller ``name`` of :mod:`sim.lab.controllers`.

    ``"cec"`` and ``"sqp"`` are :class:`mpc.CEC`, a backend name (``"daqp"``) too (see
    :func:`controller_defaults` for its ``solver``), ``"nlp"`` :class:`mpc.NLP` and ``"p"``
    :class:`sim.PController`.

    Raises
    ------
    ValueError
        For an unknown name or one without parameters to sweep (``gpi``).
    """
    if name in _not_sweepable():
        raise ValueError(f"controller {name!r} has no constructor parameters to sweep")
    return catalogue.controller_spec(name).load()


def controller_defaults(name: str) -> dict[str, Any]:
    """The keyword options the catalogue gives controller ``name`` (e.g. ``solver``)."""
    return dict(catalogue.controller_spec(name).kwargs)


def default_grid(cls: type) -> list[str] | None:
    """The default ``--grid`` axes of a controller class, or None for an unknown class."""
    key = {"CEC": "cec", "NLP": "nlp", "PController": "p"}.get(cls.__name__)
    return None if key is None else DEFAULT_GRIDS[key]


#: The words ``--grid`` takes for a switch's values.
_SWITCHES = {"true": True, "false": False, "none": None}


def parse_axis(text: str) -> tuple[str, list]:
    """``--grid``: ``"name=v1,v2,..."`` to (name, values); finite, distinct numbers, or
    ``true``, ``false`` and ``none`` for a switch (e.g. ``gap_backoff=true,false,none``).

    A value written without a decimal point or exponent stays an int (``5`` but not
    ``5.0``), so a float where an int is required is refused by the controller. Numbers
    are ASCII (:func:`sim.lab.cli.parse_float`: no ``_``, no other script's digits). One
    axis takes numbers or switch words, not both.
    """
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not name.isidentifier() or not values.strip():
        raise argparse.ArgumentTypeError(f"must look like name=v1,v2,..., got {text!r}")
    words = [v.strip().lower() for v in values.split(",")]
    if any(w in _SWITCHES for w in words):
        if not all(w in _SWITCHES for w in words):
            raise argparse.ArgumentTypeError(
                f"{name}: values must be all numbers or all of true, false, none, got {text!r}"
            )
        if len(set(words)) < len(words):
            raise argparse.ArgumentTypeError(f"{name}: values must be distinct, got {text!r}")
        return name, [_SWITCHES[w] for w in words]
    out: list = []
    for v in values.split(","):
        v = v.strip()
        num = parse_float(v)
        if num is None:
            raise argparse.ArgumentTypeError(f"{name}: not a number: {v!r} in {text!r}")
        if not math.isfinite(num):
            raise argparse.ArgumentTypeError(f"{name}: values must be finite, got {v!r}")
        whole = parse_int(v)  # ASCII digits only: "٣" and "1_0" were refused above
        out.append(num if whole is None else whole)
    dupes = sorted({v for v in out if out.count(v) > 1})
    if dupes:
        raise argparse.ArgumentTypeError(f"{name}: values must be distinct, got {dupes} twice")
    return name, out


def scale_conflict(first: str, second: str) -> str | None:
    """Why the axes ``first`` and ``second`` cannot be swept together, or None.

    ``<name>_scale`` sets ``<name>`` (a multiple of its default): with ``<name>`` on the
    other axis, one would silently override the other.
    """
    for scale, other in ((first, second), (second, first)):
        if scale == f"{other}_scale":
            return (
                f"{scale} sets {other} (a multiple of its default), which the other axis sets "
                f"too: sweep one of {other} and {scale}"
            )
    return None


def parameter_defaults(cls: type) -> dict[str, Any]:
    """The parameters a grid may set on ``cls``, with their defaults.

    Its constructor's named parameters (but the scenario), and for a controller configured
    by a settings object (``mpc.CEC``, ``mpc.NLP``), that object's fields, which the
    constructor takes as keywords.
    """
    out = {
        name: (None if p.default is inspect.Parameter.empty else p.default)
        for name, p in inspect.signature(cls).parameters.items()
        if name not in ("scenario", "settings")
        and p.kind not in (inspect.Parameter.VAR_KEYWORD, inspect.Parameter.VAR_POSITIONAL)
    }
    import mpc

    settings_cls = {mpc.CEC: mpc.CECSettings, mpc.NLP: mpc.NLPSettings}.get(cls)
    if settings_cls is not None:
        out.update(settings_cls().as_dict())  # every field flat, as the constructor takes them
    return out


def resolve_params(cls: type, params: dict) -> dict:
    """Turn ``<name>_scale`` entries into scaled copies of ``cls``'s default ``<name>``."""
    defaults = parameter_defaults(cls)
    out = {}
    for key, value in params.items():
        if key.endswith("_scale"):
            base_name = key[: -len("_scale")]
            if base_name not in defaults:
                raise ValueError(f"{cls.__name__} has no parameter {base_name!r} to scale")
            base = defaults[base_name]
            if base is None or isinstance(base, str):
                raise ValueError(f"{cls.__name__}.{base_name} has no numeric default to scale")
            with np.errstate(over="ignore"):  # an overflow to inf: refused by the controller
                out[base_name] = value * np.asarray(base, dtype=float)
        else:
            if key not in defaults:
                raise ValueError(
                    f"{cls.__name__} has no parameter {key!r}; it has {sorted(defaults)}"
                )
            out[key] = value
    return out


def grid_factories(
    cls: type,
    scenario: sim.Scenario,
    axes: list[tuple[str, list]],
    defaults: dict[str, Any] | None = None,
) -> dict[str, tuple[dict, Callable]]:
    """Label to (grid point, picklable factory) for every point of the two-axis grid.

    ``defaults`` are keyword options of every point (the catalogue's, e.g. ``solver``),
    overridden by the grid. Each factory is called once here, so that a value the
    controller refuses raises now (a ValueError naming ``--grid``, the point and the
    controller's message).
    """
    (n1, v1), (n2, v2) = axes
    out = {}
    for a, b in itertools.product(v1, v2):
        point = {n1: a, n2: b}
        label = f"{n1}={a}, {n2}={b}"
        with blame("--grid", label):
            make = partial(cls, scenario, **{**(defaults or {}), **resolve_params(cls, point)})
            make()
        out[label] = (point, make)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--controller",
        type=controller_name(_not_sweepable(), "it has no constructor parameters to sweep"),
        default="cec",
        help="a controller of sim.lab.controllers: cec (default), nlp, p, or a CEC backend name",
    )
    parser.add_argument(
        "--grid",
        type=parse_axis,
        action="append",
        help="an axis name=v1,v2,... of numbers, or of true, false, none for a switch (give "
        "exactly two; defaults depend on --controller)",
    )
    add_seeds_option(parser, 10, "noise seeds 0..N-1 (default 10)")
    add_steps_option(parser)
    parser.add_argument("--workers", type=parse_workers, default=None, help="1, an int, or 'ray'")
    parser.add_argument("--out", type=output_dir_for(OUTPUTS), required=True, help="output folder")
    add_scenario_argument(parser)
    args = parser.parse_args(argv)
    cls = controller_class(args.controller)
    if args.grid is None and default_grid(cls) is None:
        parser.error(f"argument --grid: give two axes for --controller {args.controller}")
    axes = args.grid or [parse_axis(t) for t in default_grid(cls)]
    if len(axes) != 2:
        parser.error(f"argument --grid: give exactly two axes, got {len(axes)}")
    if axes[0][0] == axes[1][0]:
        parser.error(f"argument --grid: the two axes must differ, got {axes[0][0]!r} twice")
    if message := scale_conflict(axes[0][0], axes[1][0]):
        parser.error(f"argument --grid: {message}")
    scenario = scenario_from_args(args)
    grid = grid_factories(cls, scenario, axes, controller_defaults(args.controller))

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
                "diagnostics": ev.diagnostics,
            }
        )
    table = sim.markdown_table(evs)
    print(table)
    best = min(cells, key=lambda c: (c["collision_rate"], c["error_trans"]["mean"]))
    print(f"best (fewest collisions, then lowest mean error_trans): {best['label']}")

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    title = f"{cls.__name__} on {scenario.name}: {args.seeds} seeds x {scenario.steps} steps"
    sim.plot.plot_grid(axes, error, rate, title).savefig(out / "sweep.png", dpi=110)
    payload = {
        "controller": args.controller,
        "scenario": scenario.name,
        "scenario_fingerprint": scenario.fingerprint(),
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
    (out / "sweep.json").write_text(json.dumps(jsonable(payload), indent=1) + "\n")
    (out / "sweep.md").write_text(f"{title}\n\n{table}")
    print(f"saved {out}/{', '.join(OUTPUTS)}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
