"""The scenario table: mpc.CEC (defaults) on every built-in scenario over noise seeds.

    python docs/scenarios/measure.py [--seeds 100] [--workers 1] [--out docs/scenarios]

Writes ``results.md`` and ``results.json`` in ``--out``: per scenario the runs with a
collision, error_trans (mean ± 95 % half-width), error_rot, the worst clearance over all
runs and the time per control step (median, p99 over all steps of all runs), measured by
:func:`sim.evaluate`. Timings depend on the machine and its load.
"""

from __future__ import annotations

import json
import sys
from functools import partial
from pathlib import Path

import sim
from sim.lab.cli import (
    MAX_SEEDS,
    ArgumentParser,
    int_in,
    output_dir_for,
    parse_scenario,
    parse_workers,
    refuse_repeated,
    run_main,
)
from sim.lab.evaluation import jsonable, mean_spread_cell
from sim.lab.evaluation import table as markdown
from sim.lab.machine import machine_line

#: The files written in ``--out``.
OUTPUTS = ("results.md", "results.json")


def measure(names: list[str], seeds: int, workers) -> dict[str, sim.Evaluation]:
    import mpc

    out = {}
    for name in names:
        scenario = sim.make_scenario(name)
        out[name] = sim.evaluate(
            partial(mpc.CEC, scenario), scenario, seeds=range(seeds), workers=workers, name=name
        )
        ev = out[name]
        print(
            f"  {name}: error_trans {ev.stats['error_trans'].mean:.2f}, "
            f"collision runs {int((ev.values('collisions') > 0).sum())}, "
            f"min clearance {ev.stats['min_clearance'].min:.3f}, wall {ev.wall_time_s:.0f} s",
            file=sys.stderr,
        )
    return out


COLUMNS = (
    "scenario", "runs", "runs with collision", "error_trans", "error_rot", "min clearance m",
    "ms/step median", "p99",
)  # fmt: skip


def table(evaluations: dict[str, sim.Evaluation]) -> str:
    cells = []
    for name, ev in evaluations.items():
        st = ev.stats
        cells.append(
            [
                name,
                ev.n_runs,
                int((ev.values("collisions") > 0).sum()),
                mean_spread_cell(st["error_trans"].mean, st["error_trans"].half_width, 2),
                mean_spread_cell(st["error_rot"].mean, st["error_rot"].half_width, 2),
                f"{st['min_clearance'].min:.3f}",
                f"{ev.timing['median_ms']:.2f}",
                f"{ev.timing['p99_ms']:.2f}",
            ]
        )
    return markdown(cells, COLUMNS, "l" + "r" * (len(COLUMNS) - 1))


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "names",
        nargs="*",
        type=parse_scenario,
        help="scenarios, registered names or .toml files (default: every registered one)",
    )
    parser.add_argument(
        "--seeds", type=int_in(1, MAX_SEEDS), default=100, help="noise seeds 0..N-1"
    )
    parser.add_argument("--workers", type=parse_workers, default=None, help="1, an int, 'ray'")
    parser.add_argument(
        "--out",
        type=output_dir_for(OUTPUTS),
        default=str(Path(__file__).parent),
        help="output folder (created if missing; default: this script's folder)",
    )
    args = parser.parse_args(argv)
    refuse_repeated(parser, args, ["names"])
    evaluations = measure(args.names or sim.list_scenarios(), args.seeds, args.workers)
    text = table(evaluations)
    machine = f"{machine_line()}, workers={args.workers or 1}"
    print(text)
    print(machine)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.md").write_text(text + "\n\n" + machine + "\n")
    payload = {"machine": machine, "evaluations": {n: e.to_dict() for n, e in evaluations.items()}}
    (args.out / "results.json").write_text(
        json.dumps(jsonable(payload), indent=1, allow_nan=False) + "\n"
    )
    print(f"wrote {args.out / 'results.md'} and results.json", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
