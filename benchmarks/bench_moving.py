"""Benchmark of the CEC with moving obstacles against the same scenario without them.

For each built-in with moving obstacles (``crossing``, ``oncoming``, ``patrol``) and noise
seeds 0 .. SEEDS-1, the default ``mpc.CEC`` is run on the scenario and on the same
scenario with its moving obstacles removed, alternately in this one process (so that both
see the same machine load). It prints a markdown table of the mean tracking error
``error_trans``, the per-step median time of the control call (over every step of every
seed) and their ratios (moving / static; the issue's targets are <= 1.2 each), with the
collisions and the smallest clearance, and writes it as JSON::

    python benchmarks/bench_moving.py --seeds 10 --out benchmarks/results/moving.json

Not a test: absolute times depend on the machine and its load.
"""

from __future__ import annotations

import platform
import sys
from pathlib import Path

import numpy as np

import sim
from sim.lab.cli import (
    ArgumentParser,
    add_seeds_option,
    add_steps_option,
    output_file,
    run_main,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import publish, results_json

#: The built-ins with moving obstacles.
SCENARIOS = ("crossing", "oncoming", "patrol")


def measure(name: str, seeds: int, steps: int | None) -> dict:
    """The figures of one scenario: moving against static, seeds alternated."""
    import mpc

    moving = sim.make_scenario(name)
    if steps is not None:
        moving = moving.replace(steps=steps)
    static = moving.replace(moving_obstacles=[])
    runs: dict[str, list[sim.Result]] = {"moving": [], "static": []}
    for seed in range(seeds):
        for label, scenario in (("moving", moving), ("static", static)):
            runs[label].append(sim.simulate(mpc.CEC(scenario), scenario, seed=seed))
    row: dict = {"steps": moving.steps, "seeds": seeds}
    for label, results in runs.items():
        times = np.concatenate([r.step_times for r in results]) * 1e3
        row[label] = {
            "error_trans": float(np.mean([r.error_trans for r in results])),
            "median_ms": float(np.median(times)),
            "p95_ms": float(np.percentile(times, 95)),
            "collisions": int(sum(r.collisions for r in results)),
            "min_clearance": float(min(r.min_clearance for r in results)),
        }
    row["tracking_ratio"] = row["moving"]["error_trans"] / row["static"]["error_trans"]
    row["latency_ratio"] = row["moving"]["median_ms"] / row["static"]["median_ms"]
    return row


def markdown(rows: dict[str, dict]) -> str:
    """The table of :func:`measure`'s rows."""
    lines = [
        "| scenario | error_trans moving | static | ratio | median ms moving | static | ratio "
        "| collisions (moving) | min clearance [m] |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, r in rows.items():
        m, s = r["moving"], r["static"]
        lines.append(
            f"| {name} | {m['error_trans']:.2f} | {s['error_trans']:.2f} | "
            f"{r['tracking_ratio']:.3f} | {m['median_ms']:.3f} | {s['median_ms']:.3f} | "
            f"{r['latency_ratio']:.3f} | {m['collisions']} | {m['min_clearance']:.3f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    add_seeds_option(parser, 10, "noise seeds 0 .. SEEDS-1 (10)")
    add_steps_option(parser, "steps per run (default the scenario's)")
    parser.add_argument(
        "--out", type=output_file(["json"]), default=None, help="JSON output (results/moving.json)"
    )
    args = parser.parse_args(argv)
    out = results_json(args.out, "moving.json")
    rows = {name: measure(name, args.seeds, args.steps) for name in SCENARIOS}
    text = markdown(rows)
    machine = {"machine": "2-core shared VM", "python": platform.python_version()}
    return publish(out, text, rows, machine, seeds=args.seeds, steps=args.steps)


if __name__ == "__main__":
    sys.exit(run_main(main))
