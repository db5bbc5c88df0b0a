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

import argparse
import json
import os
import platform
import sys
import time
from multiprocessing import Pool

import numpy as np

import mpc
import sim
from sim.cli import add_scenario_argument, parse_steps

METRICS = ("error_trans", "error_rot", "course_error_trans", "course_error_rot")


QUALITY_SCENARIOS = (
    "course",
    "course-noise2x",
    "circle",
    "lemniscate",
    "slalom",
    "narrow-gap",
    "waypoints-lab",
)


def quality_scenarios(names=QUALITY_SCENARIOS) -> dict[str, sim.Scenario]:
    """The scenarios of the quality check, by name (or file), from the registry."""
    return {name: sim.make_scenario(name) for name in names}


def _run(args: tuple[str, str, int, int | None]) -> dict:
    scenario_name, solver, seed, steps = args
    scenario = sim.make_scenario(scenario_name)
    if steps is not None:
        scenario = scenario.replace(steps=steps)
    controller = mpc.CEC(scenario, solver=solver)
    fallbacks = 0
    rescues = 0
    sqp = []

    class Counting:
        def reset(self) -> None:
            controller.reset()

        def __call__(self, k: int, x: np.ndarray) -> np.ndarray:
            nonlocal fallbacks, rescues
            u = controller(k, x)
            rescues += controller.plan.fallback == "rescue"
            fallbacks += controller.plan.fallback in ("shifted", "stop")
            sqp.append(controller.plan.sqp_iterations)
            return u

    result = sim.simulate(Counting(), scenario, seed=seed)
    out = result.summary()
    out["fallbacks"] = fallbacks
    out["rescues"] = rescues
    out["mean_sqp_iterations"] = float(np.mean(sqp))
    # the controller's own account: Σ_k of the executed steps' collision bounds, whose
    # mean over runs bounds the per-run collision probability (mpc.CEC's docstring)
    out["risk_spent"] = float(controller.risk_spent)
    out["step_ms"] = (result.step_times * 1e3).tolist()
    return out


def _pool_map(args: list, workers: int) -> list[dict]:
    if workers <= 1:
        return [_run(a) for a in args]
    with Pool(workers) as pool:
        return pool.map(_run, args)


def _machine() -> dict:
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def speed(seeds: int, steps: int | None, solvers: list[str], scenario: str = "course") -> dict:
    """Per-backend timing and errors on ``scenario``, one process, seeds 0 .. seeds-1."""
    rows = {}
    for solver in solvers:
        t0 = time.perf_counter()
        runs = [_run((scenario, solver, seed, steps)) for seed in range(seeds)]
        ms = np.concatenate([r["step_ms"] for r in runs])
        rows[solver] = {
            "runs": len(runs),
            "steps": int(ms.size),
            "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)),
            "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()),
            **{m: float(np.mean([r[m] for r in runs])) for m in METRICS},
            "collisions": int(sum(r["collisions"] for r in runs)),
            "fallbacks": int(sum(r["fallbacks"] for r in runs)),
            "rescue_fraction": float(sum(r["rescues"] for r in runs) / ms.size),
            "wall_s": time.perf_counter() - t0,
        }
        print(f"  {solver}: median {rows[solver]['median_ms']:.3f} ms", file=sys.stderr)
    return rows


def quality(
    seeds: int, steps: int | None, workers: int, solver: str, names=QUALITY_SCENARIOS
) -> dict:
    """The 100-seed check: per scenario, mean/std of the errors and collision counts."""
    out = {}
    for name in quality_scenarios(names):
        t0 = time.perf_counter()
        runs = _pool_map([(name, solver, s, steps) for s in range(seeds)], workers)
        row: dict = {"runs": len(runs)}
        for m in METRICS:
            values = np.array([r[m] for r in runs])
            row[m] = {"mean": float(values.mean()), "std": float(values.std())}
        row["collisions_total"] = int(sum(r["collisions"] for r in runs))
        row["runs_with_collision"] = int(sum(r["collisions"] > 0 for r in runs))
        row["min_clearance"] = float(min(r["min_clearance"] for r in runs))
        row["fallbacks"] = int(sum(r["fallbacks"] for r in runs))
        row["rescue_fraction"] = float(
            sum(r["rescues"] for r in runs) / (len(runs) * runs[0]["steps"])
        )
        row["clipped"] = int(sum(r["clipped"] for r in runs))
        clearance = np.array([r["min_clearance"] for r in runs])
        row["min_clearance_q001"] = float(np.quantile(clearance, 0.001))
        row["min_clearance_q01"] = float(np.quantile(clearance, 0.01))
        row["risk_bound_per_run"] = float(np.mean([r["risk_spent"] for r in runs]))
        row["mean_sqp_iterations"] = float(np.mean([r["mean_sqp_iterations"] for r in runs]))
        ms = np.concatenate([r["step_ms"] for r in runs])
        row["median_ms"] = float(np.median(ms))
        row["p99_ms"] = float(np.percentile(ms, 99))
        row["wall_s"] = time.perf_counter() - t0
        out[name] = row
        print(f"  {name}: done in {row['wall_s']:.1f} s", file=sys.stderr)
    return out


def speed_table(rows: dict) -> str:
    lines = [
        "| backend | median ms | p95 ms | p99 ms | max ms | error_trans | error_rot "
        "| course_error_trans | course_error_rot | collisions | rescued | fallbacks |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['median_ms']:.3f} | {r['p95_ms']:.3f} | {r['p99_ms']:.3f} "
            f"| {r['max_ms']:.2f} | {r['error_trans']:.2f} | {r['error_rot']:.2f} "
            f"| {r['course_error_trans']:.2f} | {r['course_error_rot']:.2f} "
            f"| {r['collisions']} | {100 * r['rescue_fraction']:.1f}% | {r['fallbacks']} |"
        )
    return "\n".join(lines)


def quality_table(rows: dict) -> str:
    lines = [
        "| scenario | runs | error_trans | error_rot | course_error_trans | course_error_rot "
        "| collisions (runs) | min clearance m | risk bound per run | rescued QPs "
        "| plan fallbacks |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in rows.items():
        cells = " | ".join(f"{r[m]['mean']:.2f} ± {r[m]['std']:.2f}" for m in METRICS)
        lines.append(
            f"| {name} | {r['runs']} | {cells} | {r['collisions_total']} "
            f"({r['runs_with_collision']}) | {r['min_clearance']:.3f} "
            f"| {r['risk_bound_per_run']:.1e} "
            f"| {100 * r['rescue_fraction']:.1f}% | {r['fallbacks']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="noise seeds 0 .. SEEDS-1")
    parser.add_argument(
        "--steps", type=parse_steps, default=None, help="steps per run (default all)"
    )
    parser.add_argument("--out", default=None, help="JSON output path")
    parser.add_argument(
        "--solvers",
        nargs="*",
        default=None,
        help="backends to time (default: all of mpc.available_solvers())",
    )
    parser.add_argument("--quality", action="store_true", help="run the quality check instead")
    parser.add_argument("--workers", type=int, default=2, help="processes for --quality")
    parser.add_argument("--solver", default="osqp", help="backend for --quality")
    add_scenario_argument(parser, default=None)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")

    if args.quality:
        names = QUALITY_SCENARIOS if args.scenario is None else (args.scenario,)
        rows = quality(args.seeds, args.steps, args.workers, args.solver, names)
        table = quality_table(rows)
        out = args.out or "benchmarks/results/cec_quality.json"
    else:
        solvers = args.solvers or mpc.available_solvers()
        unknown = sorted(set(solvers) - set(mpc.available_solvers()))
        if unknown:
            parser.error(f"unknown solvers {unknown}; available: {mpc.available_solvers()}")
        # the fast path first, the cvxpy reference last
        solvers = sorted(solvers, key=lambda s: (s != "osqp", s == "cvxpy", s))
        rows = speed(args.seeds, args.steps, solvers, args.scenario or "course")
        table = speed_table(rows)
        out = args.out or "benchmarks/results/cec.json"
    print(table)
    payload = {
        "mode": "quality" if args.quality else "speed",
        "scenario": args.scenario,
        "seeds": args.seeds,
        "steps": args.steps,
        "machine": _machine(),
        "results": rows,
        "table": table,
    }
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as fh:
        json.dump(payload, fh, indent=2)
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
