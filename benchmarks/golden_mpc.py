"""Golden runs of the mpc package, for refactorings that must not change behaviour.

Records ``sim.simulate(mpc.CEC(sc), sc, seed=s)`` for every built-in scenario and seeds
0, 1, 2, a few non-default CEC settings (fallback paths, other backends, injected faults)
on the course, and the NLP on the course (seed 0, 30 steps): states, controls and every
``Result.info`` array except ``solve_time`` (wall clock).

    python benchmarks/golden_mpc.py record  /work/golden_mpc_before.npz
    python benchmarks/golden_mpc.py compare /work/golden_mpc_before.npz

``compare`` exits 1 and lists the differences when any array differs bit for bit.
"""

from __future__ import annotations

import sys

import numpy as np

import mpc
import sim
from mpc.backends import Backend, make_backend

#: info keys renamed since the recording: new name -> old name
RENAMED: dict[str, str] = {}
#: wall-clock diagnostics, never equal between runs
TIMING = {"solve_time"}


class Flaky(Backend):
    """The OSQP fast path, failing every ``every``-th solve (an exception or a NaN)."""

    name = "osqp"

    def __init__(self, every: int = 7, greedy: bool = False) -> None:
        self.every = every
        self.greedy = greedy

    def reset(self, qp) -> None:
        self.inner = make_backend("osqp", qp)
        self.calls = 0

    def limit_iterations(self, limit) -> None:
        self.inner.limit_iterations(limit)

    def solve(self, qp, warm_primal=None, warm_dual=None):
        self.calls += 1
        if self.calls % self.every == 0:
            raise RuntimeError("injected")
        if self.calls % self.every == 3:
            res = self.inner.solve(qp, warm_primal, warm_dual)
            return type(res)(np.full_like(res.primal, np.nan), None, "nan", True, 1, 0.0)
        res = self.inner.solve(qp, warm_primal, warm_dual)
        if self.greedy and self.calls % 5 == 1 and res.primal is not None:
            z = res.primal.copy()
            z[0], z[1] = 1.0, 0.3  # full speed ahead: the first step may be slowed
            return type(res)(z, res.dual, "solved", True, res.iterations, 0.0)
        return res


def variants():
    yield "default", {}
    yield "one-qp", {"sqp_iters": 1, "iteration_budget": None}
    yield "strict", {"accept_inaccurate": False, "rescue_solver": None}
    yield "no-risk", {"risk": None, "backoff_steps": None, "escape_steps": None}
    yield "tight", {"solver_options": {"max_iter": 20}, "iteration_budget": 30}
    yield "daqp", {"solver": "daqp"}
    yield "horizon13", {"horizon": 13, "q": 0.1, "gamma": 0.8}


def runs():
    for name in sim.list_scenarios():
        sc = sim.make_scenario(name)
        for seed in (0, 1, 2):
            yield f"cec/{name}/{seed}", lambda sc=sc: mpc.CEC(sc), sc, seed
    course = sim.course()
    for label, kw in variants():
        for seed in (0, 1):
            yield f"var/{label}/{seed}", lambda kw=kw: mpc.CEC(course, **kw), course, seed
    flaky_sc = course.replace(steps=120)
    yield "flaky/0", lambda: mpc.CEC(flaky_sc, solver=Flaky(7)), flaky_sc, 0
    yield (
        "flaky-norescue/0",
        (lambda: mpc.CEC(flaky_sc, solver=Flaky(4), rescue_solver=None)),
        flaky_sc,
        0,
    )
    noise2 = sim.make_scenario("course-noise2x")
    yield "noise2x-flaky/3", lambda: mpc.CEC(noise2, solver=Flaky(5)), noise2, 3
    lem = sim.make_scenario("lemniscate")
    yield "lem/263", lambda: mpc.CEC(lem), lem, 263
    then = {"accept_inaccurate": False, "iteration_budget": None}
    yield "lem-then/263", lambda: mpc.CEC(lem, **then), lem, 263
    yield "lem-then-noesc/263", lambda: mpc.CEC(lem, escape_steps=None, **then), lem, 263
    centre, radius = course.obstacles[1, :2], course.obstacles[1, 2]
    near = course.replace(x0=(centre[0] - (radius + 0.17), centre[1], 0.2), steps=40)
    yield "near/0", lambda: mpc.CEC(near), near, 0
    yield "near-stop/0", lambda: mpc.CEC(near, solver=Flaky(1), rescue_solver=None), near, 0
    yield "near-greedy/1", lambda: mpc.CEC(near, solver=Flaky(1000, greedy=True)), near, 1
    yield "greedy/0", lambda: mpc.CEC(flaky_sc, solver=Flaky(1000, greedy=True)), flaky_sc, 0
    yield "stop/0", lambda: mpc.CEC(flaky_sc, solver=Flaky(1), rescue_solver=None), flaky_sc, 0
    short = course.replace(steps=30)
    yield "nlp/course/0", lambda: mpc.NLP(short), short, 0
    yield "nlp-cec/course/0", lambda: mpc.NLP(short, settings=mpc.CECSettings()), short, 0


def record() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key, make, sc, seed in runs():
        ctrl = make()
        res = sim.simulate(ctrl, sc, seed=seed)
        out[f"{key}|states"] = res.states
        out[f"{key}|controls"] = res.controls
        for name, values in res.info.items():
            if name in TIMING:
                continue
            out[f"{key}|info|{RENAMED.get(name, name)}"] = np.asarray(values)
        # a reused controller must reproduce the fresh run
        again = sim.simulate(ctrl, sc, seed=seed)
        out[f"{key}|again_equal"] = np.array(
            np.array_equal(again.states, res.states)
            and np.array_equal(again.controls, res.controls)
        )
        print(key, flush=True)
    return out


def main(argv: list[str]) -> int:
    mode, path = argv[1], argv[2]
    now = record()
    if mode == "record":
        np.savez(path, **now)
        return 0
    before = dict(np.load(path, allow_pickle=False))
    bad = sorted(set(before) ^ set(now))
    for key in sorted(set(before) & set(now)):
        if not np.array_equal(before[key], now[key]):
            bad.append(key)
    for key in bad:
        print("DIFF", key)
    print(f"{len(now)} arrays, {len(bad)} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
