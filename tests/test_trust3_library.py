"""Third trust round on the library: sizes and magnitudes it accepts, and what it refuses."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gpi
import mpc
import sim
from mpc.field import MAX_FIELD_VALUES, field_resolution, path_field
from mpc.linearize import closed_pairs, hull_normals, obstacle_pairs
from sim.validation import MAGNITUDE_LIMIT

COURSE = sim.course()


# --- the path field's size -----------------------------------------------------------------
def test_a_field_too_large_for_its_resolution_is_refused_naming_a_resolution_that_fits():
    with pytest.raises(
        ValueError,
        match=r"resolution 0\.001 m gives a field of 100 .*"
        r"MAX_FIELD_VALUES.* a resolution of 0\.01916 m or more fits",
    ):
        path_field(COURSE, 0.2, 1e-3)
    fits = field_resolution(COURSE, 100, 1e-3)
    nx, ny = math.ceil(6.0 / fits), math.ceil(6.0 / fits)
    assert 100 * nx * ny <= MAX_FIELD_VALUES < 100 * math.ceil(6.0 / (0.99 * fits)) ** 2
    assert field_resolution(COURSE, 100, 0.1) == 0.1  # the built-ins fit at the default
    assert field_resolution(COURSE, MAX_FIELD_VALUES, 0.1) is None  # not even 2 x 2 cells


@pytest.mark.parametrize("bounds", [(-50.0, 50.0, -50.0, 50.0), (-1e9, 1e9, -1e9, 1e9)])
def test_the_cec_on_a_huge_box_coarsens_its_field_with_a_warning(bounds, isolated_cache):
    """A 100 m box at 0.1 m cells would hold 1e8 distances (86 s, 2 GB before); the
    CEC takes the finest cells that fit, and says so."""
    sc = COURSE.replace(bounds=bounds, steps=4)
    with pytest.warns(UserWarning, match=r"path_resolution 0\.1 m would give .* cells of"):
        ctrl = mpc.CEC(sc)
    assert ctrl.paths.distances.size <= MAX_FIELD_VALUES
    res = sim.simulate(ctrl, sc, seed=0)
    assert res.collisions == 0 and np.all(np.isfinite(res.controls))


def test_a_field_that_fits_is_not_coarsened_and_warns_nothing(isolated_cache):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ctrl = mpc.CEC(COURSE)
    assert ctrl.paths.spacing == pytest.approx((0.1, 0.1))


# --- the hull's pairs ------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(2, 60),
    seed=st.integers(0, 2**32 - 1),
    first=st.floats(0.01, 0.6),
)
def test_the_pairs_within_a_reach_give_the_hull_every_pair_gives(n, seed, first):
    rng = np.random.default_rng(seed)
    discs = np.c_[rng.uniform(-4, 4, (n, 2)), rng.uniform(0.05, 0.6, n)]
    every, near = obstacle_pairs(discs), obstacle_pairs(discs, 4.0 * first)
    a, b = closed_pairs(every, first), closed_pairs(near, first)
    np.testing.assert_array_equal(every.i[a], near.i[b])
    np.testing.assert_array_equal(every.j[a], near.j[b])
    positions = rng.uniform(-4, 4, (6, 2))
    margins = first + np.linspace(0.0, 0.2, 6)
    normals = rng.normal(size=(6, n, 2))
    np.testing.assert_array_equal(
        hull_normals(positions, discs, margins, normals, every),
        hull_normals(positions, discs, margins, normals, near),
    )


def test_pairs_of_many_discs_are_found_without_n_squared_memory_and_checked():
    rng = np.random.default_rng(0)
    discs = np.c_[rng.uniform(-50, 50, (10_000, 2)), rng.uniform(0.05, 0.5, 10_000)]
    near = obstacle_pairs(discs, 0.8)
    assert 0 < len(near.i) < 100_000  # (all pairs: 5e7)
    assert np.all(near.i < near.j)
    with pytest.raises(ValueError, match=r"pairs hold the gaps below 0\.8 m only"):
        closed_pairs(near, 0.5)
    # hull_normals computes the pairs a wider back-off needs instead of missing some
    few = discs[:40]
    positions, normals = np.zeros((3, 2)), np.ones((3, 40, 2)) / math.sqrt(2)
    margins = np.array([0.5, 0.6, 0.7])
    np.testing.assert_array_equal(
        hull_normals(positions, few, margins, normals, obstacle_pairs(few, 0.1)),
        hull_normals(positions, few, margins, normals, obstacle_pairs(few)),
    )


# --- magnitudes ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"noise_std": (1e30, 1e30, 0.0)}, "noise_std"),
        ({"noise_std": (1e300,) * 3}, "noise_std"),
        ({"dt": 1e300}, "dt"),
        ({"v_range": (0.0, 1e160)}, "v_range"),
        ({"w_range": (-1e10, 1.0)}, "w_range"),
    ],
)
def test_scenario_numbers_beyond_the_magnitude_limit_are_refused(changes, name):
    with pytest.raises(ValueError, match=rf"{name} must .*MAGNITUDE_LIMIT"):
        COURSE.replace(**changes)


@pytest.mark.parametrize(
    "name", ["margin", "backoff", "max_backoff", "q", "terminal", "slack_penalty",
             "escape_backoff", "linearization_speed", "path_detour"],
)  # fmt: skip
def test_cec_settings_beyond_the_magnitude_limit_are_refused(name):
    with pytest.raises(ValueError, match=rf"{name} must be at most MAGNITUDE_LIMIT"):
        mpc.CECSettings(**{name: 1e31})
    with pytest.raises(ValueError, match=r"Q must be finite, its entries within"):
        mpc.CECSettings(Q=(1e200, 1.0))


def test_a_cec_at_the_magnitude_limit_runs_with_finite_controls_within_limits():
    sc = COURSE.replace(steps=4)
    for changes in ({"margin": MAGNITUDE_LIMIT}, {"backoff": MAGNITUDE_LIMIT}, {"q": 1e9}):
        res = sim.simulate(mpc.CEC(sc, **changes), sc, seed=0)
        assert np.all(np.isfinite(res.controls))
        assert np.all(res.controls >= [0.0, -1.0]) and np.all(res.controls <= [1.0, 1.0])
    big = sc.replace(noise_std=(1e9, 1e9, 1e9), dt=1e9)
    res = sim.simulate(mpc.CEC(big), big, seed=0)
    assert np.all(np.isfinite(res.controls))


@pytest.mark.parametrize("name", ["collision_cost", "q", "safety_margin", "collision_ramp"])
def test_gpi_costs_beyond_the_magnitude_limit_are_refused_before_solving(name):
    with pytest.raises(ValueError, match=rf"{name} must be at most MAGNITUDE_LIMIT"):
        gpi.Parameters(**{name: 1e38})


# --- steps, workers, finite inputs -----------------------------------------------------------
def test_a_finite_horizon_policy_refuses_a_longer_run_up_front():
    short = sim.make_scenario("crossing", steps=6)
    policy = gpi.solve(short, gpi.Grid.small(), progress=False)
    assert policy.last_step == 5
    with pytest.raises(ValueError, match=r"defined up to step k = 5 .* has 240 steps"):
        sim.simulate(policy, sim.make_scenario("crossing"), seed=0)
    with pytest.raises(ValueError, match=r"k must be <= 5: the policy was solved for a run of 6"):
        policy(6, np.zeros(3))
    assert sim.simulate(policy, short, seed=0).collisions == 0
    assert sim.simulate(policy, short.replace(steps=3), seed=0).collisions == 0  # shorter: fine
    periodic = gpi.solve(COURSE, gpi.Grid.small(), progress=False)
    assert periodic.last_step is None


def test_an_open_path_cec_refuses_a_longer_run_up_front():
    sc = sim.make_scenario("random-8-open")
    short = sc.replace(steps=30)
    ctrl = mpc.CEC(short)
    assert ctrl.last_step is not None and ctrl.last_step >= 29
    with pytest.raises(ValueError, match=r"controller is defined up to step k = "):
        sim.simulate(ctrl, sc.replace(steps=ctrl.last_step + 2), seed=0)


def test_a_huge_step_index_is_a_value_error_naming_k():
    ctrl = mpc.CEC(COURSE)
    with pytest.raises(ValueError, match=r"k must be <= 2\*\*62"):
        ctrl(2**70, np.zeros(3))
    with pytest.raises(ValueError, match=r"k must be <= 2\*\*62"):
        sim.PController(COURSE)(2**63, np.zeros(3))


def test_workers_beyond_the_limit_are_refused():
    with pytest.raises(ValueError, match=r"workers must be at most MAX_WORKERS = 1024"):
        sim.evaluate(lambda: sim.PController(COURSE), COURSE, seeds=[0], workers=2**40)


@pytest.mark.parametrize("method", ["clearance", "in_bounds", "in_obstacle", "clip_control"])
def test_non_finite_positions_and_controls_are_refused(method):
    name = "u" if method == "clip_control" else "p"
    with pytest.raises(ValueError, match=rf"{name} must be finite, got \[nan, 0\.0\]"):
        getattr(COURSE, method)([math.nan, 0.0])


@pytest.mark.parametrize("x", ["abc", None, [1.0, 2.0], [True, 0.0, 0.0], [math.nan, 0.0, 0.0]])
@pytest.mark.parametrize("make", [mpc.CEC, sim.PController])
def test_a_bad_state_names_x_for_every_controller(make, x):
    with pytest.raises(ValueError, match=r"x must be 3 finite numbers \(px, py, theta\), got"):
        make(COURSE)(0, x)


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: COURSE.replace(x0=(True, 0.5, 0.0)), "x0"),
        (lambda: COURSE.replace(obstacles=[[1.0, True, 0.5]]), "obstacles"),
        (lambda: sim.LinearPath(start=(True, 0.0), velocity=(0.1, 0.0)), "start"),
    ],
)
def test_bools_among_numbers_are_refused(make, name):
    with pytest.raises(TypeError, match=rf"{name} must be an array of shape .* of numbers"):
        make()


def test_negative_steps_are_refused_by_the_geometry():
    moving = sim.make_scenario("crossing")
    with pytest.raises(ValueError, match=r"k must be step indices in \[0, 2\*\*62\], got -1"):
        moving.obstacles_at(-1)
    with pytest.raises(ValueError, match=r"k must be step indices"):
        COURSE.clearance([0.0, 0.0], k=[0, -3])
