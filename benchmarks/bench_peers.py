"""Benchmark: ``mpc.CEC`` against the course problem written as do-mpc's examples write an MPC.

The peer is what a user would build with do-mpc (https://www.do-mpc.com): a
``do_mpc.model.Model("discrete")`` with the Euler unicycle as its right-hand side, the
reference as time-varying parameters (``_tvp``, filled by a ``tvp_fun`` for every stage
of the horizon), the CEC's weights in ``set_objective`` (position error ``p̃ᵀQp̃``, heading
as the chord ``q·2(1 − cos θ̃)``, control ``uᵀRu`` in the stage term; the terminal weight
on the last stage), input bounds in ``mpc.bounds``, and soft nonlinear constraints
(``set_nl_cons(..., soft_constraint=True)``) keeping ``--margin`` from each obstacle and
the box, solved by IPOPT (do-mpc's default, MUMPS) with its output suppressed.

Both controllers run in closed loop on the course over the same seeds, interleaved (the
order alternates seed by seed), in this process. Reported per controller: ms per control
step (median, p95, p99 over all steps, the whole control call), the ratio of the medians
and of the means from this run, error_trans (mean ± std), runs with a collision, the
smallest clearance, and for do-mpc the steps at which IPOPT did not report success
(do-mpc then returns IPOPT's last iterate, as it does for its own users).

    python benchmarks/bench_peers.py --seeds 5
    python benchmarks/bench_peers.py               # 100 seeds, writes results/peers.json

Timings on a shared CPU are noisy: quote the ratio, measured in one run.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

import sim
from sim.lab.cli import (
    ArgumentParser,
    UsageError,
    add_seeds_option,
    add_steps_option,
    float_in,
    json_file,
    run_main,
)
from sim.lab.evaluation import table
from sim.lab.machine import machine

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, write_json

#: Largest ``--margin`` (m): the course's box is 6 m wide, so a larger margin leaves no
#: feasible position (and 1e300 overflowed the constraint's square).
MAX_MARGIN = 10.0


class DoMPCController:
    """The course problem as a do-mpc MPC, behind the ``sim`` controller protocol.

    Parameters
    ----------
    scenario : Scenario
        The problem (reference, obstacles, box, limits, dt).
    horizon : int
        Stages of the horizon (the CEC's default, 9).
    Q, q, R, terminal : the CEC's default weights
        Position weight diag(Q), heading weight q, control weight diag(R), and the
        multiplier of the last stage's state weight.
    margin : float
        Clearance kept from the obstacles and the box (m), >= 0. Default 0.15: the CEC's
        back-off for the next step (3.75 σ of the course's noise), held over the horizon.
    penalty : float
        do-mpc's ``penalty_term_cons`` on the slacks of the soft constraints, > 0.
    """

    def __init__(
        self,
        scenario: sim.Scenario,
        horizon: int = 9,
        Q: tuple[float, float] = (1.0, 1.0),
        q: float = 0.01,
        R: tuple[float, float] = (0.01, 0.003),
        terminal: float = 20.0,
        margin: float = 0.15,
        penalty: float = 1e4,
    ) -> None:
        import casadi as ca

        with warnings.catch_warnings():  # do-mpc warns about its optional features
            warnings.simplefilter("ignore")
            import do_mpc

        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")
        if not (margin >= 0 and penalty > 0):
            raise ValueError(f"need margin >= 0 and penalty > 0, got {margin!r}, {penalty!r}")
        self.scenario = scenario
        self.horizon = horizon
        self.margin = float(margin)
        self.penalty = float(penalty)
        dt = scenario.dt

        model = do_mpc.model.Model("discrete")
        px = model.set_variable("_x", "px")
        py = model.set_variable("_x", "py")
        th = model.set_variable("_x", "theta")
        v = model.set_variable("_u", "v")
        w = model.set_variable("_u", "omega")
        rx = model.set_variable("_tvp", "rx")
        ry = model.set_variable("_tvp", "ry")
        rth = model.set_variable("_tvp", "rtheta")
        model.set_rhs("px", px + dt * ca.cos(th) * v)
        model.set_rhs("py", py + dt * ca.sin(th) * v)
        model.set_rhs("theta", th + dt * w)
        state_cost = Q[0] * (px - rx) ** 2 + Q[1] * (py - ry) ** 2 + q * 2 * (1 - ca.cos(th - rth))
        model.set_expression("state_cost", state_cost)
        model.set_expression("control_cost", R[0] * v**2 + R[1] * w**2)
        model.setup()

        mpc = do_mpc.controller.MPC(model)
        mpc.set_param(n_horizon=horizon, t_step=dt, n_robust=0, store_full_solution=False)
        mpc.settings.supress_ipopt_output()
        mpc.set_objective(
            lterm=model.aux["state_cost"] + model.aux["control_cost"],
            mterm=terminal * model.aux["state_cost"],
        )
        mpc.set_rterm(v=0.0, omega=0.0)  # the CEC penalises u, not its changes
        mpc.bounds["lower", "_u", "v"], mpc.bounds["upper", "_u", "v"] = scenario.v_range
        mpc.bounds["lower", "_u", "omega"], mpc.bounds["upper", "_u", "omega"] = scenario.w_range
        for i, (cx, cy, r) in enumerate(scenario.obstacles.tolist()):
            # (r + m)² − ‖p − c‖² <= 0, softened
            expr = (r + margin) ** 2 - ((px - cx) ** 2 + (py - cy) ** 2)
            mpc.set_nl_cons(f"obstacle_{i}", expr, ub=0.0, soft_constraint=True,
                            penalty_term_cons=penalty)  # fmt: skip
        xmin, xmax, ymin, ymax = scenario.bounds
        for name, expr in (
            ("box_xmin", xmin + margin - px),
            ("box_xmax", px - (xmax - margin)),
            ("box_ymin", ymin + margin - py),
            ("box_ymax", py - (ymax - margin)),
        ):
            mpc.set_nl_cons(name, expr, ub=0.0, soft_constraint=True, penalty_term_cons=penalty)

        self._tvp = mpc.get_tvp_template()
        mpc.set_tvp_fun(self._tvp_fun)
        with warnings.catch_warnings():  # casadi's numpy notice, from do-mpc's own checks
            warnings.simplefilter("ignore", FutureWarning)
            mpc.setup()
        self.mpc = mpc
        self.failures = 0

    def _tvp_fun(self, t_now: float):
        k = int(np.rint(float(np.ravel(t_now)[0]) / self.scenario.dt))
        refs = self.scenario.references(k + np.arange(self.horizon + 1))
        for i, (x, y, th) in enumerate(refs):
            self._tvp["_tvp", i, "rx"] = x
            self._tvp["_tvp", i, "ry"] = y
            self._tvp["_tvp", i, "rtheta"] = th
        return self._tvp

    def reset(self) -> None:
        """Start a run: the history cleared and the initial guess at the scenario's x0."""
        self.mpc.reset_history()
        self.mpc.x0 = np.asarray(self.scenario.x0, dtype=float).reshape(-1, 1)
        self.mpc.set_initial_guess()
        self.failures = 0

    def __call__(self, k: int, x: np.ndarray) -> np.ndarray:
        self.mpc.t0 = k * self.scenario.dt  # the tvp of stage i is the reference at k + i
        u = np.asarray(self.mpc.make_step(np.asarray(x, dtype=float).reshape(-1, 1))).ravel()
        if not self.mpc.solver_stats["success"]:
            self.failures += 1
        if not np.all(np.isfinite(u)):
            u = np.zeros(2)  # never seen; keeps the run going and is counted as a failure
        return u


class CPUTimed:
    """A controller wrapper that records the CPU time of every call (``time.process_time``).

    On a shared machine the wall time of a 20 ms call includes the time the scheduler gave
    to other processes, which a 0.3 ms call mostly escapes; CPU time does not.
    """

    def __init__(self, controller) -> None:
        self.controller = controller
        self.cpu_s: list[float] = []

    def reset(self) -> None:
        self.cpu_s = []
        reset = getattr(self.controller, "reset", None)
        if callable(reset):
            reset()

    def __call__(self, k: int, x: np.ndarray) -> np.ndarray:
        t0 = time.process_time()
        u = self.controller(k, x)
        self.cpu_s.append(time.process_time() - t0)
        return u


def _stats(
    results: list[sim.Result], cpu_s: list[list[float]], failures: list[int] | None = None
) -> dict:
    ms = np.concatenate([r.step_times for r in results]) * 1e3
    cpu_ms = np.concatenate(cpu_s) * 1e3
    err = np.array([r.error_trans for r in results])
    out = {
        "runs": len(results),
        "median_ms": float(np.median(ms)),
        "mean_ms": float(ms.mean()),
        "p95_ms": float(np.percentile(ms, 95)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "cpu_median_ms": float(np.median(cpu_ms)),
        "cpu_mean_ms": float(cpu_ms.mean()),
        "error_trans_mean": float(err.mean()),
        "error_trans_std": float(err.std(ddof=1)) if len(err) > 1 else None,
        "error_rot_mean": float(np.mean([r.error_rot for r in results])),
        "runs_with_collision": int(sum(r.collisions > 0 for r in results)),
        "collision_steps": int(sum(r.collisions for r in results)),
        "min_clearance": float(min(r.min_clearance for r in results)),
        "per_seed": [
            {
                "seed": r.seed,
                "error_trans": r.error_trans,
                "collisions": r.collisions,
                "min_clearance": r.min_clearance,
                "median_ms": float(np.median(r.step_times) * 1e3),
            }
            for r in results
        ],
    }
    if failures is not None:
        out["ipopt_failed_steps"] = int(sum(failures))
        for row, n in zip(out["per_seed"], failures):
            row["ipopt_failed_steps"] = n
    return out


def ratios(cec: dict, peer: dict) -> dict[str, float]:
    """do-mpc / CEC time per step: wall median and mean, CPU median and mean."""
    return {
        key: peer[key] / cec[key]
        for key in ("median_ms", "mean_ms", "cpu_median_ms", "cpu_mean_ms")
    }


COLUMNS = (
    "controller", "ms/step median", "p95", "p99", "CPU ms/step median",
    "time ratio (median; mean; CPU median; CPU mean)", "error_trans (mean ± std)",
    "runs with collision", "min clearance [m]", "IPOPT steps not successful",
)  # fmt: skip


def _table(cec: dict, peer: dict, seeds: int) -> str:
    r = ratios(cec, peer)

    def row(label: str, s: dict, ratio: str, fails: str) -> list[str]:
        std = "–" if s["error_trans_std"] is None else f"{s['error_trans_std']:.2f}"
        return [
            label,
            f"{s['median_ms']:.2f}",
            f"{s['p95_ms']:.2f}",
            f"{s['p99_ms']:.2f}",
            f"{s['cpu_median_ms']:.2f}",
            ratio,
            f"{s['error_trans_mean']:.2f} ± {std}",
            f"{s['runs_with_collision']}/{seeds}",
            f"{s['min_clearance']:.3f}",
            fails,
        ]

    ratio = (
        f"{r['median_ms']:.1f} ; {r['mean_ms']:.1f} ; {r['cpu_median_ms']:.1f} ; "
        f"{r['cpu_mean_ms']:.1f}"
    )
    cells = [
        row("mpc.CEC (SQP on OSQP)", cec, "1", "–"),
        row("do-mpc (IPOPT, soft constraints)", peer, ratio, str(peer["ipopt_failed_steps"])),
    ]
    return table(cells, COLUMNS, "l" + "r" * (len(COLUMNS) - 1))


def _write(args, argv, scenario, peer, build_s, t0, runs, cpu, failures, do_mpc) -> str:
    """Aggregate the seeds run so far, write the JSON, and return the table."""
    done = len(runs["do-mpc"])
    cec_stats = _stats(runs["cec"], cpu["cec"])
    peer_stats = _stats(runs["do-mpc"], cpu["do-mpc"], failures)
    table = _table(cec_stats, peer_stats, done)
    payload = {
        "command": "python benchmarks/bench_peers.py " + " ".join(argv or sys.argv[1:]),
        "machine": {**machine(), "do_mpc": do_mpc.__version__},
        "scenario": scenario.name,
        "steps": scenario.steps,
        "seeds": args.seeds,
        "seeds_done": done,
        "do_mpc_settings": {
            "horizon": peer.horizon,
            "margin": peer.margin,
            "penalty_term_cons": peer.penalty,
            "build_s": build_s,
        },
        "ratios": ratios(cec_stats, peer_stats),
        "wall_time_s": time.perf_counter() - t0,
        "cec": cec_stats,
        "do_mpc": peer_stats,
        "table": table,
    }
    write_json(args.out, payload, indent=1)
    return table


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    add_seeds_option(parser, 100, "seeds 0..N-1 (100)")
    add_steps_option(parser, "cut the runs short")
    parser.add_argument(
        "--margin",
        type=float_in(0, MAX_MARGIN),
        default=0.15,
        help=f"do-mpc's clearance (m), in [0, {MAX_MARGIN:g}]",
    )
    parser.add_argument(
        "--out",
        type=json_file,
        default=str(RESULTS / "peers.json"),
        help="JSON output (default benchmarks/results/peers.json)",
    )
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():  # do-mpc warns about its optional features
            warnings.simplefilter("ignore")
            import do_mpc
    except ImportError:
        raise UsageError('do-mpc is not installed: pip install -e ".[bench]"') from None

    import mpc

    scenario = sim.course()
    if args.steps is not None:
        scenario = scenario.replace(steps=args.steps)
    t0 = time.perf_counter()
    peer = DoMPCController(scenario, margin=args.margin)
    build_s = time.perf_counter() - t0
    controllers = {"cec": CPUTimed(mpc.CEC(scenario)), "do-mpc": CPUTimed(peer)}
    runs: dict[str, list[sim.Result]] = {"cec": [], "do-mpc": []}
    cpu: dict[str, list[list[float]]] = {"cec": [], "do-mpc": []}
    failures: list[int] = []
    for seed in range(args.seeds):
        order = ("cec", "do-mpc") if seed % 2 == 0 else ("do-mpc", "cec")
        for name in order:
            runs[name].append(sim.simulate(controllers[name], scenario, seed=seed))
            cpu[name].append(controllers[name].cpu_s)
            if name == "do-mpc":
                failures.append(peer.failures)
        c, p = runs["cec"][-1], runs["do-mpc"][-1]
        print(
            f"seed {seed}: cec {np.median(c.step_times) * 1e3:.2f} ms, error {c.error_trans:.1f}, "
            f"collisions {c.collisions} | do-mpc {np.median(p.step_times) * 1e3:.2f} ms, "
            f"error {p.error_trans:.1f}, collisions {p.collisions}, "
            f"IPOPT not successful {failures[-1]}",
            file=sys.stderr,
        )
        # written after every seed, so an interrupted run leaves its seeds so far
        table = _write(args, argv, scenario, peer, build_s, t0, runs, cpu, failures, do_mpc)
    print(table)

    print(f"Saved {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
