"""mpc's structure: light import, read-only defaults, backend objects, the fallback enum."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import mpc
import sim
from mpc.backends import Backend, OSQPBackend


def test_import_mpc_does_not_import_optional_solvers():
    code = (
        "import sys, mpc; "
        "print(','.join(m for m in ('cvxpy', 'casadi', 'ray', 'tqdm') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
    assert "cvxpy" in mpc.available_solvers()  # still found, imported on use


def test_osqp_settings_are_read_only():
    with pytest.raises(TypeError):
        mpc.OSQP_SETTINGS["max_iter"] = 1  # type: ignore[index]
    assert mpc.OSQP_SETTINGS["max_iter"] == 200


def test_a_backend_object_can_be_passed_and_is_reset_per_run():
    sc = sim.course().replace(steps=40)
    backend = OSQPBackend(mpc.CEC(sc).qp, max_iter=400)
    ctrl = mpc.CEC(sc, solver=backend)
    first = sim.simulate(ctrl, sc, seed=2)
    again = sim.simulate(ctrl, sc, seed=2)
    assert ctrl.backend is backend and ctrl.plan.solver == "osqp"
    assert np.array_equal(first.states, again.states)
    with pytest.raises(TypeError, match="solver must be a backend name"):
        mpc.CEC(sc, solver=3)


class _RecordingBackend(Backend):
    """OSQP, recording the warm start it is given and the result of every solve."""

    name = "osqp"

    def __init__(self, qp):
        self.inner = OSQPBackend(qp)
        self.calls = []

    def reset(self, qp):
        self.inner.reset(qp)
        self.calls = []

    def solve(self, qp, warm_primal=None, warm_dual=None):
        result = self.inner.solve(qp, warm_primal, warm_dual)
        self.calls.append((np.copy(warm_primal), np.copy(warm_dual), result))
        return result


def test_each_step_is_warm_started_from_the_last_solution_shifted_one_step():
    """Primal and dual: every block moved one step forward, the last step repeated; the
    predicted states replaced by the shifted controls rolled out from the new state."""
    sc = sim.course().replace(steps=30)
    backend = _RecordingBackend(mpc.CEC(sc).qp)
    ctrl = mpc.CEC(sc, solver=backend, sqp_iters=1)  # one QP per step
    plans, states = [], []

    class Recording:
        def reset(self):
            ctrl.reset()

        def __call__(self, k, x):
            states.append(np.array(x))
            u = ctrl(k, x)
            plans.append(ctrl.plan)
            return u

    sim.simulate(Recording(), sc, seed=3)
    qp = ctrl.qp
    N, layout = qp.horizon, qp.layout
    _, dual_shift = layout.shift_indices(1)
    assert len(backend.calls) == sc.steps
    checked = 0
    for k in range(1, sc.steps):
        if plans[k - 1].fallback is not None:  # the step did not keep the QP's solution
            continue
        _, _, previous = backend.calls[k - 1]
        warm_primal, warm_dual, _ = backend.calls[k]
        src = np.minimum(np.arange(N) + 1, N - 1)
        # the dual: every row block's step t is step t + 1 of the last solution
        for block in layout.rows.blocks:
            np.testing.assert_array_equal(
                block.view(warm_dual), block.view(previous.dual)[src], err_msg=block.name
            )
        np.testing.assert_array_equal(warm_dual, previous.dual[dual_shift])
        # the primal: controls and slacks shifted, states the rollout of those controls
        var = layout.variables
        for block in (var.controls, var.slacks):
            np.testing.assert_array_equal(block.view(warm_primal), block.view(previous.primal)[src])
        controls = var.controls.view(warm_primal)
        x = states[k]
        for t in range(N):
            x = x + sc.dt * np.array(
                [np.cos(x[2]) * controls[t, 0], np.sin(x[2]) * controls[t, 0], controls[t, 1]]
            )
            np.testing.assert_allclose(var.states.view(warm_primal)[t], x, atol=1e-12)
        checked += 1
    assert checked >= sc.steps // 2


def test_fallback_is_a_str_enum():
    assert mpc.Fallback.STOP == "stop" and str(mpc.Fallback.RESCUE) == "rescue"
    assert {f.value for f in mpc.Fallback} == {"escape", "rescue", "shifted", "slowed", "stop"}
