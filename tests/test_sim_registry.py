"""The scenario registry: make/list/register and the built-in scenarios."""

import argparse
import importlib.util
from pathlib import Path

import numpy as np
import pytest

import mpc
import sim
from sim.lab import cli
from sim.scenarios import registry

BUILT_INS = [
    "circle",
    "course",
    "course-noise2x",
    "lemniscate",
    "narrow-gap",
    "slalom",
    "waypoints-lab",
]


@pytest.fixture
def private_registry(monkeypatch):
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))


def test_built_ins_are_listed_and_named():
    assert set(BUILT_INS) <= set(sim.list_scenarios())
    assert sim.list_scenarios() == sorted(sim.list_scenarios())
    for name in BUILT_INS:
        scenario = sim.make_scenario(name)
        assert isinstance(scenario, sim.Scenario) and scenario.name == name
        assert scenario.clearance(scenario.x0[:2]) > 0.3


def test_course_is_exactly_sim_course():
    assert sim.make_scenario("course").fingerprint() == sim.course().fingerprint()
    doubled = sim.make_scenario("course-noise2x")
    assert doubled.noise_std == (0.08, 0.08, 0.008)
    assert (
        doubled.fingerprint() == sim.course().replace(noise_std=(0.08, 0.08, 0.008)).fingerprint()
    )


def test_circle_and_lemniscate_keep_the_benchmark_numbers():
    circle = sim.make_scenario("circle")
    assert isinstance(circle.reference, sim.Circle) and circle.period == 100
    np.testing.assert_allclose(
        circle.obstacles, [[1.0, np.sqrt(3.0), 0.4], [-1.8793852, -0.6840403, 0.3]], atol=1e-7
    )
    np.testing.assert_allclose(circle.x0, [1.5, 0.0, np.pi / 2])
    lem = sim.make_scenario("lemniscate")
    assert isinstance(lem.reference, sim.Lemniscate) and lem.period == 120
    assert lem.reference.A == 2.5
    lobe = lem.reference(15)[:2]
    np.testing.assert_allclose(lem.obstacles, [[0.0, 0.0, 0.25], [*lobe, 0.3]])
    np.testing.assert_allclose(lem.x0, [2.2, 0.0, np.pi / 2])


def test_overrides_are_validated_fields():
    short = sim.make_scenario("slalom", steps=50, noise_std=(0.0, 0.0, 0.0))
    assert short.steps == 50 and short.noise_std == (0.0, 0.0, 0.0) and short.name == "slalom"
    assert sim.make_scenario("course", name="mine").name == "mine"
    with pytest.raises(ValueError, match=r"unknown scenario field\(s\) \['stepz'\]"):
        sim.make_scenario("course", stepz=3)
    with pytest.raises(ValueError, match=r"steps must be an int in \[1, "):
        sim.make_scenario("course", steps=0)


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown scenario 'cours'; registered: circle, course"):
        sim.make_scenario("cours")
    with pytest.raises(TypeError, match="scenario name must be a str or a path"):
        sim.make_scenario(3)


def test_register_and_make(private_registry):
    sim.register_scenario("my-lab_2.0", lambda: sim.course().replace(steps=10))
    assert "my-lab_2.0" in sim.list_scenarios()
    made = sim.make_scenario("my-lab_2.0")
    assert made.steps == 10 and made.name == "my-lab_2.0"
    assert sim.make_scenario("my-lab_2.0") is not made  # a fresh scenario each time
    with pytest.raises(ValueError, match="scenario 'my-lab_2.0' is already registered"):
        sim.register_scenario("my-lab_2.0", sim.course)
    with pytest.raises(ValueError, match="scenario 'course' is already registered"):
        sim.register_scenario("course", sim.course)


@pytest.mark.parametrize("name", ["", "-lead", "has space", "a/b", "x.toml", 7, None])
def test_bad_names(private_registry, name):
    with pytest.raises(ValueError, match="scenario name must be"):
        sim.register_scenario(name, sim.course)


def test_bad_factories(private_registry):
    with pytest.raises(TypeError, match="factory must be callable"):
        sim.register_scenario("nope", 3)
    sim.register_scenario("not-a-scenario", lambda: "course")
    with pytest.raises(TypeError, match="must return a sim.Scenario, got str"):
        sim.make_scenario("not-a-scenario")


def _side_of_path(scenario, points):
    """+1 left of the reference, -1 right, at the nearest point of one period."""
    ref = scenario.references(np.arange(scenario.period))
    sides, order = [], []
    for p in points:
        k = int(np.argmin(np.linalg.norm(ref[:, :2] - p, axis=1)))
        tangent = np.array([np.cos(ref[k, 2]), np.sin(ref[k, 2])])
        d = p - ref[k, :2]
        sides.append(np.sign(tangent[0] * d[1] - tangent[1] * d[0]))
        order.append(k)
    return np.array(sides)[np.argsort(order)]


def test_slalom_weaves_between_poles_on_alternating_sides():
    sc = sim.make_scenario("slalom")
    assert sc.period is not None and len(sc.obstacles) >= 4
    sides = _side_of_path(sc, sc.obstacles[:, :2])
    assert np.all(sides[1:] == -sides[:-1]) and sides[0] == -sides[-1]
    ref = sc.references(np.arange(sc.period))
    assert sc.clearance(ref[:, :2]).min() > 0.05  # the reference itself is free


def test_narrow_gap_is_about_three_back_offs_wide():
    sc = sim.make_scenario("narrow-gap")
    assert sc.period is not None and len(sc.obstacles) == 2
    (x1, y1, r1), (x2, y2, r2) = sc.obstacles
    width = np.hypot(x2 - x1, y2 - y1) - r1 - r2
    backoff = mpc.CEC(sc).margins.max()
    assert 2.5 <= width / backoff <= 3.5  # "about three": 2.6 with today's back-off
    # the path runs through the passage: it crosses the segment between the centres
    ref = sc.references(np.arange(sc.period + 1))[:, :2]
    mid = 0.5 * (sc.obstacles[0, :2] + sc.obstacles[1, :2])
    assert np.linalg.norm(ref - mid, axis=1).min() < 0.1


def test_waypoints_lab_is_a_waypoint_path_in_a_room():
    sc = sim.make_scenario("waypoints-lab")
    assert isinstance(sc.reference, sim.Waypoints) and sc.reference.closed
    assert len(sc.obstacles) >= 3 and sc.bounds != sim.course().bounds


@pytest.mark.parametrize("name", BUILT_INS)
def test_cec_runs_every_built_in_safely(name):
    sc = sim.make_scenario(name)
    result = sim.simulate(mpc.CEC(sc), sc, seed=0)
    assert result.collisions == 0
    assert result.error_trans < 2.0 * sc.steps * 0.25


# ------------------------------------------------------------------ --scenario in scripts

ROOT = Path(__file__).resolve().parents[1]


def _load_script(relative: str):
    spec = importlib.util.spec_from_file_location(f"script_{Path(relative).stem}", ROOT / relative)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_scenario_argument_default_listing_and_errors(capsys):
    parser = argparse.ArgumentParser(prog="x")
    parser.add_argument("--steps", type=int, default=None)
    cli.add_scenario_argument(parser)
    args = parser.parse_args([])
    assert cli.scenario_from_args(args).fingerprint() == sim.course().fingerprint()
    args = parser.parse_args(["--scenario", "slalom", "--steps", "12"])
    made = cli.scenario_from_args(args)
    assert made.name == "slalom" and made.steps == 12
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["--list-scenarios"])
    assert info.value.code == 0
    listing = capsys.readouterr().out
    assert all(name in listing for name in BUILT_INS)
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["--scenario", "nope"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "argument --scenario: unknown scenario 'nope'; registered: circle" in err
    with pytest.raises(SystemExit):
        parser.parse_args(["--scenario", str(ROOT / "missing.toml")])
    assert "does not exist" in capsys.readouterr().err


def test_track_runs_a_hand_written_file_and_gpi_on_an_open_path(capsys, tmp_path, monkeypatch):
    track = _load_script("examples/track.py")
    hand = str(ROOT / "examples" / "scenarios" / "my-circle.toml")
    assert track.main(["--scenario", hand, "--solver", "sqp", "--steps", "30"]) == 0
    out = capsys.readouterr().out
    assert "Scenario: my-circle (30 steps" in out and "Final error_trans" in out
    assert "Collisions: 0" in out
    # an open path: the GPI is solved by finite-horizon backward induction
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(tmp_path))
    open_path = str(ROOT / "examples" / "scenarios" / "corridor-open.toml")
    args = ["--scenario", open_path, "--solver", "gpi", "--steps", "30"]
    assert cli.run_main(track.main, args) == 0
    out = capsys.readouterr().out
    assert "Collisions: 0" in out and "Final error_trans" in out


def test_bench_gpi_refuses_an_open_path(capsys):
    bench = _load_script("benchmarks/bench_gpi.py")
    open_path = str(ROOT / "examples" / "scenarios" / "corridor-open.toml")
    assert cli.run_main(bench.main, ["--closed-loop", "--scenario", open_path]) == 2
    assert "needs a scenario with a periodic reference" in capsys.readouterr().err
