"""sim under bad input: references checked over a whole run, validation gaps of issue 8.9,
per-step controller diagnostics (Result.info) and their aggregates in Evaluations."""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import pytest

import sim
from sim.scenario import REFERENCE_HORIZON_ALLOWANCE

COURSE = sim.course()


def _nan_from(k0: int):
    def reference(k):
        out = sim.Lissajous()(k).astype(float)
        out[np.asarray(k) >= k0] = np.nan
        return out

    return reference


def test_non_periodic_reference_is_checked_up_to_the_horizon_allowance():
    with pytest.raises(
        ValueError, match=r"reference\(k\) must be finite, got \[nan, nan, nan\] at step k=50"
    ):
        COURSE.replace(reference=_nan_from(50))
    last = COURSE.steps + REFERENCE_HORIZON_ALLOWANCE
    with pytest.raises(ValueError, match=f"at step k={last}"):
        COURSE.replace(reference=_nan_from(last))
    COURSE.replace(reference=_nan_from(last + 1))  # beyond what a run can ask for


class _LyingPeriod:
    """Claims period 100 but turns NaN at k >= 150: Scenario checks one period only."""

    period = 100

    def __call__(self, k):
        return _nan_from(150)(k)


def test_simulate_checks_every_reference_it_uses():
    scenario = COURSE.replace(reference=_LyingPeriod())
    with pytest.raises(ValueError, match="reference.*at step k=150"):
        sim.simulate(lambda k, x: np.zeros(2), scenario, seed=0)


def test_reference_failures_and_shapes_name_the_reference():
    def raises(k):
        raise RuntimeError("boom")

    with pytest.raises(ValueError, match="reference.*RuntimeError: boom"):
        COURSE.replace(reference=raises)
    with pytest.raises(ValueError, match=r"reference\(k\) must return numbers"):
        COURSE.replace(reference=lambda k: np.full((np.size(k), 3), "a"))
    with pytest.raises(ValueError, match=r"reference\(k\) for an int k must return shape \(3,\)"):
        COURSE.replace(reference=lambda k: np.zeros((np.size(k), 3)))


@pytest.mark.parametrize(
    "change, exc, match",
    [
        ({"dt": "abc"}, ValueError, "dt must be a finite number > 0, got 'abc'"),
        ({"dt": None}, ValueError, "dt must be a finite number > 0, got None"),
        ({"obstacles": np.zeros((5, 0))}, ValueError, r"obstacles .* got shape \(5, 0\)"),
        ({"obstacles": np.zeros((0, 5))}, ValueError, r"obstacles .* got shape \(0, 5\)"),
        ({"steps": 10**12}, ValueError, "steps must be an int in"),
        ({"name": 3}, TypeError, "name must be a str, got 3"),
        ({"x0": ["a", 0, 0]}, ValueError, "x0 must be an array of shape"),
    ],
)
def test_scenario_validation_gaps(change, exc, match):
    with pytest.raises(exc, match=match):
        COURSE.replace(**change)


def test_empty_obstacles_are_still_accepted():
    for empty in ([], np.zeros((0, 3))):
        assert COURSE.replace(obstacles=empty).obstacles.shape == (0, 3)


@pytest.mark.parametrize("period", [math.inf, math.nan, "abc", 2.5, 0])
def test_bad_reference_period_is_a_value_error_naming_it(period):
    class Ref:
        def __call__(self, k):
            return sim.Lissajous()(k)

    ref = Ref()
    ref.period = period
    with pytest.raises(ValueError, match=r"reference\.period must be an int >= 1"):
        COURSE.replace(reference=ref)
    with pytest.raises(ValueError, match="period must be an int >= 2"):
        sim.Lissajous(period=period)


def test_simulate_seed_and_noise_are_checked():
    p = sim.PController(COURSE)
    with pytest.raises(ValueError, match="seed must be None or an int >= 0, got -1"):
        sim.simulate(p, COURSE, seed=-1)
    with pytest.raises(TypeError, match="seed must be None or an int >= 0, got 1.5"):
        sim.simulate(p, COURSE, seed=1.5)
    with pytest.raises(TypeError, match="noise must be a bool, got 'no'"):
        sim.simulate(p, COURSE, noise="no")


def test_p_controller_is_checked_at_construction():
    with pytest.raises(TypeError, match="scenario must be a sim.Scenario or None, got 5"):
        sim.PController(5)
    with pytest.raises(ValueError, match="k_v must be a finite number >= 0, got 'a'"):
        sim.PController(k_v="a")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"x": [np.nan, 0, 0]}, "x must be finite"),
        ({"x": [0, np.inf, 0]}, "x must be finite"),
        ({"u": [np.nan, 0]}, "u must be finite"),
        ({"noise": [0, 0, np.inf]}, "noise must be finite"),
        ({"dt": "abc"}, "dt must be a finite number > 0, got 'abc'"),
        ({"u": np.zeros((4, 2)), "x": np.zeros((3, 3))}, "x and u batch shapes must broadcast"),
    ],
)
def test_step_refuses_non_finite_input(kwargs, match):
    args = {"x": [0.0, 0.0, 0.0], "u": [0.5, 0.1], "dt": 0.5, **kwargs}
    with pytest.raises(ValueError, match=match):
        sim.step(**args)
    if "dt" not in kwargs and "noise" not in kwargs:
        with pytest.raises(ValueError, match=match):
            sim.jacobian_state(args["x"], args["u"], 0.5)


# ------------------------------------------------------------------ Result.info, diagnostics
class Diagnosed:
    """A P controller that reports, per step, whether it was 'rescued' (every third step),
    a fallback label and an iteration count."""

    def __init__(self, scenario):
        self.inner = sim.PController(scenario)
        self.k = -1

    def reset(self):
        self.k = -1

    def __call__(self, k, x):
        self.k = k
        return self.inner(k, x)

    def step_info(self):
        return {
            "rescued": self.k % 3 == 0,
            "fallback": "stop" if self.k % 4 == 0 else "",
            "iterations": self.k % 5,
            "solve_time": 0.5,
        }


def test_result_info_collects_step_info_per_step():
    scenario = COURSE.replace(steps=12)
    result = sim.simulate(Diagnosed(scenario), scenario, seed=0)
    assert set(result.info) == {"rescued", "fallback", "iterations", "solve_time"}
    np.testing.assert_array_equal(result.info["rescued"], np.arange(12) % 3 == 0)
    assert result.info["fallback"].tolist() == ["stop" if k % 4 == 0 else "" for k in range(12)]
    assert result.info["iterations"].dtype.kind == "i"
    summary = result.info_summary()
    assert summary["rescued"] == pytest.approx(4 / 12)
    assert summary["fallback"] == {"": pytest.approx(9 / 12), "stop": pytest.approx(3 / 12)}
    assert summary["iterations"] == pytest.approx(np.mean(np.arange(12) % 5))
    assert sim.simulate(sim.PController(scenario), scenario).info == {}


def test_step_info_must_keep_its_keys_and_types():
    class Changing(Diagnosed):
        def step_info(self):
            return {"a": 1} if self.k == 0 else {"b": 1}

    class Typed(Diagnosed):
        def step_info(self):
            return {"a": 1 if self.k == 0 else "one"}

    class Bad(Diagnosed):
        def step_info(self):
            return {"a": [1, 2]}

    scenario = COURSE.replace(steps=3)
    with pytest.raises(ValueError, match=r"same keys at every step, got \['b'\] at step 1"):
        sim.simulate(Changing(scenario), scenario)
    with pytest.raises(TypeError, match=r"step_info\(\)\['a'\] must keep one type"):
        sim.simulate(Typed(scenario), scenario)
    with pytest.raises(TypeError, match="must map str keys to bool, int, float or str"):
        sim.simulate(Bad(scenario), scenario)


def test_evaluate_pools_diagnostics_whatever_the_workers():
    scenario = COURSE.replace(steps=12)
    make = partial(Diagnosed, scenario)
    one = sim.evaluate(make, scenario, seeds=range(3))
    two = sim.evaluate(make, scenario, seeds=range(3), workers=2)
    assert one.diagnostics == two.diagnostics
    assert one.diagnostics["rescued"] == pytest.approx(4 / 12)
    assert one.diagnostics["fallback"]["stop"] == pytest.approx(3 / 12)
    assert "rescued 0.3333" in one.to_markdown()
    assert sim.Evaluation.from_dict(one.to_dict()).diagnostics == one.diagnostics
    np.testing.assert_array_equal(one.values("error_trans"), two.values("error_trans"))


def test_values_raises_key_error_naming_the_metric_also_without_runs():
    ev = sim.evaluate(partial(sim.PController, COURSE), COURSE.replace(steps=3), seeds=[0])
    with pytest.raises(KeyError, match="unknown metric 'nope'"):
        ev.values("nope")
    empty = sim.Evaluation("x", "s", "f", (), (), {})
    with pytest.raises(KeyError, match="unknown metric 'error_trans'; available: \\[\\]"):
        empty.values("error_trans")


def test_write_csv_joins_several_evaluations(tmp_path):
    import csv

    scenario = COURSE.replace(steps=5)
    evs = sim.evaluate_many(
        {"a": partial(sim.PController, scenario), "b": partial(Diagnosed, scenario)},
        scenario,
        seeds=[0, 1],
    )
    path = sim.write_csv(evs.values(), tmp_path / "all.csv")
    rows = list(csv.DictReader(path.open()))
    assert [r["controller"] for r in rows] == ["a", "a", "b", "b"]
    assert [float(r["error_trans"]) for r in rows[:2]] == pytest.approx(
        evs["a"].values("error_trans")
    )


def test_cec_evaluation_is_the_same_whatever_the_workers_at_noise_5x():
    mpc = pytest.importorskip("mpc")
    scenario = COURSE.replace(noise_std=tuple(5 * np.asarray(COURSE.noise_std)), steps=80)
    make = partial(mpc.CEC, scenario)
    one = sim.evaluate(make, scenario, seeds=range(4))
    two = sim.evaluate(make, scenario, seeds=range(4), workers=2)
    for metric in ("error_trans", "error_rot", "min_clearance", "collisions"):
        np.testing.assert_array_equal(one.values(metric), two.values(metric))
