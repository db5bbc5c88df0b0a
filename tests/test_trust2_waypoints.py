"""Trust round 2, issue 18 classes 1, 2 and 9 (overflow): waypoint paths keep their speed,
refuse what they cannot draw, and every resource and coordinate has a limit checked first.
"""

import hashlib
import math
import tracemalloc
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicHermiteSpline, CubicSpline

import sim
from sim.references import (
    MAX_PERIOD,
    MAX_WAYPOINTS,
    WAYPOINT_MIN_GAP,
    WAYPOINT_MIN_GAP_M,
)
from sim.scenario import MAX_OBSTACLES
from sim.validation import COORDINATE_LIMIT

# the path of the issue: a step of 0.072 m where 0.005 m was declared
ISSUE_PATH = [
    [0.99, 1.14], [-2.11, -0.32], [2.01, 2.0], [1.19, 1.85], [1.12, 2.02], [-0.87, -2.57],
    [-2.43, 0.56], [-2.92, 2.05], [-1.86, 1.9], [-0.87, -2.36], [-0.78, -2.95],
    [-1.79, -2.12], [2.85, -0.4], [0.29, -2.66], [-2.65, 0.61],
]  # fmt: skip
SQUARE = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]


def _arc_length_table(points, closed: bool, per_piece: int = 2000):
    """The documented spline, independently: (the parameter at an arc length, the spline).

    The arc length of a dense polyline, Richardson-extrapolated from ``per_piece`` and
    ``2 per_piece`` segments a spline piece (the polyline's error falls like h²), inverted
    by cubic Hermite interpolation (the derivative of the parameter is 1 / speed).
    """
    pts = np.asarray(points, dtype=float)
    if closed and np.array_equal(pts[0], pts[-1]):
        pts = pts[:-1]
    ends = np.vstack([pts, pts[:1]]) if closed else pts
    knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ends, axis=0).T))])
    spline = CubicSpline(knots, ends, bc_type="periodic" if closed else "not-a-knot")
    u = np.linspace(0.0, 1.0, 2 * per_piece, endpoint=False)
    t = np.append((knots[:-1, None] + np.diff(knots)[:, None] * u).ravel(), knots[-1])
    p = spline(t)
    fine = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])[::2]
    coarse = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p[::2], axis=0).T))])
    t = t[::2]
    arc = (4.0 * fine - coarse) / 3.0
    slope = 1.0 / np.hypot(*spline(t, 1).T)
    return CubicHermiteSpline(arc, t, slope), arc[-1], spline


def _steps(w: sim.Waypoints):
    """Step indices of one lap (closed, with the return to the start) or of the whole path."""
    return np.arange(w.period + 1) if w.closed else np.arange(w.end_step + 1)


def _check_speed(w: sim.Waypoints, points, per_piece: int = 2000) -> None:
    """Every step covers ``step_speed * dt`` of arc (checked against an independent polyline)."""
    k = _steps(w)
    step = w.step_speed * w.dt
    p = w(k)[:, :2]
    parameter, length, spline = _arc_length_table(points, w.closed, per_piece)
    assert w.length == pytest.approx(length, rel=1e-6)
    # the position at the declared arc length k * step, on the independent table
    expected = spline(parameter(np.minimum(k * step, w.length)))
    off = np.hypot(*(p - expected).T)
    assert off.max() <= 1e-3 * step, f"a step is {off.max() / step:.3g} steps off its arc length"
    # so every step is as long as declared: a chord is never longer than its arc, and no
    # shorter than 1 % where the path's tangent turns in all by less than 0.14 rad within
    # the step (every tangent is then within 0.14 rad of the first: chord >= arc cos 0.14
    # = 0.990 arc); the turning is summed over 32 pieces of each step on the independent
    # table (a step's end headings alone miss an S-bend inside it)
    chords = np.hypot(*np.diff(p, axis=0).T)
    full = chords[:-1] if not w.closed else chords  # an open path's last step is shorter
    assert chords.max() <= step * (1 + 1e-6)
    sub = (k[: len(full), None] + np.linspace(0.0, 1.0, 33)) * step
    q = spline(parameter(np.minimum(sub, w.length)))  # (steps, 33, 2)
    d = np.diff(q, axis=1)
    direction = np.arctan2(d[..., 1], d[..., 0])
    turning = np.abs(sim.wrap_angle(np.diff(direction, axis=1))).sum(axis=1)
    gentle = turning < 0.14
    assert np.all(np.abs(full[gentle] / step - 1.0) <= 0.01)


def test_issue_path_keeps_its_speed_at_every_knot():
    w = sim.Waypoints(ISSUE_PATH, speed=0.05, dt=0.1)
    _check_speed(w, ISSUE_PATH)
    chords = np.hypot(*np.diff(w(_steps(w))[:, :2], axis=0).T)
    assert chords.max() <= 0.005 * (1 + 1e-6)  # was 0.072


def _random_points(rng, n):
    return np.round(rng.uniform(-3.0, 3.0, (n, 2)), 2)


def _random_paths_keep_their_speed(count: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    built = 0
    for _ in range(count):
        points = _random_points(rng, int(rng.integers(3, 9)))
        closed = bool(rng.integers(2))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                w = sim.Waypoints(points, speed=0.5, dt=0.2, closed=closed)
        except ValueError as exc:
            assert "double back" in str(exc) or "distinct" in str(exc) or "3 steps" in str(exc)
            continue
        built += 1
        _check_speed(w, points, per_piece=200)
    assert built > 0.75 * count


def test_a_thousand_random_paths_keep_their_speed():
    """A seeded loop over 1,000 random paths: each step's arc to 1e-3 of a step."""
    _random_paths_keep_their_speed(1000, seed=18)


@pytest.mark.slow
def test_five_thousand_more_random_paths_keep_their_speed():
    _random_paths_keep_their_speed(5000, seed=1018)


@st.composite
def paths(draw):
    n = draw(st.integers(3, 10))
    scale = draw(st.sampled_from([1e-3, 1.0, 50.0]))
    coords = st.floats(-3.0, 3.0, allow_nan=False, allow_subnormal=False)
    points = np.array(draw(st.lists(st.tuples(coords, coords), min_size=n, max_size=n))) * scale
    closed = draw(st.booleans())
    speed = draw(st.floats(0.05, 2.0)) * scale
    dt = draw(st.sampled_from([0.05, 0.1, 0.5]))
    return points, closed, speed, dt


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(paths())
@example(  # a 3 mm piece next to a 15 µm one: a found failure of a too-coarse check table
    path=(np.array([[0, 3e-3], [0, 0], [0, 1.5625e-5], [1.5625e-5, 0]]), False, 1.25e-4, 0.05)
)
def test_property_a_path_keeps_its_speed_or_is_refused(path):
    points, closed, speed, dt = path
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            w = sim.Waypoints(points, speed=speed, dt=dt, closed=closed)
    except ValueError as exc:
        assert str(exc).startswith(("points", "a closed path", "a path of length")), exc
        return
    assert np.all(np.isfinite(w(np.arange(-2, 5 + (w.period or w.end_step)))))
    np.testing.assert_array_equal(w(0)[:2], w.points[0])
    if not closed:
        np.testing.assert_allclose(w(w.end_step)[:2], w.points[-1], atol=1e-9 * speed)
        assert w.end_step + 1 <= MAX_PERIOD
    else:
        assert abs(w.step_speed / w.speed - 1) <= 0.5 / w.period + 1e-12
    # the independent table's own accuracy sets the floor: 600 samples a piece were too
    # coarse next to a 15 µm piece (1.1e-3 steps off, 7.8e-6 with 2000)
    _check_speed(w, points, per_piece=2000)


@settings(max_examples=100, deadline=None)
@given(
    gap=st.floats(1e-15, 1e-7),
    where=st.integers(0, 3),
    scale=st.sampled_from([1.0, 1e3]),
    closed=st.booleans(),
)
def test_property_near_duplicate_points_are_refused_naming_the_pair(gap, where, scale, closed):
    base = np.array([[0.0, 0.0], [2.0, 0.0], [3.0, 1.5], [1.0, 2.5], [-1.0, 1.0]]) * scale
    near = base[where] + gap * scale * np.array([0.6, 0.8])
    points = np.insert(base, where + 1, near, axis=0)
    longest = np.hypot(*np.diff(np.vstack([points, points[:1]]), axis=0).T).max()
    assume_gap = max(WAYPOINT_MIN_GAP * longest, WAYPOINT_MIN_GAP_M)
    if np.hypot(*(near - base[where])) == 0.0:
        match = "must not repeat consecutively"
    else:
        assert np.hypot(*(near - base[where])) < assume_gap
        match = rf"points\[{where}\] = .* and points\[{where + 1}\] = .* apart"
    with pytest.raises(ValueError, match=match):
        sim.Waypoints(points, speed=0.5, closed=closed)


def test_near_duplicates_of_the_issue_are_refused_and_a_fair_gap_is_not():
    for gap in (1e-10, 1e-12):
        with pytest.raises(ValueError, match=r"points\[1\] = \[1.0, 0.0\] and points\[2\]") as info:
            sim.Waypoints([(0, 0), (1, 0), (1 + gap, 0), (2, 1)], closed=False)
        assert "WAYPOINT_MIN_GAP = 1e-06" in str(info.value)
    # the last point near (not equal to) the first of a closed path: refused with a hint
    with pytest.raises(ValueError, match=r"points\[3\] .* and points\[0\] .*repeat the first"):
        sim.Waypoints([(0, 0), (1, 0), (1, 1), (1e-9, 0)])
    # a gap of 1e-5 of the longest chord is fine and the spline is not absurd
    w = sim.Waypoints([(0, 0), (1, 0), (1 + 1e-5, 0), (2, 1)], closed=False)
    assert w.length < 3.0


BAD = [
    ({"points": []}, "at least 3 distinct points, got \\[\\]"),
    ({"points": [[0, 0]]}, "at least 3 distinct points"),
    ({"points": [[0, 0], [1, 0]], "closed": False}, "at least 3 distinct points"),
    ({"points": np.zeros((0, 2))}, "at least 3 distinct points"),
    ({"points": [["0", "0"], ["1", "0"], ["1", "1"]]}, "numbers"),
    ({"points": [[0, "1"], [1, 0], [1, 1]]}, "numbers"),
    ({"points": [[True, False], [0, 1], [1, 1]]}, "not booleans"),
    ({"points": [[0.5, True], [0, 1], [1, 1]]}, "not booleans"),
    ({"points": np.array([[True, False], [False, True], [True, True]])}, "numbers"),
    ({"points": [[0, 0], [1], [1, 1]]}, "numbers"),
    ({"points": [[[0, 0]], [[1, 0]], [[1, 1]]]}, r"shape \(n, 2\)"),
    ({"points": [[0, 0, 0], [1, 0, 0], [1, 1, 0]]}, r"shape \(n, 2\)"),
    ({"points": "abc"}, "numbers"),
    ({"points": None}, "numbers"),
    ({"points": {1: 2}}, "numbers"),
    ({"points": np.array(SQUARE) * 1j}, "numbers"),
    ({"points": [[10**400, 0], [0, 1], [1, 1]]}, "numbers"),
    ({"points": [[1e308, 0], [0, 1e308], [-1e308, 0]]}, "COORDINATE_LIMIT"),
    ({"speed": 5e-324}, r"speed \* dt must be a positive finite distance"),
    ({"dt": 5e-324}, r"speed \* dt must be a positive finite distance"),
    ({"speed": 1e200, "dt": 1e200}, r"speed \* dt = inf"),
    ({"speed": float("inf")}, "speed must be a finite number > 0"),
    ({"speed": True}, "speed must be a finite number > 0, got True"),
    ({"speed": "0.5"}, "speed must be a finite number > 0, got '0.5'"),
    ({"dt": -0.5}, "dt must be a finite number > 0"),
    ({"dt": float("nan")}, "dt must be a finite number > 0"),
    ({"dt": np.bool_(True)}, "dt must be a finite number > 0"),
    ({"closed": 1}, "closed must be a bool"),
]


@pytest.mark.parametrize("kwargs, match", BAD)
def test_bad_waypoint_input_is_a_clear_value_error(kwargs, match):
    args = {"points": SQUARE, "speed": 0.5, **kwargs}
    with pytest.raises(ValueError, match=match):
        sim.Waypoints(**args)


def test_numpy_scalars_and_arrays_are_numbers():
    w = sim.Waypoints(
        [[np.float32(0), np.int64(0)], [np.float64(2), 0], [2, 2], [0, 2]],
        speed=np.float32(0.5),
        dt=np.int64(1),
        closed=np.bool_(True),
    )
    ref = sim.Waypoints(SQUARE, speed=0.5, dt=1.0)
    np.testing.assert_array_equal(w(np.arange(ref.period)), ref(np.arange(ref.period)))


def test_collinear_points_make_a_straight_open_path_and_a_cusp_when_closed():
    w = sim.Waypoints([[0, 0], [1, 0], [2, 0], [3, 0]], speed=0.5, dt=0.5, closed=False)
    np.testing.assert_allclose(w(np.arange(w.end_step + 1))[:, 1:], 0.0, atol=1e-12)
    assert w.length == pytest.approx(3.0, rel=1e-12)
    with pytest.raises(ValueError, match="double back"):
        sim.Waypoints([[0, 0], [1, 0], [2, 0], [3, 0]])


def test_a_cusp_between_the_sampled_points_is_found():
    # the closed spline through these points nearly stops (speed 5e-5 of its chord-length
    # parameter) between two of the 65 samples a piece the previous check looked at: it
    # was accepted, with the heading flipping in one step
    points = [
        [-0.25, 2.02], [-2.66, -0.69], [0.36, 0.72], [-1.5, -0.6], [2.68, 0.89],
        [0.51, -2.61], [-2.69, -1.73], [-2.17, 2.9], [-2.98, -0.8],
    ]  # fmt: skip
    ends = np.vstack([points, points[:1]])
    knots = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(ends, axis=0).T))])
    velocity = CubicSpline(knots, ends, bc_type="periodic").derivative()
    assert np.hypot(*velocity(np.linspace(0, knots[-1], 400001)).T).min() < 1e-3
    with pytest.raises(ValueError, match=r"double back .* between points\[6\]"):
        sim.Waypoints(points, speed=0.2, dt=0.1)


def test_short_lap_warns_that_step_speed_differs_from_speed():
    with pytest.warns(UserWarning, match=r"step_speed = .* % off the speed asked for"):
        w = sim.Waypoints(SQUARE, speed=1.2)
    assert w.period < 50
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sim.Waypoints(SQUARE, speed=0.05)  # 175 steps a lap: within 1 %, no warning


# --------------------------------------------------------------------- resource limits


def _peak_mb(make) -> float:
    tracemalloc.start()
    try:
        make()
    except ValueError:
        pass
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def test_a_slow_path_is_refused_before_its_table_is_allocated():
    with pytest.raises(ValueError, match=r"1.752e\+08 steps, more than MAX_PERIOD = 1000000"):
        sim.Waypoints(SQUARE, speed=1e-7)
    assert _peak_mb(lambda: sim.Waypoints(SQUARE, speed=1e-7)) < 5
    with pytest.raises(ValueError, match="MAX_PERIOD"):
        sim.Waypoints(SQUARE, speed=1e-7, closed=False)


def test_too_many_waypoints_are_refused_before_conversion():
    many = np.random.default_rng(0).uniform(size=(10**6, 2))
    with pytest.raises(ValueError, match=r"at most MAX_WAYPOINTS = 10000 points .* got 1000000"):
        sim.Waypoints(many)
    as_list = [[0.0, 0.0]] * (MAX_WAYPOINTS + 1)
    assert _peak_mb(lambda: sim.Waypoints(as_list)) < 1


@pytest.mark.parametrize("cls", [sim.Lissajous, sim.Circle, sim.Lemniscate])
def test_a_huge_period_is_refused(cls):
    with pytest.raises(ValueError, match="period must be an int <= MAX_PERIOD = 1000000"):
        cls(period=10**9)
    cls(period=MAX_PERIOD)  # the limit itself is allowed


def test_scenario_refuses_a_custom_reference_with_a_huge_period_before_evaluating_it():
    calls = []

    def ref(k):
        calls.append(np.shape(k))
        return sim.Lissajous()(k)

    ref.period = 10**9
    with pytest.raises(ValueError, match="reference.period must be <= MAX_PERIOD = 1000000"):
        sim.course().replace(reference=ref)
    assert calls == []


def test_too_many_obstacles_are_refused():
    obstacles = np.tile([10.0, 10.0, 0.1], (MAX_OBSTACLES + 1, 1))
    with pytest.raises(ValueError, match="at most MAX_OBSTACLES = 10000 rows"):
        sim.course().replace(obstacles=obstacles)


# ------------------------------------------------------------- coordinates that overflow


def test_an_overflowing_obstacle_containing_x0_is_refused():
    with pytest.raises(
        ValueError, match=r"obstacles .* must lie within \+-COORDINATE_LIMIT = 1e\+09 m"
    ):
        sim.course().replace(obstacles=[[1e308, 1e308, 1.7e308]])
    with pytest.raises(ValueError, match="x0 must lie outside the obstacles"):
        sim.course().replace(obstacles=[[5e8, 5e8, 1e9]], x0=[0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"bounds": (-1e308, 1e308, -3, 3)}, "bounds must lie within"),
        ({"bounds": (-2e9, 3, -3, 3)}, "bounds must lie within"),
        ({"obstacles": [[0.0, 2e9, 1.0]]}, "obstacles .* must lie within"),
        ({"obstacles": [[5.0, 5.0, 1e10]]}, "obstacles .* must lie within"),
        ({"reference": sim.Circle(center=(1e300, 0.0))}, "positions must lie within"),
        ({"reference": sim.Lissajous(A=1e300)}, "positions must lie within"),
    ],
)
def test_coordinates_beyond_the_limit_are_refused(changes, match):
    with pytest.raises(ValueError, match=match):
        sim.course().replace(**changes)


@settings(max_examples=150, deadline=None)
@given(
    ox=st.floats(-COORDINATE_LIMIT, COORDINATE_LIMIT),
    oy=st.floats(-COORDINATE_LIMIT, COORDINATE_LIMIT),
    r=st.floats(1e-3, COORDINATE_LIMIT),
    x=st.floats(-COORDINATE_LIMIT, COORDINATE_LIMIT),
    y=st.floats(-COORDINATE_LIMIT, COORDINATE_LIMIT),
)
def test_property_x0_inside_an_obstacle_is_refused_at_any_magnitude(ox, oy, r, x, y):
    distance = math.hypot(x - ox, y - oy)
    if abs(distance - r) <= 1e-9 * max(r, distance):
        return  # on the edge: either answer is right
    bounds = (-COORDINATE_LIMIT, COORDINATE_LIMIT, -COORDINATE_LIMIT, COORDINATE_LIMIT)
    make = lambda: sim.course().replace(  # noqa: E731
        obstacles=[[ox, oy, r]], x0=[x, y, 0.0], bounds=bounds
    )
    if distance < r:
        with pytest.raises(ValueError, match="x0 must lie outside the obstacles"):
            make()
    else:
        sc = make()
        assert sc.clearance(sc.x0[:2]) > 0 or sc.clearance(sc.x0[:2]) == pytest.approx(0)


# ----------------------------------------------------------------- built-ins unchanged


def test_built_in_waypoint_scenarios_are_bit_for_bit_as_before_the_fix():
    """The arc-length fix leaves already-accurate paths alone (digests of the old tables)."""
    expected = {
        "waypoints-lab": "2be1833f949d182a",
        "slalom": "efbd4b84402f7f06",
    }
    for name, digest in expected.items():
        sc = sim.make_scenario(name)
        table = np.ascontiguousarray(sc.references(np.arange(sc.period)))
        assert hashlib.sha256(table.tobytes()).hexdigest()[:16] == digest, name
