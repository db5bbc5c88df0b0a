"""Issue 18, classes 3 and 9 (k): a controller for another scenario, and the step index type.

A controller that knows its scenario (its public ``scenario``) is refused on a scenario
posing another problem, by sim.simulate (so by every run of sim.evaluate) and the env's
``check_controller``; a receding horizon's reads of the reference are validated; the step
``k`` of the simple controller and the GPI policy is an int, never a truncated float.
"""

from __future__ import annotations

import importlib.util
from functools import partial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gpi
import mpc
import sim
from sim.simulate import check_controller_scenario, check_reference_horizon, check_step

COURSE = sim.course()

#: One change of each field a controller depends on, keeping the course valid.
CHANGES = {
    "reference": {"reference": sim.Lissajous(A=2.1)},
    "obstacles": {"obstacles": [[-2.0, -2.0, 0.6], [1.0, 2.0, 0.5]]},
    "bounds": {"bounds": (-3.0, 3.0, -3.0, 3.2)},
    "dt": {"dt": 0.4},
    "noise_std": {"noise_std": (0.05, 0.04, 0.004)},
    "limits": {"v_range": (0.0, 0.9)},
}
#: Changes a feedback controller does not depend on.
IRRELEVANT = [
    {"steps": 30},
    {"steps": 300},
    {"x0": [1.4, 0.1, 1.5]},
    {"name": "renamed"},
    {"steps": 7, "x0": [0.0, 0.0, 0.0], "name": "other"},
]


@pytest.fixture(scope="module")
def policy():
    return gpi.solve(COURSE, gpi.Grid.small(), progress=False)


class _Horizon:
    """A controller reading ``horizon`` reference steps ahead (it only returns zeros)."""

    def __init__(self, scenario, horizon):
        self.scenario, self.horizon = scenario, horizon

    def __call__(self, k, x):
        return np.zeros(2)


class _NanFrom:
    """An aperiodic reference (the course's curve) that is NaN from step ``first`` on."""

    period = None

    def __init__(self, first):
        self.first = first
        self.curve = sim.Lissajous()

    def __call__(self, k):
        k = np.asarray(k)
        out = np.array(self.curve(k), dtype=float)
        out[k >= self.first] = np.nan
        return out


# ----------------------------------------------------------------------------- class 3


def test_the_issue_example_is_refused_naming_both_scenarios():
    lab = sim.make_scenario("waypoints-lab")
    with pytest.raises(ValueError) as info:
        sim.simulate(mpc.CEC(COURSE), lab, seed=0)
    message = str(info.value)
    assert "'course'" in message and "'waypoints-lab'" in message
    assert "fingerprint" in message and "reference" in message and "obstacles" in message
    assert "mpc.CEC(scenario)" in message  # how to fix it


def test_every_controller_that_knows_its_scenario_is_checked(policy):
    other = COURSE.replace(noise_std=(0.08, 0.08, 0.008), name="loud")
    controllers = [mpc.CEC(COURSE), policy, sim.PController(COURSE)]
    if importlib.util.find_spec("casadi") is not None:  # (the nlp extra)
        controllers.append(mpc.NLP(COURSE))
    for controller in controllers:
        assert controller.scenario is COURSE
        with pytest.raises(ValueError, match="'course'.*'loud'.*noise_std differ"):
            sim.simulate(controller, other, seed=0)
    # a plain function knows no scenario: not checked
    sim.simulate(lambda k, x: np.zeros(2), other.replace(steps=3), seed=0)


@pytest.mark.parametrize("field", sorted(CHANGES))
def test_each_field_a_controller_depends_on_is_compared(field):
    other = COURSE.replace(**CHANGES[field])
    with pytest.raises(ValueError, match=f"their {field}.* differ"):
        sim.simulate(sim.PController(COURSE), other)
    with pytest.raises(ValueError, match=f"their {field}.* differ"):
        check_controller_scenario(sim.PController(other), COURSE)


@pytest.mark.parametrize("change", IRRELEVANT, ids=str)
def test_start_length_and_name_may_differ_and_change_nothing(change):
    variant = COURSE.replace(**change)
    check_controller_scenario(mpc.CEC(COURSE), variant)
    short = variant.replace(steps=min(variant.steps, 8))
    reused = sim.simulate(mpc.CEC(COURSE), short, seed=3)
    fresh = sim.simulate(mpc.CEC(short), short, seed=3)
    np.testing.assert_array_equal(reused.states, fresh.states)
    np.testing.assert_array_equal(reused.controls, fresh.controls)


def test_an_open_path_is_compared_over_the_steps_the_run_and_the_horizon_read():
    path = sim.Waypoints([[-2, -2], [2, -2], [2, 2], [-2, 2]], speed=0.3, dt=0.5, closed=False)
    sc = sim.Scenario(path, [], [-2.0, -2.0, 0.0], steps=60, name="open")
    assert sc.period is None
    cec = mpc.CEC(sc)
    last = cec.last_step  # the steps its window validated: 60 and the allowance
    for steps in (10, 60, last + 1):  # shorter and longer runs of the same path
        check_controller_scenario(cec, sc.replace(steps=steps))
    with pytest.raises(ValueError, match=rf"controller is defined up to step k = {last} "):
        check_controller_scenario(cec, sc.replace(steps=last + 2))  # up front, not mid-run
    bent = sim.Waypoints([[-2, -2], [2, -2], [2, 2], [-2, 2.5]], speed=0.3, dt=0.5, closed=False)
    with pytest.raises(ValueError, match="'open'.*'bent'.*their reference differ"):
        check_controller_scenario(cec, sc.replace(reference=bent, name="bent"))
    # a periodic reference against an open one
    with pytest.raises(ValueError, match="their reference"):
        check_controller_scenario(cec, COURSE)


def test_evaluate_runs_are_checked():
    lab = sim.make_scenario("waypoints-lab", steps=5)
    with pytest.raises(ValueError, match="'course'.*'waypoints-lab'"):
        sim.evaluate(partial(sim.PController, COURSE), lab, seeds=[0])
    sim.evaluate(partial(sim.PController, COURSE), COURSE.replace(steps=5), seeds=[0])


def test_env_check_controller():
    pytest.importorskip("gymnasium")
    env = sim.TrackingEnv("waypoints-lab")
    with pytest.raises(ValueError, match="'course'.*'waypoints-lab'"):
        env.check_controller(sim.PController(COURSE))
    env.check_controller(sim.PController(env.scenario))
    env.check_controller(lambda k, x: np.zeros(2))


def test_a_long_horizon_reads_only_validated_reference_steps():
    sc = COURSE.replace(reference=_NanFrom(106), steps=40, name="nan-late")  # valid: 0..104
    sim.simulate(_Horizon(sc, 65), sc, noise=False)  # reads up to 40 + 65 - 1 = 104
    for controller in (_Horizon(sc, 100), _Horizon(sc.replace(name="copy"), 100)):
        with pytest.raises(ValueError, match=r"finite.*k=106.*horizon of 100 steps"):
            sim.simulate(controller, sc, noise=False)
    with pytest.raises(ValueError, match=r"k=106.*horizon of 100"):
        sim.simulate(mpc.CEC(sc, horizon=100), sc, noise=False)
    # a shorter run reads less
    sim.simulate(_Horizon(sc, 100), sc.replace(steps=6), noise=False)


def test_check_reference_horizon():
    sc = COURSE.replace(reference=_NanFrom(106), steps=40)
    assert check_reference_horizon(sc, 0).shape == (41, 3)
    assert check_reference_horizon(sc, 66).shape == (106, 3)
    with pytest.raises(ValueError, match=r"k=106 .*reads the reference at k = 0..106"):
        check_reference_horizon(sc, 67)
    assert check_reference_horizon(sc, 67, steps=39).shape == (106, 3)
    assert check_reference_horizon(COURSE, 10**6).shape == (100, 3)  # periodic: one period
    for bad in (-1, 1.5, True, 10**7):
        with pytest.raises(ValueError, match="horizon must be an int"):
            check_reference_horizon(sc, bad)
    with pytest.raises(ValueError, match="steps must be an int"):
        check_reference_horizon(sc, 3, steps=0)
    with pytest.raises(TypeError, match="scenario must be a sim.Scenario"):
        check_reference_horizon("course", 3)


@settings(max_examples=60, deadline=None)
@given(
    changed=st.sets(st.sampled_from(sorted(CHANGES))),
    irrelevant=st.sampled_from(IRRELEVANT),
)
def test_property_refused_exactly_when_the_problem_differs(changed, irrelevant):
    kwargs = dict(irrelevant)
    for field in changed:
        kwargs.update(CHANGES[field])
    other = COURSE.replace(**kwargs)
    controller = sim.PController(COURSE)
    if not changed:
        check_controller_scenario(controller, other)
        return
    with pytest.raises(ValueError) as info:
        check_controller_scenario(controller, other)
    listed = str(info.value).split("their ", 1)[1].split(" differ", 1)[0]
    assert {name.split(" ")[0] for name in listed.split(", ")} == changed


# ----------------------------------------------------------------------------- class 9: k

X = np.array([1.5, 0.0, np.pi / 2])


@pytest.mark.parametrize("bad", [1.7, 3.0, "3", True, np.bool_(False), None, [3], np.array(3)])
def test_k_must_be_an_int(bad, policy):
    for controller in (sim.PController(COURSE), policy):
        with pytest.raises(TypeError, match="k must be an int"):
            controller(bad, X)
    for method in (policy.error, policy.value, policy.grid_action):
        with pytest.raises(TypeError, match="k must be an int"):
            method(bad, X)
    with pytest.raises(TypeError, match="k must be an int"):
        policy.lookahead_values(bad, X, [[0.5, 0.0]])


def test_k_must_not_be_negative(policy):
    for controller in (sim.PController(COURSE), policy):
        with pytest.raises(ValueError, match="k must be an int >= 0"):
            controller(-1, X)


def test_simple_controller_x_and_reference_are_checked():
    controller = sim.PController(COURSE)
    for bad in ([1.0, 2.0], ["1", "2", "3"], [np.nan, 0.0, 0.0]):
        with pytest.raises(ValueError, match="x must be 3 finite numbers"):
            controller(0, bad)
    late = COURSE.replace(reference=_NanFrom(106), steps=40)
    with pytest.raises(ValueError, match="reference.*finite.*k=200"):
        sim.PController(late)(200, X)


@settings(max_examples=100, deadline=None)
@given(
    k=st.integers(0, 10**6),
    kind=st.sampled_from([int, np.int64, np.int32, np.uint32, np.int16, np.uint64]),
)
def test_property_integer_steps_of_any_integer_type_act_alike(k, kind, policy):
    k = k % 30000 if kind is np.int16 else k
    assert check_step(kind(k)) == k and type(check_step(kind(k))) is int
    for controller in (sim.PController(COURSE), policy):
        np.testing.assert_array_equal(controller(kind(k), X), controller(k, X))


@settings(max_examples=100, deadline=None)
@given(
    k=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.booleans(),
        st.text(max_size=3),
        st.integers(-(10**9), -1),
    )
)
def test_property_anything_but_an_int_step_is_refused(k, policy):
    error = ValueError if isinstance(k, int) and not isinstance(k, bool) else TypeError
    for controller in (sim.PController(COURSE), policy):
        with pytest.raises(error, match="k must be an int"):
            controller(k, X)
