"""The CEC's safety trade-off: the risk budget against error_trans and the collision rate.

For each run budget Δ (``mpc.CECSettings.risk``; the first-step back-off is then
κ₁ = Φ⁻¹(1 − Δ / risk_steps)) and, as a reference, the fixed back-offs of ``risk=None``,
runs ``mpc.CEC`` on ``--scenario`` (default the course) over ``--runs`` seeds from
``--seed-start`` with :func:`sim.evaluate`, and reports error_trans (mean ± 95 %
half-width), the runs with a collision and their exact Clopper–Pearson 95 % upper bound,
the 0.1 % and 1 % quantiles of the per-run minimum clearance, and the controller's own
per-run risk account (mean of Σ_k p_k). Prints a markdown table, writes JSON and a figure::

    python benchmarks/bench_tradeoff.py --runs 1000 --workers 2 \\
        --out benchmarks/results/tradeoff.json --figure benchmarks/results/tradeoff.png

Not a test: 1,000 runs per setting take about 1.5 min on 2 cores.
"""

from __future__ import annotations

import sys
from functools import partial
from pathlib import Path

import numpy as np

import sim
from sim.lab.certify import clopper_pearson
from sim.lab.cli import (
    MAX_SEEDS,
    ArgumentParser,
    add_scenario_argument,
    int_in,
    json_file,
    output_file,
    parse_seed,
    parse_workers,
    run_main,
    scenario_from_args,
)
from sim.lab.evaluation import table as markdown

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, machine, write_json
from bench_cec import risk_spent

#: (label, CECSettings overrides): the run budgets, then the fixed back-offs.
SETTINGS = [
    ("risk 1e-2", {"risk": 1e-2}),
    ("risk 1e-3", {"risk": 1e-3}),
    ("risk 1e-4 (default)", {"risk": 1e-4}),
    ("risk 1e-5", {"risk": 1e-5}),
    ("risk 1e-6", {"risk": 1e-6}),
    ("fixed 3.75 sigma, no budget", {"risk": None, "backoff": 3.75}),
    ("risk 1e-4, no escape check", {"risk": 1e-4, "escape_steps": None}),
]


def row(label: str, overrides: dict, ev: sim.Evaluation) -> dict:
    """The table row of one setting."""
    import mpc

    hits = ev.values("collisions") > 0
    clearance = ev.values("min_clearance")
    k, n = int(hits.sum()), ev.n_runs
    stats = ev.stats["error_trans"]
    return {
        "label": label,
        "settings": overrides,
        # the run budget in force (None: fixed back-offs), also for the defaults' row
        "budget": mpc.CECSettings(**overrides).safety.risk,
        "runs": n,
        "error_trans": stats.mean,
        "error_trans_ci95": (stats.ci_high - stats.ci_low) / 2,
        "runs_with_collision": k,
        "collision_upper95": clopper_pearson(k, n)[0],
        "min_clearance_q001": float(np.quantile(clearance, 0.001)),
        "min_clearance_q01": float(np.quantile(clearance, 0.01)),
        "worst_clearance": float(clearance.min()),
        "risk_account": float(ev.values("risk_spent").mean()),
        "rescued": float(ev.diagnostics.get("rescued", np.nan)),
        "escaped": float(ev.diagnostics.get("fallback", {}).get("escape", 0.0)),
    }


COLUMNS = (
    "setting", "runs", "error_trans", "runs with collision", "per-run 95 % upper",
    "clearance q0.1 % m", "q1 % m", "worst m", "risk account per run", "escapes",
)  # fmt: skip


def table(rows: list[dict]) -> str:
    cells = [
        [
            r["label"],
            r["runs"],
            f"{r['error_trans']:.2f} ± {r['error_trans_ci95']:.2f}",
            r["runs_with_collision"],
            f"{r['collision_upper95']:.1e}",
            f"{r['min_clearance_q001']:.3f}",
            f"{r['min_clearance_q01']:.3f}",
            f"{r['worst_clearance']:.3f}",
            f"{r['risk_account']:.1e}",
            f"{100 * r['escaped']:.2f} %",
        ]
        for r in rows
    ]
    return markdown(cells, COLUMNS, "l" + "r" * (len(COLUMNS) - 1))


def figure(rows: list[dict], path: Path) -> None:
    """error_trans and the collision bound against the budget, fixed settings as markers."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    # the run budgets alone, each naming its own (a setting that also changes something
    # else is a marker)
    def run_budget(r: dict) -> float | None:  # rows written before "budget": the setting
        return r["budget"] if "budget" in r else r["settings"].get("risk")

    budget = [r for r in rows if set(r["settings"]) <= {"risk"} and run_budget(r) is not None]
    budget.sort(key=run_budget)
    x = [run_budget(r) for r in budget]
    fig = Figure(figsize=(7, 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.errorbar(
        x,
        [r["error_trans"] for r in budget],
        yerr=[r["error_trans_ci95"] for r in budget],
        marker="o",
        color="C0",
        label="error_trans",
    )
    ax.set_xscale("log")
    ax.set_xlabel("run budget Δ (mpc.CECSettings.risk)")
    ax.set_ylabel("error_trans", color="C0")
    twin = ax.twinx()
    twin.plot(x, [r["collision_upper95"] for r in budget], "s--", color="C3", label="95 % upper")
    twin.plot(
        x,
        [max(r["runs_with_collision"] / r["runs"], 1e-5) for r in budget],
        "v:",
        color="C1",
        label="observed (floored at 1e-5)",
    )
    twin.set_yscale("log")
    twin.set_ylabel("P(collision) per run", color="C3")
    for r in budget:
        ax.annotate(
            f"{r['runs_with_collision']}/{r['runs']}",
            (run_budget(r), r["error_trans"]),
            textcoords="offset points",
            xytext=(4, 6),
            fontsize=8,
        )
    lines = ax.get_legend_handles_labels()
    more = twin.get_legend_handles_labels()
    ax.legend(lines[0] + more[0], lines[1] + more[1], loc="upper right", fontsize=8)
    ax.set_title(f"CEC safety trade-off, {rows[0]['runs']} runs per setting")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--runs",
        type=int_in(2, MAX_SEEDS),
        default=1000,
        help="seeds per setting, >= 2 (default 1000)",
    )
    parser.add_argument(
        "--seed-start", type=parse_seed, default=200000, help="first seed (default 200000)"
    )
    parser.add_argument(
        "--workers", type=parse_workers, default=2, help="processes or 'ray' (default 2)"
    )
    parser.add_argument(
        "--out",
        type=json_file,
        default=str(RESULTS / "tradeoff.json"),
        help="JSON output (default benchmarks/results/tradeoff.json), checked before the runs",
    )
    parser.add_argument(
        "--figure",
        type=output_file(["png", "pdf", "svg"]),
        default=None,
        help="write the figure (.png, .pdf, .svg; default: none)",
    )
    add_scenario_argument(parser)
    args = parser.parse_args(argv)
    if args.seed_start + args.runs > 2**63:
        parser.error(f"argument --runs: seeds beyond 2**63 - 1 from --seed-start {args.seed_start}")
    if args.figure is not None and args.figure.resolve() == args.out.resolve():
        parser.error(f"argument --figure: the same file as --out: {str(args.figure)!r}")
    import mpc

    scenario = scenario_from_args(args)
    seeds = range(args.seed_start, args.seed_start + args.runs)
    rows = []
    for label, overrides in SETTINGS:
        ev = sim.evaluate(
            partial(mpc.CEC, scenario, **overrides),
            scenario,
            seeds=seeds,
            workers=args.workers,
            name=label,
            metrics={"risk_spent": risk_spent},
        )
        rows.append(row(label, overrides, ev))
        print(f"  {label}: {ev.wall_time_s:.0f} s", file=sys.stderr)
    text = table(rows)
    print(text)
    payload = {
        "scenario": scenario.name,
        "seeds": [seeds.start, seeds.stop - 1],
        "machine": machine(),
        "rows": rows,
        "table": text,
    }
    write_json(args.out, payload)
    if args.figure is not None:
        figure(rows, args.figure)
    print(f"wrote {args.out}" + (f" and {args.figure}" if args.figure else ""), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
