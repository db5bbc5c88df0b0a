"""Closed-loop runs, the two metric conventions, reproducibility and control checks."""

import math

import numpy as np
import pytest

import sim


def starter_rollout(steps):
    """The course starter code's noise-free loop, written out independently with math."""
    x, y, th = 1.5, 0.0, math.pi / 2
    states, refs = [(x, y, th)], []
    for k in range(steps):
        t = (k % 100) * 0.5
        a = 2 * math.pi / 50
        rx, ry = 2 * math.sin(a * t + math.pi / 2), 2 * math.sin(3 * a * t)
        ra = math.atan2(2 * 3 * a * math.cos(3 * a * t), 2 * a * math.cos(a * t + math.pi / 2))
        refs.append((rx, ry, ra))
        v = min(max(0.55 * math.sqrt((x - rx) ** 2 + (y - ry) ** 2), 0.0), 1.0)
        diff = (ra - th + math.pi) % (2 * math.pi) - math.pi
        w = min(max(1.0 * diff, -1.0), 1.0)
        x, y, th = x + 0.5 * math.cos(th) * v, y + 0.5 * math.sin(th) * v, th + 0.5 * w
        states.append((x, y, th))
    return np.array(states), np.array(refs)


def test_noise_free_p_controller_matches_independent_rollout():
    result = sim.simulate(sim.PController(), sim.course(), noise=False)
    states, refs = starter_rollout(240)
    np.testing.assert_allclose(result.states[:, :2], states[:, :2], atol=1e-9, rtol=0)
    dtheta = sim.wrap_angle(result.states[:, 2] - states[:, 2])
    assert np.max(np.abs(dtheta)) < 1e-9
    np.testing.assert_allclose(result.refs[:-1], refs, atol=1e-12)
    # the starter's printed errors: state after step k against the reference of step k
    err_t = sum(np.linalg.norm(states[k + 1, :2] - refs[k, :2]) for k in range(240))
    err_r = sum(abs(sim.wrap_angle(states[k + 1, 2] - refs[k, 2])) for k in range(240))
    assert result.course_error_trans == pytest.approx(err_t, rel=1e-9)
    assert result.course_error_rot == pytest.approx(err_r, rel=1e-9)


class Replay:
    """Plays back a fixed control sequence."""

    def __init__(self, controls):
        self.controls = np.asarray(controls, dtype=float)
        self.resets = 0

    def reset(self):
        self.resets += 1

    def __call__(self, k, x):
        return self.controls[k]


def three_step_scenario(reference):
    return sim.Scenario(
        reference=reference, obstacles=np.zeros((0, 3)), x0=[0.0, 0.0, 0.0], steps=3, dt=1.0
    )


def test_metrics_on_a_hand_made_three_step_run():
    def ref(k):
        k = np.asarray(k, dtype=float)
        return np.stack([k, np.zeros_like(k), np.full_like(k, 0.5)], axis=-1)

    # drive at 0.5 m/s along x, then turn: states (0,0,0) (0.5,0,0) (1,0,0) (1.5,0,1)
    ctrl = Replay([[0.5, 0.0], [0.5, 0.0], [0.5, 1.0]])
    r = sim.simulate(ctrl, three_step_scenario(ref), noise=False)
    np.testing.assert_allclose(r.states, [[0, 0, 0], [0.5, 0, 0], [1, 0, 0], [1.5, 0, 1]])
    # aligned: |p_k - r_k| for k = 1..3 -> 0.5, 1.0, 1.5 ; heading |theta_k - 0.5| -> .5 .5 .5
    assert r.error_trans == pytest.approx(3.0)
    assert r.error_rot == pytest.approx(1.5)
    # course: |p_{k+1} - r_k| for k = 0..2 -> 0.5, 0.0, 0.5 ; headings .5 .5 .5
    assert r.course_error_trans == pytest.approx(1.0)
    assert r.course_error_rot == pytest.approx(1.5)
    assert r.collisions == 0 and r.clipped == 0
    assert r.min_clearance == pytest.approx(1.5)
    assert ctrl.resets == 1


def test_heading_errors_are_wrapped():
    def ref(k):
        k = np.asarray(k, dtype=float)
        return np.stack([np.zeros_like(k), np.zeros_like(k), np.full_like(k, np.pi - 0.1)], axis=-1)

    sc = sim.Scenario(reference=ref, obstacles=[], x0=[0.0, 0.0, -np.pi + 0.1], steps=2)
    r = sim.simulate(Replay([[0, 0], [0, 0]]), sc, noise=False)
    assert r.error_rot == pytest.approx(0.4)


def test_clipping_and_collisions_are_counted():
    sc = sim.Scenario(
        reference=sim.Circle(), obstacles=[[1.0, 0.0, 0.3]], x0=[0.0, 0.0, 0.0], steps=4
    )
    r = sim.simulate(Replay([[2.0, 0.0], [1.0, 0.0], [0.5, -3.0], [0.0, 0.0]]), sc, noise=False)
    np.testing.assert_allclose(r.controls[0], [1.0, 0.0])
    np.testing.assert_allclose(r.controls[2], [0.5, -1.0])
    assert r.clipped == 2
    # x: 0 -> 0.5 -> 1.0 (inside) -> ~1.25 (inside) -> same
    assert r.collisions == 3
    assert r.min_clearance == pytest.approx(-0.3)
    s = r.summary()
    assert s["collisions"] == 3 and s["clipped"] == 2


def test_same_seed_same_run_and_different_seeds_differ():
    sc = sim.course()
    a = sim.simulate(sim.PController(), sc, seed=7)
    b = sim.simulate(sim.PController(), sc, seed=7)
    c = sim.simulate(sim.PController(), sc, seed=8)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.controls, b.controls)
    assert a.error_trans == b.error_trans
    assert not np.allclose(a.states, c.states)


def test_noise_has_the_scenario_standard_deviations():
    sc = sim.Scenario(
        reference=sim.Circle(),
        obstacles=[],
        x0=[0.0, 0.0, 0.0],
        steps=4000,
        noise_std=(0.04, 0.02, 0.004),
        bounds=(-100, 100, -100, 100),
    )
    r = sim.simulate(Replay(np.zeros((4000, 2))), sc, seed=3)
    increments = np.diff(r.states, axis=0)
    np.testing.assert_allclose(increments.std(axis=0), [0.04, 0.02, 0.004], rtol=0.05)
    np.testing.assert_allclose(increments.mean(axis=0), 0.0, atol=3e-3)


@pytest.mark.parametrize(
    "bad, match",
    [
        ([np.nan, 0.0], r"non-finite control at step 0: \[nan, 0.0\]"),
        ([0.1, 0.2, 0.3], r"must return shape \(2,\), got shape \(3,\) at step 0"),
        ("go", "non-numeric control at step 0"),
    ],
)
def test_bad_controls_raise_naming_step_and_value(bad, match):
    with pytest.raises(ValueError, match=match):
        sim.simulate(lambda k, x: bad, sim.course(), seed=0)


def test_bad_arguments_raise_type_errors():
    with pytest.raises(TypeError, match="scenario must be a sim.Scenario, got dict"):
        sim.simulate(sim.PController(), {})
    with pytest.raises(TypeError, match="controller must be callable"):
        sim.simulate(3, sim.course())


def test_step_times_and_summary_are_json_ready():
    import json

    r = sim.simulate(sim.PController(), sim.course(), seed=0)
    assert r.step_times.shape == (240,) and np.all(r.step_times >= 0)
    s = json.loads(json.dumps(r.summary()))
    for key in (
        "error_trans",
        "error_rot",
        "course_error_trans",
        "course_error_rot",
        "collisions",
        "min_clearance",
        "clipped",
        "mean_ms",
        "median_ms",
        "p95_ms",
        "max_ms",
    ):
        assert key in s
    assert s["median_ms"] <= s["p95_ms"] <= s["max_ms"]


def test_p_controller_rejects_bad_gains():
    with pytest.raises(ValueError, match="k_v must be a finite number >= 0, got -1"):
        sim.PController(k_v=-1)
