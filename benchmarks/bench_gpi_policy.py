"""The GPI policy against the CEC: the ablation of the gap, the scenarios, the collision check.

Ablation (default): solves the course's MDP for each variant of the parameters, runs each
variant of the policy's lookahead on the same seeds as ``mpc.CEC`` (defaults) and prints
error_trans, its ratio to the CEC's measured in the same run, collisions, the minimum
clearance and the policy's ms per step::

    python benchmarks/bench_gpi_policy.py --seeds 20

Scenarios (``--scenarios``): the default GPI policy against the CEC on the course
(``--seeds``), and on the course with its noise doubled, the circle and the lemniscate of
``bench_cec.py`` (``--other-seeds``)::

    python benchmarks/bench_gpi_policy.py --scenarios --seeds 100 --other-seeds 20

Collision check (``--collisions N``): the default course policy over seeds 0 .. N-1 with
``sim.evaluate(workers=1)``::

    python benchmarks/bench_gpi_policy.py --collisions 2000

Policies are solved once and kept in the GPI cache (``--no-cache`` to solve without it).
Results go to ``benchmarks/results/gpi_policy*.json``. Times are disturbed by other load.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

import sim
from sim.lab.cli import (
    MAX_SEEDS,
    ArgumentParser,
    add_seeds_option,
    int_in,
    json_file,
    run_main,
)
from sim.lab.evaluation import jsonable, table
from sim.lab.statistics import MetricStats

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, results_json, write_json
from bench_cec import quality_scenarios

#: The default of ``--seeds`` and ``--other-seeds``.
SEEDS = 20
OLD_MDP = {
    "safety_margin": 0.1,
    "safety_sigmas": 0.0,
    "collision_cost": 20.0,
    "R": ((0.02, 0.0), (0.0, 0.01)),
}
NEW_R = {k: v for k, v in OLD_MDP.items() if k != "R"}
OLD_POLICY = {"horizon": 1, "quadrature": 3}

#: (label, MDP parameter overrides, policy options): the steps from the old defaults to
#: the new ones, then single changes of the new defaults.
ABLATION = [
    (
        "old defaults: margin 0.1 m, penalty 20, R (0.02, 0.01), 1 step, 3x3 points",
        OLD_MDP,
        OLD_POLICY,
    ),
    ("+ lookahead on the predicted mean", OLD_MDP, {"horizon": 1}),
    ("+ two-step lookahead", OLD_MDP, {}),
    ("+ R = diag(0.01, 0.003)", NEW_R, {}),
    ("+ margin 3.25 sigma = 0.13 m, penalty 5", {"safety_sigmas": 3.25}, {}),
    ("+ margin 4.5 sigma = 0.18 m (new defaults)", {}, {}),
    ("new defaults, 3x3 noise points", {}, {"quadrature": 3}),
    ("new defaults, gamma 0.9", {"gamma": 0.9}, {}),
    (
        "new defaults, MDP margin 0.05 m (policy 0.18)",
        {"safety_sigmas": 0.0},
        {"safety_margin": 0.18},
    ),
]


def _policy_factory(scenario, params: dict, options: dict, use_cache: bool):
    import gpi

    policy, _, _ = gpi.solve_cached(
        scenario, params=gpi.Parameters(**params), use_cache=use_cache, progress=False
    )
    if options:
        policy = gpi.Policy(
            scenario,
            policy.grid,
            policy.params,
            policy.values,
            policy.actions,
            policy.result,
            **options,
        )
    return policy


def _default_policy(scenario, use_cache: bool):
    import gpi

    policy, _, _ = gpi.solve_cached(scenario, use_cache=use_cache, progress=False)
    return policy


def _row(label: str, ev: sim.Evaluation, cec: float) -> dict:
    et = ev.values("error_trans")
    ms = ev.step_ms.ravel() if ev.step_ms is not None else np.array([np.nan])
    return {
        "variant": label,
        "runs": int(et.size),
        "error_trans": float(et.mean()),
        # Student's t, as every table of the toolkit (sim.MetricStats), not 1.96 sigma
        "ci95": MetricStats.of(et, 0.95).half_width if et.size > 1 else 0.0,
        "ratio_to_cec": float(et.mean() / cec),
        "runs_with_collision": int(np.sum(ev.values("collisions") > 0)),
        "min_clearance": float(ev.values("min_clearance").min()),
        "ms_median": float(np.median(ms)),
        "ms_p99": float(np.percentile(ms, 99)),
    }


COLUMNS = (
    "variant", "runs", "error_trans", "ratio to CEC", "runs with collision", "min clearance m",
    "ms/step median", "p99",
)  # fmt: skip


def _table(rows: list[dict]) -> str:
    cells = [
        [
            r["variant"],
            r["runs"],
            f"{r['error_trans']:.2f} ± {r['ci95']:.2f}",
            f"{r['ratio_to_cec']:.3f}",
            r["runs_with_collision"],
            f"{r['min_clearance']:.3f}",
            f"{r['ms_median']:.2f}",
            f"{r['ms_p99']:.2f}",
        ]
        for r in rows
    ]
    return table(cells, COLUMNS, "lrrrrrrr")


def _cec(scenario, seeds) -> sim.Evaluation:
    import mpc

    return sim.evaluate(partial(mpc.CEC, scenario), scenario, seeds=seeds, workers=1, name="cec")


def ablation(seeds: range, use_cache: bool) -> list[dict]:
    scenario = sim.course()
    cec = _cec(scenario, seeds)
    cec_mean = float(cec.values("error_trans").mean())
    rows = [{**_row("CEC (mpc.CEC defaults)", cec, cec_mean)}]
    print(_table(rows), flush=True)
    for label, params, options in ABLATION:
        t0 = time.perf_counter()
        policy = _policy_factory(scenario, params, options, use_cache)
        ev = sim.evaluate(lambda p=policy: p, scenario, seeds=seeds, workers=1, name=label)
        rows.append(_row(label, ev, cec_mean))
        print(
            f"{_table(rows[-1:]).splitlines()[-1]}  ({time.perf_counter() - t0:.0f} s)", flush=True
        )
    return rows


def scenarios(seeds: int, other_seeds: int, use_cache: bool) -> list[dict]:
    rows = []
    for name, scenario in quality_scenarios().items():
        n = seeds if name == "course" else other_seeds
        cec = _cec(scenario, range(n))
        cec_mean = float(cec.values("error_trans").mean())
        t0 = time.perf_counter()
        policy = _default_policy(scenario, use_cache)
        solve_s = time.perf_counter() - t0
        ev = sim.evaluate(lambda p=policy: p, scenario, seeds=range(n), workers=1, name="gpi")
        rows.append(
            {
                **_row(f"{name}: CEC", cec, cec_mean),
                "scenario": name,
            }
        )
        rows.append({**_row(f"{name}: GPI", ev, cec_mean), "scenario": name, "solve_s": solve_s})
        print(_table(rows[-2:]), flush=True)
    return rows


def collisions(runs: int, use_cache: bool) -> dict:
    scenario = sim.course()
    policy = _default_policy(scenario, use_cache)
    t0 = time.perf_counter()
    ev = sim.evaluate(lambda: policy, scenario, seeds=range(runs), workers=1, name="gpi")
    row = _row("GPI default, course", ev, float("nan"))
    hits = ev.values("collisions")
    row["collision_steps"] = int(hits.sum())
    row["seeds_with_collision"] = [int(s) for s, n in zip(ev.seeds, hits, strict=True) if n > 0]
    row["wall_s"] = time.perf_counter() - t0
    return row


def check_modes(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse the seed options the chosen mode does not use, then fill in their defaults:
    ``--collisions N`` runs seeds 0 .. N-1 (no ``--seeds``), ``--other-seeds`` is only for
    ``--scenarios``."""
    if args.collisions is not None and args.seeds is not None:
        parser.error(
            f"argument --seeds: not used with --collisions {args.collisions} (which runs "
            f"seeds 0..{args.collisions - 1})"
        )
    if args.other_seeds is not None and not args.scenarios:
        parser.error("argument --other-seeds: only used with --scenarios")
    args.seeds = SEEDS if args.seeds is None else args.seeds
    args.other_seeds = SEEDS if args.other_seeds is None else args.other_seeds


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    add_seeds_option(
        parser, None, "course seeds, >= 2 (default 20; not with --collisions)", minimum=2
    )
    parser.add_argument(
        "--other-seeds",
        type=int_in(2, MAX_SEEDS),
        default=None,
        help="seeds on the other scenarios (only with --scenarios), >= 2 (default 20)",
    )
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--scenarios", action="store_true", help="GPI against CEC per scenario")
    mode.add_argument(
        "--collisions", type=int_in(1, MAX_SEEDS), metavar="N", help="N-run collision check"
    )
    parser.add_argument("--no-cache", action="store_true", help="solve without the GPI cache")
    parser.add_argument("--out", type=json_file, help="JSON output (default in benchmarks/results)")
    args = parser.parse_args(argv)
    check_modes(parser, args)
    if args.collisions is not None:
        default = "gpi_policy_collisions.json"
    elif args.scenarios:
        default = "gpi_policy_scenarios.json"
    else:
        default = "gpi_policy_ablation.json"
    path = results_json(args.out, default, "the JSON output")
    use_cache = not args.no_cache
    if args.collisions is not None:
        out = {"collisions": collisions(args.collisions, use_cache)}
        print(json.dumps(jsonable(out), indent=2))
    elif args.scenarios:
        out = {"scenarios": scenarios(args.seeds, args.other_seeds, use_cache)}
    else:
        rows = ablation(range(args.seeds), use_cache)
        print()
        print(_table(rows))
        out = {"ablation": rows}
    # the course, or each scenario's rows name theirs
    where = {"scenario": "course"} if not args.scenarios else {}
    write_json(path, {**where, "machine": machine(), **out})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
