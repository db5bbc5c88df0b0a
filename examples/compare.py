"""Compare the controllers on the course over many noise seeds.

Runs each available controller — p (the starter's P controller), sqp (``mpc.CEC``), cvxpy
(``mpc.CEC(solver="cvxpy")``), gpi (``gpi.solve``) and nlp (``mpc.NLP``, CasADi + IPOPT) —
on the same noise seeds through :func:`sim.evaluate_many`, prints a markdown table, and saves
a box plot of the errors, a bar chart of the time per control step, the table, JSON and the
per-seed CSV in ``--out``. Controllers that cannot be built here are skipped with a reason.

Examples
--------
    python examples/compare.py --seeds 100 --workers 2
    python examples/compare.py --controllers p,nlp --seeds 10 --steps 120 --out /tmp/cmp
    RAY_ADDRESS=auto python examples/compare.py --seeds 1000 --workers ray
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import os
import platform
import sys
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import sim
from sim.cli import course_scenario, parse_steps, parse_workers

CONTROLLERS = ("p", "sqp", "cvxpy", "gpi", "nlp")
ERROR_METRICS = ("error_trans", "course_error_trans", "error_rot", "course_error_rot")


class NotAvailable(Exception):
    """The controller cannot be built here (not written yet, or a dependency is missing)."""


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def _cec_factory(scenario: sim.Scenario, **kwargs) -> Callable:
    try:
        import mpc
    except Exception as exc:
        raise NotAvailable(f"the mpc package cannot be imported ({_one_line(exc)})") from None
    cec = getattr(mpc, "CEC", None)
    if cec is None:
        raise NotAvailable("mpc.CEC (the sequential-QP CEC) is not built yet")
    try:
        cec(scenario, **kwargs)(0, np.asarray(scenario.x0, dtype=float))  # probe once
    except Exception as exc:
        raise NotAvailable(f"mpc.CEC(scenario, **{kwargs}) failed: {_one_line(exc)}") from None
    return partial(cec, scenario, **kwargs)


def _nlp_factory(scenario: sim.Scenario) -> Callable:
    try:
        from mpc.nlp import NLP
    except Exception as exc:
        raise NotAvailable(f"mpc.nlp cannot be imported ({_one_line(exc)})") from None
    try:
        NLP(scenario, horizon=1)
    except ImportError as exc:
        raise NotAvailable(_one_line(exc)) from None
    return partial(NLP, scenario)


def _gpi_factory(
    scenario: sim.Scenario, policy_file: Path | None, no_cache: bool = False
) -> Callable:
    try:
        import gpi
    except Exception as exc:
        raise NotAvailable(f"the gpi package cannot be imported ({_one_line(exc)})") from None
    if not hasattr(gpi, "solve_cached"):
        raise NotAvailable("gpi.solve (generalized policy iteration) not built yet")
    try:
        policy, path, loaded = gpi.solve_cached(scenario, path=policy_file, use_cache=not no_cache)
    except Exception as exc:
        raise NotAvailable(f"gpi.solve failed: {_one_line(exc)}") from None
    if path is None:  # --no-cache: each worker gets a copy of the solved policy
        print("gpi: solved the policy (not cached)", file=sys.stderr)
        return partial(copy.deepcopy, policy)
    how = "using the cached policy" if loaded else "solved and saved the policy to"
    print(f"gpi: {how} {path}", file=sys.stderr)
    return partial(gpi.Policy.load, path, scenario)


def build_factories(
    names: list[str],
    scenario: sim.Scenario,
    policy_file: Path | None = None,
    no_cache: bool = False,
) -> tuple[dict[str, Callable], dict[str, str]]:
    """Picklable controller factories for the available ``names``, and why others are not.

    Returns
    -------
    factories : dict
        Label to ``make_controller`` (a functools.partial, so it works with processes).
    skipped : dict
        Label to a one-line reason.
    """
    factories: dict[str, Callable] = {}
    skipped: dict[str, str] = {}
    for name in names:
        try:
            if name == "p":
                factories[name] = partial(sim.PController, scenario)
            elif name == "sqp":
                factories[name] = _cec_factory(scenario)
            elif name == "cvxpy":
                factories[name] = _cec_factory(scenario, solver="cvxpy")
            elif name == "gpi":
                factories[name] = _gpi_factory(scenario, policy_file, no_cache)
            elif name == "nlp":
                factories[name] = _nlp_factory(scenario)
            else:
                raise NotAvailable(f"unknown controller, expected one of {CONTROLLERS}")
        except NotAvailable as exc:
            skipped[name] = str(exc)
    return factories, skipped


def plot_errors(evaluations: dict[str, sim.Evaluation], path: Path) -> Path:
    """Box plots of the per-seed errors of each controller, one panel per error metric."""
    fig = Figure(figsize=(4.0 * len(ERROR_METRICS), 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(ERROR_METRICS))
    labels = list(evaluations)
    for ax, metric in zip(axes, ERROR_METRICS):
        data = [evaluations[name].values(metric) for name in labels]
        ax.boxplot(data, tick_labels=labels, showmeans=True)
        ax.set_title(metric)
        ax.grid(axis="y", alpha=0.3)
    n = {ev.n_runs for ev in evaluations.values()}
    fig.suptitle(f"errors over {'/'.join(map(str, sorted(n)))} noise seeds (box: quartiles)")
    fig.savefig(path, dpi=110)
    return path


def plot_timing(evaluations: dict[str, sim.Evaluation], path: Path) -> Path:
    """Bars of the median ms per control step, with the p95 and p99 marked (log scale)."""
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
    fig.savefig(path, dpi=110)
    return path


def write_csv(evaluations: dict[str, sim.Evaluation], path: Path) -> Path:
    """All controllers' per-seed summaries in one CSV."""
    rows = [{"controller": name, **run} for name, ev in evaluations.items() for run in ev.runs]
    columns = list(dict.fromkeys(key for row in rows for key in row))
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--controllers",
        default=",".join(CONTROLLERS),
        help=f"comma-separated subset of {','.join(CONTROLLERS)} (default: all)",
    )
    parser.add_argument("--seeds", type=int, default=20, help="noise seeds 0..N-1 (default 20)")
    parser.add_argument(
        "--steps", type=parse_steps, default=None, help="control steps (default 240)"
    )
    parser.add_argument(
        "--workers", type=parse_workers, default=None, help="1 (default), an int, or 'ray'"
    )
    parser.add_argument("--out", type=Path, default=Path("compare_out"), help="output folder")
    parser.add_argument("--policy-file", type=Path, help="GPI policy cache (.npz)")
    parser.add_argument(
        "--no-cache", action="store_true", help="solve the GPI policy without the file cache"
    )
    parser.add_argument(
        "--cvxpy-seeds",
        type=int,
        default=5,
        help="cvxpy (the readable reference, about 100x slower) runs on the first N seeds "
        "only (default 5)",
    )
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]

    scenario = course_scenario(args.steps)

    factories, skipped = build_factories(names, scenario, args.policy_file, args.no_cache)
    for name, reason in skipped.items():
        print(f"skipped {name}: {reason}", file=sys.stderr)
    if not factories:
        print("no controller available", file=sys.stderr)
        return 2

    slow = {n: f for n, f in factories.items() if n == "cvxpy"}
    fast = {n: f for n, f in factories.items() if n not in slow}
    done = {}
    if fast:
        done.update(sim.evaluate_many(fast, scenario, range(args.seeds), workers=args.workers))
    if slow:
        n_slow = max(1, min(args.cvxpy_seeds, args.seeds))
        done.update(sim.evaluate_many(slow, scenario, range(n_slow), workers=args.workers))
    evaluations = {name: done[name] for name in factories}
    table = sim.markdown_table(evaluations)
    machine = (
        f"{platform.node()} ({platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}); workers={args.workers or 1}; "
        f"{args.seeds} seeds x {scenario.steps} steps"
    )
    print(table)
    print(machine)
    for name, reason in skipped.items():
        print(f"- skipped {name}: {reason}")

    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "compare.md").write_text(
        table + "\n" + machine + "\n" + "".join(f"- skipped {n}: {r}\n" for n, r in skipped.items())
    )
    payload = {
        "machine": machine,
        "skipped": skipped,
        "evaluations": {name: ev.to_dict() for name, ev in evaluations.items()},
    }
    (args.out / "compare.json").write_text(json.dumps(payload, indent=1) + "\n")
    write_csv(evaluations, args.out / "compare.csv")
    plot_errors(evaluations, args.out / "errors.png")
    plot_timing(evaluations, args.out / "ms_per_step.png")
    print(f"saved {args.out}/compare.md, compare.json, compare.csv, errors.png, ms_per_step.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
