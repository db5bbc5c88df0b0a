"""Track the course's reference with one controller and print the seed's statistics.

Examples
--------
    python examples/track.py --solver sqp
    python examples/track.py --solver p --gif out.gif --plot out.png
    python examples/track.py --solver gpi --seed 3 --json
    python examples/track.py --solver daqp        # any installed qpsolvers backend
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import sim
from sim.cli import course_scenario, parse_steps

SOLVERS = ("p", "sqp", "cvxpy", "gpi", "nlp")


class NotAvailable(Exception):
    """The chosen solver cannot be used here (not built yet, or a dependency is missing)."""


def make_controller(
    solver: str, scenario: sim.Scenario, policy_file: Path | None, no_cache: bool = False
):
    """Build the controller named ``solver``; returns (controller, a note for the user)."""
    if solver == "p":
        return sim.PController(scenario), "starter P controller"
    if solver == "gpi":
        return _gpi_policy(scenario, policy_file, no_cache)
    try:
        import mpc
    except ImportError as exc:
        raise NotAvailable(f"the mpc package cannot be imported ({exc})") from None
    if solver == "nlp":
        if not hasattr(mpc, "NLP"):
            raise NotAvailable("mpc.NLP (the CasADi/IPOPT reference) is not built yet")
        try:
            return mpc.NLP(scenario), "NLP CEC (CasADi + IPOPT)"
        except ImportError as exc:  # the message names the install command
            raise NotAvailable(str(exc)) from None
    if not hasattr(mpc, "CEC"):
        raise NotAvailable("mpc.CEC (the sequential-QP CEC) is not built yet")
    backend = "osqp" if solver == "sqp" else solver
    try:
        controller = mpc.CEC(scenario, solver=backend)
    except ValueError as exc:  # unknown or uninstalled backend: the message lists them
        raise NotAvailable(str(exc)) from None
    return controller, f"sequential-QP CEC on {backend}"


def _gpi_policy(scenario: sim.Scenario, policy_file: Path | None, no_cache: bool = False):
    try:
        import gpi
    except ImportError as exc:
        raise NotAvailable(f"the gpi package cannot be imported ({exc})") from None
    if not hasattr(gpi, "solve_cached"):
        raise NotAvailable("gpi.solve (generalized policy iteration) is not built yet")
    policy, path, loaded = gpi.solve_cached(scenario, path=policy_file, use_cache=not no_cache)
    if loaded:
        return policy, f"GPI policy loaded from {path}"
    res = policy.result
    note = (
        f"GPI policy solved in {res.build_time + res.solve_time:.1f} s "
        f"({res.nit} iterations, converged={res.success}); "
        + ("not cached" if path is None else f"saved to {path}")
    )
    return policy, note


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--solver",
        default="sqp",
        help=f"one of {', '.join(SOLVERS)}, or any installed qpsolvers backend name "
        "(daqp, proxqp, piqp, clarabel, ...) for the CEC's QPs (default: sqp)",
    )
    parser.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    parser.add_argument(
        "--steps", type=parse_steps, default=None, help="control steps (default 240)"
    )
    parser.add_argument("--no-noise", action="store_true", help="run the noise-free model")
    parser.add_argument("--plot", type=Path, metavar="FILE.png", help="save the trajectory")
    parser.add_argument("--gif", type=Path, metavar="FILE.gif", help="save an animation")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--policy-file", type=Path, help="GPI policy cache (.npz)")
    parser.add_argument(
        "--no-cache", action="store_true", help="solve the GPI policy without the file cache"
    )
    args = parser.parse_args(argv)

    scenario = course_scenario(args.steps)
    try:
        controller, note = make_controller(args.solver, scenario, args.policy_file, args.no_cache)
    except NotAvailable as exc:
        print(f"not available yet: {exc}", file=sys.stderr)
        return 2

    result = sim.simulate(controller, scenario, seed=args.seed, noise=not args.no_noise)
    summary = result.summary()
    summary["solver"] = args.solver
    if args.plot:
        sim.plot.plot_trajectory(result, title=f"{args.solver}: {note}").savefig(args.plot, dpi=120)
    if args.gif:
        sim.plot.save_gif(result, args.gif)

    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{args.solver}: {note}")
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
    for name, path in (("trajectory", args.plot), ("animation", args.gif)):
        if path:
            print(f"Saved {name} to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
