"""Certify a controller's safety over many noise seeds: a collision bound, clearance
quantiles and the worst runs.

Runs ``--runs`` seeds from ``--seed-start`` through :func:`sim.certify` (in batches, with a
progress bar), appending one row per seed to ``OUT/runs.csv``; running the same command
again continues where it stopped. Then writes to ``OUT``: ``report.md`` (the table and the
worst runs with the commands that replay them), ``summary.json``, ``min_clearance.png``
(histogram, worst runs marked) and ``worst_<rank>_seed<seed>.png`` (their trajectories).

The default seeds start at 100000, away from the seeds 0-99 the controllers were tuned
and compared on. One call at a time per ``OUT`` (a second one fails at once naming the
first one's pid); Ctrl-C or SIGTERM keep the finished batches (exit 130 or 143) and are
logged in ``OUT/runs.sessions.jsonl``. ``--runs`` is at most ``sim.certify.MAX_RUNS``
(1,000,000); ``--policy-file`` is only for ``--solver gpi``.

Examples
--------
    python examples/certify.py --runs 1000 --workers 2 --out /tmp/certify
    RAY_ADDRESS=auto python examples/certify.py --runs 20000 --workers ray --out docs/certify
    python examples/certify.py --solver gpi --runs 2000 --workers 2 --out /tmp/certify-gpi
    python examples/certify.py --scenario course-noise2x --runs 2000 --out /tmp/noise2x
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

import sim
import sim.lab.controllers as catalogue
from sim.lab.certify import MAX_RUNS, MAX_SEED, Terminated
from sim.lab.cli import (
    ArgumentParser,
    add_scenario_argument,
    add_steps_option,
    blame,
    blame_policy_file,
    controller_name,
    description,
    int_in,
    output_dir_for,
    parse_seed,
    parse_workers,
    policy_file,
    refuse_unused,
    run_main,
    scenario_from_args,
)
from sim.lab.evaluation import table
from sim.lab.machine import machine_line
from sim.lab.parallel import init_ray

COURSE_STEPS = 240
#: The files of ``--out`` read or written by name (the worst runs' plots are new names):
#: each that exists must be a writable regular file (a FIFO blocks the call that opens it,
#: a device never ends).
OUT_FILES = (
    "runs.csv", "runs.meta.json", "runs.sessions.jsonl", "runs.lock", "report.md",
    "summary.json", "min_clearance.png",
)  # fmt: skip


def make_factory(
    solver: str, scenario: sim.Scenario, policy_file: Path | None, progress: bool = True
) -> Callable:
    """A picklable factory of the controller ``solver`` of :mod:`sim.lab.controllers`;
    ``progress``: show the GPI solve's progress bar (``--no-progress`` hides it)."""
    if solver == "gpi":
        with blame_policy_file():
            return catalogue.controller_factory(
                "gpi",
                scenario,
                path=policy_file,
                report=lambda line: print(f"gpi: {line}", file=sys.stderr),
                progress=progress,
            )
    with blame("--solver", solver):
        factory = catalogue.controller_factory(solver, scenario)
        factory()  # a bad backend or a missing dependency shows now, not in a worker
    return factory


def replay_command(args: argparse.Namespace, seed: int) -> str:
    """The examples/track.py command that replays ``seed`` with this solver and scenario."""
    cmd = ["python", "examples/track.py", "--solver", args.solver, "--seed", str(seed)]
    if args.scenario != "course":
        cmd += ["--scenario", args.scenario]
    if args.steps is not None:
        cmd += ["--steps", str(args.steps)]
    if args.policy_file is not None:
        cmd += ["--policy-file", str(args.policy_file)]
    return shlex.join(cmd)


def check_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse options the chosen solver does not use and a seed range beyond
    :data:`MAX_SEED` (so that every call that runs can print replay commands that work);
    ``--out``'s files are checked while parsing (:func:`sim.lab.cli.output_dir_for`)."""
    if args.solver != "gpi":
        why = f"only used with --solver gpi, got --solver {args.solver}"
        refuse_unused(parser, args, ("--policy-file",), why)
    last = args.seed_start + args.runs - 1
    if last > MAX_SEED:
        parser.error(
            f"argument --seed-start: the last seed {args.seed_start} + {args.runs} - 1 = {last} "
            f"exceeds {MAX_SEED}"
        )


def missing_folders(path: Path) -> list[Path]:
    """``path`` and those of its parents that do not exist, the deepest first: what
    ``path.mkdir(parents=True)`` creates."""
    missing = []
    while not path.exists() and path != path.parent:
        missing.append(path)
        path = path.parent
    return missing


def remove_empty(folders: list[Path]) -> None:
    """Remove ``folders`` (the deepest first) while they are empty: a call that wrote
    nothing leaves no folder it created."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:  # not empty (or gone): keep it and its parents
            return


def _worst_plots(cert: sim.Certification, factory: Callable, args, out: Path) -> list[str]:
    cells = []
    for rank, row in enumerate(cert.worst(args.worst), start=1):
        seed, step = row["seed"], row["min_clearance_step"]
        result = cert.replay(factory, seed)
        if not np.isclose(result.min_clearance, row["min_clearance"], rtol=0, atol=1e-12):
            print(
                f"warning: replaying seed {seed} gives min clearance {result.min_clearance:.6f}"
                f", the row says {row['min_clearance']:.6f} (the controller is not reproducible)",
                file=sys.stderr,
            )
        title = (
            f"{args.solver} on {cert.scenario.name}, seed {seed}: min clearance "
            f"{row['min_clearance']:.4f} m at step {step}"
        )
        fig = sim.plot.plot_trajectory(result, title=title)
        ax = fig.axes[0]
        ax.plot(*result.states[step, :2], "o", ms=12, mfc="none", mec="tab:red", mew=2)
        fig.savefig(out / f"worst_{rank}_seed{seed}.png", dpi=110)
        command = replay_command(args, seed)
        cells.append(
            [
                rank,
                seed,
                f"{row['min_clearance']:.4f}",
                step,
                row["collisions"],
                f"{row['error_trans']:.2f}",
                f"`{command}`",
            ]
        )
        print(f"worst #{rank}: seed {seed}, min clearance {row['min_clearance']:.4f} m: {command}")
    columns = ("rank", "seed", "min clearance [m]", "at step", "steps in collision")
    columns += ("error_trans", "replay")
    return table(cells, columns, "rrrrrrl").splitlines()


def write_report(
    cert: sim.Certification, factory: Callable, args: argparse.Namespace, argv: list[str] | None
) -> None:
    """Write report.md, summary.json, the histogram and the worst runs' plots to ``--out``."""
    table = cert.to_markdown()
    worst = _worst_plots(cert, factory, args, args.out)
    fig = cert.plot_histogram(worst=args.worst)
    fig.savefig(args.out / "min_clearance.png", dpi=120)
    cert.to_json(args.out / "summary.json")
    machine = machine_line()
    command = shlex.join(["python", "examples/certify.py", *(argv or sys.argv[1:])])
    report = [
        f"# Certification: {args.solver} on {cert.scenario.name}",
        "",
        f"`{command}` — {machine}; the {cert.n_runs} runs took "
        f"{sum(x['wall_time_s'] for x in cert.sessions):.0f} s over {len(cert.sessions)} "
        f"call(s) (workers {', '.join(sorted({x['workers'] for x in cert.sessions}))}); "
        "timings on a shared machine are rough.",
        "",
        table,
        f"## The {len(worst) - 2} runs closest to an obstacle",
        "",
        *worst,
        "",
    ]
    (args.out / "report.md").write_text("\n".join(report))
    print(table)
    print(f"Saved {args.out / 'report.md'}, summary.json, min_clearance.png and the worst runs")


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=description(__doc__))
    add_scenario_argument(parser)
    parser.add_argument(
        "--solver",
        type=controller_name(),
        default="sqp",
        help="a controller of sim.lab.controllers, as in examples/track.py (default sqp)",
    )
    parser.add_argument(
        "--runs",
        type=int_in(1, MAX_RUNS),
        default=1000,
        help=f"seeds, <= {MAX_RUNS} (default 1000)",
    )
    parser.add_argument(
        "--seed-start",
        type=parse_seed,
        default=100000,
        help="the first seed (default 100000)",
    )
    parser.add_argument(
        "--workers",
        type=parse_workers,
        default=None,
        help="1 (in-process, default), N processes, or 'ray' (RAY_ADDRESS or a local Ray)",
    )
    parser.add_argument(
        "--batch-size",
        type=int_in(1, MAX_RUNS),
        default=None,
        help="seeds per batch (rows saved after each; default 25 per worker)",
    )
    parser.add_argument(
        "--out", type=output_dir_for(OUT_FILES), required=True, help="output folder"
    )
    add_steps_option(parser, "cut the runs short")
    parser.add_argument("--worst", type=int_in(0, 1000), default=5, help="worst runs kept (5)")
    parser.add_argument(
        "--policy-file",
        type=policy_file,
        help="GPI policy file (.npz, appended to a name without an extension; only with "
        "--solver gpi)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    check_options(parser, args)

    scenario = scenario_from_args(args)
    factory = make_factory(args.solver, scenario, args.policy_file, not args.no_progress)
    csv_path = args.out / "runs.csv"
    if args.workers == "ray":  # Ray missing or no cluster: refused before --out is created
        init_ray("--workers ray")
    created = missing_folders(args.out)
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        cert = sim.certify(
            factory,
            scenario,
            runs=args.runs,
            workers=args.workers,
            seed_start=args.seed_start,
            batch_size=args.batch_size,
            path=csv_path,
            name=args.solver,
            fresh=args.solver != "gpi",  # a GPI policy is stateless and large to load
            progress=not args.no_progress,
        )
    except RuntimeError as exc:  # a killed worker: the finished batches are saved
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print(
            f"\ninterrupted{' by SIGTERM' if isinstance(exc, Terminated) else ''}: the finished "
            f"batches are in {csv_path}; run the same command again to continue",
            file=sys.stderr,
        )
        return 143 if isinstance(exc, Terminated) else 130
    finally:  # refused (or stopped before writing): leave no folder behind
        remove_empty(created)

    if cert.new_runs < cert.n_runs:
        print(
            f"resumed: {cert.n_runs - cert.new_runs} runs read from {csv_path}, "
            f"{cert.new_runs} run now",
            file=sys.stderr,
        )
    write_report(cert, factory, args, argv)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
