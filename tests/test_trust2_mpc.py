"""Trust, round 2, for the mpc package: settings (class 9) and what the horizon reads (class 3).

Every invalid setting, solver option or step is refused up front with an error naming the
key and the value; valid solver options are accepted by the solver itself.
"""

from __future__ import annotations

import math
import typing

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpc
import sim
from mpc.backends import OSQP_OPTIONS

COURSE = sim.course()
PROPS = settings(max_examples=60, deadline=None, database=None)


# --- solver options ----------------------------------------------------------------------
@pytest.mark.parametrize(
    "options, error, words",
    [
        ({"max_iter": -1}, ValueError, ["max_iter", "-1"]),
        ({"max_iter": 0}, ValueError, ["max_iter", "0"]),
        ({"max_iter": 2.5}, TypeError, ["max_iter", "2.5"]),
        ({"eps_abs": "x"}, TypeError, ["eps_abs", "'x'"]),
        ({"eps_abs": math.nan}, ValueError, ["eps_abs", "nan"]),
        ({"eps_rel": math.inf}, ValueError, ["eps_rel", "inf"]),
        ({"eps_abs": 0, "eps_rel": 0.0}, ValueError, ["eps_abs", "eps_rel"]),
        ({"alpha": 2.0}, ValueError, ["alpha", "2.0"]),
        ({"polishing": 2}, TypeError, ["polishing", "2"]),
        ({"time_limit": 0.0}, ValueError, ["time_limit"]),
        ({"max_iters": 10}, ValueError, ["max_iters", "max_iter"]),
        ({1: 2}, TypeError, ["keys"]),
        ("eps_abs=1", TypeError, ["solver_options", "eps_abs=1"]),
    ],
)
def test_invalid_osqp_options_are_refused_by_the_settings_naming_key_and_value(
    options, error, words, capfd
):
    for make in (lambda: mpc.CECSettings(solver_options=options),
                 lambda: mpc.CEC(COURSE, solver_options=options)):  # fmt: skip
        with pytest.raises(error) as info:
            make()
        for word in words:
            assert word in str(info.value)
    out, err = capfd.readouterr()
    assert "ERROR" not in out + err  # no C-level message: refused before OSQP sees it


def test_options_of_other_backends_are_checked_too():
    with pytest.raises(ValueError, match=r"'eps_abs'.*nan"):
        mpc.CECSettings(solver="daqp", solver_options={"eps_abs": math.nan})
    with pytest.raises(TypeError, match=r"'x'.*\[1\]"):
        mpc.CECSettings(solver="clarabel", solver_options={"x": [1]})
    with pytest.raises(ValueError, match="initvals"):
        mpc.CECSettings(solver="daqp", solver_options={"initvals": None})
    with pytest.raises(ValueError, match=r"cvxpy.*'NOPE'"):
        mpc.CECSettings(solver="cvxpy", solver_options={"solver": "NOPE"})


def test_the_settings_refuse_an_unknown_solver_listing_the_available_ones():
    with pytest.raises(mpc.SolverNotFound, match=r"solver 'nope'.*available solvers: .*osqp"):
        mpc.CECSettings(solver="nope")
    with pytest.raises(mpc.SolverNotFound, match="rescue_solver 'nope'"):
        mpc.CECSettings(rescue_solver="nope")
    with pytest.raises(TypeError, match="rescue_solver"):
        mpc.CECSettings(rescue_solver=3)


def test_solver_options_are_copied_so_a_later_change_does_not_reach_the_settings():
    options = {"max_iter": 300}
    s = mpc.CECSettings(solver_options=options)
    options["max_iter"] = -1
    assert s.solver_options == {"max_iter": 300}


_KIND_VALUES = {
    "bool": st.sampled_from([True, False, 0, 1]),
    "int": None,  # from the range
    "float": None,
}


@st.composite
def valid_osqp_option(draw):
    key = draw(st.sampled_from(sorted(k for k in OSQP_OPTIONS if k not in ("device",))))
    kind, low, high, low_open, high_open = OSQP_OPTIONS[key]
    if kind == "bool":
        return key, draw(_KIND_VALUES["bool"])
    if kind == "int":
        lo = int(low) + (1 if low_open else 0)
        hi = min(int(high) if high is not None else 10**6, 10**6)
        return key, draw(st.integers(lo, hi))
    lo = float(low) if low is not None else -1e6
    hi = float(high) if high is not None else 1e6
    value = draw(st.floats(lo, hi, exclude_min=low_open, exclude_max=high_open, allow_nan=False))
    if key in ("eps_abs", "eps_rel"):
        value = max(value, 1e-6)
    if key == "time_limit":
        value = max(value, 1e-3)
    return key, value


@PROPS
@given(option=valid_osqp_option())
def test_property_every_valid_osqp_option_is_accepted_by_osqp(option):
    key, value = option
    # OSQP is set up here (horizon 9 set: the horizon choice's runs are not tested here)
    ctrl = mpc.CEC(COURSE, solver_options={key: value}, horizon=9, gap_backoff=False)
    assert ctrl.settings.solver_options == {key: value}


bad_values = st.one_of(
    st.text(max_size=3),
    st.lists(st.integers(), max_size=2),
    st.just(None),
    st.just(math.nan),
    st.just(math.inf),
    st.just(-math.inf),
    st.complex_numbers(allow_nan=False, allow_infinity=False),
)


@PROPS
@given(key=st.sampled_from(sorted(OSQP_OPTIONS)), value=bad_values)
def test_property_osqp_options_of_a_wrong_type_or_not_finite_are_refused_naming_the_key(key, value):
    with pytest.raises((TypeError, ValueError)) as info:
        mpc.CECSettings(solver_options={key: value})
    assert repr(key) in str(info.value)


@PROPS
@given(
    key=st.sampled_from(
        sorted(k for k, v in OSQP_OPTIONS.items() if v[0] != "bool" and k != "adaptive_rho")
    ),
    excess=st.floats(1e-3, 1e6),
)
def test_property_osqp_options_out_of_range_are_refused_naming_the_key(key, excess):
    kind, low, high, low_open, _ = OSQP_OPTIONS[key]
    value = low - excess if high is None or excess < 1 else high + excess
    if kind == "int":
        value = math.floor(value) if value < low else math.ceil(value) + 1
    if key in ("eps_abs", "eps_rel") or (low == 0.0 and not low_open and value >= 0):
        value = -abs(value) - 1
    with pytest.raises(ValueError) as info:
        mpc.CECSettings(solver_options={key: value})
    assert repr(key) in str(info.value)


# --- the step k ----------------------------------------------------------------------------
@pytest.mark.parametrize("k", [1.7, "3", True, np.True_, None, 2.0, [3]])
def test_a_step_that_is_not_an_integer_is_a_type_error(k):
    ctrl = mpc.CEC(COURSE)
    with pytest.raises(TypeError, match="k must be an int"):
        ctrl(k, COURSE.x0)


def test_a_numpy_integer_step_is_the_same_as_an_int():
    a, b = mpc.CEC(COURSE), mpc.CEC(COURSE)
    np.testing.assert_array_equal(a(np.int64(3), COURSE.x0), b(3, COURSE.x0))
    with pytest.raises(ValueError, match="k must be an int >= 0"):
        a(-1, COURSE.x0)


@PROPS
@given(
    k=st.one_of(
        st.floats(allow_nan=True),
        st.text(max_size=2),
        st.booleans(),
        st.lists(st.integers(0, 5), max_size=2),
    )
)
def test_property_the_cec_refuses_any_non_integer_step(k):
    with pytest.raises(TypeError, match="k must be an int"):
        mpc.CEC(COURSE).window.check_step(k)


@pytest.mark.nlp
@pytest.mark.parametrize("k", [1.7, "3", True])
def test_the_nlp_refuses_a_non_integer_step(k):
    ctrl = mpc.NLP(COURSE.replace(steps=5))
    with pytest.raises(TypeError, match="k must be an int"):
        ctrl(k, COURSE.x0)


# --- what the horizon reads (class 3) -----------------------------------------------------
class _NaNLater:
    """A straight line that is NaN from step ``bad`` on (not periodic)."""

    def __init__(self, bad: int) -> None:
        self.bad = bad

    def __call__(self, k):
        k = np.asarray(k)
        out = np.stack([0.01 * k, 0.0 * k, 0.0 * k], axis=-1).astype(float)
        out[k >= self.bad] = np.nan
        return out


def _open_run(bad: int, steps: int = 40) -> sim.Scenario:
    return sim.Scenario(
        reference=_NaNLater(bad), obstacles=np.zeros((0, 3)), x0=(0.0, 0.0, 0.0), steps=steps
    )


def test_a_horizon_reading_unvalidated_reference_steps_is_refused_at_construction():
    sc = _open_run(bad=120)  # valid over the scenario's 40 + 1 + 64 steps
    with pytest.raises(ValueError, match=r"k=1[0-9][0-9] .*horizon of 100 steps .*k = 0..139"):
        mpc.CEC(sc, horizon=100)
    mpc.CEC(sc, horizon=60)  # reads up to step 99: validated by the scenario
    ok = _open_run(bad=10_000)
    ctrl = mpc.CEC(ok, horizon=100)  # validated by the CEC over 0..139
    assert ctrl.window.last_step == 39
    with pytest.raises(ValueError, match="<= 39"):
        ctrl(40, ok.x0)


@pytest.mark.nlp
def test_the_nlp_validates_what_its_horizon_reads():
    with pytest.raises(ValueError, match="horizon of 100 steps"):
        mpc.NLP(_open_run(bad=120), horizon=100)


@PROPS
@given(horizon=st.integers(1, 150), bad=st.integers(41, 200))
def test_property_a_cec_is_built_only_when_every_step_it_can_read_is_finite(horizon, bad):
    sc = _open_run(bad=bad) if bad > 40 + 64 else None
    if sc is None:
        return  # the scenario itself refuses it (see sim's tests)
    if 40 - 1 + horizon >= bad:
        with pytest.raises(ValueError, match=f"horizon of {horizon} steps"):
            mpc.CEC(sc, horizon=horizon)
    else:
        ctrl = mpc.CEC(sc, horizon=horizon)
        last = ctrl.window.last_step
        assert last >= 39 and last + horizon < bad


# --- settings by concern ----------------------------------------------------------------
def test_flat_keywords_and_groups_are_the_same_settings():
    flat = mpc.CECSettings(horizon=13, risk=None, escape_steps=None)
    grouped = mpc.CECSettings(
        cost=mpc.CostSettings(horizon=13),
        safety=mpc.SafetySettings(risk=None),
        escape=mpc.EscapeSettings(escape_steps=None),
    )
    assert flat.as_dict().keys() == grouped.as_dict().keys()
    for name, value in flat.as_dict().items():
        np.testing.assert_array_equal(value, getattr(grouped, name), err_msg=name)
    assert flat.horizon == flat.cost.horizon == 13
    assert flat.replace(horizon=5).cost.horizon == 5 and flat.cost.horizon == 13
    with pytest.raises(TypeError, match=r"unknown CEC settings \['horizn'\]"):
        flat.replace(horizn=5)
    with pytest.raises(TypeError, match="cost must be an mpc.CostSettings"):
        mpc.CECSettings(cost={"horizon": 3})
    with pytest.raises(ValueError, match="margin must be one number >= 0 for the CEC"):
        mpc.CECSettings(margin=[0.1] * 9)
    ctrl = mpc.CEC(COURSE, settings=flat, q=0.3)
    assert ctrl.horizon == 13 and ctrl.q == 0.3 and ctrl.settings.cost.q == 0.3
    assert "horizon" not in vars(ctrl)  # read from the settings, not copied


def _json(value):
    if isinstance(value, np.ndarray):
        return _json(value.tolist())
    if isinstance(value, (list, tuple)):
        return [_json(v) for v in value]
    if isinstance(value, dict):
        return {k: _json(v) for k, v in value.items()}
    return value


def test_the_identity_of_a_default_cec_is_the_one_its_certification_recorded():
    """The course's stored certification identified the CEC by its attributes; the
    grouped settings give the same identity, so it resumes."""
    import json
    from pathlib import Path

    meta = Path(__file__).resolve().parents[1] / "docs/certify/course/runs.meta.json"
    if not meta.exists():
        pytest.skip("no stored certification")
    recorded = json.loads(meta.read_text())["settings"]["attributes"]
    assert _json(mpc.CEC(COURSE).identity()) == recorded
    # the identity of a controller after a run is that of a fresh one
    ctrl = mpc.CEC(COURSE.replace(steps=5))
    before = _json(ctrl.identity())
    sim.simulate(ctrl, COURSE.replace(steps=5), seed=0)
    assert _json(ctrl.identity()) == before


# --- the step-info schema and the plan's status -------------------------------------------
def test_step_info_follows_the_documented_schema_at_every_step():
    sc = COURSE.replace(steps=30)
    ctrl = mpc.CEC(sc)
    res = sim.simulate(ctrl, sc, seed=0)
    schema = typing.get_type_hints(mpc.StepInfo)
    assert set(res.info) == set(schema)
    info = ctrl.step_info()
    for key, kind in schema.items():
        assert isinstance(info[key], kind), (key, info[key])
    values = {f.value for f in mpc.Fallback} | {""}
    assert set(res.info["fallback"].tolist()) <= values


def test_the_status_is_fields_and_one_rendering():
    s = mpc.Status("solved", failed="maximum iterations reached", rescue_solver="daqp")
    s = type(s)(**{**vars(s), "escape": (-0.0214, 0.0339)})
    assert s.events == (mpc.Event.RESCUED, mpc.Event.ESCAPE)
    assert str(s) == "maximum iterations reached; daqp: solved; escape (margin -0.021 -> 0.034 m)"
    later = mpc.Status("solved", "error: RuntimeError: x", failed_iteration=2)
    assert str(later) == "solved; SQP iteration 2: error: RuntimeError: x"
    assert later.events == (mpc.Event.SQP_FAILED,)
    stop = mpc.Status("failed", first_step_unsafe=True, non_finite=True)
    assert str(stop) == "failed; first step unsafe (non-finite control replaced)"


_NUMERIC = {
    mpc.CostSettings: ("horizon", "q", "gamma", "terminal"),
    mpc.SafetySettings: ("margin", "backoff", "backoff_steps", "risk", "risk_steps"),
    mpc.SQPSettings: ("sqp_iters", "sqp_tol", "iteration_budget", "linearization_speed"),
    mpc.SlackSettings: ("slack_penalty", "slack_quadratic", "first_step_penalty"),
    mpc.EscapeSettings: ("escape_steps", "escape_backoff"),
}
_FIELDS = [(group, name) for group, names in _NUMERIC.items() for name in names]


@PROPS
@given(
    where=st.sampled_from(_FIELDS),
    value=st.one_of(
        st.just(math.nan),
        st.just(math.inf),
        st.just(-math.inf),
        st.text(max_size=3),
        st.floats(-1e9, -1e-9),
        st.just(True),
    ),
)
def test_property_every_group_refuses_bad_numbers_naming_the_field_flat_or_grouped(where, value):
    group, name = where
    for make in (lambda: group(**{name: value}), lambda: mpc.CECSettings(**{name: value})):
        with pytest.raises((TypeError, ValueError)) as info:
            make()
        assert name in str(info.value)


#: Certification folders of another controller than today's default CEC, on purpose.
_OTHER_CONTROLLERS = {"course-1000"}  # a trial of the tool with the previous defaults


def test_every_cec_certification_folder_records_todays_default_controller():
    """Each CEC folder of ``docs/certify`` records the identity of ``mpc.CEC(scenario)``
    with today's defaults for its scenario (the horizon and gap cap chosen as now): the
    rows the README's certification table reports are those of the controller a user gets
    (a default changed without certifying again fails here)."""
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "docs" / "certify"
    metas = sorted(root.glob("*/runs.meta.json"))
    if not metas:
        pytest.skip("no stored certification")
    checked = []
    for meta_path in metas:
        folder = meta_path.parent
        meta = json.loads(meta_path.read_text())
        if meta["controller"] != "sqp" or folder.name in _OTHER_CONTROLLERS:
            continue
        toml = folder / "scenario.toml"
        scenario = sim.load_scenario(toml) if toml.exists() else sim.make_scenario(meta["scenario"])
        assert scenario.fingerprint() == meta["scenario_fingerprint"], folder.name
        identity = _json(mpc.CEC(scenario).identity())
        assert identity == _json(meta["settings"]["attributes"]), folder.name
        checked.append(folder.name)
    assert "course" in checked and len(checked) >= 20
