"""Benchmark of ``mpc.CEC``: time per control step and tracking errors, per QP backend.

Speed (default): runs the CEC with its defaults on ``--scenario`` (default: the course)
for a few noise seeds with every available backend (the OSQP fast path, each installed
qpsolvers solver, and the cvxpy reference), prints a markdown table of the per-step time
(median, p95, p99, max over all steps of all seeds, the whole control call included) and
the mean errors, and writes it as JSON::

    python benchmarks/bench_cec.py --seeds 3 --out benchmarks/results/cec.json

Quality (``--quality``): the 100-seed check of the issue's targets on every built-in
scenario of the registry (``sim.make_scenario``: course, course-noise2x, circle and
lemniscate with obstacles on their paths, slalom, narrow-gap, waypoints-lab), or only on
``--scenario``, with the OSQP defaults, over ``--seeds`` seeds in ``--workers`` processes::

    python benchmarks/bench_cec.py --quality --seeds 100 --out benchmarks/results/cec_quality.json

Not a test: absolute times depend on the machine and its load.
"""

from __future__ import annotations

import sys
from functools import partial
from pathlib import Path

import numpy as np

import sim
from sim.lab.cli import (
    ArgumentParser,
    add_scenario_argument,
    add_seeds_option,
    add_steps_option,
    output_file,
    parse_processes,
    refuse_repeated,
    run_main,
)
from sim.lab.evaluation import mean_spread_cell, table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, publish, results_json

METRICS = ("error_trans", "error_rot", "course_error_trans", "course_error_rot")


#: Every registered built-in (:func:`sim.list_scenarios`).
QUALITY_SCENARIOS = tuple(sim.list_scenarios())


def quality_scenarios(names=QUALITY_SCENARIOS) -> dict[str, sim.Scenario]:
    """The scenarios of the quality check, by name (or file), from the registry."""
    return {name: sim.make_scenario(name) for name in names}


def _count(result: sim.Result, key: str, values: tuple[str, ...]) -> float:
    return float(np.isin(np.asarray(result.info[key]), values).sum())


def fallbacks(result: sim.Result) -> float:
    """Steps of a run whose control came from a plan fallback (shifted, stop, escape,
    slowed)."""
    return _count(result, "fallback", ("shifted", "stop", "escape", "slowed"))


def rescues(result: sim.Result) -> float:
    """Steps of a run whose QP was re-solved by the rescue solver."""
    return float(np.count_nonzero(np.asarray(result.info["rescued"])))


def risk_spent(result: sim.Result) -> float:
    """The controller's own account at the end of the run, Σ_k of the executed steps'
    collision bounds (its mean over runs bounds the per-run collision probability)."""
    return float(np.asarray(result.info["risk_spent"])[-1])


#: The extra per-run metrics, from the controller's diagnostics (``sim.Result.info``).
EXTRA_METRICS = {"fallbacks": fallbacks, "rescues": rescues, "risk_spent": risk_spent}


def evaluate(
    scenario: sim.Scenario,
    solver: str,
    seeds: int,
    steps: int | None,
    workers: int = 1,
) -> sim.Evaluation:
    """``mpc.CEC(scenario, solver=solver)`` over seeds 0 .. seeds-1 with ``sim.evaluate``."""
    import mpc

    if steps is not None:
        scenario = scenario.replace(steps=steps)
    return sim.evaluate(
        partial(mpc.CEC, scenario, solver=solver),
        scenario,
        seeds=range(seeds),
        workers=workers,
        name=solver,
        metrics=EXTRA_METRICS,
    )


def speed(seeds: int, steps: int | None, solvers: list[str], scenario: str = "course") -> dict:
    """Per-backend timing and errors on ``scenario``, in this process, seeds 0 .. seeds-1."""
    rows = {}
    sc = sim.make_scenario(scenario)
    for solver in solvers:
        ev = evaluate(sc, solver, seeds, steps, workers=1)
        stats = ev.stats
        rows[solver] = {
            "runs": ev.n_runs,
            "steps": int(ev.step_ms.size),
            **{k: ev.timing[k] for k in ("median_ms", "p95_ms", "p99_ms", "max_ms")},
            **{m: stats[m].mean for m in METRICS},
            "collisions": int(ev.values("collisions").sum()),
            "fallbacks": int(ev.values("fallbacks").sum()),
            "rescue_fraction": float(ev.diagnostics.get("rescued", 0.0)),
            "inaccurate_fraction": float(ev.diagnostics.get("inaccurate", 0.0)),
            "wall_s": ev.wall_time_s,
        }
        print(f"  {solver}: median {rows[solver]['median_ms']:.3f} ms", file=sys.stderr)
    return rows


def quality(
    seeds: int, steps: int | None, workers: int, solver: str, names=QUALITY_SCENARIOS
) -> dict:
    """The 100-seed check: per scenario, mean/std of the errors and collision counts."""
    out = {}
    for name, scenario in quality_scenarios(names).items():
        ev = evaluate(scenario, solver, seeds, steps, workers=workers)
        stats = ev.stats
        row: dict = {"runs": ev.n_runs}
        for m in METRICS:
            row[m] = {"mean": stats[m].mean, "std": stats[m].std}
        collisions = ev.values("collisions")
        clearance = ev.values("min_clearance")
        row["collisions_total"] = int(collisions.sum())
        row["runs_with_collision"] = int(np.count_nonzero(collisions))
        row["min_clearance"] = float(clearance.min())
        row["fallbacks"] = int(ev.values("fallbacks").sum())
        row["rescue_fraction"] = float(ev.diagnostics.get("rescued", 0.0))
        row["inaccurate_fraction"] = float(ev.diagnostics.get("inaccurate", 0.0))
        row["clipped"] = int(ev.values("clipped").sum())
        row["min_clearance_q001"] = float(np.quantile(clearance, 0.001))
        row["min_clearance_q01"] = float(np.quantile(clearance, 0.01))
        row["risk_bound_per_run"] = float(ev.values("risk_spent").mean())
        row["mean_sqp_iterations"] = float(ev.diagnostics.get("sqp_iterations", np.nan))
        row["median_ms"] = ev.timing["median_ms"]
        row["p99_ms"] = ev.timing["p99_ms"]
        row["wall_s"] = ev.wall_time_s
        out[name] = row
        print(f"  {name}: done in {row['wall_s']:.1f} s", file=sys.stderr)
    return out


SPEED_COLUMNS = (
    "backend", "median ms", "p95 ms", "p99 ms", "max ms", "error_trans", "error_rot",
    "course_error_trans", "course_error_rot", "collisions", "rescued", "inaccurate used",
    "fallbacks",
)  # fmt: skip


def speed_table(rows: dict) -> str:
    cells = [
        [
            name,
            f"{r['median_ms']:.3f}",
            f"{r['p95_ms']:.3f}",
            f"{r['p99_ms']:.3f}",
            f"{r['max_ms']:.2f}",
            f"{r['error_trans']:.2f}",
            f"{r['error_rot']:.2f}",
            f"{r['course_error_trans']:.2f}",
            f"{r['course_error_rot']:.2f}",
            r["collisions"],
            f"{100 * r['rescue_fraction']:.1f}%",
            f"{100 * r['inaccurate_fraction']:.1f}%",
            r["fallbacks"],
        ]
        for name, r in rows.items()
    ]
    return table(cells, SPEED_COLUMNS)


QUALITY_COLUMNS = (
    "scenario", "runs", *(f"{m} (mean ± std)" for m in METRICS), "collisions (runs)",
    "min clearance m", "risk bound per run", "median ms", "p99 ms", "rescued",
    "inaccurate used", "plan fallbacks",
)  # fmt: skip


def quality_table(rows: dict) -> str:
    cells = [
        [
            name,
            r["runs"],
            *(mean_spread_cell(r[m]["mean"], r[m]["std"], 2) for m in METRICS),
            f"{r['collisions_total']} ({r['runs_with_collision']})",
            f"{r['min_clearance']:.3f}",
            f"{r['risk_bound_per_run']:.1e}",
            f"{r['median_ms']:.3f}",
            f"{r['p99_ms']:.3f}",
            f"{100 * r['rescue_fraction']:.1f}%",
            f"{100 * r['inaccurate_fraction']:.1f}%",
            r["fallbacks"],
        ]
        for name, r in rows.items()
    ]
    return table(cells, QUALITY_COLUMNS)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    add_seeds_option(parser, 3, "noise seeds 0 .. SEEDS-1 (default 3)")
    add_steps_option(parser, "steps per run (default all)")
    parser.add_argument(
        "--out",
        type=output_file(["json"]),
        default=None,
        help="JSON output (default benchmarks/results/cec.json; cec_quality.json with --quality)",
    )
    parser.add_argument(
        "--solvers",
        nargs="+",
        default=None,
        metavar="SOLVER",
        help="distinct backends to time (default: all of mpc.available_solvers())",
    )
    parser.add_argument("--quality", action="store_true", help="run the quality check instead")
    parser.add_argument(
        "--workers", type=parse_processes, default=None, help="processes for --quality (default 2)"
    )
    parser.add_argument("--solver", default=None, help="backend for --quality (default osqp)")
    add_scenario_argument(parser, default=None)
    args = parser.parse_args(argv)
    if args.quality and args.solvers is not None:
        parser.error("argument --solvers: not used with --quality (use --solver)")
    refuse_repeated(parser, args, ["--solvers"])
    for option in ("solver", "workers"):
        if not args.quality and getattr(args, option) is not None:
            parser.error(f"argument --{option}: only used with --quality")
    args.solver = args.solver or "osqp"
    args.workers = args.workers or 2
    import mpc

    if args.quality:
        if args.solver not in mpc.available_solvers():
            parser.error(
                f"argument --solver: {args.solver!r} is not one of {mpc.available_solvers()}"
            )
        out = results_json(args.out, "cec_quality.json")
        names = QUALITY_SCENARIOS if args.scenario is None else (args.scenario,)
        rows = quality(args.seeds, args.steps, args.workers, args.solver, names)
        text = quality_table(rows)
        scenario = list(names)
    else:
        solvers = args.solvers or mpc.available_solvers()
        unknown = sorted(set(solvers) - set(mpc.available_solvers()))
        if unknown:
            parser.error(
                f"argument --solvers: unknown {unknown}; available: {mpc.available_solvers()}"
            )
        out = results_json(args.out, "cec.json")
        # the fast path first, the cvxpy reference last
        solvers = sorted(solvers, key=lambda s: (s != "osqp", s == "cvxpy", s))
        scenario = args.scenario or "course"
        rows = speed(args.seeds, args.steps, solvers, scenario)
        text = speed_table(rows)
    return publish(
        out,
        text,
        rows,
        machine(),
        mode="quality" if args.quality else "speed",
        scenario=scenario,
        seeds=args.seeds,
        steps=args.steps,
    )


if __name__ == "__main__":
    sys.exit(run_main(main))
