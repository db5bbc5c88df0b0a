"""GPI on open paths (finite-horizon backward induction) against the CEC on the same seeds.

For each open-path scenario — ``waypoints-lab`` opened (its waypoints as an open path, 240
steps) and, with ``--random N``, the open paths among the first random scenarios of the
quality suite (``sim.random_scenario``, when it exists) — the default GPI policy is solved
on the default grid in a fresh process (its wall time and peak RSS measured there), then it
and the default ``mpc.CEC`` run the same ``--seeds`` noise seeds. Prints a table (solve s,
peak MB, error_trans mean ± 95 % CI for both, their ratio, runs with a collision, worst
clearance) and writes JSON::

    python benchmarks/bench_gpi_open.py --seeds 200 --workers 2 \\
        --json benchmarks/results/gpi_open.json

Targets (issue 20): solve <= 10 s and <= 2 GB, 0 collisions in 200 runs, error_trans <=
1.2 x the CEC's.
"""

from __future__ import annotations

import resource
import sys
import time
from functools import partial
from pathlib import Path

from sim.lab.cli import ArgumentParser, int_in, json_file, parse_workers, run_main
from sim.lab.evaluation import table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import child_json, machine, write_json


def open_lab():
    """``waypoints-lab`` with its waypoints as an open path (240 steps)."""
    import sim

    scenario = sim.make_scenario("waypoints-lab")
    ref = scenario.reference
    path = sim.Waypoints(ref.points, speed=ref.speed, dt=ref.dt, closed=False)
    return scenario.replace(reference=path, name="waypoints-lab-open")


def open_scenarios(n_random: int) -> list:
    """The scenarios of the benchmark: the opened lab, then open random ones."""
    import sim

    out = [open_lab()]
    make = getattr(sim, "random_scenario", None)
    seed = 0
    while make is not None and sum(s.name.startswith("random") for s in out) < n_random:
        scenario = make(seed)
        if scenario.period is None:
            out.append(scenario)
        seed += 1
        if seed > 20 * n_random + 20:
            break
    return out


_CHILD = """
import resource, sys, time, json
sys.path.insert(0, {here!r})
from bench_gpi_open import open_scenarios
import gpi
scenario = open_scenarios({n_random})[{index}]
t = time.perf_counter()
policy, path, loaded = gpi.solve_cached(scenario, progress=False, use_cache=False)
wall = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({{"solve_s": wall, "peak_mb": peak}}))
"""


def measure_solve(index: int, n_random: int) -> dict:
    """Wall time and peak RSS of the default GPI solve of scenario ``index``, in a child."""
    from pathlib import Path

    code = _CHILD.format(here=str(Path(__file__).resolve().parent), n_random=n_random, index=index)
    what = f"the GPI solve of scenario {index} (a child process)"
    return child_json([sys.executable, "-c", code], what, timeout=600)


def _table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    cells = [
        [f"{r[k]:.3f}" if isinstance(r[k], float) else str(r[k]) for k, _ in columns] for r in rows
    ]
    return table(cells, [title for _, title in columns])


#: The columns of the table: (key of a row, title).
COLUMNS = [
    ("scenario", "scenario"),
    ("solve_s", "solve s"),
    ("peak_mb", "peak MB"),
    ("gpi_error_trans", "GPI error_trans"),
    ("cec_error_trans", "CEC error_trans"),
    ("ratio", "GPI / CEC"),
    ("gpi_runs_with_collision", "GPI runs with collision"),
    ("gpi_worst_clearance", "GPI worst clearance m"),
]


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int_in(1, 100_000), default=200, help="runs (200)")
    parser.add_argument(
        "--random", type=int_in(0, 100), default=0, help="open random scenarios (default 0)"
    )
    parser.add_argument(
        "--workers", type=parse_workers, default=None, help="1 (default), N or 'ray'"
    )
    parser.add_argument("--json", type=json_file, default=None, help="write the results")
    args = parser.parse_args(argv)

    import gpi
    import mpc
    import sim

    rows = []
    seeds = range(args.seeds)
    for index, scenario in enumerate(open_scenarios(args.random)):
        solve = measure_solve(index, args.random)
        _, path, _ = gpi.solve_cached(scenario, progress=False)
        t0 = time.perf_counter()
        ev_gpi = sim.evaluate(
            partial(gpi.Policy.load, path, scenario),
            scenario,
            seeds=seeds,
            workers=args.workers,
            name="gpi",
        )
        ev_cec = sim.evaluate(
            partial(mpc.CEC, scenario),
            scenario,
            seeds=seeds,
            workers=args.workers,
            name="cec",
        )
        g, c = ev_gpi.stats["error_trans"], ev_cec.stats["error_trans"]
        hits_gpi = int((ev_gpi.values("collisions") > 0).sum())
        hits_cec = int((ev_cec.values("collisions") > 0).sum())
        row = {
            "scenario": scenario.name,
            "steps": scenario.steps,
            **solve,
            "gpi_error_trans": g.mean,
            "gpi_ci": (g.ci_high - g.ci_low) / 2,
            "cec_error_trans": c.mean,
            "cec_ci": (c.ci_high - c.ci_low) / 2,
            "ratio": g.mean / c.mean,
            "gpi_runs_with_collision": hits_gpi,
            "cec_runs_with_collision": hits_cec,
            "gpi_worst_clearance": ev_gpi.stats["min_clearance"].min,
            "cec_worst_clearance": ev_cec.stats["min_clearance"].min,
            "wall_s": time.perf_counter() - t0,
        }
        rows.append(row)
        print(
            f"{row['scenario']}: solve {row['solve_s']:.2f} s, {row['peak_mb']:.0f} MB; "
            f"gpi {g.mean:.2f} ± {row['gpi_ci']:.2f} ({hits_gpi} coll.), "
            f"cec {c.mean:.2f} ± {row['cec_ci']:.2f} ({hits_cec} coll.), ratio {row['ratio']:.3f}",
            file=sys.stderr,
        )
    print(_table(rows, COLUMNS))
    if args.json is not None:
        meta = {
            "machine": machine(),
            "seeds": args.seeds,
            "peak_rss_parent_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
        write_json(args.json, {"meta": meta, "rows": rows})
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
