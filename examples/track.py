"""Track a scenario's reference with one controller and print the seed's statistics.

Examples
--------
    python examples/track.py --solver sqp
    python examples/track.py --solver p --gif out.gif --plot out.png
    python examples/track.py --solver gpi --seed 3 --json
    python examples/track.py --solver daqp        # any installed qpsolvers backend
    python examples/track.py --scenario slalom    # any registered scenario (--list-scenarios)
    python examples/track.py --scenario examples/scenarios/my-circle.toml --solver sqp
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import sim
import sim.lab.controllers as catalogue
from sim.lab.cli import (
    ArgumentParser,
    add_policy_options,
    add_scenario_argument,
    add_steps_option,
    blame,
    blame_policy_file,
    controller_name,
    description,
    gif_file,
    parse_seed,
    plot_file,
    refuse_unused,
    run_main,
    scenario_from_args,
)
from sim.lab.evaluation import diagnostics_text, jsonable

#: The controllers listed first in --help; every name of sim.lab.controllers works.
SOLVERS = ("p", "sqp", "cvxpy", "gpi", "nlp")
#: ``--seed`` when not given (the option's default is None, so that it is refused with
#: ``--no-noise`` even when given as 0).
SEED = 0


def make_controller(
    solver: str, scenario: sim.Scenario, policy_path: Path | None, no_cache: bool = False
):
    """Build the controller ``solver`` of :mod:`sim.lab.controllers`; returns (controller, a note).

    For ``gpi`` the policy comes from ``policy_path`` (loaded, or solved and saved there),
    else from the cache (``no_cache``: solved, no file read or written).
    """
    if solver == "gpi":
        notes: list[str] = []
        options = {"path": policy_path, "use_cache": not no_cache, "report": notes.append}
        with blame_policy_file():
            controller = catalogue.make_controller(solver, scenario, **options)
        return controller, notes[-1]
    with blame("--solver", solver):
        controller = catalogue.make_controller(solver, scenario)
    return controller, catalogue.controller_spec(solver).description


def field_note(controller) -> str | None:
    """One line on the CEC's path field (:mod:`mpc.field`): computed or loaded, where; None
    for a controller without one."""
    paths = getattr(controller, "paths", None)
    if paths is None:
        return None
    if paths.loaded:
        return f"Path field: loaded from {paths.path} in {paths.seconds:.3f} s"
    where = "not cached" if paths.path is None else f"saved to {paths.path}"
    return f"Path field: computed in {paths.seconds:.3f} s, {where}"


def horizon_note(controller) -> str | None:
    """One line on how the CEC's horizon and gap cap were chosen (:mod:`mpc.horizon`); None
    for a controller whose horizon and gap cap were both set, or that has none."""
    choice = getattr(controller, "horizon_choice", None)
    return None if choice is None else choice.describe()


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=description(__doc__))
    parser.add_argument(
        "--solver",
        type=controller_name(),
        default="sqp",
        help=f"a controller of sim.lab.controllers: {', '.join(SOLVERS)}, or any qpsolvers backend "
        "name (daqp, proxqp, piqp, clarabel, ...) for the CEC's QPs (default: sqp)",
    )
    parser.add_argument(
        "--seed",
        type=parse_seed,
        default=None,
        help=f"noise seed >= 0 (default {SEED}; not with --no-noise)",
    )
    add_steps_option(parser)
    parser.add_argument("--no-noise", action="store_true", help="run the noise-free model")
    parser.add_argument(
        "--plot", type=plot_file, metavar="FILE.png", help="save the trajectory (.png, .pdf, ...)"
    )
    parser.add_argument("--gif", type=gif_file, metavar="FILE.gif", help="save an animation")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_policy_options(parser, metavar="FILE.npz")
    add_scenario_argument(parser)
    args = parser.parse_args(argv)
    if args.solver != "gpi":
        why = f"only used with --solver gpi, got --solver {args.solver}"
        refuse_unused(parser, args, ("--policy-file", "--no-cache"), why)
    if args.no_noise:
        refuse_unused(parser, args, ("--seed",), "the noise seed is not used with --no-noise")
    args.seed = SEED if args.seed is None else args.seed
    if args.plot is not None and args.gif is not None and args.plot.resolve() == args.gif.resolve():
        parser.error(f"argument --gif: the same file as --plot: {str(args.gif)!r}")

    scenario = scenario_from_args(args)
    controller, note = make_controller(args.solver, scenario, args.policy_file, args.no_cache)
    result = sim.simulate(controller, scenario, seed=args.seed, noise=not args.no_noise)
    summary = result.summary()
    summary["solver"] = args.solver
    diagnostics = result.info_summary()
    if diagnostics:
        summary["diagnostics"] = diagnostics
    account = risk_account(controller)
    if account is not None:
        summary["risk_spent"], summary["risk_budget"] = account
    if args.plot:
        figure = sim.plot.plot_trajectory(result, title=f"{args.solver}: {note}")
        figure.savefig(args.plot, dpi=120)
    if args.gif:
        sim.plot.save_gif(result, args.gif)

    if args.json:
        print(json.dumps(jsonable(summary), indent=2))
        return 0
    print(f"{args.solver}: {note}")
    for line in (horizon_note(controller), field_note(controller)):
        if line is not None:
            print(line)
    print(f"Scenario: {scenario.name} ({scenario.steps} steps of {scenario.dt:g} s)")
    print(f"Total time: {summary['total_time_s']:.3f} s")
    print(
        f"Average iteration time: {summary['mean_ms']:.3f} ms "
        f"(median {summary['median_ms']:.3f}, p95 {summary['p95_ms']:.3f}, "
        f"max {summary['max_ms']:.3f})"
    )
    print(f"Final error_trans: {summary['error_trans']:.2f}")
    print(f"Final error_rot: {summary['error_rot']:.2f}")
    print(
        f"Course convention: error_trans {summary['course_error_trans']:.2f}, "
        f"error_rot {summary['course_error_rot']:.2f}"
    )
    print(
        f"Collisions: {summary['collisions']}, minimum clearance "
        f"{summary['min_clearance']:.3f} m, clipped controls {summary['clipped']}"
    )
    if account is not None:
        spent, budget = account
        over = (
            ": over the budget, beyond what the controller can promise on this scenario"
            " (its noise against the room its obstacles leave)"
            if spent > budget
            else ""
        )
        print(f"Risk account: {spent:.2g} spent of the run's budget {budget:.2g}{over}")
    if diagnostics:
        print(f"Diagnostics: {diagnostics_text(diagnostics)}")
    for name, path in (("trajectory", args.plot), ("animation", args.gif)):
        if path:
            print(f"Saved {name} to {path}")
    return 0


def risk_account(controller) -> tuple[float, float] | None:
    """(the collision risk the CEC's guard booked over the run, its run budget), or None
    for a controller without a risk account (or without a budget: ``risk=None``)."""
    spent = getattr(controller, "risk_spent", None)
    settings = getattr(controller, "settings", None)
    budget = getattr(getattr(settings, "safety", None), "risk", None)
    if spent is None or budget is None:
        return None
    return float(spent), float(budget)


if __name__ == "__main__":
    sys.exit(run_main(main))
