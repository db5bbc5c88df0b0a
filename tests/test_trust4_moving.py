"""Moving obstacles probed as a demanding user would: a path asked beyond what the scenario
validated, or with bad arguments, is an error naming the parameter, never a NaN centre, a
silently wrapped step or a disc folded into a box it cannot fit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
from sim.obstacles import path_centres

BOX = (-3.0, 3.0, -3.0, 3.0)


def _late_nan(k):
    """A centre that walks right along y = -0.5 and is NaN from step 101 on."""
    k = np.asarray(k)
    x = np.where(k > 100, np.nan, -2.5 + 0.01 * k)
    return np.stack([x, 0.0 * k - 0.5], axis=-1)


def _short_run() -> sim.Scenario:
    """30 steps: the scenario validates the path up to 30 + 64, where it is finite."""
    return sim.course().replace(steps=30, moving_obstacles=[sim.MovingObstacle(0.2, _late_nan)])


@pytest.mark.parametrize(
    "query",
    [
        lambda sc: sc.obstacles_at(200),
        lambda sc: sc.obstacles_at(np.arange(95, 105)),
        lambda sc: sc.clearance([0.0, 0.0], k=200),
        lambda sc: sc.in_collision([0.0, 0.0], k=200),
        lambda sc: sc.moving_obstacles[0].centres(200, sc.dt),
    ],
    ids=["obstacles_at", "obstacles_at-range", "clearance", "in_collision", "centres"],
)
def test_a_callable_path_not_finite_past_the_validated_steps_is_an_error_not_a_nan(query):
    sc = _short_run()  # accepted: finite over every step it validated
    assert np.isfinite(sc.clearance([0.0, 0.0], k=94))
    with pytest.raises(ValueError, match=r"finite centres, got \[nan, -0\.5\] at step k=(200|101)"):
        query(sc)


def test_the_scenario_error_names_the_obstacle_and_draw_scene_does_not_draw_nan():
    from matplotlib.figure import Figure

    sc = _short_run()
    with pytest.raises(ValueError, match=r"moving_obstacles\[0\]: path\(k\) must return finite"):
        sc.obstacles_at(150)
    with pytest.raises(ValueError, match="finite centres"):
        sim.plot.draw_scene(Figure().add_subplot(), sc, step=150)
    with pytest.raises(ValueError, match=r"moving_obstacles\[0\].*step k=101"):  # validated
        sc.replace(steps=60)


_BOUNCING = sim.LinearPath((0.0, 0.0), (0.4, 0.1), bounce=True)
_STRAIGHT = sim.LinearPath((0.0, 0.0), (0.4, 0.1))
_LOOP = sim.Waypoints([(-1, -1), (1, -1), (1, 1)], speed=0.3, dt=0.5)


@pytest.mark.parametrize(
    ("path", "args", "error", "words"),
    [
        (_STRAIGHT, (5, float("nan")), ValueError, "dt must be a finite number > 0, got nan"),
        (_STRAIGHT, (5, 0.0), ValueError, "dt must be a finite number > 0, got 0.0"),
        (_STRAIGHT, (5, -0.5), ValueError, "dt must be a finite number > 0, got -0.5"),
        (_STRAIGHT, (5, "0.5"), TypeError, "dt must be a finite number > 0, got '0.5'"),
        (_LOOP, (5, float("inf")), ValueError, "dt must be a finite number > 0, got inf"),
        (_BOUNCING, (5, 0.5, (3.0, -3.0, -3.0, 3.0)), ValueError, "got bounds [3.0, -3.0"),
        (_BOUNCING, (5, 0.5, (-0.2, 0.2, -3.0, 3.0), 0.3), ValueError, "radius 0.3"),
        (_BOUNCING, (5, 0.5, (-3.0, 3.0, -3.0)), ValueError, "bounds must be an array of shape"),
        (_BOUNCING, (5, 0.5, (-3.0, 3.0, -3.0, np.nan)), ValueError, "bounds must be finite"),
        (_BOUNCING, (5, 0.5, (-3.0, 3.0, -3.0, np.inf)), ValueError, "bounds must be finite"),
        (_BOUNCING, (5, 0.5, "-3 3 -3 3"), TypeError, "bounds must be an array"),
        (_BOUNCING, (5, 0.5, BOX, -0.1), ValueError, "radius must be a finite number >= 0"),
        (_BOUNCING, (5, 0.5, BOX, float("nan")), ValueError, "radius must be a finite number"),
        (_STRAIGHT, (-1, 0.5), ValueError, "k must be step indices in [0, 2**62], got -1"),
        (_STRAIGHT, (np.array([0, 3, -2]), 0.5), ValueError, "k must be step indices"),
        (_LOOP, (np.array([-7]), 0.5), ValueError, "k must be step indices"),
        (_STRAIGHT, (np.uint64(2**64 - 1), 0.5), ValueError, "18446744073709551615"),
        (_STRAIGHT, (np.int64(2**62 + 1), 0.5), ValueError, "k must be step indices"),
        (_STRAIGHT, (True, 0.5), TypeError, "k must be an int or an integer array"),
        (_STRAIGHT, (2.0, 0.5), TypeError, "k must be an int or an integer array"),
    ],
)
def test_path_centres_refuse_bad_steps_dt_bounds_and_radius_naming_them(path, args, error, words):
    with pytest.raises(error) as info:
        path_centres(path, *args)
    assert words in str(info.value)
    if isinstance(path, sim.LinearPath):  # the same checks through the path's own method
        with pytest.raises(error) as again:
            path.centres(*args)
        assert words in str(again.value)


def test_a_disc_is_refused_where_obstacle_centres_would_have_no_room_to_bounce():
    disc = sim.MovingObstacle(0.3, _BOUNCING)
    with pytest.raises(ValueError, match="radius 0.3"):
        disc.centres(np.arange(4), 0.5, (-0.2, 0.2, -3.0, 3.0))
    np.testing.assert_array_equal(  # a box exactly the disc's width holds it still
        disc.centres(np.arange(3), 0.5, (-0.3, 0.3, -3.0, 3.0))[:, 0], [0.0, 0.0, 0.0]
    )


@settings(max_examples=40, deadline=None)
@given(
    k=st.lists(st.integers(0, 2**40), min_size=1, max_size=6),
    bounce=st.booleans(),
    r=st.floats(0.0, 2.9),
)
def test_any_valid_step_gives_the_same_finite_centre_whatever_its_integer_type(k, bounce, r):
    path = sim.LinearPath((0.0, 0.0), (0.4, -0.3), bounce=bounce)
    signed = path.centres(np.array(k, dtype=np.int64), 0.5, BOX, r)
    unsigned = path.centres(np.array(k, dtype=np.uint64), 0.5, BOX, r)
    np.testing.assert_array_equal(signed, unsigned)
    assert np.all(np.isfinite(signed))
    if bounce:
        assert np.all(np.abs(signed) <= 3.0 - r + 1e-9)
    for i, step in enumerate(k):
        np.testing.assert_array_equal(path.centres(step, 0.5, BOX, r), signed[i])


@settings(max_examples=25, deadline=None)
@given(k=st.integers(-(2**63), -1) | st.integers(2**62 + 1, 2**64 - 1))
def test_any_step_outside_the_range_is_refused_not_wrapped(k):
    dtype = np.int64 if k < 0 else np.uint64
    for path in (_STRAIGHT, _BOUNCING, _LOOP):
        with pytest.raises(ValueError, match="k must be step indices"):
            path_centres(path, np.array([0, k], dtype=dtype), 0.5, BOX, 0.3)


def test_a_scenario_with_valid_moving_obstacles_is_unchanged():
    sc = sim.make_scenario("crossing")
    k = np.arange(sc.steps + 1)
    disc = sc.moving_obstacles[0]
    expected = path_centres(disc.path, k, sc.dt, sc.bounds, disc.radius)
    np.testing.assert_array_equal(sc.obstacles_at(k)[:, -1, :2], expected)
    assert sc.fingerprint() == sim.make_scenario("crossing").fingerprint()


@pytest.mark.parametrize(
    ("step", "trail", "error", "words"),
    [
        (-5, 20, ValueError, "step must be an int in [0, 4611686018427387904], got -5"),
        (1.5, 20, TypeError, "step must be an int"),
        (True, 1, TypeError, "step must be an int"),
        (2**63, 1, ValueError, "step must be an int"),
        (5, -3, ValueError, "trail must be an int in [0, 1000000], got -3"),
        (5, 2.5, TypeError, "trail must be an int"),
        (10**12, 10**12, ValueError, "trail must be an int in [0, 1000000]"),
    ],
)
def test_moving_the_drawn_discs_checks_the_step_and_the_trail(step, trail, error, words):
    from matplotlib.figure import Figure

    sc = sim.make_scenario("crossing")
    ax = Figure().add_subplot()
    artists = sim.plot.draw_scene(ax, sc)
    with pytest.raises(error) as info:  # was an IndexError, a TypeError naming k, a MemoryError
        sim.plot.move_obstacles(artists, sc, step, trail)
    assert words in str(info.value)
    with pytest.raises(error) as info:
        sim.plot.draw_scene(Figure().add_subplot(), sc, step=step, trail=trail)
    assert words in str(info.value)
    sim.plot.move_obstacles(artists, sc, np.int64(30), np.int64(3))  # numpy ints are fine
    np.testing.assert_allclose(artists[0][0].center, sc.obstacles_at(30)[-1, :2])
    np.testing.assert_allclose(artists[0][2].center, sc.obstacles_at(27)[-1, :2])


class _CallableWithBounce:
    """A callable path that happens to have a ``bounce`` attribute (not a LinearPath)."""

    bounce = True

    def __call__(self, k):
        k = np.asarray(k)
        return np.stack([0.0 * k - 2.5, 0.1 * k - 1.0], axis=-1)


def test_a_callable_path_with_a_bounce_attribute_is_a_callable_not_a_linear_path():
    sc = sim.course().replace(moving_obstacles=[sim.MovingObstacle(0.3, _CallableWithBounce())])
    np.testing.assert_allclose(sc.obstacles_at(4)[-1], [-2.5, -0.6, 0.3])  # was AttributeError
