"""Scenario validation, the course scenario and the free-space geometry."""

import numpy as np
import pytest

import sim


def test_course_is_the_scenario_of_the_seed():
    sc = sim.course()
    assert sc.dt == 0.5 and sc.steps == 240
    np.testing.assert_allclose(sc.x0, [1.5, 0.0, np.pi / 2])
    assert sc.v_range == (0.0, 1.0) and sc.w_range == (-1.0, 1.0)
    assert sc.noise_std == (0.04, 0.04, 0.004)
    np.testing.assert_allclose(sc.obstacles, [[-2, -2, 0.5], [1, 2, 0.5]])
    assert sc.bounds == (-3.0, 3.0, -3.0, 3.0)
    assert sc.period == 100
    assert isinstance(sc.reference, sim.Lissajous)


def test_course_geometry_matches_scenario_notes():
    sc = sim.course()
    ref = sc.references(np.arange(100))[:, :2]
    d1 = np.linalg.norm(ref - [-2, -2], axis=1)
    d2 = np.linalg.norm(ref - [1, 2], axis=1)
    assert np.count_nonzero(d1 <= 0.5) == 6
    assert d1.min() == pytest.approx(0.20, abs=0.01)
    assert d2.min() - 0.5 == pytest.approx(0.095, abs=0.005)


def test_clearance_and_collision_agree():
    sc = sim.course()
    pts = np.array([[-2.0, -2.0], [-2.0, -1.6], [0.0, 0.0], [3.5, 0.0], [2.9, 0.0], [1.0, 2.5]])
    np.testing.assert_allclose(
        sc.clearance(pts), [-0.5, -0.1, np.sqrt(5) - 0.5, -0.5, 0.1, 0.0], atol=1e-12
    )
    np.testing.assert_array_equal(sc.in_collision(pts), [True, True, False, True, False, True])
    assert sc.clearance(pts.reshape(2, 3, 2)).shape == (2, 3)


def test_frozen_and_replace_revalidates():
    sc = sim.course()
    with pytest.raises(AttributeError):
        sc.dt = 1.0
    doubled = sc.replace(noise_std=(0.08, 0.08, 0.008))
    assert doubled.noise_std == (0.08, 0.08, 0.008) and sc.noise_std == (0.04, 0.04, 0.004)
    with pytest.raises(ValueError, match="noise_std must be >= 0"):
        sc.replace(noise_std=(-0.1, 0.0, 0.0))


def test_fingerprint_changes_with_any_number():
    sc = sim.course()
    assert sc.fingerprint() == sim.course().fingerprint()
    others = [
        sc.replace(dt=0.4),
        sc.replace(obstacles=[[-2, -2, 0.6], [1, 2, 0.5]]),
        sc.replace(reference=sim.Lissajous(A=2.1)),
        sc.replace(noise_std=(0.04, 0.04, 0.005)),
    ]
    assert len({o.fingerprint() for o in others} | {sc.fingerprint()}) == 5


def test_accepts_any_reference_callable_and_no_obstacles():
    def still(k):
        k = np.asarray(k)
        return np.zeros((*k.shape, 3))

    sc = sim.Scenario(reference=still, obstacles=np.zeros((0, 3)), x0=[0.5, 0.0, 0.0], steps=5)
    assert sc.period is None
    assert sc.clearance([0.0, 0.0]) == pytest.approx(3.0)
    assert len(sc.fingerprint()) == 16


GOOD = dict(reference=sim.Lissajous(), obstacles=[[-2, -2, 0.5]], x0=[1.5, 0.0, 0.0])


@pytest.mark.parametrize(
    "change, match",
    [
        ({"obstacles": [[0, 0]]}, r"obstacles must be an array of shape \(n, 3\)"),
        ({"obstacles": [[0, 0, np.inf]]}, "obstacles must be finite"),
        ({"obstacles": [[0, 2, 0.0]]}, r"obstacles radius must be > 0, got radii \[0.0\]"),
        ({"x0": [0, 0]}, r"x0 must be an array of shape \(3,\)"),
        ({"x0": [0, np.nan, 0]}, "x0 must be finite"),
        ({"x0": [-2.1, -2.0, 0]}, "x0 must lie outside the obstacles"),
        ({"x0": [3.5, 0.0, 0]}, "x0 must lie inside bounds"),
        ({"dt": 0}, "dt must be a finite number > 0, got 0"),
        ({"dt": float("nan")}, "dt must be a finite number > 0"),
        ({"steps": 0}, r"steps must be an int in \[1, 1000000\], got 0"),
        ({"steps": 2.5}, r"steps must be an int in \[1, 1000000\], got 2.5"),
        ({"noise_std": (0.1, -0.1, 0.0)}, r"noise_std must be >= 0 \(standard deviations\)"),
        ({"noise_std": (0.1, 0.1)}, r"noise_std must be an array of shape \(3,\)"),
        ({"v_range": (1.0, 0.0)}, "v_range must be \\(low, high\\) with low < high"),
        ({"w_range": (1.0, 1.0)}, "w_range must be \\(low, high\\) with low < high"),
        (
            {"bounds": (3, -3, -3, 3)},
            "bounds must be \\(xmin, xmax, ymin, ymax\\) with xmin < xmax",
        ),
        ({"reference": 3}, "reference must be callable, got 3"),
        (
            {"reference": lambda k: np.zeros(2)},
            r"reference\(k\) for an array k of 305 steps must return shape \(305, 3\)",
        ),
    ],
)
def test_scenario_validation_errors(change, match):
    with pytest.raises(ValueError, match=match):
        sim.Scenario(**{**GOOD, **change})
