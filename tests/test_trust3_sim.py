"""Trust defects of sim (round 3): negative zeros in a scenario's numbers, the path of
Scenario.save, unknown fields in Scenario.replace, the folder of sim.plot.save_gif and the
message for repeated waypoints."""

from __future__ import annotations

import math
import os
import re
import struct
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim

COURSE = sim.course()


# --- 1. negative zero ----------------------------------------------------------------------
def _negative_zero(x: float) -> bool:
    return x == 0.0 and math.copysign(1.0, x) < 0


def _bits(values) -> bytes:
    return np.ascontiguousarray(np.asarray(values, dtype=float)).tobytes()


def _numbers_of(scenario: sim.Scenario) -> list[float]:
    """Every number a scenario stores: its fields, its reference's and its moving paths'."""
    out = [*scenario.x0, *scenario.obstacles.ravel(), scenario.dt, *scenario.noise_std]
    out += [*scenario.v_range, *scenario.w_range, *scenario.bounds]
    ref = scenario.reference
    for name in ("center", "points"):
        if hasattr(ref, name):
            out += np.asarray(getattr(ref, name), dtype=float).ravel().tolist()
    if hasattr(ref, "delta"):
        out.append(ref.delta)
    for obstacle in scenario.moving_obstacles:
        path = obstacle.path
        out.append(obstacle.radius)
        if isinstance(path, sim.LinearPath):
            out += [*path.start, *path.velocity]
        else:
            out += path.points.ravel().tolist()
    return [float(v) for v in out]


#: The slots of :func:`_scenario` that hold a zero, each given as 0.0 or -0.0.
SLOTS = 12


def _scenario(kind: str, zeros: list[float]) -> sim.Scenario:
    """A scenario of reference ``kind`` with a zero (``zeros[i]``, 0.0 or -0.0) in every
    kind of field: x0, obstacles, noise, limits, bounds, reference, both moving paths."""
    z = zeros
    references = {
        "lissajous": lambda: sim.Lissajous(center=(z[0], z[1]), delta=z[2]),
        "circle": lambda: sim.Circle(center=(z[0], z[1])),
        "lemniscate": lambda: sim.Lemniscate(center=(z[0], z[1])),
        "waypoints": lambda: sim.Waypoints(
            [[z[0], -1.0], [1.0, z[1]], [z[2], 1.0], [-1.0, 0.0]], speed=0.3
        ),
    }
    moving = (
        sim.MovingObstacle(0.3, sim.LinearPath(start=(-2.5, z[3]), velocity=(0.2, z[4]))),
        sim.MovingObstacle(
            0.2, sim.Waypoints([[z[5], 2.5], [1.0, 2.5], [0.5, 2.8]], speed=0.2, closed=False)
        ),
    )
    return sim.Scenario(
        reference=references[kind](),
        obstacles=[[-2.0, -2.0, 0.5], [1.0, 2.0, 0.5], [z[6], -2.0, 0.3]],
        x0=(1.5, z[7], z[8]),
        steps=12,
        noise_std=(0.04, z[9], 0.004),
        v_range=(z[10], 1.0),
        w_range=(-1.0, 1.0),
        bounds=(-3.0, 3.0, z[11], 3.0),  # x0 and the moving discs start on its edge y = 0
        moving_obstacles=moving,
        name="zeros",
    )


def _saved_text(scenario: sim.Scenario) -> str:
    with tempfile.TemporaryDirectory() as folder:
        path = scenario.save(Path(folder) / "s.toml")
        return path.read_text(encoding="utf-8")


@settings(max_examples=25, deadline=None)
@given(
    kind=st.sampled_from(["lissajous", "circle", "lemniscate", "waypoints"]),
    negated=st.lists(st.booleans(), min_size=SLOTS, max_size=SLOTS),
)
def test_a_scenario_built_with_negative_zeros_is_the_one_built_with_zeros(kind, negated):
    zeros = [-0.0 if n else 0.0 for n in negated]
    signed, plain = _scenario(kind, zeros), _scenario(kind, [0.0] * SLOTS)
    assert not any(map(_negative_zero, _numbers_of(signed)))
    assert _bits(_numbers_of(signed)) == _bits(_numbers_of(plain))
    assert signed.fingerprint() == plain.fingerprint()
    text = _saved_text(signed)
    assert text == _saved_text(plain)
    assert not re.search(r"-0\.0(?![0-9])", text)
    k = np.arange(signed.steps + 1)
    assert _bits(signed.references(k)) == _bits(plain.references(k))
    assert _bits(signed.obstacles_at(k)) == _bits(plain.obstacles_at(k))
    runs = [sim.simulate(sim.PController(sc), sc, seed=3) for sc in (signed, plain)]
    assert _bits(runs[0].states) == _bits(runs[1].states)


def test_the_reported_negative_zeros_give_the_zero_fingerprints():
    signed = COURSE.replace(noise_std=(-0.0, -0.0, -0.0))
    assert signed.noise_std == (0.0, 0.0, 0.0)
    assert not any(map(_negative_zero, signed.noise_std))
    assert signed.fingerprint() == COURSE.replace(noise_std=(0.0, 0.0, 0.0)).fingerprint()
    random_signed = sim.random_scenario(17, noise_scale=-0.0)
    random_plain = sim.random_scenario(17, noise_scale=0.0)
    assert not any(map(_negative_zero, random_signed.noise_std))
    assert random_signed.fingerprint() == random_plain.fingerprint()
    assert random_signed.name == random_plain.name
    assert _saved_text(random_signed) == _saved_text(random_plain)


def test_a_file_with_negative_zeros_loads_as_the_one_with_zeros(tmp_path):
    base = COURSE.replace(x0=(1.5, 0.0, 0.0), v_range=(0.0, 1.0))
    text = _saved_text(base)
    assert "x0 = [1.5, 0.0, 0.0]" in text
    signed = text.replace("x0 = [1.5, 0.0, 0.0]", "x0 = [1.5, -0.0, -0.0]")
    signed = signed.replace("v_range = [0.0, 1.0]", "v_range = [-0.0, 1.0]")
    signed = signed.replace("center = [0.0, 0.0]", "center = [-0.0, -0.0]")
    assert signed.count("-0.0") == 5
    (tmp_path / "signed.toml").write_text(signed, encoding="utf-8")
    loaded = sim.load_scenario(tmp_path / "signed.toml")
    assert not any(map(_negative_zero, _numbers_of(loaded)))
    assert loaded.fingerprint() == base.fingerprint()
    assert _saved_text(loaded) == text


@settings(max_examples=25, deadline=None)
@given(
    noise=st.lists(
        st.floats(0.0, 1.0, allow_subnormal=True) | st.just(-0.0), min_size=3, max_size=3
    ),
    heading=st.floats(-3.0, 3.0, allow_subnormal=True) | st.just(-0.0),
)
def test_every_value_but_a_negative_zero_is_stored_bit_for_bit(noise, heading):
    sc = COURSE.replace(noise_std=tuple(noise), x0=(1.5, 0.0, heading))
    for given_value, stored in [*zip(noise, sc.noise_std), (heading, sc.x0[2])]:
        expected = 0.0 if given_value == 0.0 else given_value
        assert struct.pack("<d", stored) == struct.pack("<d", expected)


# --- 2. Scenario.save's path ---------------------------------------------------------------
@pytest.mark.parametrize("path", [5, None, 1.5, b"course.toml", ["course.toml"]])
def test_save_refuses_a_path_of_the_wrong_type_as_load_scenario_does(path):
    with pytest.raises(TypeError) as loading:
        sim.load_scenario(path)
    with pytest.raises(TypeError, match="path must be a str or a path-like object") as saving:
        COURSE.save(path)
    assert str(saving.value) == str(loading.value)


def test_save_still_takes_a_str_and_a_path(tmp_path):
    for path in (str(tmp_path / "a.toml"), tmp_path / "b.toml"):
        written = COURSE.save(path)
        assert written == Path(path)
        assert sim.load_scenario(written).fingerprint() == COURSE.fingerprint()


# --- 3. Scenario.replace's unknown fields --------------------------------------------------
def _known_fields(message: str) -> str:
    return message.split("known: ", 1)[1]


def test_replace_names_an_unknown_field_as_make_scenario_does():
    with pytest.raises(ValueError, match=r"unknown scenario field\(s\) \['foo'\]") as made:
        sim.make_scenario("course", foo=1)
    with pytest.raises(ValueError, match=r"unknown scenario field\(s\) \['foo'\]") as replaced:
        COURSE.replace(foo=1)
    assert isinstance(replaced.value, TypeError)  # what an unknown keyword raised before
    assert "Scenario.replace" in str(replaced.value)
    assert _known_fields(str(replaced.value)) == _known_fields(str(made.value))
    for field in ("reference", "noise_std", "moving_obstacles"):
        assert repr(field) in _known_fields(str(replaced.value))


@settings(max_examples=25, deadline=None)
@given(
    names=st.lists(
        st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12), min_size=1, max_size=4
    )
)
def test_replace_names_exactly_the_unknown_fields(names):
    known = set(sim.Scenario.__dataclass_fields__)
    unknown = sorted(set(names) - known)
    changes = {name: getattr(COURSE, name) if name in known else 1 for name in names}
    if not unknown:
        assert COURSE.replace(**changes).fingerprint() == COURSE.fingerprint()
        return
    with pytest.raises(ValueError) as info:
        COURSE.replace(**changes)
    assert f"unknown scenario field(s) {unknown!r} in " in str(info.value)


# --- 4. sim.plot.save_gif's folder ---------------------------------------------------------
def test_save_gif_checks_its_path_before_drawing(tmp_path, monkeypatch):
    import sim.lab.plot as plot

    sc = COURSE.replace(steps=4)
    result = sim.simulate(sim.PController(sc), sc, seed=0)

    def no_drawing(*args, **kwargs):
        raise AssertionError("save_gif drew before checking its path")

    (tmp_path / "a-folder.gif").mkdir()
    (tmp_path / "a-file").write_text("x")
    bad = {
        tmp_path / "missing" / "run.gif": "does not exist",
        tmp_path / "a-folder.gif": "a folder",
        tmp_path / "a-file" / "run.gif": "cannot write the animation",
    }
    if sys.platform.startswith("linux") and os.path.isdir("/proc"):
        bad[Path("/proc/x/a.gif")] = "the folder '/proc/x' does not exist"
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "pipe.gif")
        bad[tmp_path / "pipe.gif"] = "a FIFO"
    before = sorted(os.listdir(tmp_path))
    with monkeypatch.context() as patch:
        patch.setattr(plot, "draw_scene", no_drawing)
        for path, reason in bad.items():
            with pytest.raises(ValueError, match=re.escape(reason)) as info:
                plot.save_gif(result, path)
            assert repr(str(path)) in str(info.value)  # names the file
        for path in (5, None, b"run.gif"):
            with pytest.raises(TypeError, match="path must be a str or a path-like object"):
                plot.save_gif(result, path)
        with pytest.raises(ValueError, match="must end in .gif"):
            plot.save_gif(result, tmp_path / "run.png")
    assert sorted(os.listdir(tmp_path)) == before  # nothing created
    (tmp_path / "old.gif").write_text("not a gif yet")
    written = plot.save_gif(result, tmp_path / "old.gif", stride=2)
    from PIL import Image

    with Image.open(written) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == len(range(0, len(result.states), 2))


# --- 5. the message for repeated waypoints -------------------------------------------------
@pytest.mark.parametrize(
    ("points", "closed", "i", "value"),
    [
        ([(1, 1), (1, 1), (1, 1)], True, 0, [1.0, 1.0]),  # the report
        ([(1, 1), (1, 1), (1, 1)], False, 0, [1.0, 1.0]),
        ([(1, 1), (1, 1), (1, 1), (1, 1)], True, 0, [1.0, 1.0]),
        ([(0, 0), (0, 0), (1, 0), (0, 1), (0, 0), (0, 0)], True, 0, [0.0, 0.0]),
        ([(0, 0), (1, 0), (1, 0), (0, 1), (0, 0), (0, 0)], True, 1, [1.0, 0.0]),
    ],
)
def test_repeated_points_are_named_by_index_not_as_the_closing_point(points, closed, i, value):
    with pytest.raises(ValueError, match="must not repeat consecutively") as info:
        sim.Waypoints(points, speed=0.5, dt=0.5, closed=closed)
    assert f"points[{i}] == points[{i + 1}] == {value}" in str(info.value)
    assert "closing point" not in str(info.value)


def test_the_closing_point_twice_is_named_with_its_indices():
    with pytest.raises(ValueError, match="closing point") as info:
        sim.Waypoints([[0, 0], [1, 0], [0, 1], [0, 0], [0, 0]])
    assert r"points[3] == points[4] == points[0]" in str(info.value)


SQUARE = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [-1.0, 1.0]]


@settings(max_examples=25, deadline=None)
@given(
    i=st.integers(0, len(SQUARE) - 1),
    closed=st.booleans(),
    closing=st.booleans(),
)
def test_the_first_consecutive_repeat_is_named(i, closed, closing):
    points = [*SQUARE[: i + 1], SQUARE[i], *SQUARE[i + 1 :]]  # points[i] repeated
    if closing:
        points.append(points[0])  # a closed path may repeat its first point at the end
    with pytest.raises(ValueError, match="must not repeat consecutively") as info:
        sim.Waypoints(points, speed=0.5, dt=0.5, closed=closed)
    message = str(info.value)
    assert f"points[{i}] == points[{i + 1}] == {SQUARE[i]}" in message
    assert "closing point" not in message
