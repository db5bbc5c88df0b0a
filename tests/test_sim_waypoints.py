"""sim.Waypoints: a C² spline through points, driven at constant speed by arc length."""

import numpy as np
import pytest

import sim

SQUARE = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]
WOBBLY = [[0.0, 0.0], [1.5, -0.4], [2.5, 0.6], [2.0, 2.2], [0.5, 1.6], [-0.8, 1.0]]


@pytest.mark.parametrize("points", [SQUARE, WOBBLY])
def test_constant_speed_by_arc_length(points):
    w = sim.Waypoints(points, speed=0.5, dt=0.01)
    p = w(np.arange(w.period + 1))[:, :2]
    chords = np.linalg.norm(np.diff(p, axis=0), axis=1)
    # steps of 5 mm: chord and arc agree to ~1e-6 relative, so the chords measure the speed
    np.testing.assert_allclose(chords, w.step_speed * w.dt, rtol=1e-4)
    assert chords.sum() == pytest.approx(w.length, rel=1e-5)
    assert w.step_speed == pytest.approx(0.5, rel=1.0 / w.period)
    assert w.period == round(w.length / (0.5 * 0.01))


def test_course_time_step_steps_match_speed():
    w = sim.Waypoints(WOBBLY, speed=0.5, dt=0.5)
    p = w(np.arange(w.period + 1))[:, :2]
    chords = np.linalg.norm(np.diff(p, axis=0), axis=1)
    np.testing.assert_allclose(chords, w.step_speed * 0.5, rtol=0.05)  # chord < arc on bends


def test_length_of_a_circle_through_many_points():
    phi = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    w = sim.Waypoints(np.column_stack([1.5 * np.cos(phi), 1.5 * np.sin(phi)]), speed=0.4)
    assert w.length == pytest.approx(2 * np.pi * 1.5, rel=1e-5)


def test_passes_through_the_points_and_starts_at_the_first():
    w = sim.Waypoints(WOBBLY, speed=0.5, dt=0.002)
    p = w(np.arange(w.period))[:, :2]
    np.testing.assert_array_equal(w(0)[:2], WOBBLY[0])
    for point in WOBBLY:
        assert np.linalg.norm(p - point, axis=1).min() < 0.5 * 0.5 * 0.002 + 1e-9


def test_heading_is_the_direction_of_travel():
    w = sim.Waypoints(WOBBLY, speed=0.5, dt=0.01)
    k = np.arange(w.period)
    p = w(np.arange(-1, w.period + 1))[:, :2]
    central = p[2:] - p[:-2]
    travel = np.arctan2(central[:, 1], central[:, 0])
    np.testing.assert_allclose(sim.wrap_angle(w(k)[:, 2] - travel), 0.0, atol=1e-4)


def _third_difference_max(points, dt):
    w = sim.Waypoints(points, speed=0.5, dt=dt)
    # two laps, so the seam where the periodic spline closes is inside the window
    p = w(np.arange(2 * w.period + 4))[:, :2]
    return np.abs(np.diff(p, n=3, axis=0)).max()


def test_c2_continuity_including_the_seam():
    # Third differences of a C² path with piecewise-continuous third derivative shrink like
    # h³ (ratio 8 when h halves); a jump in curvature (only C¹) would give h² (ratio 4).
    coarse = _third_difference_max(WOBBLY, 0.02)
    fine = _third_difference_max(WOBBLY, 0.01)
    assert coarse / fine > 6.5


def test_periodic_and_vectorised():
    w = sim.Waypoints(WOBBLY, speed=0.5)
    k = np.arange(-3, 2 * w.period + 3)
    np.testing.assert_array_equal(w(k), w(k + w.period))
    np.testing.assert_array_equal(w(k.reshape(-1, 1))[:, 0], w(k))
    assert w(5).shape == (3,) and w(np.int32(5)).shape == (3,)
    assert w(np.arange(6).reshape(2, 3)).shape == (2, 3, 3)
    with pytest.raises(TypeError, match="integer"):
        w(np.array([0.5]))


def test_closing_point_may_repeat_the_first():
    a = sim.Waypoints(WOBBLY, speed=0.5)
    b = sim.Waypoints([*WOBBLY, WOBBLY[0]], speed=0.5)
    np.testing.assert_array_equal(a(np.arange(a.period)), b(np.arange(b.period)))


def test_open_path_stops_at_the_end():
    w = sim.Waypoints(WOBBLY, speed=0.5, dt=0.5, closed=False)
    assert w.period is None
    end = w(w.end_step)
    np.testing.assert_allclose(end[:2], WOBBLY[-1], atol=1e-12)
    np.testing.assert_array_equal(w(np.arange(w.end_step, w.end_step + 50)), np.tile(end, (50, 1)))
    p = w(np.arange(w.end_step + 1))[:, :2]
    chords = np.linalg.norm(np.diff(p, axis=0), axis=1)
    np.testing.assert_allclose(chords[:-1], 0.25, rtol=0.02)
    assert chords[-1] <= 0.25 + 1e-9
    assert w.end_step == int(np.ceil(w.length / 0.25))
    sc = sim.Scenario(reference=w, obstacles=[], x0=[0.0, 0.0, 0.0], bounds=(-2, 4, -2, 4))
    assert sc.period is None


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"points": [[0, 0], [1, 0]]}, "at least 3 distinct points"),
        ({"points": [[0, 0], [1, 0], [0, 0], [1, 0]]}, "at least 3 distinct points"),
        ({"points": [[0, 0], [1, 0], [1, 0], [1, 1]]}, r"points\[1\] == points\[2\]"),
        ({"points": [[0, 0], [1, 0], [0, 1], [0, 0], [0, 0]]}, "closing point"),
        ({"points": [[0, 0], [1, 0], [2, 0]]}, "must not double back"),
        ({"points": [[0, 0], [2, 0], [1, 0]], "closed": False}, "must not double back"),
        ({"points": [[0, 0], [1, np.nan], [1, 1]]}, "points must be finite"),
        ({"points": [[0, 0], [1, np.inf], [1, 1]]}, "points must be finite"),
        ({"points": [0, 1, 2]}, r"points must have shape \(n, 2\)"),
        ({"points": [["a", "b"]] * 3}, r"points must be an \(n, 2\) array"),
        ({"speed": 0.0}, "speed must be a finite number > 0, got 0.0"),
        ({"speed": -1.0}, "speed must be a finite number > 0"),
        ({"speed": float("nan")}, "speed must be a finite number > 0"),
        ({"dt": 0.0}, "dt must be a finite number > 0"),
        ({"closed": "yes"}, "closed must be a bool"),
        ({"speed": 10.0}, "at least 3 steps per lap"),
    ],
)
def test_bad_input_is_a_clear_error(kwargs, match):
    args = {"points": SQUARE, "speed": 0.5, **kwargs}
    with pytest.raises(ValueError, match=match):
        sim.Waypoints(**args)


def test_scenario_refuses_a_path_faster_than_v_max():
    fast = sim.Waypoints(SQUARE, speed=1.2)
    with pytest.raises(ValueError, match=r"reference speed must be <= v_range\[1\] = 1.0"):
        sim.Scenario(reference=fast, obstacles=[], x0=[0.0, 0.0, 0.0])
    sc = sim.Scenario(reference=fast, obstacles=[], x0=[0.0, 0.0, 0.0], v_range=(0.0, 1.5))
    assert sc.period == fast.period
    with pytest.raises(ValueError, match="reference dt must equal the scenario's dt 0.25"):
        sim.Scenario(reference=sim.Waypoints(SQUARE), obstacles=[], x0=[0, 0, 0], dt=0.25)


def test_a_lap_rounded_faster_than_v_max_says_which_speed_fits():
    """speed = v_max on a loop whose lap rounds to the shorter whole number of steps is
    driven faster than v_max: the error says so and names a speed that fits, which does."""
    square = [[0.0, 0.0], [2.06, 0.0], [2.06, 2.06], [0.0, 2.06]]
    fast = sim.Waypoints(square, speed=1.0, dt=0.5)  # (0.3 % off: no warning)
    assert fast.step_speed > 1.0
    with pytest.raises(ValueError, match="speed 1.0 m/s was asked for") as info:
        sim.Scenario(reference=fast, obstacles=[], x0=[0.0, 0.0, 0.0])
    most = float(str(info.value).split("at most ")[1].split(" m/s")[0])
    fits = sim.Waypoints(square, speed=most, dt=0.5)
    assert sim.Scenario(reference=fits, obstacles=[], x0=[0.0, 0.0, 0.0]).period == 19
