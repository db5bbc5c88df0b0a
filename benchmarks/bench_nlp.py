"""Benchmark: the sequential-QP CEC (``mpc.CEC``) against the full NLP on IPOPT (``mpc.NLP``).

Three controllers run in closed loop on a scenario (``--scenario``, default the course)
over the same noise seeds:

- ``sqp``: ``mpc.CEC`` with its defaults (one QP per step on OSQP);
- ``nlp-seed``: ``mpc.NLP`` with the seed's defaults (its cost, horizon 13);
- ``nlp-matched``: ``mpc.NLP(scenario, settings=cec.settings)``, solving exactly the CEC's
  problem — the CEC's horizon, weights, discount, terminal weight, quadratic heading term
  and per-step back-off (at the start of a run: the NLP keeps no risk account) — but
  nonlinear, with hard constraints, to IPOPT's tolerance.

Reported: time per step (median, p95, p99; the whole control call), the time ratio
NLP / SQP, the errors, and the realised closed-loop cost under the CEC's weights and under
the seed's weights. Then the open-loop optimality gap on shared states: along an SQP run,
``nlp-matched`` is asked for a plan at every state the SQP saw, and both plans' controls
are rolled through the nonlinear model and scored by the CEC's horizon cost.

    python benchmarks/bench_nlp.py                 # 10 seeds, in this process
    python benchmarks/bench_nlp.py --seeds 100 --workers 2

Writes benchmarks/results/nlp.json (or ``--out``). Timings on a shared CPU are noisy: the
ratio, measured in one run, is the figure to quote.
"""

from __future__ import annotations

import argparse
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

import sim
from sim.lab.cli import (
    ArgumentParser,
    UsageError,
    add_run_options,
    add_scenario_argument,
    json_file,
    run_main,
    scenario_from_args,
)
from sim.lab.evaluation import table
from sim.lab.machine import machine_line

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, write_json

#: The seed document's state weights on its own indexing (x_k scored with γ^k, as
#: ``realised_cost(heading="seed")`` does); ``mpc.NLPSettings()`` holds them times γ.
SEED_WEIGHTS = {"Q": np.diag([0.8, 0.3]), "q": 0.7}


def settings_record(settings) -> dict:
    """Every field of a settings object flat (``as_dict()``: the groups of
    :class:`mpc.NLPSettings` opened), arrays as nested lists, for the JSON record."""
    return {
        name: value.tolist() if isinstance(value, np.ndarray) else value
        for name, value in settings.as_dict().items()
    }


def realised_cost(
    result: sim.Result,
    Q: np.ndarray,
    q: float,
    R: np.ndarray,
    heading: str,
    gamma: float = 1.0,
) -> float:
    """Σ_k γ^k ℓ over a closed-loop run, scored like the controllers score their plans.

    ``heading="quadratic"`` is the CEC's convention: ℓ_k = p̃_{k+1}ᵀ Q p̃_{k+1} +
    q wrap(θ̃_{k+1})² + u_kᵀ R u_k. ``heading="seed"`` is the seed's: ℓ_k = p̃_kᵀ Q p̃_k +
    q (1 − cos θ̃_k)² + u_kᵀ R u_k.
    """
    n = result.steps
    e = result.states - result.refs
    if heading == "quadratic":
        ep, eth = e[1:, :2], sim.wrap_angle(e[1:, 2])
        state = np.einsum("ki,ij,kj->k", ep, Q, ep) + q * eth**2
    else:
        ep, eth = e[:-1, :2], e[:-1, 2]
        state = np.einsum("ki,ij,kj->k", ep, Q, ep) + q * (1 - np.cos(eth)) ** 2
    u = result.controls
    stage = state + np.einsum("ki,ij,kj->k", u, R, u)
    return float(np.sum(gamma ** np.arange(n) * stage))


def horizon_cost(cec, k: int, x: np.ndarray, controls: np.ndarray) -> tuple[float, float]:
    """The CEC's horizon cost of ``controls`` from (k, x) under the nonlinear model.

    Returns the cost and the worst violation of the CEC's back-off (m_t minus the clearance
    of the predicted positions, <= 0 when every back-off is met).
    """
    scenario = cec.scenario
    T = len(controls)
    states = [np.asarray(x, dtype=float)]
    for u in controls:  # benchmark code, not a control path
        states.append(sim.step(states[-1], u, scenario.dt))
    pred = np.array(states[1:])
    refs = scenario.references(k + 1 + np.arange(T))
    ep = pred[:, :2] - refs[:, :2]
    eth = sim.wrap_angle(pred[:, 2] - refs[:, 2])
    state = np.einsum("ti,ij,tj->t", ep, cec.Q, ep) + cec.q * eth**2
    state[-1] *= cec.terminal
    effort = np.einsum("ti,ij,tj->t", controls, cec.R, controls)
    cost = float(np.sum(cec.gamma ** np.arange(T) * (state + effort)))
    violation = float(np.max(cec.margins - scenario.clearance(pred[:, :2])))
    return cost, violation


#: The figures of :func:`open_loop_gap` besides the seed and the count of states compared.
GAP_KEYS = (
    "sqp_cost_mean", "nlp_cost_mean", "relative_gap_mean", "relative_gap_median",
    "relative_gap_p95", "sqp_at_least_as_good_fraction", "sqp_max_backoff_violation_m",
    "nlp_max_backoff_violation_m",
)  # fmt: skip


def open_loop_gap(scenario: sim.Scenario, seed: int) -> dict:
    """Score SQP and matched-NLP plans made at the same states along one SQP run.

    The states where IPOPT failed are left out; if it failed at every one, nothing is
    compared: ``steps_compared`` is 0, the figures of :data:`GAP_KEYS` are None (null in
    the JSON) and ``note`` says why.
    """
    import mpc
    from mpc.nlp import NLP

    cec = mpc.CEC(scenario)
    nlp = NLP(scenario, settings=cec.settings)
    cec.reset()
    nlp.reset()
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((scenario.steps, 3)) * np.asarray(scenario.noise_std)
    x = np.array(scenario.x0, dtype=float)
    rows = []
    for k in range(scenario.steps):
        u = cec(k, x)
        nlp(k, x)
        j_sqp, v_sqp = horizon_cost(cec, k, x, cec.plan.controls)
        if nlp.plan.success:
            j_nlp, v_nlp = horizon_cost(cec, k, x, nlp.plan.controls)
            rows.append((j_sqp, j_nlp, v_sqp, v_nlp))
        x = sim.step(x, scenario.clip_control(u), scenario.dt, w[k])
    if not rows:
        note = f"IPOPT failed at all {scenario.steps} steps: no plans to compare"
        return {"seed": seed, "steps_compared": 0, **dict.fromkeys(GAP_KEYS), "note": note}
    arr = np.array(rows)
    rel = (arr[:, 0] - arr[:, 1]) / np.maximum(arr[:, 1], 1e-12)
    return {
        "seed": seed,
        "steps_compared": len(rows),
        "sqp_cost_mean": float(arr[:, 0].mean()),
        "nlp_cost_mean": float(arr[:, 1].mean()),
        "relative_gap_mean": float(rel.mean()),
        "relative_gap_median": float(np.median(rel)),
        "relative_gap_p95": float(np.percentile(rel, 95)),
        "sqp_at_least_as_good_fraction": float(np.mean(rel <= 1e-6)),
        "sqp_max_backoff_violation_m": float(arr[:, 2].max()),
        "nlp_max_backoff_violation_m": float(arr[:, 3].max()),
    }


def gap_line(gap: dict) -> str:
    """The line of the open-loop gap (its ``note`` when no state could be compared)."""
    if not gap["steps_compared"]:
        return f"open-loop gap (seed {gap['seed']}): none, {gap['note']}"
    return (
        f"open-loop gap on {gap['steps_compared']} shared states (seed {gap['seed']}): mean "
        f"{gap['relative_gap_mean']:+.2%}, median {gap['relative_gap_median']:+.2%}, "
        f"p95 {gap['relative_gap_p95']:+.2%}; SQP max back-off violation "
        f"{gap['sqp_max_backoff_violation_m']:.3f} m (soft), NLP "
        f"{gap['nlp_max_backoff_violation_m']:.3f} m"
    )


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The options, checked (the output file while parsing)."""
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    add_run_options(parser, seeds=10)
    parser.add_argument(
        "--out",
        type=json_file,
        default=str(RESULTS / "nlp.json"),
        help="JSON output (default benchmarks/results/nlp.json)",
    )
    add_scenario_argument(parser)
    return parser.parse_args(argv)


def import_controllers() -> tuple[type, type, type]:
    """``mpc.CEC``, ``mpc.nlp.NLP`` and ``NLPSettings``; a :class:`UsageError` (one
    ``error:`` line) when mpc or CasADi/IPOPT cannot be imported or built."""
    try:
        import mpc

        cec_cls = mpc.CEC
        from mpc.nlp import NLP, NLPSettings

        NLP(horizon=1)
    except (ImportError, AttributeError) as exc:
        raise UsageError(f"cannot run: {exc}") from None
    return cec_cls, NLP, NLPSettings


def run(args: argparse.Namespace) -> dict:
    """The closed-loop evaluations of the three controllers and the open-loop gap.

    Returns
    -------
    dict
        ``scenario``, ``matched_settings`` (what ``nlp-matched`` is built with), ``evs``
        (label to :class:`sim.Evaluation`), ``gap`` (:func:`open_loop_gap`) and ``wall``.
    """
    cec_cls, NLP, NLPSettings = import_controllers()
    scenario = scenario_from_args(args)
    cec = cec_cls(scenario)
    seed = dict(SEED_WEIGHTS, R=NLPSettings().R)
    costs = {
        "cost_cec_weights": partial(realised_cost, Q=cec.Q, q=cec.q, R=cec.R, heading="quadratic"),
        "cost_seed_weights": partial(realised_cost, **seed, heading="seed"),
        "discounted_cost_seed_weights": partial(
            realised_cost, **seed, heading="seed", gamma=NLPSettings().gamma
        ),
    }
    factories = {
        "sqp": partial(cec_cls, scenario),
        "nlp-seed": partial(NLP, scenario),
        "nlp-matched": partial(NLP, scenario, settings=cec.settings),
    }
    t0 = time.perf_counter()
    evs = sim.evaluate_many(
        factories, scenario, seeds=range(args.seeds), workers=args.workers, metrics=costs
    )
    gap = open_loop_gap(scenario, seed=0)
    return {
        "scenario": scenario,
        "matched_settings": NLPSettings.from_cec(cec.settings),
        "evs": evs,
        "gap": gap,
        "wall": time.perf_counter() - t0,
    }


TIMING_COLUMNS = (
    "controller", "ms/step median", "p95", "p99", "ratio to sqp (median)", "ratio (p95)",
    "cost, CEC weights", "cost, seed weights", "discounted, seed", "error_trans",
)  # fmt: skip


def summarise(evs: dict[str, sim.Evaluation]) -> tuple[list[list], dict]:
    """The rows of the timing table and the JSON summary of each controller."""
    sqp = evs["sqp"]
    cells = []
    summary = {}
    for name, ev in evs.items():
        s = ev.stats
        ratio_med = ev.timing["median_ms"] / sqp.timing["median_ms"]
        ratio_p95 = ev.timing["p95_ms"] / sqp.timing["p95_ms"]
        cells.append(
            [
                name,
                f"{ev.timing['median_ms']:.3f}",
                f"{ev.timing['p95_ms']:.3f}",
                f"{ev.timing['p99_ms']:.3f}",
                f"{ratio_med:.1f}",
                f"{ratio_p95:.1f}",
                f"{s['cost_cec_weights'].mean:.2f}",
                f"{s['cost_seed_weights'].mean:.2f}",
                f"{s['discounted_cost_seed_weights'].mean:.3f}",
                f"{s['error_trans'].mean:.1f}",
            ]
        )
        summary[name] = {
            "timing": ev.timing,
            "time_ratio_to_sqp_median": ratio_med,
            "time_ratio_to_sqp_p95": ratio_p95,
            "means": {m: st.mean for m, st in s.items()},
            "ci95_half_width": {m: st.half_width for m, st in s.items()},
            "collision_rate": ev.collision_rate,
        }
    return cells, summary


def report(args: argparse.Namespace, done: dict) -> None:
    """Print the tables and the gaps, and write the JSON to ``--out``."""
    evs, gap, scenario, wall = done["evs"], done["gap"], done["scenario"], done["wall"]
    machine = f"{machine_line()}, workers={args.workers or 1}, shared CPU"
    print(sim.markdown_table(evs))
    cells, summary = summarise(evs)
    print(table(cells, TIMING_COLUMNS, "l" + "r" * (len(TIMING_COLUMNS) - 1)))
    matched = evs["nlp-matched"].stats["cost_cec_weights"].mean
    closed_gap = (evs["sqp"].stats["cost_cec_weights"].mean - matched) / matched
    print(
        f"\nclosed-loop cost gap (CEC weights), (sqp - nlp-matched) / nlp-matched: "
        f"{closed_gap:+.2%}"
    )
    print(gap_line(gap))
    print(
        f"{machine}; scenario {scenario.name!r}; {args.seeds} seeds x {scenario.steps} steps; "
        f"wall {wall:.1f} s"
    )
    payload = {
        "machine": machine,
        "scenario": scenario.name,
        "seeds": args.seeds,
        "steps": scenario.steps,
        "workers": str(args.workers or 1),
        "wall_time_s": wall,
        "nlp_matched_kwargs": settings_record(done["matched_settings"]),
        "controllers": summary,
        "closed_loop_cost_gap_cec_weights": closed_gap,
        "open_loop_gap": gap,
        "evaluations": {name: ev.to_dict() for name, ev in evs.items()},
    }
    write_json(args.out, payload)
    print(f"wrote {args.out}")


def main(argv: list[str] | None = None) -> int:
    """Parse and check the options, run the controllers, print and write the results."""
    args = parse_args(argv)
    report(args, run(args))
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
