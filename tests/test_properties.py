"""Property tests (hypothesis): random valid scenarios run cleanly, random invalid input is
refused with an error naming the parameter.

Example counts are modest so the suite stays fast; hypothesis keeps a database of failing
examples only when run with its default settings (here ``database=None``: no hidden files).
"""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import gpi
import mpc
import sim

COURSE = sim.course()
RUNS = settings(
    max_examples=10,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
CHECKS = settings(max_examples=60, deadline=None, database=None)

periods = st.integers(40, 150)
sizes = st.floats(0.8, 2.2)
references = st.one_of(
    st.builds(sim.Lissajous, A=sizes, B=sizes, period=periods, ratio=st.integers(1, 3)),
    st.builds(sim.Circle, radius=sizes, period=periods, clockwise=st.booleans()),
    st.builds(sim.Lemniscate, A=st.floats(1.0, 2.5), period=periods),
)


@st.composite
def scenarios(draw) -> sim.Scenario:
    """A valid scenario: a built-in reference family of random size and period, 0-4 random
    obstacles away from x0, noise 0..3 x the course's, random limits, 60-100 steps."""
    reference = draw(references)
    x0 = np.array(reference(0), dtype=float)
    obstacles = []
    for _ in range(draw(st.integers(0, 4))):
        c = np.array([draw(st.floats(-2.5, 2.5)), draw(st.floats(-2.5, 2.5))])
        r = draw(st.floats(0.15, 0.5))
        if np.linalg.norm(c - x0[:2]) > r + 0.5:  # away from the start
            obstacles.append([c[0], c[1], r])
    noise = draw(st.floats(0.0, 3.0)) * np.asarray(COURSE.noise_std)
    v_max = draw(st.floats(0.5, 1.5))
    w_max = draw(st.floats(0.5, 1.5))
    return sim.Scenario(
        reference=reference,
        obstacles=np.array(obstacles).reshape(-1, 3),
        x0=x0,
        steps=draw(st.integers(60, 100)),
        noise_std=tuple(noise),
        v_range=(0.0, v_max),
        w_range=(-w_max, w_max),
        name="random",
    )


@RUNS
@given(scenario=scenarios(), seed=st.integers(0, 2**31 - 1))
def test_cec_on_random_valid_scenarios_is_finite_within_limits_and_repeatable(scenario, seed):
    first = sim.simulate(mpc.CEC(scenario), scenario, seed=seed)  # raises on a NaN control
    assert first.clipped == 0, "the CEC asked for a control outside the limits"
    assert np.all(np.isfinite(first.controls)) and np.all(np.isfinite(first.states))
    lo = np.array([scenario.v_range[0], scenario.w_range[0]])
    hi = np.array([scenario.v_range[1], scenario.w_range[1]])
    assert np.all(first.controls >= lo) and np.all(first.controls <= hi)
    again = sim.simulate(mpc.CEC(scenario), scenario, seed=seed)
    np.testing.assert_array_equal(first.states, again.states)
    np.testing.assert_array_equal(first.controls, again.controls)


@pytest.mark.parametrize(
    "scenario",
    [
        COURSE.replace(noise_std=tuple(5 * np.asarray(COURSE.noise_std)), steps=100),
        sim.Scenario(  # an obstacle on the path
            reference=sim.Circle(radius=2.0, period=80),
            obstacles=[[0.0, 2.0, 0.3]],
            x0=[2.0, 0.0, np.pi / 2],
            steps=100,
            name="circle-obstacle",
        ),
    ],
    ids=["course-noise5x", "circle-obstacle"],
)
def test_reused_cec_repeats_a_run(scenario):
    cec = mpc.CEC(scenario)
    first = sim.simulate(cec, scenario, seed=3)
    again = sim.simulate(cec, scenario, seed=3)
    np.testing.assert_array_equal(first.states, again.states)


# ----------------------------------------------------------------------------- invalid input
class _Opaque:
    def __repr__(self) -> str:
        return "<opaque>"


NUMBER_BAD = [np.nan, np.inf, -np.inf, "abc", "1.0", None, True, [1.0, 2.0], _Opaque(), 1j]
POSITIVE_BAD = [*NUMBER_BAD, -1.0]
INT_BAD = [2.5, "3", None, True, np.nan, np.inf, np.float64(3.0), -1, [3], _Opaque()]
MATRIX_BAD = [np.nan, "abc", None, [1.0], [[1, 2], [3, 4]], [np.nan, 1.0], [-1.0, 1.0], np.eye(3)]
VECTOR3_BAD = [
    None,
    "abc",
    [0.0, 0.0],
    [0.0, 0.0, np.nan],
    [0, 0, np.inf],
    [[0, 0, 0]],
    [0, "a", 0],
]
RANGE_BAD = [None, "ab", (1.0,), (1.0, 0.0), (0.0, 0.0), (0.0, np.nan), (0.0, 1.0, 2.0)]


def _cases(fields: dict[str, list]) -> list[tuple[str, object]]:
    return [(name, value) for name, values in fields.items() for value in values]


SCENARIO_CASES = _cases(
    {
        "dt": [*POSITIVE_BAD, 0.0],
        "steps": [*INT_BAD, 0, 10**7],
        "x0": [*VECTOR3_BAD, [-2.0, -2.0, 0.0], [5.0, 0.0, 0.0]],
        "noise_std": [*VECTOR3_BAD, [0.1, -0.1, 0.0]],
        "v_range": RANGE_BAD,
        "w_range": RANGE_BAD,
        "bounds": [None, "abcd", (3, -3, -3, 3), (0, 1, 0), (-3, 3, -3, np.nan)],
        "obstacles": [
            np.zeros((5, 0)),
            np.zeros((0, 5)),
            [[0, 0]],
            [[0, 0, -1.0]],
            [[0, 0, np.nan]],
            "abc",
            [[0, 0, 1], [1, 1]],
            5.0,
        ],
        "reference": [3, None, "lissajous", lambda k: np.zeros(2)],
        "name": [3, None, ["a"]],
    }
)


def _nan_from(k0: int):
    def reference(k):
        out = sim.Lissajous()(k).astype(float)
        out[np.asarray(k) >= k0] = np.nan
        return out

    return reference


class _Periodic:
    """A reference with a bad ``period`` attribute."""

    def __init__(self, period):
        self.period = period

    def __call__(self, k):
        return sim.Lissajous()(k)


@CHECKS
@given(case=st.sampled_from(SCENARIO_CASES))
def test_scenario_refuses_invalid_fields_naming_them(case):
    name, value = case
    with pytest.raises((ValueError, TypeError), match=name):
        COURSE.replace(**{name: value})


@CHECKS
@given(k0=st.integers(0, 240 + 64), period=st.sampled_from([None, np.inf, np.nan, "abc", 0, 2.5]))
def test_scenario_refuses_non_finite_references_and_bad_periods(k0, period):
    with pytest.raises(ValueError, match=r"reference.*k=\d+"):
        COURSE.replace(reference=_nan_from(k0))
    if period is not None:
        with pytest.raises(ValueError, match=r"reference\.period"):
            COURSE.replace(reference=_Periodic(period))


CEC_CASES = _cases(
    {
        # (horizon=None is valid: chosen per scenario, mpc.horizon)
        "horizon": [*(v for v in INT_BAD if v is not None), 0],
        "horizon_candidates": [(), (9, 9), (0,), (2.5,), "9", 9, None, [True]],
        "sqp_iters": [*INT_BAD, 0],
        "backoff_steps": [v for v in INT_BAD if v is not None],
        **{
            p: POSITIVE_BAD
            for p in (
                "q",
                "gamma",
                "terminal",
                "sqp_tol",
                "margin",
                "backoff",
                "slack_penalty",
                "slack_quadratic",
                "linearization_speed",
                "first_step_penalty",
            )
        },
        "Q": MATRIX_BAD,
        "R": MATRIX_BAD,
        "solver": [1, 3.5, "nope", [], _Opaque()],
        "solver_options": [1, "x", [1], _Opaque()],
    }
)


@CHECKS
@given(case=st.sampled_from(CEC_CASES))
def test_cec_refuses_invalid_settings_naming_them(case):
    name, value = case
    with pytest.raises((ValueError, TypeError), match=name):
        mpc.CEC(COURSE, **{name: value})


@pytest.mark.parametrize("value", [1, "nope"])
def test_cec_rescue_solver_error_names_it(value):
    with pytest.raises((ValueError, TypeError), match="rescue_solver"):
        mpc.CEC(COURSE, rescue_solver=value)


GRID_CASES = _cases(
    {
        **{p: [*INT_BAD, 0] for p in ("n_x", "n_y", "n_theta", "n_v", "n_w")},
        **{p: POSITIVE_BAD for p in ("extent", "concentration", "theta_concentration")},
    }
)
PARAMETERS_CASES = _cases(
    {
        **{p: POSITIVE_BAD for p in ("gamma", "q", "collision_cost", "safety_margin", "prob_tol")},
        "Q": MATRIX_BAD,
        "R": MATRIX_BAD,
        "forbid_unsafe": ["no", 1, None, 0.5],
    }
)


@CHECKS
@given(case=st.sampled_from(GRID_CASES))
def test_gpi_grid_refuses_invalid_sizes_naming_them(case):
    name, value = case
    with pytest.raises((ValueError, TypeError), match=name):
        gpi.Grid(**{name: value})


@CHECKS
@given(case=st.sampled_from(PARAMETERS_CASES))
def test_gpi_parameters_refuse_invalid_values_naming_them(case):
    name, value = case
    with pytest.raises((ValueError, TypeError), match=name):
        gpi.Parameters(**{name: value})


SIMULATE_CASES = _cases(
    {
        "seed": [-1, 2.5, "0", True, [0], np.nan],
        "noise": ["no", 0, 1, None, "False", np.nan],
        "scenario": [None, "course", 3, {}],
        "controller": [None, 3, "p"],
    }
)


@CHECKS
@given(case=st.sampled_from(SIMULATE_CASES))
def test_simulate_refuses_invalid_arguments_naming_them(case):
    name, value = case
    kwargs = {"controller": sim.PController(COURSE), "scenario": COURSE, name: value}
    with pytest.raises((ValueError, TypeError), match=name):
        sim.simulate(**kwargs)


EVALUATE_CASES = _cases(
    {
        "seeds": [[-1], [0, 0], [], [0.5], "012", 3, [True], None],
        "workers": [0, -1, "four", 2.5, True, [2]],
        "noise": ["no", 0, None],
        "confidence": [0, 1, 1.5, np.nan, "0.9", True, None],
        "name": [3, ["a"]],
        "metrics": [3, {"m": 3}, {"error_trans": len}],
        "scenario": [None, "course"],
        "make_controller": [None, 3],
    }
)


@CHECKS
@given(case=st.sampled_from(EVALUATE_CASES))
def test_evaluate_refuses_invalid_arguments_naming_them(case):
    name, value = case
    kwargs = {
        "make_controller": partial(sim.PController, COURSE),
        "scenario": COURSE.replace(steps=2),
        "seeds": [0],
        name: value,
    }
    with pytest.raises((ValueError, TypeError), match=name):
        sim.evaluate(**kwargs)


STEP_CASES = _cases(
    {
        "x": [[np.nan, 0, 0], [0, np.inf, 0], [0, 0], "abc", None],
        "u": [[np.nan, 0], [0, -np.inf], [0, 0, 0], "ab", None],
        "dt": [0.0, -1.0, np.nan, np.inf, "0.5", None, True],
        "noise": [[np.nan, 0, 0], [0, 0], "abc"],
    }
)


@CHECKS
@given(case=st.sampled_from(STEP_CASES))
def test_step_refuses_non_finite_or_malformed_input_naming_it(case):
    name, value = case
    kwargs = {"x": [0.0, 0.0, 0.0], "u": [0.5, 0.1], "dt": 0.5, "noise": None, name: value}
    with pytest.raises((ValueError, TypeError), match=rf"\b{name}\b"):
        sim.step(**kwargs)


@CHECKS
@given(
    gain=st.sampled_from(["k_v", "k_w"]),
    value=st.sampled_from([*POSITIVE_BAD]),
)
def test_p_controller_refuses_bad_gains_and_scenarios(gain, value):
    with pytest.raises((ValueError, TypeError), match=gain):
        sim.PController(COURSE, **{gain: value})
    with pytest.raises(TypeError, match="scenario"):
        sim.PController(5)


REFERENCE_CASES = [
    (sim.Lissajous, "A", POSITIVE_BAD),
    (sim.Lissajous, "ratio", [*INT_BAD, 0]),
    (sim.Lissajous, "period", [*INT_BAD, 1]),
    (sim.Lissajous, "delta", NUMBER_BAD),
    (sim.Circle, "radius", POSITIVE_BAD),
    (sim.Circle, "clockwise", ["yes", 1, None]),
    (sim.Circle, "center", [None, "ab", [0.0], [0.0, np.nan]]),
    (sim.Lemniscate, "period", [*INT_BAD, 1]),
]


@CHECKS
@given(data=st.data())
def test_references_refuse_bad_parameters_naming_them(data):
    cls, name, values = data.draw(st.sampled_from(REFERENCE_CASES))
    value = data.draw(st.sampled_from(values))
    assume(not (name == "delta" and isinstance(value, float) and np.isfinite(value)))
    with pytest.raises((ValueError, TypeError), match=name):
        cls(**{name: value})
