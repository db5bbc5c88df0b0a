"""Fault containment: every backend failure takes the one path of a failed solve.

Faults are injected into each backend (the OSQP fast path, a qpsolvers backend, cvxpy and
mpc.NLP's CasADi solver): an exception, a NaN, a wrong-sized solution. The run must go on,
the failed step must say what happened in its status, and every control must be finite
and within the limits.
"""

from __future__ import annotations

import numpy as np
import osqp
import pytest

import mpc
import sim
from mpc.backends import QPResult

COURSE = sim.course()


def _in_limits(controls: np.ndarray, scenario: sim.Scenario) -> bool:
    v, w = controls[:, 0], controls[:, 1]
    return bool(
        np.all(np.isfinite(controls))
        and np.all((scenario.v_range[0] <= v) & (v <= scenario.v_range[1]))
        and np.all((scenario.w_range[0] <= w) & (w <= scenario.w_range[1]))
    )


class _Recording:
    def __init__(self, ctrl):
        self.ctrl = ctrl
        self.infos: list[dict] = []

    def reset(self):
        self.ctrl.reset()
        self.infos = []

    def __call__(self, k, x):
        u = self.ctrl(k, x)
        self.infos.append(self.ctrl.step_info())
        return u


def _contained(info) -> bool:
    """Whether a step whose QP had the injected fault took a fallback, or kept the
    solution of the SQP iteration before the one that failed."""
    if info["fallback"] in ("rescue", "shifted", "stop"):
        return True
    earlier = info["status"].startswith("solved; SQP iteration ")
    return earlier and info["fallback"] in ("", None) and not info["rescued"]


def _raise_on(calls: set[int], original):
    count = {"n": 0}

    def patched(self, *args, **kwargs):
        count["n"] += 1
        if count["n"] in calls:
            raise RuntimeError(f"injected fault at call {count['n']}")
        return original(self, *args, **kwargs)

    return patched


@pytest.mark.parametrize("method", ["solve", "update_data_vec", "update_data_mat"])
def test_osqp_exception_mid_run_is_a_failed_solve(monkeypatch, method):
    sc = COURSE.replace(steps=80)
    ctrl = mpc.CEC(sc)
    # the backend calls OSQP's compiled solver directly (osqp.OSQP's wrapper is the
    # fallback path, checked below): the fault is injected there
    compiled = type(ctrl.backend.compiled)
    monkeypatch.setattr(compiled, method, _raise_on({50, 51}, getattr(compiled, method)))
    rec = _Recording(ctrl)
    res = sim.simulate(rec, sc, seed=0)
    assert _in_limits(res.controls, sc)
    failed = [i for i in rec.infos if "injected fault" in i["status"]]
    assert failed, "the fault must show in the step's status"
    # the failed QP went to the rescue solver (DAQP) or a plan fallback, or it was a
    # second SQP iteration's and the first iteration's solution was kept
    assert all(_contained(i) for i in failed)
    assert res.collisions == 0


@pytest.mark.parametrize("method", ["solve", "update"])
def test_osqp_wrapper_path_contains_faults_and_matches_the_direct_path(monkeypatch, method):
    """Without the compiled solver's calls (another OSQP release) the wrapper is used:
    same runs, and a fault there is contained the same way."""
    sc = COURSE.replace(steps=80)
    direct = sim.simulate(mpc.CEC(sc), sc, seed=3)
    monkeypatch.setattr(mpc.backends.OSQPBackend, "DIRECT_CALLS", ("no_such_method",))
    ctrl = mpc.CEC(sc)
    assert ctrl.backend.compiled is None
    wrapped = sim.simulate(ctrl, sc, seed=3)
    np.testing.assert_array_equal(wrapped.states, direct.states)
    monkeypatch.setattr(osqp.OSQP, method, _raise_on({50, 51}, getattr(osqp.OSQP, method)))
    rec = _Recording(mpc.CEC(sc))
    res = sim.simulate(rec, sc, seed=0)
    assert _in_limits(res.controls, sc)
    failed = [i for i in rec.infos if "injected fault" in i["status"]]
    assert failed and all(_contained(i) for i in failed)


def test_osqp_refuses_non_finite_data_and_recovers():
    """NaN in the QP (here: a reference that turns NaN) never reaches OSQP's workspace."""
    sc = COURSE.replace(steps=30)
    ctrl = mpc.CEC(sc, rescue_solver=None)
    original = ctrl.references

    def poisoned(k):
        refs = original(k).copy()
        if 10 <= k < 13:
            refs[:, 0] = np.nan
        return refs

    ctrl.references = poisoned
    rec = _Recording(ctrl)
    res = sim.simulate(rec, sc, seed=0)
    assert _in_limits(res.controls, sc)
    for info in rec.infos[10:13]:
        assert info["status"].startswith("invalid data: non-finite values in linear_cost")
        assert info["fallback"] in ("shifted", "stop")
    # and the workspace is intact afterwards: the next steps solve again
    assert all(i["fallback"] in ("", "rescue") for i in rec.infos[14:])


class _WrongSize:
    """Wraps a backend; returns a solution one entry short on chosen calls."""

    name = "wrong-size"

    def __init__(self, inner, calls):
        self.inner, self.calls, self.n = inner, calls, 0

    def solve(self, qp, warm_primal=None, warm_dual=None):
        self.n += 1
        result = self.inner.solve(qp, warm_primal, warm_dual)
        if self.n in self.calls and result.primal is not None:
            return QPResult(result.primal[:-1], result.dual, result.status, True, 1, 0.0)
        return result


def test_wrong_sized_solution_is_a_failed_solve():
    sc = COURSE.replace(steps=20)
    ctrl = mpc.CEC(sc, sqp_iters=1)  # (a failed 2nd SQP iteration keeps the 1st: no fallback)
    rec = _Recording(ctrl)

    class Inject:
        def reset(self):
            rec.reset()
            ctrl.backend = _WrongSize(ctrl.backend, {5})

        def __call__(self, k, x):
            return rec(k, x)

    res = sim.simulate(Inject(), sc, seed=0)
    assert _in_limits(res.controls, sc)
    wrong = [i for i in rec.infos if "shape" in i["status"]]
    assert len(wrong) == 1
    assert "solution of shape (53,), expected (54,)" in wrong[0]["status"]
    assert wrong[0]["fallback"] == "rescue"


def test_qpsolvers_backend_exception_and_nan_are_failed_solves(monkeypatch):
    import qpsolvers

    sc = COURSE.replace(steps=25)
    ctrl = mpc.CEC(sc, solver="daqp", rescue_solver=None, sqp_iters=1)
    original = qpsolvers.solve_problem
    count = {"n": 0}

    def faulty(problem, solver, **kwargs):
        count["n"] += 1
        if count["n"] == 8:
            raise RuntimeError("injected fault in qpsolvers")
        solution = original(problem, solver=solver, **kwargs)
        if count["n"] == 12:
            solution.x = np.full_like(solution.x, np.nan)
        return solution

    monkeypatch.setattr(qpsolvers, "solve_problem", faulty)
    rec = _Recording(ctrl)
    res = sim.simulate(rec, sc, seed=0)
    assert _in_limits(res.controls, sc)
    statuses = [i["status"] for i in rec.infos]
    assert "injected fault in qpsolvers" in statuses[7]
    assert "non-finite solution" in statuses[11]
    assert rec.infos[7]["fallback"] in ("shifted", "stop")
    assert rec.infos[11]["fallback"] in ("shifted", "stop")


def test_cvxpy_exception_is_a_failed_solve(monkeypatch):
    cp = pytest.importorskip("cvxpy")
    sc = COURSE.replace(steps=8)
    ctrl = mpc.CEC(sc, solver="cvxpy", rescue_solver=None, sqp_iters=1)
    monkeypatch.setattr(cp.Problem, "solve", _raise_on({3}, cp.Problem.solve))
    rec = _Recording(ctrl)
    res = sim.simulate(rec, sc, seed=0)
    assert _in_limits(res.controls, sc)
    assert "injected fault" in rec.infos[2]["status"]
    assert rec.infos[2]["fallback"] in ("shifted", "stop")


@pytest.mark.nlp
def test_nlp_casadi_exception_is_a_failed_solve():
    from mpc.nlp import NLP

    sc = COURSE.replace(steps=12)
    ctrl = NLP(sc)
    solver = ctrl.nlpsol

    class Faulty:
        n = 0

        def __call__(self, **kwargs):
            Faulty.n += 1
            if Faulty.n in (4, 5):
                raise RuntimeError("injected fault inside CasADi")
            return solver(**kwargs)

        def stats(self):
            return solver.stats()

    ctrl.nlpsol = Faulty()
    statuses = []

    class Recording:
        def reset(self):
            ctrl.reset()

        def __call__(self, k, x):
            u = ctrl(k, x)
            statuses.append((ctrl.plan.status, ctrl.plan.fallback))
            return u

    res = sim.simulate(Recording(), sc, seed=0)
    assert _in_limits(res.controls, sc)
    assert statuses[3][0].startswith("error: RuntimeError: injected fault inside CasADi")
    assert statuses[3][1] == "shifted"
    assert ctrl.stats["failures"] == 2


def test_stop_fallback_with_a_non_finite_reference_is_finite():
    sc = COURSE
    ctrl = mpc.CEC(sc, rescue_solver=None)
    ctrl.references = lambda k: np.full((ctrl.horizon, 3), np.nan)
    u = ctrl(0, sc.x0.copy())
    assert np.all(np.isfinite(u)) and ctrl.plan.fallback == "stop"
    assert sc.w_range[0] <= u[1] <= sc.w_range[1]
