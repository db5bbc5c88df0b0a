"""Moving obstacles in the scenario: paths, validation, clearance at a step, files, metrics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim

BOX = (-3.0, 3.0, -3.0, 3.0)


def _moving(*obstacles, **changes) -> sim.Scenario:
    return sim.course().replace(moving_obstacles=list(obstacles), **changes)


def _walker(start=(-2.5, 0.0), velocity=(0.4, 0.0), bounce=False, radius=0.3):
    return sim.MovingObstacle(radius, sim.LinearPath(start, velocity, bounce))


# --------------------------------------------------------------------------- paths
def test_linear_path_is_start_plus_k_dt_velocity():
    path = sim.LinearPath((-2.5, 0.0), (0.2, -0.1))
    k = np.arange(5)
    expected = np.column_stack([-2.5 + 0.2 * 0.5 * k, -0.1 * 0.5 * k])
    np.testing.assert_allclose(path.centres(k, 0.5), expected, rtol=0, atol=1e-15)
    assert path.centres(3, 0.5).shape == (2,)
    assert path.centres(np.zeros((2, 3), dtype=int), 0.5).shape == (2, 3, 2)


@settings(max_examples=40, deadline=None)
@given(
    sx=st.floats(-2.6, 2.6),
    sy=st.floats(-2.6, 2.6),
    vx=st.floats(-2.0, 2.0),
    vy=st.floats(-2.0, 2.0),
    r=st.floats(0.05, 0.4),
)
def test_a_bouncing_path_stays_in_the_box_and_moves_at_its_speed(sx, sy, vx, vy, r):
    lo, hi = -3.0 + r, 3.0 - r
    sx, sy = np.clip(sx, lo, hi), np.clip(sy, lo, hi)
    path = sim.LinearPath((sx, sy), (vx, vy), bounce=True)
    c = path.centres(np.arange(400), 0.5, BOX, r)
    assert np.all(c >= lo - 1e-9) and np.all(c <= hi + 1e-9)
    np.testing.assert_allclose(c[0], (sx, sy), atol=1e-12)
    # each axis moves |v| dt per step, except at a reflection (where it moves less)
    step = np.abs(np.diff(c, axis=0))
    assert np.all(step <= 0.5 * np.abs([vx, vy]) + 1e-9)
    straight = np.isclose(step, 0.5 * np.abs([vx, vy]), atol=1e-9)
    assert straight.mean() > 0.5


def test_a_waypoint_path_and_a_callable_give_their_centres():
    wp = sim.Waypoints([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0]], speed=0.3, dt=0.5)
    sc = _moving(
        sim.MovingObstacle(0.25, wp),
        sim.MovingObstacle(0.2, lambda k: np.stack([0.01 * k - 2.0, -2.5 + 0 * k], axis=-1)),
    )
    discs = sc.obstacles_at(np.arange(10))
    assert discs.shape == (10, 4, 3)
    np.testing.assert_array_equal(discs[:, :2], np.broadcast_to(sc.obstacles, (10, 2, 3)))
    np.testing.assert_array_equal(discs[:, 2, :2], wp(np.arange(10))[:, :2])
    np.testing.assert_allclose(discs[:, 3, 0], 0.01 * np.arange(10) - 2.0)
    assert np.all(discs[:, 2, 2] == 0.25) and np.all(discs[:, 3, 2] == 0.2)


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("obstacle", "words"),
    [
        (lambda: _walker(radius=-0.3), "radius"),
        (lambda: _walker(radius=float("nan")), "radius"),
        (lambda: _walker(start=(float("inf"), 0.0)), "start"),
        (lambda: _walker(velocity=(0.1, "a")), "velocity"),
        (lambda: _walker(start=(1.5, 0.1)), "moving_obstacles[0] must start clear of x0"),
        (lambda: _walker(start=(4.0, 0.0)), "inside bounds"),
        (lambda: _walker(start=(2.9, 0.0), bounce=True), "moving_obstacles[0].path.start"),
        (
            lambda: sim.MovingObstacle(
                0.2, lambda k: np.where(k > 50, np.nan, 0.0)[..., None] * [1, 1]
            ),
            "finite",
        ),
        (lambda: sim.MovingObstacle(0.2, lambda k: np.zeros(3)), "shape"),
        (lambda: sim.MovingObstacle(0.2, lambda k: 1 / 0), "failed"),
        (
            lambda: sim.MovingObstacle(0.2, sim.Waypoints([[0, 0], [1, 0], [1, 1]], 0.3, dt=0.25)),
            "dt",
        ),
    ],
)
def test_bad_moving_obstacles_are_refused_naming_them(obstacle, words):
    with pytest.raises(ValueError) as info:
        _moving(_walker(start=(-2.5, 2.5)), obstacle())
    text = str(info.value)
    assert words.replace("[0]", "[1]") in text  # the second obstacle: index 1
    if "moving_obstacles" not in words:  # refused by the scenario: it names the index
        assert "moving_obstacles[1]" in text or words in ("radius", "start", "velocity")


def test_wrong_types_are_type_errors():
    with pytest.raises(TypeError, match="moving_obstacles must be a list or tuple"):
        _moving().replace(moving_obstacles=_walker())
    with pytest.raises(TypeError, match=r"moving_obstacles\[0\] must be a sim.MovingObstacle"):
        sim.course().replace(moving_obstacles=[(0.3, (0.0, 0.0))])
    with pytest.raises(TypeError, match="path must be"):
        sim.MovingObstacle(0.3, (0.0, 0.0))
    with pytest.raises(TypeError, match="bounce"):
        sim.LinearPath((0.0, 0.0), (0.1, 0.0), bounce=1)
    with pytest.raises(TypeError, match="k must be"):
        _moving(_walker()).clearance([0.0, 0.0], k=1.5)


def test_clearance_needs_the_step_when_obstacles_move():
    sc = _moving(_walker())
    with pytest.raises(ValueError, match="k \\(the step index\\) must be given"):
        sc.clearance([0.0, 0.0])
    with pytest.raises(ValueError, match="must be given"):
        sc.in_collision([0.0, 0.0])


# --------------------------------------------------------------------------- geometry
@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    bounce=st.booleans(),
    n=st.integers(1, 40),
)
def test_clearance_at_a_step_is_the_clearance_against_that_steps_discs(seed, bounce, n):
    rng = np.random.default_rng(seed)
    sc = _moving(
        _walker(start=(-2.5, rng.uniform(-2.5, 2.5)), velocity=rng.uniform(-1, 1, 2), bounce=bounce)
    )
    p = rng.uniform(-3.2, 3.2, (n, 2))
    k = rng.integers(0, 300, n)
    got = sc.clearance(p, k=k)
    hit = sc.in_collision(p, k=k)
    for i in range(n):
        discs = sc.obstacles_at(int(k[i]))
        d = np.hypot(*(p[i] - discs[:, :2]).T) - discs[:, 2]
        box = min(p[i, 0] + 3, 3 - p[i, 0], p[i, 1] + 3, 3 - p[i, 1])
        assert got[i] == pytest.approx(min(d.min(), box), abs=1e-12)
        assert hit[i] == (d.min() <= 0 or box < 0)
    # broadcasting: one position over many steps, and many rollouts over one step axis
    assert sc.clearance(p[0], k=k).shape == (n,)
    assert sc.clearance(np.broadcast_to(p, (3, n, 2)), k=k).shape == (3, n)


def test_a_static_scenario_ignores_k_and_keeps_its_fingerprint():
    sc = sim.course()
    p = np.zeros((4, 2))
    np.testing.assert_array_equal(sc.clearance(p, k=np.arange(4)), sc.clearance(p))
    assert sc.fingerprint() == "574c29de74b1e64c"  # the value before moving obstacles
    moved = _moving(_walker())
    assert moved.fingerprint() != sc.fingerprint()
    assert moved.fingerprint() != _moving(_walker(velocity=(0.41, 0.0))).fingerprint()
    assert moved.fingerprint() != _moving(_walker(radius=0.31)).fingerprint()


def test_metrics_use_the_obstacle_where_it_is():
    # a disc driving through where a standing robot is: a collision only while it passes
    sc = sim.course().replace(
        obstacles=np.zeros((0, 3)),
        x0=np.array([0.0, 0.0, 0.0]),
        steps=40,
        noise_std=(0.0, 0.0, 0.0),
        moving_obstacles=[_walker(start=(-2.0, 0.0), velocity=(0.4, 0.0), radius=0.3)],
    )
    result = sim.simulate(lambda k, x: np.zeros(2), sc, noise=False)
    centre_x = -2.0 + 0.2 * np.arange(41)
    inside = np.abs(centre_x) <= 0.3
    assert result.collisions == int(inside[1:].sum()) > 0
    np.testing.assert_allclose(result.clearances, np.minimum(np.abs(centre_x) - 0.3, 3.0))
    assert result.min_clearance == pytest.approx(-0.3)


# --------------------------------------------------------------------------- files
def test_the_issue_toml_form_loads_and_round_trips_exactly(tmp_path):
    text = """
[reference]
type = "lissajous"

[[moving_obstacles]]
radius = 0.3
[moving_obstacles.path]
type = "linear"
start = [-2.5, 0.0]
velocity = [0.2, 0.0]
bounce = false

[[moving_obstacles]]
radius = 0.25
[moving_obstacles.path]
type = "waypoints"
points = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0]]
speed = 0.3
closed = true
"""
    path = tmp_path / "m.toml"
    path.write_text(text)
    sc = sim.load_scenario(path)
    a, b = sc.moving_obstacles
    assert a.radius == 0.3 and a.path.start == (-2.5, 0.0) and a.path.velocity == (0.2, 0.0)
    assert b.radius == 0.25 and isinstance(b.path, sim.Waypoints) and b.path.closed
    first = sc.save(tmp_path / "first.toml")
    again = sim.load_scenario(first)
    assert again.fingerprint() == sc.fingerprint()
    second = again.save(tmp_path / "second.toml")
    assert first.read_text() == second.read_text()  # both named "m": the same text
    k = np.arange(sc.steps + 60)
    np.testing.assert_array_equal(again.obstacles_at(k), sc.obstacles_at(k))


_LINEAR = (
    'radius = 0.3\n[moving_obstacles.path]\ntype = "linear"\nstart = [-2.5, 0.0]\n'
    "velocity = [0.2, 0.0]"
)


@pytest.mark.parametrize(
    ("table", "words"),
    [
        (_LINEAR.replace("0.3", "-0.3", 1), "radius"),
        ('radius = 0.3\n[moving_obstacles.path]\ntype = "spiral"', "moving_obstacles[0].path.type"),
        (_LINEAR.replace("[-2.5, 0.0]", "[-2.5]"), "moving_obstacles[0].path.start"),
        (_LINEAR.replace("[-2.5, 0.0]", "[2.0, 0.1]"), "clear of x0"),
        (
            'radius = 0.3\n[moving_obstacles.path]\ntype = "linear"\nstart = [0.0, 0.0]',
            "needs velocity",
        ),
        (
            'radius = 0.3\nspeed = 1\n[moving_obstacles.path]\ntype = "linear"',
            "unknown key moving_obstacles[0].'speed'",
        ),
        ("radius = 0.3", "needs a path"),
    ],
)
def test_bad_files_name_the_file_key_and_value(tmp_path, table, words):
    path = tmp_path / "bad.toml"
    path.write_text(f'[reference]\ntype = "lissajous"\n\n[[moving_obstacles]]\n{table}\n')
    with pytest.raises(ValueError, match="bad.toml") as info:
        sim.load_scenario(path)
    assert words in str(info.value)


def test_a_callable_path_cannot_be_saved(tmp_path):
    sc = _moving(sim.MovingObstacle(0.2, lambda k: np.zeros((*np.shape(k), 2)) - 2.0))
    with pytest.raises(ValueError, match="cannot express moving_obstacles\\[0\\].path"):
        sc.save(tmp_path / "x.toml")
    assert not (tmp_path / "x.toml").exists()


# --------------------------------------------------------------------------- plots
def test_draw_scene_puts_the_disc_where_it_is_and_the_gif_moves_it(tmp_path):
    from matplotlib.figure import Figure

    sc = _moving(_walker(), steps=12)
    ax = Figure().add_subplot()
    artists = sim.plot.draw_scene(ax, sc, step=10)
    (disc, trail, ghost) = artists[0]
    np.testing.assert_allclose(disc.center, sc.obstacles_at(10)[-1, :2])
    np.testing.assert_allclose(ghost.center, sc.obstacles_at(0)[-1, :2])
    assert len(trail.get_xdata()) == 11
    assert sim.plot.draw_scene(Figure().add_subplot(), sim.course()) == []
    result = sim.simulate(lambda k, x: np.array([0.2, 0.0]), sc, seed=0)
    path = sim.plot.save_gif(result, tmp_path / "m.gif", stride=3)
    from PIL import Image

    with Image.open(path) as gif:
        frames = []
        for i in range(gif.n_frames):
            gif.seek(i)
            frames.append(np.asarray(gif.convert("RGB"), dtype=int))
    assert len(frames) == 5 and np.abs(frames[0] - frames[-1]).sum() > 0


@settings(max_examples=15, deadline=None)
@given(
    sx=st.floats(-2.5, 2.5),
    sy=st.floats(-2.5, 2.5),
    vx=st.floats(-1.0, 1.0),
    vy=st.floats(-1.0, 1.0),
    r=st.floats(0.05, 0.4),
    bounce=st.booleans(),
)
def test_any_linear_obstacle_round_trips_through_a_file_exactly(sx, sy, vx, vy, r, bounce):
    import tempfile
    from pathlib import Path

    if np.hypot(sx - 1.5, sy) <= r + 1e-9:
        return  # on x0: refused (tested above)
    sc = _moving(sim.MovingObstacle(r, sim.LinearPath((sx, sy), (vx, vy), bounce)))
    with tempfile.TemporaryDirectory() as folder:
        again = sim.load_scenario(sc.save(Path(folder) / "m.toml"))
    (a,) = again.moving_obstacles
    got = (a.radius, a.path.start, a.path.velocity, a.path.bounce)
    assert got == (r, (sx, sy), (vx, vy), bounce)
    assert again.fingerprint() == sc.fingerprint()
