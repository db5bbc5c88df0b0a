"""Benchmark of gpi: build and solve times, memory, throughput, MDP toolboxes, closed loop.

Each measurement runs in a fresh subprocess so that its peak RSS (``ru_maxrss``) is its
own. Prints markdown tables and writes JSON to ``benchmarks/results/``.

Examples
--------
    python benchmarks/bench_gpi.py                       # small + default grids, toolboxes
    python benchmarks/bench_gpi.py --no-compare --repeat 3
    python benchmarks/bench_gpi.py --grids default fine fine-u --no-compare
    python benchmarks/bench_gpi.py --grids fine --ray 1 2 --no-compare   # Ray speedup
    python benchmarks/bench_gpi.py --closed-loop --grids default fine --seeds 10 --workers 2
    python benchmarks/bench_gpi.py --closed-loop --scenario slalom --seeds 20

The targets of issue 11 (:data:`TARGETS`) are checked in the solve table's last column.

The toolboxes (mdptoolbox-hiive, mdpsolver) are optional: missing ones are reported as
skipped. They get the same MDP materialised as full sparse matrices over all
``n_t * N`` states (one per control), costs as negative rewards, and ``forbid_unsafe=False``
so that every cost is finite.
"""

from __future__ import annotations

import argparse
import functools
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import sim
from sim.lab.cli import (
    ArgumentParser,
    UsageError,
    add_scenario_argument,
    add_seeds_option,
    blame_policy_file,
    check_output_file,
    float_in,
    int_in,
    json_file,
    parse_processes,
    policy_file,
    refuse_repeated,
    refuse_unused,
    run_main,
)
from sim.lab.evaluation import table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, defaults, machine, write_json

#: Largest ``--timeout`` (s, 11.6 days) and ``--memory-gb`` (1 PB): beyond, the numbers
#: overflow what subprocess and setrlimit take.
MAX_TIMEOUT_S = 1e6
MAX_MEMORY_GB = 1e6

GRIDS = {
    "micro": {"n_x": 5, "n_y": 5, "n_theta": 6, "n_v": 2, "n_w": 3},
    "tiny": {"n_x": 7, "n_y": 7, "n_theta": 8, "n_v": 3, "n_w": 5},
    "small": "small",
    "medium": {"n_x": 15, "n_y": 15, "n_theta": 16, "n_v": 4, "n_w": 7},
    "default": "default",
    "31x31x36": {"n_x": 31, "n_y": 31, "n_theta": 36},
    # issue 11: 41 x 41 x 48 x 100 slices = 8.07 M states, 66 and 231 controls
    "fine": {"n_x": 41, "n_y": 41, "n_theta": 48},
    "fine-u": {"n_x": 41, "n_y": 41, "n_theta": 48, "n_v": 11, "n_w": 21},
}
# issue 11's targets on the 2-core machine: build + solve seconds, peak RSS MB, residual
TARGETS = {
    "default": {"total_s": 3.0, "peak_rss_mb": 800.0},
    "fine": {"total_s": 60.0, "peak_rss_mb": 4000.0, "residual": 1e-4},
    "fine-u": {"peak_rss_mb": 6000.0},
}
# materialised full matrices beyond this many bytes are not attempted (the toolboxes break)
TOOLBOX_BYTES_LIMIT = 3e9
# mdpsolver takes nested Python lists: beyond this many stored probabilities it is skipped
MDPSOLVER_ENTRIES_LIMIT = 2e7


def _grid(name: str):
    import gpi

    spec = GRIDS[name]
    if spec == "small":
        return gpi.Grid.small()
    if spec == "default":
        return gpi.Grid.default()
    return gpi.Grid(**spec)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


# ---------------------------------------------------------------- child: solve


def child_solve(
    scenario_name: str, grid_name: str, eval_sweeps: int, tol: float, ray_workers: int = 0
) -> dict:
    """Build and solve one grid in this (fresh) process; ``ray_workers > 0`` uses Ray actors."""
    import gpi
    import sim

    scenario = sim.make_scenario(scenario_name)
    grid = _grid(grid_name)
    if ray_workers:
        import os

        # Ray starts its workers at niceness 15; on a shared machine they then get only
        # what the other processes leave, so the comparison with one process would be
        # one of priorities, not of work. Equal priority unless the caller set it.
        os.environ.setdefault("RAY_worker_niceness", "0")
        cpu0 = time.process_time()
        policy = gpi.solve(
            scenario, grid, tol=tol, eval_sweeps=eval_sweeps, backend="ray",
            workers=ray_workers, progress=False,
        )  # fmt: skip
        result, values = policy.result, policy.values
        build_time = result.build_time
        rss_build = float("nan")
        cpu_s = float("nan")  # the work is in the actors' processes
        nnz = nbytes = None
        del cpu0
    else:
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        mdp = gpi.build(scenario, grid)
        build_time = time.perf_counter() - t0
        rss_build = _peak_rss_mb()
        values, _, result = gpi.solve_mdp(mdp, tol=tol, eval_sweeps=eval_sweeps)
        cpu_s = time.process_time() - cpu0
        nnz, nbytes = mdp.nnz, mdp.nbytes / 1e6
    # the greedy sweep is the first of each iteration (its time includes the residual check)
    greedy_times = result.sweep_times[::eval_sweeps]
    n_states, n_controls = result.n_states, result.n_controls
    pairs = n_states * n_controls
    return {
        "grid": grid_name,
        "backend": result.backend,
        "workers": result.workers,
        "shape": [scenario.period, *grid.slice_shape],
        "states": n_states,
        "controls": n_controls,
        "nnz_factors": nnz,
        "factors_mb": nbytes,
        "build_s": build_time,
        "solve_s": result.solve_time,
        "total_s": build_time + result.solve_time,
        "cpu_s": cpu_s,
        "iterations": result.nit,
        "sweeps": result.nsweeps,
        "eval_sweeps": eval_sweeps,
        "greedy_sweep_s": float(np.mean(greedy_times)),
        "sweep_s_all": [float(s) for s in result.sweep_times],
        "residual": result.residual,
        "residuals": result.residuals,
        "converged": bool(result.success),
        "pairs_per_s": pairs / float(np.mean(greedy_times)),
        "peak_rss_build_mb": rss_build,
        "peak_rss_mb": _peak_rss_mb(),
        "worker_peak_rss_mb": result.worker_peak_rss_mb,
        "value_max": float(values.max()),
    }


# ---------------------------------------------------------------- child: toolboxes


def _bellman_residual(p, cost, gamma, v) -> float:
    tv = (cost + gamma * np.stack([pa @ v for pa in p], axis=1)).min(axis=1)
    return float(np.abs(tv - v).max() / np.abs(v).max())


TOOLBOX_SOLVERS = {
    "gpi": "gpi (Gauss-Seidel VI, factored)",
    "vi": "mdptoolbox-hiive ValueIteration",
    "vi-nobound": "mdptoolbox-hiive ValueIteration, iteration bound skipped",
    "mpi": "mdptoolbox-hiive PolicyIterationModified",
    "mdpsolver": "mdpsolver (C++ MPI)",
}


def child_compare(
    scenario_name: str, grid_name: str, tol: float, solver: str, memory_gb: float
) -> dict:
    """One solver on the materialised MDP of a grid, under an address-space limit."""
    import gpi
    import sim

    scenario = sim.make_scenario(scenario_name)
    mdp = gpi.build(scenario, _grid(grid_name), forbid_unsafe=False)
    values, _, result = gpi.solve_mdp(mdp, tol=tol)
    v_ref = values.ravel().astype(np.float64)
    nnz = mdp.full_nnz()
    entry = {
        "grid": grid_name,
        "states": mdp.n_states,
        "controls": mdp.n_controls,
        "full_nnz": nnz,
        "full_gb": (nnz * 12 + mdp.n_controls * (mdp.n_states + 1) * 4) / 1e9,
        "solver": TOOLBOX_SOLVERS[solver],
    }
    if solver == "gpi":
        entry.update(time_s=result.solve_time, iterations=result.nit, setup_s=mdp.build_time)
        entry["residual"] = result.residual
        entry["max_rel_diff"] = 0.0
        return entry
    if entry["full_gb"] > TOOLBOX_BYTES_LIMIT / 1e9:
        entry["error"] = f"not attempted: the full matrices need {entry['full_gb']:.1f} GB"
        return entry
    if solver == "mdpsolver" and nnz > MDPSOLVER_ENTRIES_LIMIT:
        entry["error"] = f"not attempted: {nnz:.1e} probabilities as nested Python lists"
        return entry
    try:
        if solver in ("vi", "vi-nobound", "mpi"):
            from hiive.mdptoolbox import mdp as toolbox
        else:
            import mdpsolver
    except ImportError:
        entry["error"] = "not installed"
        return entry
    import scipy.sparse as sp

    t0 = time.perf_counter()
    p = [sp.csr_matrix(m) for m in mdp.full_transitions()]
    cost = mdp.stage_costs()
    entry["setup_s"] = time.perf_counter() - t0
    gamma = mdp.params.gamma
    scale = float(np.abs(v_ref).max())
    epsilon = tol * scale  # the toolboxes' tolerance is absolute, in reward units
    limit = int(memory_gb * 1e9)
    hard = resource.getrlimit(resource.RLIMIT_AS)[1]
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        t0 = time.perf_counter()
        if solver in ("vi", "vi-nobound", "mpi"):
            if solver == "mpi":
                cls = toolbox.PolicyIterationModified
            elif solver == "vi":
                cls = toolbox.ValueIteration
            else:  # the constructor's iteration bound is what is slow: skip it

                class cls(toolbox.ValueIteration):
                    def _boundIter(self, epsilon):
                        pass

            run = cls(p, -cost, gamma, epsilon=epsilon, max_iter=100000, skip_check=True)
            entry["init_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            run.run()
            v, entry["iterations"] = -np.asarray(run.V), run.iter
        else:
            n_s, n_a = mdp.n_states, mdp.n_controls
            probs = [[None] * n_a for _ in range(n_s)]
            cols = [[None] * n_a for _ in range(n_s)]
            for a, pa in enumerate(p):
                ptr, idx, dat = pa.indptr, pa.indices, pa.data
                for s in range(n_s):
                    lo, hi = ptr[s], ptr[s + 1]
                    probs[s][a] = dat[lo:hi].tolist()
                    cols[s][a] = idx[lo:hi].tolist()
            model = mdpsolver.model()
            model.mdp(
                discount=gamma, rewards=(-cost).tolist(), tranMatProbs=probs, tranMatColumns=cols
            )
            entry["convert_s"] = time.perf_counter() - t0
            model.solve(algorithm="mpi", tolerance=epsilon, update="standard")
            v = -np.asarray(model.getValueVector())
        entry["time_s"] = time.perf_counter() - t0
    except MemoryError:
        entry["error"] = f"MemoryError under a {memory_gb:.0f} GB address-space limit"
        return entry
    resource.setrlimit(resource.RLIMIT_AS, (hard, hard))
    entry["residual"] = _bellman_residual(p, cost, gamma, v)
    entry["max_rel_diff"] = float(np.abs(v - v_ref).max() / scale)
    return entry


# ---------------------------------------------------------------- child: closed loop


def load_policy_file(path: Path, scenario: sim.Scenario, grid_name: str):
    """The policy of ``--policy-file`` for ``scenario``, solved on the grid ``grid_name``.

    Raises
    ------
    UsageError
        Naming ``--policy-file``, if the file is not a policy of this scenario
        (:class:`gpi.PolicyFileError`) or holds one on another grid (its results would be
        reported under ``grid_name``).
    """
    import gpi

    with blame_policy_file():
        policy = gpi.Policy.load(path, scenario)
    expected = _grid(grid_name)
    if policy.grid != expected:
        raise UsageError(
            f"--policy-file: {path} holds a policy on the grid {_grid_text(policy.grid)}, "
            f"not on --grids {grid_name} ({_grid_text(expected)}); give another file or grid"
        )
    return policy


def _grid_text(grid) -> str:
    return f"{'x'.join(map(str, grid.slice_shape))} x {grid.n_v}x{grid.n_w} controls"


def child_closed_loop(
    scenario_name: str, grid_name: str, seeds: int, workers: int, policy_file: str | None
) -> dict:
    """Solve (or load) the grid's policy and run it on the course with :func:`sim.evaluate`."""
    import gpi
    import sim

    scenario = sim.make_scenario(scenario_name)
    note = "solved"
    if policy_file and Path(policy_file).exists():  # never overwritten: an error if unusable
        policy = load_policy_file(Path(policy_file), scenario, grid_name)
        note = f"loaded {policy_file}"
    else:
        policy = gpi.solve(scenario, _grid(grid_name), progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(policy_file) if policy_file else Path(tmp) / "policy.npz"
        if note == "solved":
            policy.save(path)
        # each worker loads the saved policy (no module state, no private pool)
        make = functools.partial(gpi.Policy.load, path, scenario)
        evaluation = sim.evaluate(
            make, scenario, seeds=range(seeds), workers=None if workers <= 1 else workers,
            name=f"gpi {grid_name}",
        )  # fmt: skip
    stats = evaluation.stats
    keys = ("error_trans", "error_rot", "course_error_trans", "course_error_rot")
    agg = {k: {"mean": stats[k].mean, "std": stats[k].std} for k in keys if k in stats}
    return {
        "grid": grid_name,
        "policy": note,
        "seeds": seeds,
        "metrics": agg,
        "evaluation": evaluation.to_dict(),
        "collisions": int(evaluation.values("collisions").sum()),
        "runs_with_collision": int((evaluation.values("collisions") > 0).sum()),
        "min_clearance": float(evaluation.values("min_clearance").min()),
        "timing": evaluation.timing,
        "solve": None
        if policy.result is None
        else {
            "build_s": policy.result["build_time"],
            "solve_s": policy.result["solve_time"],
            "residual": policy.result["residual"],
        },
    }


# ---------------------------------------------------------------- parent


def _spawn(args: list[str], scenario_name: str, timeout: float | None = None) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", *args]
    cmd += ["--scenario", scenario_name]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s"}
    if proc.returncode != 0:
        last = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
        return {"error": f"exit code {proc.returncode} {last}".strip()}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _fmt(x, digits=2) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return (
            f"{x:.{digits}e}"
            if (x != 0 and (abs(x) < 1e-2 or abs(x) >= 1e6))
            else f"{x:.{digits}f}"
        )
    return str(x)


def check_targets(row: dict) -> str:
    """``ok`` or the missed targets of :data:`TARGETS` for a solve row ("-" without any)."""
    if row.get("backend") == "ray":
        return "-"
    targets = TARGETS.get(row.get("grid"), {})
    if not targets:
        return "-"
    missed = [
        f"{key} {row[key]:.3g} > {limit:g}"
        for key, limit in targets.items()
        if not row.get(key, float("inf")) <= limit
    ]
    return "ok" if not missed else "missed: " + ", ".join(missed)


SOLVE_COLUMNS = (
    "grid", "backend", "states", "controls", "build s", "solve s", "total s", "cpu s",
    "sweeps", "s / greedy sweep", "pairs / s", "residual", "peak RSS MB", "per-actor peak MB",
    "targets",
)  # fmt: skip


def print_solve_table(rows: list[dict]) -> None:
    cells = []
    for r in rows:
        if "error" in r:
            cells.append([r.get("grid"), f"error: {r['error']}"])
            continue
        backend = r["backend"] if r["backend"] == "numpy" else f"ray x {r['workers']}"
        actors = " / ".join(f"{m:.0f}" for m in r["worker_peak_rss_mb"]) or "-"
        cells.append(
            [
                f"{r['grid']} {'x'.join(map(str, r['shape']))}",
                backend,
                f"{r['states']:,}",
                r["controls"],
                f"{r['build_s']:.2f}",
                f"{r['solve_s']:.2f}",
                f"{r['total_s']:.2f}",
                _fmt(r["cpu_s"]),
                r["sweeps"],
                f"{r['greedy_sweep_s']:.3f}",
                f"{r['pairs_per_s']:.2e}",
                f"{r['residual']:.1e}",
                f"{r['peak_rss_mb']:.0f}",
                actors,
                check_targets(r),
            ]
        )
    print(table(cells, SOLVE_COLUMNS))


COMPARE_COLUMNS = (
    "grid", "states x controls", "solver", "setup s", "solve s", "iterations", "residual",
    "max rel. diff to gpi", "note",
)  # fmt: skip


def print_compare_table(rows: list[dict]) -> None:
    cells = []
    for r in rows:
        size = f"{r['states']:,} x {r['controls']}" if "states" in r else "-"
        note = r.get("error", "")
        if "convert_s" in r:
            note = f"incl. {r['convert_s']:.1f} s list conversion"
        if "init_s" in r:
            note = f"constructor {r['init_s']:.1f} s"
        if "error" in r:
            note = r["error"]
        cells.append(
            [
                r.get("grid"),
                size,
                r.get("solver"),
                _fmt(r.get("setup_s")),
                _fmt(r.get("time_s")),
                _fmt(r.get("iterations")),
                _fmt(r.get("residual")),
                _fmt(r.get("max_rel_diff")),
                note,
            ]
        )
    print(table(cells, COMPARE_COLUMNS))


def periodic_reference_error(scenario: sim.Scenario, option: str) -> str | None:
    """The message for ``option`` on a scenario whose reference is not periodic, else None.

    GPI solves the error-state MDP over one period of the reference, so it needs one.
    """
    if scenario.period is not None:
        return None
    return (
        f"{option} needs a scenario with a periodic reference; {scenario.name!r} has none "
        "(reference.period is None, e.g. an open sim.Waypoints path); GPI solves over one "
        "period of the reference: use the CEC (mpc.CEC) or a closed path"
    )


#: The defaults of the options a mode may not use (None on the parser, so that
#: :func:`sim.lab.cli.refuse_unused` refuses them when given with these values too).
DEFAULTS = {
    "repeat": 1,
    "ray": [],
    "eval_sweeps": 1,
    "tol": 1e-4,
    "compare_grids": ["micro", "tiny", "small", "default"],
    "timeout": 300.0,
    "memory_gb": 6.0,
    "seeds": 100,
    "workers": 2,
}
#: The options of the solve and toolbox runs, not used with ``--closed-loop``.
SOLVE_OPTIONS = ("--repeat", "--ray", "--ray-only", "--eval-sweeps", "--tol", "--no-compare")
#: The options of the toolbox comparison, not used with ``--no-compare``.
COMPARE_OPTIONS = ("--compare-grids", "--timeout", "--memory-gb")


def build_parser() -> ArgumentParser:
    """The command line of the benchmark (the defaults of :data:`DEFAULTS` in the help)."""
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    grids = ", ".join(GRIDS)
    parser.add_argument(
        "--grids", nargs="+", default=["small", "default"], choices=list(GRIDS), metavar="GRID",
        help=f"the grids solved or run in closed loop ({grids}; default: small default)",
    )  # fmt: skip
    parser.add_argument(
        "--repeat", type=int_in(1, 100), help="solve runs per grid, 1-100 (best kept; default 1)"
    )
    parser.add_argument(
        "--ray", type=int_in(1, 1024), nargs="+", metavar="N",
        help="also solve each grid with backend='ray' and N actors, 1-1024 (e.g. --ray 1 2)",
    )  # fmt: skip
    parser.add_argument(
        "--ray-only", action="store_true", help="with --ray: skip the single-process solves"
    )
    parser.add_argument(
        "--eval-sweeps", type=int_in(1, 1000), help="sweeps per iteration, 1-1000 (default 1)"
    )
    parser.add_argument(
        "--tol", type=float_in(0, 1, open_min=True), help="residual, in (0, 1] (default 1e-4)"
    )
    parser.add_argument("--no-compare", action="store_true", help="skip the toolbox comparison")
    parser.add_argument(
        "--compare-grids", nargs="+", choices=list(GRIDS), metavar="GRID",
        help="the grids of the toolbox comparison (default: micro tiny small default)",
    )  # fmt: skip
    parser.add_argument(
        "--timeout", type=float_in(0, MAX_TIMEOUT_S, open_min=True),
        help=f"seconds per toolbox run, in (0, {MAX_TIMEOUT_S:g}] (default 300)",
    )  # fmt: skip
    parser.add_argument(
        "--memory-gb", type=float_in(0, MAX_MEMORY_GB, open_min=True),
        help=f"address-space cap per toolbox run, in (0, {MAX_MEMORY_GB:g}] (default 6)",
    )  # fmt: skip
    parser.add_argument("--closed-loop", action="store_true", help="run the closed-loop check")
    add_seeds_option(parser, None, "closed-loop seeds (default 100)")
    parser.add_argument("--workers", type=parse_processes, help="closed-loop processes (default 2)")
    parser.add_argument(
        "--policy-file",
        type=policy_file,
        default=None,
        help="cache of the closed-loop policy of the one grid of --grids (loaded if it exists)",
    )
    parser.add_argument("--json", type=json_file, default=None, help="output JSON file")
    add_scenario_argument(parser)
    return parser


def check_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse the options the run would not use and repeated grids, then fill in the
    defaults."""
    refuse_repeated(parser, args, ("--grids", "--compare-grids", "--ray"))
    if args.closed_loop:
        refuse_unused(parser, args, SOLVE_OPTIONS + COMPARE_OPTIONS, "not used with --closed-loop")
    else:
        refuse_unused(parser, args, ("--seeds", "--workers"), "only used with --closed-loop")
        if args.policy_file is not None:
            parser.error("argument --policy-file: only used with --closed-loop")
    if args.ray_only and not args.ray:
        parser.error("argument --ray-only: only used with --ray N")
    if args.no_compare:
        refuse_unused(parser, args, COMPARE_OPTIONS, "not used with --no-compare")
    if args.policy_file is not None and len(args.grids) > 1:
        parser.error(
            "argument --policy-file: a policy file holds the policy of one grid, got "
            f"--grids {' '.join(args.grids)}; give one grid"
        )
    defaults(args, **DEFAULTS)


def run_child(args: argparse.Namespace) -> int:
    """``--child KIND ...``: one measurement in this (fresh) process, printed as JSON."""
    kind, *rest = args.child
    if kind == "solve":
        out = child_solve(args.scenario, rest[0], int(rest[1]), float(rest[2]), int(rest[3]))
    elif kind == "compare":
        out = child_compare(args.scenario, rest[0], float(rest[1]), rest[2], float(rest[3]))
    elif kind == "closed-loop":
        grid, seeds, workers, policy = rest
        out = child_closed_loop(args.scenario, grid, int(seeds), int(workers), policy or None)
    else:
        raise UsageError(f"--child: unknown child {kind!r}")
    print(json.dumps(out))
    return 0


def run_closed_loop(args: argparse.Namespace, report: dict) -> None:
    """``--closed-loop``: each grid's policy run on the scenario, in a child process."""
    report["closed_loop"] = []
    for grid in args.grids:
        policy = "" if args.policy_file is None else str(args.policy_file)
        out = _spawn(
            ["closed-loop", grid, str(args.seeds), str(args.workers), policy], args.scenario
        )
        out.setdefault("grid", grid)
        report["closed_loop"].append(out)
        summary = {k: v for k, v in out.items() if k != "evaluation"}
        print(json.dumps(summary, indent=2))


def run_solves(args: argparse.Namespace, report: dict) -> None:
    """The solves of every grid (best of ``--repeat``), then the toolbox comparison."""
    solves = []
    for grid in args.grids:
        for ray_workers in ([] if args.ray_only and args.ray else [0]) + args.ray:
            cmd = ["solve", grid, str(args.eval_sweeps), str(args.tol), str(ray_workers)]
            runs = [_spawn(cmd, args.scenario) for _ in range(args.repeat)]
            ok = [r for r in runs if "error" not in r]
            best = min(ok, key=lambda r: r["total_s"]) if ok else runs[0]
            best.setdefault("grid", grid)
            best["repeats_total_s"] = [r.get("total_s") for r in runs]
            solves.append(best)
    report["solve"] = solves
    print_solve_table(solves)
    if args.no_compare:
        return
    comparisons = []
    for g in args.compare_grids:
        for solver in TOOLBOX_SOLVERS:
            cmd = ["compare", g, str(args.tol), solver, str(args.memory_gb)]
            entry = _spawn(cmd, args.scenario, timeout=args.timeout)
            entry.setdefault("grid", g)
            entry.setdefault("solver", TOOLBOX_SOLVERS[solver])
            comparisons.append(entry)
    report["compare"] = comparisons
    print()
    print_compare_table(comparisons)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_options(parser, args)
    if args.child:
        return run_child(args)

    from sim.scenarios.registry import make_scenario

    scenario = make_scenario(args.scenario)
    if message := periodic_reference_error(scenario, "bench_gpi.py"):
        raise UsageError(message)
    if args.policy_file is not None and args.policy_file.exists():
        load_policy_file(args.policy_file, scenario, args.grids[0])  # refused before the runs
    default = "gpi_closed_loop.json" if args.closed_loop else "gpi.json"
    path = args.json or check_output_file(RESULTS / default, ["json"], "the JSON output")
    report: dict = {"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M")}
    report["scenario"] = args.scenario
    (run_closed_loop if args.closed_loop else run_solves)(args, report)
    write_json(path, report)
    print(f"\nmachine: {report['machine']}\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
