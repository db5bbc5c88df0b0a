"""The unicycle model, its Jacobians and the reference curves."""

import math

import numpy as np
import pytest

import sim


def test_step_matches_hand_computed_values():
    x = np.array([1.0, 2.0, np.pi / 3])
    u = np.array([0.8, -0.4])
    nxt = sim.step(x, u, 0.5)
    expected = [1.0 + 0.5 * 0.8 * 0.5, 2.0 + 0.5 * 0.8 * math.sqrt(3) / 2, np.pi / 3 - 0.2]
    np.testing.assert_allclose(nxt, expected, atol=1e-15)


def test_step_adds_noise_sample_and_wraps_heading():
    x = np.array([0.0, 0.0, 3.1])
    nxt = sim.step(x, [0.0, 1.0], 0.5, noise=[0.1, -0.2, 0.0])
    np.testing.assert_allclose(nxt[:2], [0.1, -0.2])
    assert nxt[2] == pytest.approx(3.6 - 2 * np.pi)


def test_step_is_vectorised_over_batch_axes():
    rng = np.random.default_rng(0)
    x = rng.uniform(-3, 3, (4, 5, 3))
    u = rng.uniform(-1, 1, (4, 5, 2))
    w = rng.normal(size=(4, 5, 3))
    batch = sim.step(x, u, 0.3, w)
    for i in range(4):
        for j in range(5):
            np.testing.assert_allclose(batch[i, j], sim.step(x[i, j], u[i, j], 0.3, w[i, j]))


def test_step_rejects_bad_shapes_and_dt():
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 3\)"):
        sim.step(np.zeros(2), np.zeros(2), 0.5)
    with pytest.raises(ValueError, match=r"u must have shape \(\.\.\., 2\)"):
        sim.step(np.zeros(3), np.zeros(3), 0.5)
    with pytest.raises(ValueError, match="dt must be a finite number > 0, got -0.5"):
        sim.step(np.zeros(3), np.zeros(2), -0.5)


@pytest.mark.parametrize(
    "angle, wrapped",
    [
        (np.pi, -np.pi),
        (-np.pi, -np.pi),
        (3 * np.pi / 2, -np.pi / 2),
        (7.0, 7.0 - 2 * np.pi),
        (0.3, 0.3),
    ],
)
def test_wrap_angle_lands_in_half_open_interval(angle, wrapped):
    assert sim.wrap_angle(angle) == pytest.approx(wrapped)


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    eps = 1e-6
    for _ in range(20):
        x = rng.uniform([-3, -3, -np.pi + 0.1], [3, 3, np.pi - 0.1])
        u = rng.uniform([0, -1], [1, 1])
        jx, ju = sim.jacobian_state(x, u, 0.5), sim.jacobian_control(x, u, 0.5)
        for i in range(3):
            d = np.zeros(3)
            d[i] = eps
            fd = (sim.step(x + d, u, 0.5) - sim.step(x - d, u, 0.5)) / (2 * eps)
            np.testing.assert_allclose(jx[:, i], fd, atol=1e-7)
        for i in range(2):
            d = np.zeros(2)
            d[i] = eps
            fd = (sim.step(x, u + d, 0.5) - sim.step(x, u - d, 0.5)) / (2 * eps)
            np.testing.assert_allclose(ju[:, i], fd, atol=1e-7)


def test_jacobians_are_vectorised():
    rng = np.random.default_rng(2)
    x, u = rng.normal(size=(7, 3)), rng.normal(size=(7, 2))
    jx, ju = sim.jacobian_state(x, u, 0.5), sim.jacobian_control(x, u, 0.5)
    assert jx.shape == (7, 3, 3) and ju.shape == (7, 3, 2)
    np.testing.assert_allclose(jx[3], sim.jacobian_state(x[3], u[3], 0.5))
    np.testing.assert_allclose(ju[3], sim.jacobian_control(x[3], u[3], 0.5))


def lissajous_formula(k):
    """SCENARIO.md's reference, written out independently."""
    A = B = 2.0
    a = 2 * math.pi / 50
    b = 3 * a
    delta = math.pi / 2
    t = (k % 100) * 0.5
    return (
        A * math.sin(a * t + delta),
        B * math.sin(b * t),
        math.atan2(B * b * math.cos(b * t), A * a * math.cos(a * t + delta)),
    )


def test_course_lissajous_matches_formula_and_period():
    ref = sim.Lissajous()
    k = np.arange(0, 240)
    values = ref(k)
    assert values.shape == (240, 3)
    np.testing.assert_allclose(values, [lissajous_formula(int(i)) for i in k], atol=1e-12)
    np.testing.assert_allclose(ref(0), [2.0, 0.0, np.pi / 2], atol=1e-12)
    assert ref.period == 100
    np.testing.assert_allclose(ref(k[:100]), ref(k[:100] + 100), atol=1e-12)
    np.testing.assert_allclose(ref(57), values[57])


def test_reference_rejects_non_integer_steps():
    with pytest.raises(TypeError, match="k must be an int"):
        sim.Lissajous()(0.5)


@pytest.mark.parametrize(
    "ref",
    [
        sim.Lissajous(),
        sim.Circle(radius=1.5, center=(0.5, 0.0)),
        sim.Circle(clockwise=True),
        sim.Lemniscate(),
    ],
)
def test_reference_heading_is_direction_of_motion(ref):
    k = np.arange(ref.period)
    p = ref(k)[:, :2]
    # central differences over the wrapped sequence approximate the velocity direction
    ahead, behind = ref(k + 1)[:, :2], ref(k - 1 + ref.period)[:, :2]
    direction = np.arctan2(*(ahead - behind)[:, ::-1].T)
    err = sim.wrap_angle(direction - ref(k)[:, 2])
    assert np.max(np.abs(err)) < 0.15, np.max(np.abs(err))
    # and the curve closes: one period later it is at the same place
    np.testing.assert_allclose(ref(k + ref.period)[:, :2], p, atol=1e-12)


def test_circle_radius_and_lemniscate_shape():
    c = sim.Circle(radius=1.5, center=(0.5, -0.5))(np.arange(100))
    np.testing.assert_allclose(np.hypot(c[:, 0] - 0.5, c[:, 1] + 0.5), 1.5)
    lem = sim.Lemniscate(A=2.0)(np.arange(120))
    # Bernoulli's lemniscate: (x^2 + y^2)^2 = A^2 (x^2 - y^2)
    x, y = lem[:, 0], lem[:, 1]
    np.testing.assert_allclose((x**2 + y**2) ** 2, 4.0 * (x**2 - y**2), atol=1e-12)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: sim.Lissajous(A=0), "A must be a finite number > 0, got 0"),
        (lambda: sim.Lissajous(period=1), "period must be an int >= 2"),
        (lambda: sim.Lissajous(ratio=1.5), "ratio must be an int >= 1"),
        (lambda: sim.Circle(radius=-1), "radius must be a finite number > 0, got -1"),
        (lambda: sim.Circle(center=(0, np.nan)), "center must be finite"),
        (lambda: sim.Lemniscate(period=float("inf")), "period must be an int >= 2, got inf"),
    ],
)
def test_reference_parameter_errors(make, match):
    with pytest.raises(ValueError, match=match):
        make()
