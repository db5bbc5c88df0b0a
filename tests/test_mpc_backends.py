"""Every installed backend solves the same QP to the same solution."""

from __future__ import annotations

import numpy as np
import pytest

import mpc
import sim

TIGHT = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 200000, "polishing": True}
# a state next to C1 while the reference runs through it, so obstacle rows are active
STATE = (54, np.array([-1.842, -1.276, -0.81]))
LOOSE = {"scs": 2e-2}  # first-order conic solver at its default accuracy
# the back-offs the QP of STATE was chosen at: the plan skirts C1 with its rows binding
BACKOFFS = {"backoff": 2.5, "turn_backoff": None, "risk": 1e-5}


def _plan(solver, options=None):
    ctrl = mpc.CEC(sim.course(), solver=solver, solver_options=options, sqp_iters=1, **BACKOFFS)
    k, x = STATE
    ctrl(k, x)
    return ctrl.plan


@pytest.fixture(scope="module")
def reference_plan():
    plan = _plan("osqp", TIGHT)
    assert plan.success and plan.fallback is None
    return plan


def test_reference_qp_has_active_obstacle_rows(reference_plan):
    sc = sim.course()
    clear = sc.clearance(reference_plan.states[1:, :2])
    assert np.min(clear) < 0.25  # the plan skirts C1 at its back-off: the half-spaces bind


@pytest.mark.parametrize("solver", [s for s in mpc.available_solvers() if s != "osqp"])
def test_backend_agrees_with_osqp(solver, reference_plan):
    plan = _plan(solver)
    assert plan.success, plan.status
    assert plan.fallback is None
    tol = LOOSE.get(solver, 2e-3)
    np.testing.assert_allclose(plan.controls, reference_plan.controls, atol=tol)
    np.testing.assert_allclose(plan.states, reference_plan.states, atol=tol)
    np.testing.assert_allclose(plan.objective, reference_plan.objective, rtol=tol, atol=tol)


def test_default_osqp_settings_are_accurate(reference_plan):
    # the real-time settings (eps 1e-4) reach the optimal cost to 1e-3 and the applied
    # speed to 1e-3; the turn rates are weakly determined (R_omega and q are small), so
    # they are only close
    plan = _plan("osqp")
    np.testing.assert_allclose(plan.objective, reference_plan.objective, rtol=1e-3)
    np.testing.assert_allclose(plan.controls[0, 0], reference_plan.controls[0, 0], atol=1e-3)
    np.testing.assert_allclose(plan.controls[0, 1], reference_plan.controls[0, 1], atol=0.1)


def test_available_solvers_lists_the_fast_path():
    names = mpc.available_solvers()
    assert names == sorted(names)
    assert "osqp" in names
