"""mpc's structure: light import, read-only defaults, backend objects, the fallback enum."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import mpc
import sim
from mpc.backends import OSQPBackend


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


def test_fallback_is_a_str_enum():
    assert mpc.Fallback.STOP == "stop" and str(mpc.Fallback.RESCUE) == "rescue"
    assert {f.value for f in mpc.Fallback} == {"escape", "rescue", "shifted", "stop"}
