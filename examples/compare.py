"""Compare the controllers on a scenario (default: the course) over many noise seeds.

Runs each chosen controller of :mod:`sim.lab.controllers` — by default p (the starter's P
controller), sqp (``mpc.CEC``), cvxpy (``mpc.CEC(solver="cvxpy")``), gpi (``gpi.solve``)
and nlp (``mpc.NLP``, CasADi + IPOPT), or any CEC backend name (``daqp``, ...) — on the
same noise seeds through :func:`sim.evaluate_many`, prints a markdown table, and saves a box
plot of the errors, a bar chart of the time per control step, the table, JSON and the
per-seed CSV in ``--out`` (required: nothing is written to the working folder unless
asked). A controller whose optional dependency is not installed is skipped with the
install hint.

Examples
--------
    python examples/compare.py --seeds 100 --workers 2 --out /tmp/cmp
    python examples/compare.py --controllers p,nlp --seeds 10 --steps 120 --out /tmp/cmp
    python examples/compare.py --scenario narrow-gap --controllers sqp,gpi --seeds 20 --out /tmp/gap
    RAY_ADDRESS=auto python examples/compare.py --seeds 1000 --workers ray --out /tmp/cmp
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path

import sim
import sim.lab.controllers as catalogue
from sim.lab.cli import (
    MAX_SEEDS,
    ArgumentParser,
    add_policy_options,
    add_run_options,
    add_scenario_argument,
    blame_policy_file,
    controller_names,
    description,
    int_in,
    one_line,
    output_dir_for,
    refuse_unused,
    run_main,
    scenario_from_args,
)
from sim.lab.evaluation import jsonable
from sim.lab.machine import machine_line

#: The default --controllers; any name of sim.lab.controllers works.
CONTROLLERS = ("p", "sqp", "cvxpy", "gpi", "nlp")
OUTPUTS = ("compare.md", "compare.json", "compare.csv", "errors.png", "ms_per_step.png")
#: ``--cvxpy-seeds`` when not given (the option's default is None, so that it is refused
#: without the cvxpy controller even when given as 5).
CVXPY_SEEDS = 5


def make_factory(
    name: str, scenario: sim.Scenario, policy_path: Path | None, no_cache: bool = False
) -> Callable:
    """A picklable factory of the controller ``name`` of :mod:`sim.lab.controllers`.

    The controller is built once here, so that a bad option or a missing dependency shows
    before the runs; a GPI policy is solved or loaded once here and each worker loads the
    file (or gets a copy with ``no_cache``).

    Raises
    ------
    ImportError
        If the controller's optional dependency or QP backend is not installed (the
        message says which).
    """
    if name == "gpi":
        with blame_policy_file():
            return catalogue.controller_factory(
                name,
                scenario,
                path=policy_path,
                use_cache=not no_cache,
                report=lambda line: print(f"gpi: {line}", file=sys.stderr),
            )
    from mpc import SolverNotFound

    factory = catalogue.controller_factory(name, scenario)
    try:
        factory()
    except SolverNotFound as exc:  # the backend's package is not installed
        raise ImportError(str(exc)) from None
    return factory


def parse_controllers(text: str) -> list[str]:
    """``--controllers``: distinct comma-separated names of :mod:`sim.lab.controllers`."""
    return controller_names(text)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=description(__doc__))
    parser.add_argument(
        "--controllers",
        type=parse_controllers,
        default=list(CONTROLLERS),
        help="comma-separated controllers of sim.lab.controllers (any CEC backend name too; "
        f"default: {','.join(CONTROLLERS)})",
    )
    add_run_options(parser, seeds=20)
    parser.add_argument("--out", type=output_dir_for(OUTPUTS), required=True, help="output folder")
    add_policy_options(parser)
    parser.add_argument(
        "--cvxpy-seeds",
        type=int_in(1, MAX_SEEDS),
        default=None,
        help="cvxpy (the readable reference, about 100x slower) runs on the first N seeds "
        f"only (default {CVXPY_SEEDS}, capped at --seeds; only with the cvxpy controller)",
    )
    add_scenario_argument(parser)
    args = parser.parse_args(argv)
    chosen = f"got --controllers {','.join(args.controllers)}"
    if "gpi" not in args.controllers:
        why = f"only used with the gpi controller, {chosen}"
        refuse_unused(parser, args, ("--policy-file", "--no-cache"), why)
    if "cvxpy" not in args.controllers:
        why = f"only used with the cvxpy controller, {chosen}"
        refuse_unused(parser, args, ("--cvxpy-seeds",), why)
    args.cvxpy_seeds = CVXPY_SEEDS if args.cvxpy_seeds is None else args.cvxpy_seeds
    scenario = scenario_from_args(args)

    factories: dict[str, Callable] = {}
    skipped: dict[str, str] = {}
    for name in args.controllers:
        try:
            factories[name] = make_factory(name, scenario, args.policy_file, args.no_cache)
        except ImportError as exc:  # an optional dependency: skip with its install hint
            skipped[name] = one_line(exc)
            print(f"skipped {name}: {skipped[name]}", file=sys.stderr)
    if not factories:
        raise ValueError(f"--controllers: none of {','.join(args.controllers)} can run here")

    slow = {n: f for n, f in factories.items() if n == "cvxpy"}
    fast = {n: f for n, f in factories.items() if n not in slow}
    done = {}
    if fast:
        done.update(sim.evaluate_many(fast, scenario, range(args.seeds), workers=args.workers))
    if slow:
        n_slow = min(args.cvxpy_seeds, args.seeds)
        done.update(sim.evaluate_many(slow, scenario, range(n_slow), workers=args.workers))
    evaluations = {name: done[name] for name in factories}
    table = sim.markdown_table(evaluations)
    machine = (
        f"{machine_line()}; workers={args.workers or 1}; "
        f"{args.seeds} seeds x {scenario.steps} steps on scenario {scenario.name!r}"
    )
    skipped_lines = "".join(f"- skipped {n}: {r}\n" for n, r in skipped.items())
    print(table)
    print(machine)
    print(skipped_lines, end="")

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.md").write_text(table + "\n" + machine + "\n" + skipped_lines)
    payload = {
        "machine": machine,
        "skipped": skipped,
        "evaluations": {name: ev.to_dict() for name, ev in evaluations.items()},
    }
    (out / "compare.json").write_text(json.dumps(jsonable(payload), indent=1) + "\n")
    sim.write_csv(evaluations.values(), out / "compare.csv")
    sim.plot.plot_error_boxes(evaluations).savefig(out / "errors.png", dpi=110)
    sim.plot.plot_timing(evaluations).savefig(out / "ms_per_step.png", dpi=110)
    print(f"saved {out}/{', '.join(OUTPUTS)}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
