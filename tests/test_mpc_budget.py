"""The CEC's time bounds: inaccurate QP solutions, the iteration budget, the continuation.

A QP that stops at OSQP's iteration cap within 10 times its tolerances ("solved
inaccurate") is used only when its first step keeps the first back-off; the SQP
iterations of a step share ``iteration_budget``; a first QP that stops short gets the
rest of the budget before the rescue solver.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import mpc
import sim
from mpc.backends import Backend, OSQPBackend, QPResult

COURSE = sim.course()


class _Scripted(Backend):
    """The OSQP backend, with the results of chosen calls rewritten by ``script``."""

    name = "osqp"

    def __init__(self, script):
        self.script = script  # call number (from 1) -> function(QPResult) -> QPResult
        self.calls = 0
        self.limits: list[int | None] = []
        self.warm: list[np.ndarray | None] = []

    def reset(self, qp):
        self.inner = OSQPBackend(qp)
        self.calls = 0
        self.limits, self.warm = [], []

    def limit_iterations(self, limit):
        self.limits.append(limit)
        self.inner.limit_iterations(limit)

    def solve(self, qp, warm_primal=None, warm_dual=None):
        self.calls += 1
        self.warm.append(None if warm_primal is None else np.array(warm_primal))
        result = self.inner.solve(qp, warm_primal, warm_dual)
        change = self.script.get(self.calls)
        return result if change is None else change(result)


def _inaccurate(result: QPResult) -> QPResult:
    return replace(result, status="solved inaccurate", success=True, accurate=False)


def _stopped(result: QPResult) -> QPResult:
    return replace(result, status="maximum iterations reached", success=False, iterations=200)


def _one_step(backend, **settings):
    ctrl = mpc.CEC(COURSE, solver=backend, sqp_iters=1, **settings)
    u = ctrl(0, COURSE.x0.copy())
    return ctrl, u


def test_inaccurate_solution_with_a_safe_first_step_is_used():
    ctrl, u = _one_step(_Scripted({1: _inaccurate}))
    plan, info = ctrl.plan, ctrl.step_info()
    assert plan.success and plan.fallback is None and not plan.accurate
    assert info["inaccurate"] and not info["rescued"]
    assert str(plan.status) == "solved inaccurate"
    np.testing.assert_allclose(u, plan.controls[0])


def test_inaccurate_solution_is_rescued_when_not_accepted():
    ctrl, _ = _one_step(_Scripted({1: _inaccurate}), accept_inaccurate=False, iteration_budget=None)
    plan, info = ctrl.plan, ctrl.step_info()
    assert plan.fallback == "rescue" and info["rescued"] and not info["inaccurate"]
    assert plan.accurate  # the rescue solver's solution
    assert str(plan.status).startswith("solved inaccurate; daqp: ")


def test_inaccurate_solution_whose_first_step_enters_the_backoff_is_rescued():
    # start just inside the first back-off of C2, heading at it: the QP's first step
    # cannot reach m_1, so an inaccurate solution of it must not be used
    c = np.array([1.0, 2.0])
    d = np.array([np.cos(-0.6), np.sin(-0.6)])
    p = c + (0.5 + 0.05) * d
    sc = COURSE.replace(x0=np.array([*p, np.arctan2(*(c - p)[::-1])]))
    backend = _Scripted({1: _inaccurate, 2: _inaccurate})
    # (the later back-offs 2.5 everywhere and the budget the case was built at, 1e-5:
    # the rescued plan then heads at C2)
    ctrl = mpc.CEC(
        sc,
        solver=backend,
        sqp_iters=1,
        escape_steps=None,
        backoff=2.5,
        turn_backoff=None,
        risk=1e-5,
    )
    assert float(sc.clearance(p)) < ctrl.margins[0]
    u = ctrl(0, sc.x0.copy())
    assert ctrl.step_info()["rescued"]
    assert "solved inaccurate (first step inside m_1)" in str(ctrl.plan.status)
    # the rescued plan heads at C2 from inside m_1: its first step is slowed so as not to
    # come closer (the guard's step 3), turning as planned
    assert ctrl.plan.fallback == "slowed"
    assert sc.clearance(sim.step(sc.x0, u, sc.dt)[:2]) >= sc.clearance(p)


def test_a_qp_stopped_short_continues_from_its_iterate_with_the_rest_of_the_budget():
    backend = _Scripted({1: _stopped})
    ctrl, _ = _one_step(backend, iteration_budget=250)
    plan = ctrl.plan
    assert backend.calls == 2 and plan.fallback is None and plan.success
    assert backend.limits == [None, 50]  # the first at the solver's cap, then 250 - 200
    assert str(plan.status).startswith("maximum iterations reached, continued: ")
    assert plan.qp_iterations >= 200
    # warm-started from where it stopped (the scripted result kept OSQP's iterate)
    assert backend.warm[1] is not None


def test_no_continuation_without_budget_left():
    backend = _Scripted({1: _stopped})
    ctrl, _ = _one_step(backend, iteration_budget=210)  # 10 < 25 left
    assert backend.calls == 1 and ctrl.plan.fallback == "rescue"


def test_iteration_budget_bounds_every_step_and_binds():
    sc = COURSE.replace(steps=120)
    per_step = {}
    for budget in (250, None):
        ctrl = mpc.CEC(sc, iteration_budget=budget)
        res = sim.simulate(ctrl, sc, seed=1)
        per_step[budget] = np.asarray(res.info["qp_iterations"])
        assert res.collisions == 0
    assert per_step[250].max() <= 250
    assert per_step[None].max() > 250  # without it two QPs at the cap happen


def test_osqp_backend_limit_iterations_caps_and_restores():
    ctrl = mpc.CEC(COURSE)
    ctrl(0, COURSE.x0.copy())
    backend, qp = ctrl.backend, ctrl.qp
    backend.reset(qp)
    backend.limit_iterations(5)
    capped = backend.solve(qp)
    assert capped.iterations <= 5 and not capped.accurate
    backend.limit_iterations(10_000)  # never above the setting's own cap
    assert backend.workspace.settings.max_iter == mpc.OSQP_SETTINGS["max_iter"]
    backend.limit_iterations(None)
    backend.reset(qp)
    full = backend.solve(qp)
    assert full.success and full.accurate and full.status == "solved"
    assert full.iterations > 5


def test_osqp_accurate_means_solved():
    """Over a run, a result is accurate exactly when OSQP said "solved", and success
    includes "solved inaccurate"."""
    seen = []

    class Watch(OSQPBackend):
        def solve(self, qp, warm_primal=None, warm_dual=None):
            r = super().solve(qp, warm_primal, warm_dual)
            seen.append((r.status, r.success, r.accurate))
            return r

    sc = sim.make_scenario("lemniscate").replace(steps=150)
    watch = Watch(mpc.CEC(sc).qp)
    sim.simulate(mpc.CEC(sc, solver=watch), sc, seed=0)
    statuses = {s for s, _, _ in seen}
    assert "solved inaccurate" in statuses and "solved" in statuses
    for status, success, accurate in seen:
        assert accurate == (status == "solved")
        assert success == (status in ("solved", "solved inaccurate"))


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"accept_inaccurate": 1}, TypeError, r"accept_inaccurate must be True or False, got 1"),
        ({"iteration_budget": 0}, ValueError, r"iteration_budget must be an int >= 1, got 0"),
        ({"iteration_budget": 2.5}, ValueError, r"iteration_budget must be an int >= 1"),
    ],
)
def test_bad_budget_settings(kwargs, error, match):
    with pytest.raises(error, match=match):
        mpc.CECSettings(**kwargs)


def _facing_c2(gap: float) -> sim.Scenario:
    """The course started ``gap`` m outside C2's first back-off, facing C2's centre."""
    c = np.array([1.0, 2.0])
    d = np.array([np.cos(-0.6), np.sin(-0.6)])
    m1 = mpc.CEC(COURSE).margins[0]
    p = c + (0.5 + m1 + gap) * d
    return COURSE.replace(x0=np.array([*p, np.arctan2(*(c - p)[::-1])]))


def _full_speed_ahead(result: QPResult) -> QPResult:
    z = result.primal.copy()
    z[0], z[1] = 1.0, 0.3  # v_max straight at the obstacle, a small turn
    return replace(result, primal=z, success=True, accurate=True, status="solved")


def test_a_first_step_into_the_backoff_is_slowed_to_keep_it():
    sc = _facing_c2(0.05)
    backend = _Scripted({1: _full_speed_ahead})
    ctrl = mpc.CEC(sc, solver=backend, sqp_iters=1, escape_steps=None)
    x = sc.x0.copy()
    keep = ctrl.margins[0] - ctrl.margin
    assert sc.clearance(x[:2]) > keep
    u = ctrl(0, x)
    plan = ctrl.plan
    assert plan.fallback == "slowed" and "first step slowed (1.000 -> " in str(plan.status)
    assert plan.status.events == (mpc.Event.SLOWED,) and plan.status.slowed[0] == 1.0
    assert 0.0 <= u[0] < 1.0 and u[1] == pytest.approx(0.3)
    nxt = x[:2] + sc.dt * u[0] * np.array([np.cos(x[2]), np.sin(x[2])])
    assert sc.clearance(nxt) >= keep
    # the fastest of the 8 speeds that keeps it: one step faster would not
    faster = u[0] + 1.0 / 8
    assert sc.clearance(x[:2] + sc.dt * faster * np.array([np.cos(x[2]), np.sin(x[2])])) < keep
    assert not ctrl.step_info()["rescued"]


def test_a_first_step_that_keeps_the_backoff_is_not_slowed():
    sc = _facing_c2(0.6)  # 0.5 m of driving still leaves 0.1 m over the back-off
    ctrl = mpc.CEC(sc, solver=_Scripted({1: _full_speed_ahead}), sqp_iters=1)
    u = ctrl(0, sc.x0.copy())
    assert ctrl.plan.fallback is None and u[0] == pytest.approx(1.0)


def test_a_rescued_plan_that_is_slowed_still_counts_as_rescued():
    sc = _facing_c2(0.05)
    script = {1: _stopped, 2: _stopped}
    ctrl = mpc.CEC(sc, solver=_Scripted(script), sqp_iters=1, escape_steps=None)
    real = ctrl.rescue
    ctrl.rescue = _Scripted({1: _full_speed_ahead})
    ctrl.rescue.reset(ctrl.qp)
    ctrl(0, sc.x0.copy())
    assert real is not None
    assert ctrl.plan.fallback == "slowed" and ctrl.plan.rescued
    assert "; daqp: solved; first step slowed" in str(ctrl.plan.status)
    assert ctrl.plan.status.events == (mpc.Event.RESCUED, mpc.Event.SLOWED)
    assert ctrl.plan.status.rescue_solver == "daqp" and ctrl.plan.status.qp == "solved"
    assert ctrl.step_info()["rescued"]
