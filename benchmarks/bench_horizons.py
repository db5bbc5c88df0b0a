r"""Benchmark of the default CEC at horizons a user may set: collisions and stalls.

The issue's target: for horizons 5-40 set by the user, no run stalls for more than 20 steps
(``sim.Result.stalled_steps``, README "Stall metric") and none collides. For each
scenario and horizon, ``mpc.CEC(scenario, horizon=H)`` (every other setting the default)
runs noise seeds 100000 .. 100000 + SEEDS - 1 (those of the certification) through
:func:`sim.evaluate`; it prints a markdown table (runs with a collision, the smallest and
the 0.1 % quantile of the minimum clearance, stalled runs, the longest stall, the mean
error_trans) and writes it as JSON::

    python benchmarks/bench_horizons.py --workers 2 \
        --out benchmarks/results/stall-horizons-unseen.json

By default the scenarios random-60 ... random-69 at horizons 5, 15, 25, 40 and six
built-ins at 15, 25, 40 (the 58 rows of that file, 580 runs at 10 seeds).
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np

import sim
from sim.lab.cli import (
    ArgumentParser,
    add_seeds_option,
    int_in,
    output_file,
    parse_scenario,
    parse_workers,
    refuse_repeated,
    run_main,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, publish, results_json

#: The default rows: (scenario, horizons).
DEFAULT_ROWS = tuple((f"random-{i}", (5, 15, 25, 40)) for i in range(60, 70)) + tuple(
    (name, (15, 25, 40))
    for name in ("slalom", "lemniscate", "waypoints-lab", "circle", "narrow-gap", "course-noise2x")
)
#: The first noise seed (the certification's).
SEED_START = 100_000
#: The longest stall the issue allows (steps).
STALL_TARGET = 20


def make_cec(scenario: sim.Scenario, horizon: int):
    """The default CEC of ``scenario`` at ``horizon`` (a top-level function: picklable)."""
    import mpc

    return mpc.CEC(scenario, horizon=horizon)


def measure(name: str, horizon: int, seeds: int, workers: int | str) -> dict:
    """One row: the default CEC at ``horizon`` on scenario ``name`` over ``seeds`` seeds."""
    scenario = sim.make_scenario(name)
    make = functools.partial(make_cec, scenario, horizon)
    evaluation = sim.evaluate(
        make, scenario, seeds=range(SEED_START, SEED_START + seeds), workers=workers,
        name=f"cec-h{horizon}",
    )  # fmt: skip
    clearance = evaluation.values("min_clearance")
    stalled = evaluation.values("stalled_steps")
    return {
        "name": name,
        "H": horizon,
        "n": seeds,
        "coll": int(np.count_nonzero(evaluation.values("collisions") > 0)),
        "q": float(np.quantile(clearance, 0.001)),
        "worst": float(clearance.min()),
        "stalled_runs": int(np.count_nonzero(stalled > 0)),
        "max_stalled": int(stalled.max()),
        "err": float(evaluation.values("error_trans").mean()),
    }


def markdown(rows: list[dict]) -> str:
    """The table of ``rows``, with a last line of totals against the targets."""
    lines = [
        "| scenario | horizon | runs | with collision | min clearance | q0.1 % | stalled runs "
        "| longest stall | error_trans |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['H']} | {r['n']} | {r['coll']} | {r['worst']:.3f} m | "
            f"{r['q']:.3f} m | {r['stalled_runs']} | {r['max_stalled']} | {r['err']:.1f} |"
        )
    runs = sum(r["n"] for r in rows)
    longest = max((r["max_stalled"] for r in rows), default=0)
    over = sum(r["max_stalled"] > STALL_TARGET for r in rows)
    lines.append("")
    lines.append(
        f"{runs} runs: {sum(r['coll'] for r in rows)} with a collision (target 0), "
        f"{sum(r['stalled_runs'] for r in rows)} stalled, the longest stall {longest} steps "
        f"(target <= {STALL_TARGET}; {over} rows beyond it)"
    )
    return "\n".join(lines)


def _rows(scenarios: list[str] | None, horizons: list[int] | None) -> list[tuple[str, int]]:
    """The (scenario, horizon) pairs: the defaults, or every given scenario at every given
    horizon (the default rows' horizons for a scenario when only scenarios are given)."""
    if scenarios is None:
        pairs = [(n, h) for n, hs in DEFAULT_ROWS for h in hs]
        return pairs if horizons is None else [(n, h) for n, _ in DEFAULT_ROWS for h in horizons]
    return [(n, h) for n in scenarios for h in (horizons or (5, 15, 25, 40))]


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    add_seeds_option(parser, 10, f"noise seeds {SEED_START}..{SEED_START}+N-1 (default 10)")
    parser.add_argument(
        "--workers", type=parse_workers, default=None, help="1 (default), an int, or 'ray'"
    )
    parser.add_argument(
        "--scenarios",
        nargs="+",
        type=parse_scenario,
        default=None,
        help="scenarios (default: random-60 ... random-69 and six built-ins)",
    )
    parser.add_argument(
        "--horizons",
        nargs="+",
        type=int_in(1, 100),
        default=None,
        help="horizons (default: 5, 15, 25, 40; 15, 25, 40 on the built-ins)",
    )
    parser.add_argument(
        "--out",
        type=output_file(["json"]),
        default=None,
        help="JSON output (results/stall-horizons-unseen.json)",
    )
    args = parser.parse_args(argv)
    refuse_repeated(parser, args, ["--scenarios", "--horizons"])
    out = results_json(args.out, "stall-horizons-unseen.json")
    pairs = _rows(args.scenarios, args.horizons)
    rows = [measure(name, horizon, args.seeds, args.workers) for name, horizon in pairs]
    return publish(out, markdown(rows), rows, machine(), seeds=args.seeds, seed_start=SEED_START)


if __name__ == "__main__":
    sys.exit(run_main(main))
