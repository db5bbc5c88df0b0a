"""The CEC's per-step CPU time in two checkouts of the toolkit, interleaved in one run.

Each checkout runs in a worker process of its own (``PYTHONPATH`` set to it), and the
default ``mpc.CEC`` closed loop of each scenario, seed 0 .. SEEDS-1, is asked of the two
in turn, the order alternating, ``--repeat`` times: both see the same machine at the same
time, and each step's time is its fastest over the repetitions (the runs are
deterministic, so the same steps repeat), which removes most of a shared machine's load
noise. Prints, per scenario, the median and p99 ms per step of each and their ratios
(after / before), and writes JSON::

    git worktree add --detach ../before dd013cf
    python benchmarks/bench_checkouts.py course slalom --before ../before \\
        --json benchmarks/results/redesign_speed.json

Used to show that a restructuring kept the speed (issue 17: within 3 %). Not a test:
absolute times depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from sim.lab.cli import (
    ArgumentParser,
    add_seeds_option,
    int_in,
    json_file,
    refuse_repeated,
    run_main,
    scenario_name,
)
from sim.lab.evaluation import table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, write_json

HERE = Path(__file__).resolve().parents[1]

#: The worker: reads a seed per line, answers the process CPU time (s) of each control call
#: of that seed's run as a JSON list (CPU time: the time the machine gave the step, not the
#: time other processes took from it).
_WORKER = """
import json, sys, time
import mpc, sim
scenario = sim.make_scenario({name!r})
for line in sys.stdin:
    cec, times = mpc.CEC(scenario), []
    def timed(k, x, cec=cec, times=times, clock=time.process_time):
        start = clock()
        u = cec(k, x)
        times.append(clock() - start)
        return u
    timed.reset = cec.reset
    sim.simulate(timed, scenario, seed=int(line))
    print(json.dumps(times), flush=True)
"""


def checkout(text: str) -> Path:
    """A folder holding a checkout of the toolkit (its ``sim`` and ``mpc`` packages)."""
    path = Path(text).resolve()
    if not (path / "sim" / "__init__.py").is_file() or not (path / "mpc").is_dir():
        raise argparse.ArgumentTypeError(f"must be a checkout of the toolkit, got {text!r}")
    return path


def _worker(folder: Path, name: str) -> subprocess.Popen:
    """A worker process for scenario ``name`` running the checkout ``folder``."""
    env = {**os.environ, "PYTHONPATH": str(folder), "MPLBACKEND": "Agg"}
    command = [sys.executable, "-c", _WORKER.format(name=name)]
    pipe = subprocess.PIPE
    return subprocess.Popen(
        command, stdin=pipe, stdout=pipe, stderr=pipe, text=True, env=env, cwd=folder
    )


def measure(name: str, folders: dict[str, Path], seeds: int, repeat: int) -> dict:
    """Median and p99 ms per step of each checkout on scenario ``name``, and the ratios."""
    workers = {label: _worker(folder, name) for label, folder in folders.items()}
    fastest: dict[str, dict[int, np.ndarray]] = {label: {} for label in folders}
    try:
        for rep in range(repeat):
            for seed in range(seeds):
                order = list(workers) if (rep + seed) % 2 == 0 else list(workers)[::-1]
                for label in order:
                    worker = workers[label]
                    worker.stdin.write(f"{seed}\n")
                    worker.stdin.flush()
                    line = worker.stdout.readline()
                    if not line:
                        last = (worker.stderr.read().strip().splitlines() or ["no message"])[-1]
                        raise ChildProcessError(
                            f"the {label} checkout's worker stopped on {name!r}: {last}"
                        )
                    times = np.array(json.loads(line))
                    best = fastest[label].get(seed, times)
                    fastest[label][seed] = np.minimum(best, times)
    finally:
        for worker in workers.values():
            worker.stdin.close()
            worker.wait()
    row: dict = {}
    for label, runs in fastest.items():
        ms = np.concatenate([runs[s] for s in range(seeds)]) * 1e3
        row[label] = {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99))}
    row["median_ratio"] = row["after"]["median_ms"] / row["before"]["median_ms"]
    row["p99_ratio"] = row["after"]["p99_ms"] / row["before"]["p99_ms"]
    return row


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "names", nargs="*", type=scenario_name, default=["course", "slalom"],
        help="registered scenarios (course slalom)",
    )  # fmt: skip
    parser.add_argument("--before", type=checkout, required=True, help="the older checkout")
    parser.add_argument(
        "--after", type=checkout, default=HERE, help="the newer checkout (this one)"
    )
    add_seeds_option(parser, 5, "noise seeds 0 .. SEEDS-1 (5)")
    parser.add_argument(
        "--repeat", type=int_in(1, 100), default=6, help="runs of each seed per checkout (6)"
    )
    parser.add_argument("--json", type=json_file, default=None, help="write the results")
    args = parser.parse_args(argv)
    refuse_repeated(parser, args, ["names"])
    folders = {"before": args.before, "after": args.after}
    rows = {name: measure(name, folders, args.seeds, args.repeat) for name in args.names}
    cells = [
        [
            name,
            f"{r['before']['median_ms']:.3f}",
            f"{r['after']['median_ms']:.3f}",
            f"{r['median_ratio']:.3f}",
            f"{r['before']['p99_ms']:.3f}",
            f"{r['after']['p99_ms']:.3f}",
            f"{r['p99_ratio']:.3f}",
        ]
        for name, r in rows.items()
    ]
    columns = ["scenario", "median ms before", "after", "ratio", "p99 ms before", "after", "ratio"]
    text = table(cells, columns, "l" + "r" * 6)
    print(text)
    if args.json is not None:
        payload = {
            "method": "per-step process CPU time of mpc.CEC defaults, each step's fastest of "
            f"{args.repeat} runs of seeds 0..{args.seeds - 1}, the two checkouts in worker "
            "processes asked in turn (order alternating)",
            "before": str(args.before),
            "after": str(args.after),
            "machine": machine(),
            "scenarios": rows,
            "table": text,
        }
        write_json(args.json, payload)
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
