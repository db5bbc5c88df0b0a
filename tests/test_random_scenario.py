"""sim.random_scenario and the registry form random-SEED: valid, clear, feasible, deterministic."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
from sim.lab import cli
from sim.scenarios.random import (
    CLEARANCE,
    X0_CLEARANCE,
    clearance_route_exists,
    parse_random_name,
)

COURSE_NOISE = (0.04, 0.04, 0.004)


def _path_distance(scenario: sim.Scenario, points: np.ndarray) -> np.ndarray:
    """Distance of ``points`` to the run's reference points (a fine sampling of the path)."""
    refs = scenario.references(np.arange(scenario.steps + 1))[:, :2]
    return np.min(np.linalg.norm(points[:, None] - refs[None], axis=-1), axis=1)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**63 - 1))
def test_every_random_scenario_is_valid_clear_feasible_and_deterministic(seed):
    scenario = sim.random_scenario(seed)
    assert isinstance(scenario, sim.Scenario) and scenario.name == f"random-{seed}"
    assert scenario.replace().fingerprint() == scenario.fingerprint()  # validates again
    path = scenario.reference
    assert isinstance(path, sim.Waypoints)
    assert 4 <= len(path.points) <= 10
    assert 2 <= len(scenario.obstacles) <= 6
    assert 0.3 <= path.speed <= 0.6
    scale = scenario.noise_std[0] / COURSE_NOISE[0]
    assert scale in (1.0, 2.0)
    assert np.allclose(scenario.noise_std, np.multiply(scale, COURSE_NOISE))
    if path.closed:
        assert scenario.steps == math.ceil(1.5 * scenario.period)
    else:
        assert scenario.period is None and scenario.steps == path.end_step + 10
    # x0 clear, a 0.3 m route exists, every obstacle stands on or near the path
    assert scenario.clearance(scenario.x0[:2]) >= X0_CLEARANCE
    assert clearance_route_exists(scenario, CLEARANCE)
    edges = _path_distance(scenario, scenario.obstacles[:, :2]) - scenario.obstacles[:, 2]
    assert np.all(edges <= CLEARANCE + 0.16)  # the path is sampled every <= 0.3 m
    # deterministic: the same seed, the same scenario
    assert sim.random_scenario(seed).fingerprint() == scenario.fingerprint()


def test_registry_form_builds_the_same_scenario_and_takes_options():
    assert sim.make_scenario("random-17").fingerprint() == sim.random_scenario(17).fingerprint()
    open_ = sim.make_scenario("random-17-open-noise2x")
    assert open_.name == "random-17-open-noise2x" and open_.reference.closed is False
    assert open_.noise_std == tuple(2 * s for s in COURSE_NOISE)
    assert (
        open_.fingerprint() == sim.random_scenario(17, closed=False, noise_scale=2.0).fingerprint()
    )
    assert sim.make_scenario("random-17-closed").reference.closed is True
    assert sim.make_scenario("random-17", steps=20).steps == 20
    assert not any(name.startswith("random") for name in sim.list_scenarios())
    # the box is drawn before the options, so an option changes only what it names
    assert sim.random_scenario(5, closed=True).bounds == sim.random_scenario(5).bounds


def test_every_scenario_option_of_the_scripts_accepts_the_registry_form():
    assert cli.parse_scenario("random-3-open") == "random-3-open"
    with pytest.raises(Exception, match=r"random-SEED\[-open\|-closed\]"):
        cli.parse_scenario("random-3-sideways")


@pytest.mark.parametrize(
    "name",
    ["random-", "random-x", "random-1-open-closed", "random-01", "random-1-noise3x", "Random-1"],
)
def test_malformed_random_names_are_unknown_scenarios(name):
    assert parse_random_name(name) is None
    with pytest.raises(ValueError, match=r"unknown scenario .*random-SEED"):
        sim.make_scenario(name)


def test_a_seed_beyond_int64_is_refused():
    with pytest.raises(ValueError, match="must be <= 2\\*\\*63 - 1"):
        sim.make_scenario("random-9999999999999999999")


def test_random_names_cannot_be_registered():
    with pytest.raises(ValueError, match="reserved for sim.random_scenario"):
        sim.register_scenario("random-3", sim.course)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"seed": -1}, ValueError, r"seed must be an int in \[0, 9223372036854775807\], got -1"),
        ({"seed": None}, TypeError, "seed must be an int >= 0, got None"),
        ({"seed": 1.5}, TypeError, r"seed must be an int in \[0, 9223372036854775807\], got 1.5"),
        ({"seed": True}, TypeError, r"seed must be an int in \[0, 9223372036854775807\], got True"),
        ({"seed": 2**63}, ValueError, r"seed must be an int in \[0, 9223372036854775807\]"),
        ({"seed": 1, "points": 3}, ValueError, r"points must be an int in \[4, 10\], got 3"),
        ({"seed": 1, "obstacles": 7}, ValueError, r"obstacles must be an int in \[0, 6\]"),
        ({"seed": 1, "speed": 0.0}, ValueError, "speed must be a finite number"),
        ({"seed": 1, "noise_scale": -1}, ValueError, "noise_scale must be a finite number"),
        ({"seed": 1, "closed": "yes"}, TypeError, "closed must be a bool, got 'yes'"),
        ({"seed": 1, "name": 3}, TypeError, "name must be a str, got 3"),
    ],
)
def test_bad_options_raise_naming_them(kwargs, error, message):
    with pytest.raises(error, match=message):
        sim.random_scenario(**kwargs)


@pytest.mark.parametrize("digits", ["9223372036854775808", "123456789012345678901", "9" * 400])
def test_a_registry_seed_beyond_int64_is_refused_as_such(digits):
    """Any number of digits gets the seed's message, not "unknown scenario"; every seed
    random_scenario takes has a name the registry rebuilds."""
    with pytest.raises(ValueError, match=r"must be <= 2\*\*63 - 1"):
        sim.make_scenario(f"random-{digits}")
    top = sim.random_scenario(2**63 - 1)
    assert sim.make_scenario(top.name).fingerprint() == top.fingerprint()


def test_options_are_taken():
    s = sim.random_scenario(8, closed=False, points=10, obstacles=0, speed=0.5, noise_scale=0)
    assert s.name == "random-8-custom" and len(s.obstacles) == 0
    assert not s.reference.closed and len(s.reference.points) == 10
    assert s.reference.speed == 0.5 and s.noise_std == (0.0, 0.0, 0.0)


def test_random_scenarios_round_trip_through_a_scenario_file(tmp_path):
    for seed in (0, 2):  # a loop and an open path
        s = sim.random_scenario(seed)
        assert sim.load_scenario(s.save(tmp_path / f"r{seed}.toml")).fingerprint() == (
            s.fingerprint()
        )


def _barrier(gap_disc: int | None) -> sim.Scenario:
    """An open path across the box and a row of touching discs across it at x = 0."""
    path = sim.Waypoints([(-2.0, 0.2), (0.0, 0.0), (2.0, 0.2)], speed=0.4, closed=False)
    ys = np.arange(-3.0, 3.01, 0.9)
    discs = [[0.0, y, 0.46] for i, y in enumerate(ys) if i != gap_disc]
    return sim.Scenario(reference=path, obstacles=discs, x0=path(0), steps=30)


def test_route_check_finds_a_barrier_and_a_gap():
    assert not clearance_route_exists(_barrier(None))
    # one disc of radius 0.46 removed from a row at 0.9 m: a gap of 1.34 m > 2 x 0.3 m
    assert clearance_route_exists(_barrier(1))
    # ... but not for a clearance of 0.7 m
    assert not clearance_route_exists(_barrier(1), clearance=0.7)


def test_route_check_validates_its_parameters():
    s = sim.random_scenario(0)
    with pytest.raises(ValueError, match="step must be a finite number > 0"):
        clearance_route_exists(s, step=0)
    with pytest.raises(ValueError, match="at most 10\\^7 grid nodes"):
        clearance_route_exists(s, step=1e-4)
    with pytest.raises(TypeError, match="scenario must be a sim.Scenario"):
        clearance_route_exists("random-0")


def test_a_seed_whose_drawn_counts_do_not_fit_still_gives_a_scenario():
    """Seed 376417726132 draws an open walk of ten waypoints that never fits its box (400
    draws, found by the property test above): the scenario is drawn with fewer waypoints;
    the counts the caller gives are kept, and then the error says so."""
    seed = 376_417_726_132
    sc = sim.random_scenario(seed)
    assert sc.name == f"random-{seed}" and len(sc.obstacles) == 5
    assert sim.make_scenario(f"random-{seed}").fingerprint() == sc.fingerprint()
    with pytest.raises(ValueError, match="no feasible scenario"):
        sim.random_scenario(seed, points=10, obstacles=5)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    speed=st.one_of(st.just(1.0), st.floats(0.9, 1.0)),
    closed=st.booleans(),
)
def test_every_speed_of_the_range_gives_a_drivable_scenario(seed, speed, closed):
    """Up to the largest speed allowed (v_max = 1 m/s): a loop's lap, rounded to a whole
    number of steps, is never driven faster than the robot can (seeds 540-599 at 1.0
    raised "reference speed must be <= v_range[1]" for 20 of the 60)."""
    scenario = sim.random_scenario(seed, speed=speed, closed=closed)
    assert scenario.reference.max_speed <= scenario.v_range[1]
    period = scenario.reference.period
    if period is not None:  # the next longer lap at most: one step more than asked for
        assert scenario.reference.max_speed >= speed * (period - 1) / period
