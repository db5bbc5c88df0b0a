"""TOML scenario files: exact round trips, defaults, and clear errors for bad files."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import sim

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "scenarios"


def _same(a: sim.Scenario, b: sim.Scenario) -> None:
    """Every field equal, bit for bit, and the reference equal over two periods."""
    assert type(a.reference) is type(b.reference)
    assert repr(a.reference) == repr(b.reference)
    for name in ("dt", "steps", "noise_std", "v_range", "w_range", "bounds", "name"):
        assert getattr(a, name) == getattr(b, name), name
    np.testing.assert_array_equal(a.obstacles, b.obstacles)
    np.testing.assert_array_equal(a.x0, b.x0)
    k = np.arange(-5, 2 * (a.period or a.steps) + 5)
    np.testing.assert_array_equal(a.references(k), b.references(k))
    assert a.fingerprint() == b.fingerprint()


@pytest.mark.parametrize("name", sim.list_scenarios())
def test_built_ins_round_trip_exactly(tmp_path, name):
    scenario = sim.make_scenario(name)
    path = scenario.save(tmp_path / f"{name}.toml")
    _same(scenario, sim.load_scenario(path))
    _same(scenario, sim.make_scenario(str(path)))


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=True)
small = st.floats(1e-3, 10.0, allow_nan=False)


@st.composite
def scenarios(draw):
    dt = draw(st.floats(0.05, 2.0))
    kind = draw(st.sampled_from(["lissajous", "circle", "lemniscate", "waypoints"]))
    center = (draw(finite), draw(finite))
    period = draw(st.integers(2, 500))
    if kind == "lissajous":
        ref = sim.Lissajous(
            A=draw(small), B=draw(small), period=period, ratio=draw(st.integers(1, 5)),
            delta=draw(finite), center=center,
        )  # fmt: skip
    elif kind == "circle":
        ref = sim.Circle(
            radius=draw(small), period=period, center=center, clockwise=draw(st.booleans()),
        )  # fmt: skip
    elif kind == "lemniscate":
        ref = sim.Lemniscate(A=draw(small), period=period, center=center)
    else:
        n = draw(st.integers(3, 8))
        angles = np.sort(draw(st.lists(st.floats(0, 6.2), min_size=n, max_size=n, unique=True)))
        radii = np.array(draw(st.lists(st.floats(0.5, 3.0), min_size=n, max_size=n)))
        points = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
        if len(np.unique(np.round(points, 6), axis=0)) < 3:
            points = np.array([[0.0, 0.0], [1.0, 0.0], [0.3, 0.9]])
        speed, closed = draw(st.floats(0.01, 0.2)), draw(st.booleans())
        try:
            ref = sim.Waypoints(points, speed=speed, dt=dt, closed=closed)
        except ValueError as exc:  # a path that doubles back or has points closer than
            # WAYPOINT_MIN_GAP (angles drawn 1e-9 apart): refused input, not a scenario
            assume("double back" not in str(exc) and "apart" not in str(exc))
            raise
    lo_x, lo_y = draw(finite), draw(finite)
    bounds = (lo_x, lo_x + draw(small), lo_y, lo_y + draw(small))
    x0 = [
        draw(st.floats(bounds[0], bounds[1])),
        draw(st.floats(bounds[2], bounds[3])),
        draw(finite),
    ]
    n_obs = draw(st.integers(0, 4))
    obstacles = [
        [x0[0] + draw(st.floats(1.0, 5.0)), x0[1] + draw(finite), draw(st.floats(0.01, 0.99))]
        for _ in range(n_obs)
    ]
    v_hi = draw(st.floats(1.0, 5.0))
    return sim.Scenario(
        reference=ref,
        obstacles=obstacles,
        x0=x0,
        dt=dt,
        steps=draw(st.integers(1, 1000)),
        noise_std=(draw(st.floats(0, 1)), draw(st.floats(0, 1)), draw(st.floats(0, 1))),
        v_range=(draw(st.floats(-1.0, 0.5)), v_hi),
        w_range=(-draw(small), draw(small)),
        bounds=bounds,
        name=draw(st.text(st.characters(exclude_categories=("Cs",)), max_size=12)),
    )


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(scenario=scenarios())
def test_any_scenario_round_trips_exactly(tmp_path, scenario):
    path = scenario.save(tmp_path / "s.toml")
    _same(scenario, sim.load_scenario(path))


def test_hand_written_example_follows_the_issue_format():
    sc = sim.load_scenario(EXAMPLES / "my-circle.toml")
    assert isinstance(sc.reference, sim.Circle) and sc.period == 80
    assert sc.reference.radius == 2.0 and not sc.reference.clockwise
    np.testing.assert_array_equal(sc.obstacles, [[-2.0, -2.0, 0.5], [1.0, 2.0, 0.5]])
    np.testing.assert_array_equal(sc.x0, [1.5, 0.0, np.pi / 2])
    assert sc.name == "my-circle"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_every_example_file_loads(path):
    sc = sim.make_scenario(path)
    assert sc.clearance(sc.x0[:2]) > 0


def test_omitted_keys_take_the_defaults(tmp_path):
    path = tmp_path / "minimal.toml"
    path.write_text('[reference]\ntype = "lemniscate"\n')
    sc = sim.load_scenario(path)
    default = sim.Scenario(reference=sim.Lemniscate(), obstacles=[], x0=sim.Lemniscate()(0))
    _same(default.replace(name="minimal"), sc)
    np.testing.assert_array_equal(sc.x0, sim.Lemniscate()(0))
    assert len(sc.obstacles) == 0 and sc.steps == 240 and sc.noise_std == (0.04, 0.04, 0.004)


def test_reference_takes_the_scenario_dt(tmp_path):
    path = tmp_path / "w.toml"
    path.write_text(
        'dt = 0.25\n[reference]\ntype = "waypoints"\npoints = [[0, 0], [2, 0], [1, 1.5]]\n'
    )
    sc = sim.load_scenario(path)
    assert sc.reference.dt == 0.25 and sc.reference.closed and sc.reference.speed == 0.5


def test_open_waypoints_file_is_not_periodic():
    sc = sim.make_scenario(EXAMPLES / "corridor-open.toml")
    assert sc.period is None and not sc.reference.closed


def test_make_scenario_overrides_a_file(tmp_path):
    path = sim.course().save(tmp_path / "c.toml")
    assert sim.make_scenario(path, steps=7).steps == 7


BAD = [
    ("dt = 0.5\n", "missing the \\[reference\\] table"),
    ("[reference]\nradius = 2.0\n", "\\[reference\\] needs a type"),
    ('[reference]\ntype = "spiral"\n', "reference.type must be one of 'lissajous'.*got 'spiral'"),
    ('reference = "circle"\n', "reference must be a table \\[reference\\], got 'circle'"),
    ('stepz = 3\n[reference]\ntype = "circle"\n', "unknown key 'stepz' = 3; known keys: name"),
    ('[reference]\ntype = "circle"\nradiuss = 2\n', "unknown key reference.'radiuss' = 2"),
    ('[reference]\ntype = "circle"\nA = 2\n', "unknown key reference.'A' = 2"),
    ('[extra]\na = 1\n[reference]\ntype = "circle"\n', "unknown key 'extra' = \\{'a': 1\\}"),
    ('steps = 240.0\n[reference]\ntype = "circle"\n', "steps must be an integer, got 240.0"),
    ('steps = "240"\n[reference]\ntype = "circle"\n', "steps must be an integer, got '240'"),
    ('steps = 0\n[reference]\ntype = "circle"\n', r"steps must be an int in \[1, 1000000\], got 0"),
    ('dt = true\n[reference]\ntype = "circle"\n', "dt must be a number, got True"),
    ('dt = -1\n[reference]\ntype = "circle"\n', "dt must be a finite number > 0, got -1"),
    ('dt = nan\n[reference]\ntype = "circle"\n', "dt must be a finite number > 0"),
    ('x0 = [1, 2]\n[reference]\ntype = "circle"\n',
     "x0 must be a list of 3 numbers, got \\[1, 2\\]"),
    ('x0 = [0, 0, "a"]\n[reference]\ntype = "circle"\n', "x0 must be a list of 3 numbers"),
    ('x0 = [0.0, 2.0, 0]\nobstacles = [[0, 2, 0.5]]\n[reference]\ntype = "circle"\n',
     "x0 must lie outside the obstacles"),
    ('obstacles = [[0, 2]]\n[reference]\ntype = "circle"\n',
     "obstacles must be a list of \\[3 numbers\\] rows, got \\[\\[0, 2\\]\\]"),
    ('obstacles = [[0, 2, -1]]\n[reference]\ntype = "circle"\n', "obstacles radius must be > 0"),
    ('noise_std = [0.1, -0.1, 0]\n[reference]\ntype = "circle"\n', "noise_std must be >= 0"),
    ('v_range = [1, 0]\n[reference]\ntype = "circle"\n', "v_range must be \\(low, high\\)"),
    ('steps = 1e999\n[reference]\ntype = "circle"\n', "steps must be an integer, got inf"),
    ('dt = 99999999999999999999999999999999999999999\n[reference]\ntype = "circle"\n',
     "dt must be at most MAGNITUDE_LIMIT"),  # a finite float (1e41), beyond the limit
    ('[reference]\ntype = "circle"\nradius = -2\n', "radius must be a finite number > 0, got -2"),
    ('[reference]\ntype = "circle"\nperiod = 1.5\n', "reference.period must be an integer"),
    ('[reference]\ntype = "circle"\nclockwise = 1\n', "reference.clockwise must be true or false"),
    ('[reference]\ntype = "circle"\ncenter = [0]\n', "reference.center must be a list of 2"),
    ('[reference]\ntype = "waypoints"\npoints = [[0, 0], [1, 0]]\n', "at least 3 distinct points"),
    ('[reference]\ntype = "waypoints"\npoints = [[0, 0], [1, 0], [0, 1]]\nspeed = 2.0\n',
     "reference speed must be <= v_range\\[1\\] = 1.0"),
    ('[reference]\ntype = "waypoints"\npoints = [[0, 0], [1, 0], [1, 0], [0, 1]]\n',
     "points must not repeat consecutively"),
    ('[reference]\ntype = "waypoints"\npoints = [[0, 0], [1, 0], [0, inf]]\n',
     "points must be finite"),
    ("[reference\ntype = 'circle'\n", "not valid TOML"),
    ("a = = 1\n", "not valid TOML"),
]  # fmt: skip


@pytest.mark.parametrize("text, match", BAD)
def test_bad_files_are_value_errors_naming_file_key_value(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    if match is None:
        sim.load_scenario(path)
        return
    with pytest.raises(ValueError, match=match) as info:
        sim.load_scenario(path)
    assert str(path) in str(info.value)


def test_missing_or_binary_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        sim.load_scenario(tmp_path / "none.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ValueError, match="not a UTF-8 text file"):
        sim.load_scenario(binary)


def test_save_refuses_a_reference_the_format_cannot_express(tmp_path):
    def still(k):
        return np.zeros((*np.shape(k), 3))

    sc = sim.Scenario(reference=still, obstacles=[], x0=[0.5, 0, 0])
    target = tmp_path / "x.toml"
    with pytest.raises(ValueError, match="cannot express the reference"):
        sc.save(target)
    assert not target.exists()

    class MyCircle(sim.Circle):
        pass

    with pytest.raises(ValueError, match="type MyCircle"):
        sim.course().replace(reference=MyCircle()).save(target)


def test_names_are_escaped_and_unwritable_text_refused(tmp_path):
    sc = sim.course().replace(name='lab "A"\\b\n\tü')
    _same(sc, sim.load_scenario(sc.save(tmp_path / "n.toml")))
    with pytest.raises(ValueError, match="lone surrogate"):
        sim.course().replace(name="\ud800").save(tmp_path / "s.toml")
    assert not (tmp_path / "s.toml").exists()
