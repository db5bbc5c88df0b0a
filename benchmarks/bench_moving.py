"""Benchmark of the CEC with moving obstacles against the same scenario without them.

For each built-in with moving obstacles (``crossing``, ``oncoming``, ``patrol``) and noise
seeds 0 .. SEEDS-1, the default ``mpc.CEC`` is run on the scenario and on the same
scenario with its moving obstacles removed. The control calls of the two runs are then
replayed ``--repeat`` times by fresh controllers (the runs are deterministic: a replay
asks the same states in the same order and gets the same controls, checked), the two
replays advanced together a step at a time, so that both see the same machine load at
every step, and each step's time is its fastest over the replays (which removes most of
a shared machine's load noise). It prints a markdown table of the mean tracking error
``error_trans``, the per-step median time of the control call (over every step of every
seed) and their ratios (moving / static; the issue's targets are <= 1.2 each), with the
collisions and the smallest clearance, and writes it as JSON::

    python benchmarks/bench_moving.py --seeds 10 --repeat 10 --out benchmarks/results/moving.json

Not a test: absolute times depend on the machine and its load.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

import sim
from sim.lab.cli import ArgumentParser, add_run_options, int_in, output_file, run_main
from sim.lab.evaluation import table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, publish, results_json

#: The built-ins with moving obstacles.
SCENARIOS = ("crossing", "oncoming", "patrol")


def measure(name: str, seeds: int, steps: int | None, repeat: int = 1) -> dict:
    """The figures of one scenario: moving against static. Each seed is run once for the
    metrics; then each run's calls are replayed ``repeat`` times (a fresh controller asked
    at the same states in the same order reproduces the run: checked), the two replays
    advanced together a step at a time, so that both see the machine alike at every step;
    each step's time is its fastest over the replays."""
    import mpc

    moving = sim.make_scenario(name)
    if steps is not None:
        moving = moving.replace(steps=steps)
    cases = {"moving": moving, "static": moving.replace(moving_obstacles=[])}
    results: dict[str, list[sim.Result]] = {label: [] for label in cases}
    times: dict[str, list[np.ndarray]] = {label: [] for label in cases}
    for seed in range(seeds):
        for label, scenario in cases.items():
            results[label].append(sim.simulate(mpc.CEC(scenario), scenario, seed=seed))
        runs = {label: results[label][-1] for label in cases}
        fastest = replay_together(cases, runs, repeat)
        for label in cases:
            times[label].append(fastest[label])
    row: dict = {"steps": moving.steps, "seeds": seeds, "repeat": repeat}
    for label, runs in results.items():
        ms = np.concatenate(times[label]) * 1e3
        row[label] = {
            "error_trans": float(np.mean([r.error_trans for r in runs])),
            "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)),
            "collisions": int(sum(r.collisions for r in runs)),
            "min_clearance": float(min(r.min_clearance for r in runs)),
        }
    row["tracking_ratio"] = row["moving"]["error_trans"] / row["static"]["error_trans"]
    row["latency_ratio"] = row["moving"]["median_ms"] / row["static"]["median_ms"]
    return row


def replay_together(
    cases: dict[str, sim.Scenario], runs: dict[str, sim.Result], repeat: int
) -> dict[str, np.ndarray]:
    """Each step's fastest control-call time (s) of each case's run, over ``repeat``
    replays: fresh controllers asked at the run's states, the cases' calls alternating
    step by step (which goes first alternates too)."""
    import mpc

    clock = time.perf_counter
    labels = list(cases)
    n = min(len(runs[label].step_times) for label in labels)
    fastest = {label: np.full(n, np.inf) for label in labels}
    for rep in range(repeat):
        controllers = {label: mpc.CEC(cases[label]) for label in labels}
        for label in labels:
            controllers[label].reset()
        for k in range(n):
            order = labels if (k + rep) % 2 == 0 else labels[::-1]
            for label in order:
                x = runs[label].states[k].copy()
                t0 = clock()
                u = controllers[label](k, x)
                elapsed = clock() - t0
                if elapsed < fastest[label][k]:
                    fastest[label][k] = elapsed
                if rep == 0 and not np.array_equal(
                    np.clip(u, *_limits(cases[label])), runs[label].controls[k]
                ):
                    raise RuntimeError(f"the replay of {label} left its run at step {k}")
    return fastest


def _limits(scenario: sim.Scenario) -> tuple[np.ndarray, np.ndarray]:
    return tuple(np.array([scenario.v_range, scenario.w_range]).T)


TABLE_COLUMNS = (
    "scenario", "error_trans moving", "static", "ratio", "median ms moving", "static",
    "ratio", "collisions (moving)", "min clearance [m]",
)  # fmt: skip


def markdown(rows: dict[str, dict]) -> str:
    """The table of :func:`measure`'s rows (:func:`sim.lab.evaluation.table`)."""
    cells = [
        [
            name,
            f"{r['moving']['error_trans']:.2f}",
            f"{r['static']['error_trans']:.2f}",
            f"{r['tracking_ratio']:.3f}",
            f"{r['moving']['median_ms']:.3f}",
            f"{r['static']['median_ms']:.3f}",
            f"{r['latency_ratio']:.3f}",
            r["moving"]["collisions"],
            f"{r['moving']['min_clearance']:.3f}",
        ]
        for name, r in rows.items()
    ]
    return table(cells, TABLE_COLUMNS, "l" + "r" * (len(TABLE_COLUMNS) - 1))


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    add_run_options(parser, 10, workers=False, steps_help="steps per run (default the scenario's)")
    parser.add_argument(
        "--repeat",
        type=int_in(1, 100),
        default=3,
        help="runs of each seed; a step's time is its fastest (3)",
    )
    parser.add_argument(
        "--out", type=output_file(["json"]), default=None, help="JSON output (results/moving.json)"
    )
    args = parser.parse_args(argv)
    out = results_json(args.out, "moving.json")
    rows = {name: measure(name, args.seeds, args.steps, args.repeat) for name in SCENARIOS}
    text = markdown(rows)
    return publish(
        out, text, rows, machine(), seeds=args.seeds, steps=args.steps, repeat=args.repeat
    )


if __name__ == "__main__":
    sys.exit(run_main(main))
