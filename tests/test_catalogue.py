"""The controller catalogue (sim.lab.controllers): one registry of named controllers."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
import sim.lab.controllers as catalogue

ROOT = Path(__file__).resolve().parents[1]
COURSE = sim.course().replace(steps=6)


def test_every_name_the_scripts_accepted_is_registered():
    names = set(catalogue.list_controllers())
    # examples/track.py, compare.py, certify.py and sweep.py before the catalogue
    assert {"p", "sqp", "cvxpy", "gpi", "nlp", "cec"} <= names
    assert {"osqp", "daqp", "proxqp", "piqp", "clarabel", "highs", "scs"} <= names
    assert catalogue.list_controllers() == sorted(names)


def test_import_sim_catalogue_imports_neither_mpc_nor_gpi():
    code = (
        "import sys, sim.lab.controllers as c; c.list_controllers()\n"
        "print('mpc' in sys.modules, 'gpi' in sys.modules)"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False"]


def test_the_controllers_are_the_ones_the_scripts_built():
    import mpc

    assert isinstance(catalogue.make_controller("p", COURSE), sim.PController)
    sqp = catalogue.make_controller("sqp", COURSE)
    assert type(sqp) is mpc.CEC and repr(sqp.settings) == repr(mpc.CEC(COURSE).settings)
    assert repr(catalogue.make_controller("cec", COURSE).settings) == repr(sqp.settings)
    assert catalogue.make_controller("daqp", COURSE).settings.solver == "daqp"
    assert catalogue.make_controller("sqp", COURSE, horizon=5).settings.horizon == 5
    # the same runs as the scripts' own factories, bit for bit
    a = sim.simulate(catalogue.make_controller("sqp", COURSE), COURSE, seed=3)
    b = sim.simulate(mpc.CEC(COURSE), COURSE, seed=3)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.controls, b.controls)


def test_factories_are_picklable_and_build_the_controller():
    import mpc

    make = catalogue.controller_factory("cvxpy", COURSE)
    again = pickle.loads(pickle.dumps(make))
    assert again.func is mpc.CEC and again.keywords == {"solver": "cvxpy"}
    assert isinstance(catalogue.controller_factory("p", COURSE)(), sim.PController)


def test_a_missing_backend_is_refused_when_made():
    import mpc

    missing = [n for n in catalogue.QP_BACKENDS if n not in mpc.available_solvers()]
    if not missing:
        pytest.skip("every backend is installed")
    with pytest.raises(mpc.SolverNotFound, match=missing[0]):
        catalogue.make_controller(missing[0], COURSE)


def test_gpi_is_the_cached_policy(tmp_path):
    gpi = pytest.importorskip("gpi")
    notes: list[str] = []
    options = {"grid": gpi.Grid.small(), "path": tmp_path / "p", "report": notes.append}
    policy = catalogue.make_controller("gpi", COURSE, **options)
    assert isinstance(policy, gpi.Policy) and (tmp_path / "p.npz").exists()
    make = catalogue.controller_factory("gpi", COURSE, **options)
    assert notes[-1].startswith("GPI policy loaded from")
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(make))().values, policy.values)


def test_register_and_make_a_controller_of_ones_own():
    spec = catalogue.register_controller(
        "test-p-slow", "sim.lab.baseline:PController", "a slow P", kwargs={"k_v": 0.1}
    )
    try:
        assert "test-p-slow" in catalogue.list_controllers()
        assert catalogue.make_controller("test-p-slow", COURSE).k_v == 0.1
        assert catalogue.make_controller("test-p-slow", COURSE, k_v=0.2).k_v == 0.2
        assert spec.description == "a slow P"
        with pytest.raises(ValueError, match="already registered"):
            catalogue.register_controller("test-p-slow", sim.PController)
        catalogue.register_controller("test-p-slow", sim.PController, overwrite=True)
        assert isinstance(catalogue.make_controller("test-p-slow", COURSE), sim.PController)
    finally:
        catalogue._REGISTRY.pop("test-p-slow", None)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"name": 3, "entry_point": "m:a"}, TypeError, "name"),
        ({"name": "a,b", "entry_point": "m:a"}, ValueError, "name"),
        ({"name": "", "entry_point": "m:a"}, ValueError, "name"),
        ({"name": "x", "entry_point": "no colon"}, ValueError, "entry_point"),
        ({"name": "x", "entry_point": 3}, TypeError, "entry_point"),
        ({"name": "x", "entry_point": "m:a", "kwargs": [1]}, TypeError, "kwargs"),
        ({"name": "x", "entry_point": "m:a", "overwrite": 1}, TypeError, "overwrite"),
        ({"name": "x", "entry_point": "m:a", "description": None}, TypeError, "description"),
    ],
)
def test_bad_registrations_are_refused(kwargs, error, match):
    with pytest.raises(error, match=match):
        catalogue.register_controller(**kwargs)
    assert "x" not in catalogue.list_controllers()


def test_bad_names_and_entry_points_are_clear_errors():
    with pytest.raises(ValueError, match="unknown controller 'nope'; registered: cec"):
        catalogue.make_controller("nope", COURSE)
    with pytest.raises(TypeError, match="controller name"):
        catalogue.make_controller(None, COURSE)
    with pytest.raises(TypeError, match="scenario"):
        catalogue.make_controller("p", "course")
    catalogue.register_controller("test-missing", "no_such_module_xyz:C")
    catalogue.register_controller("test-noattr", "sim.lab.controllers:Nope")
    try:
        with pytest.raises(ImportError, match="no_such_module_xyz"):
            catalogue.make_controller("test-missing", COURSE)
        with pytest.raises(ImportError, match="Nope"):
            catalogue.make_controller("test-noattr", COURSE)
    finally:
        catalogue._REGISTRY.pop("test-missing", None)
        catalogue._REGISTRY.pop("test-noattr", None)


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=12))
def test_names_are_refused_or_registered_and_listed(name):
    try:
        catalogue.register_controller(name, "sim.lab.baseline:PController")
    except ValueError as exc:
        assert "name" in str(exc) or "already registered" in str(exc)
        return
    try:
        assert name in catalogue.list_controllers() and "," not in name and name.strip() == name
        assert catalogue.controller_spec(name).entry_point == "sim.lab.baseline:PController"
    finally:
        catalogue._REGISTRY.pop(name, None)
