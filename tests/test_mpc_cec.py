"""The CEC controller: SQP fixed point, safety, fallbacks, bad input, robustness, speed."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mpc
import sim
from mpc.backends import QPResult

TIGHT = {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 100000, "polishing": True}


def _rollout(x0, controls, dt):
    states = [np.asarray(x0, dtype=float)]
    for u in controls:
        x = states[-1]
        states.append(x + dt * np.array([np.cos(x[2]) * u[0], np.sin(x[2]) * u[0], u[1]]))
    return np.array(states)


def test_sqp_converges_to_a_fixed_point_of_the_nonlinear_model():
    sc = sim.course()
    ctrl = mpc.CEC(
        sc,
        horizon=9,
        gap_backoff=False,  # (set: the horizon choice is not what this tests)
        sqp_iters=60,
        sqp_tol=1e-6,
        iteration_budget=None,
        linearization_speed=0.0,
        solver_options=TIGHT,
        rescue_solver=None,
    )
    x = np.array([1.6, 0.3, 1.2])
    u = ctrl(3, x)
    plan = ctrl.plan
    assert plan.success and plan.fallback is None
    assert 1 < plan.sqp_iterations < 60
    assert plan.sqp_step <= 1e-6
    # at the fixed point the linearisation is exact: the plan obeys the unicycle
    np.testing.assert_allclose(plan.states, _rollout(x, plan.controls, sc.dt), atol=1e-5)
    np.testing.assert_allclose(u, plan.controls[0])
    # and one more SQP iteration from it, linearised about the plan, does not move it
    qp = ctrl.qp
    qp.update(x, plan.states, plan.controls, plan.references)
    res = ctrl.backend.solve(qp)
    assert res.success
    controls, states, slacks = qp.unpack(res.primal)
    np.testing.assert_allclose(controls, plan.controls, atol=1e-5)
    np.testing.assert_allclose(states, plan.states[1:], atol=1e-5)
    np.testing.assert_allclose(slacks, plan.slacks, atol=1e-5)


def test_one_sqp_iteration_differs_from_the_fixed_point_far_from_it():
    """The fixed-point test above is not vacuous: one QP from the reference is not it."""
    sc = sim.course()
    x = np.array([1.6, 0.3, 1.2])
    one = mpc.CEC(
        sc, horizon=9, gap_backoff=False, sqp_iters=1, linearization_speed=0.0, solver_options=TIGHT
    )
    many = mpc.CEC(
        sc,
        horizon=9,
        gap_backoff=False,
        sqp_iters=40,
        sqp_tol=1e-7,
        iteration_budget=None,
        linearization_speed=0.0,
        solver_options=TIGHT,
    )
    one(3, x)
    many(3, x)
    assert np.max(np.abs(one.plan.states - many.plan.states)) > 1e-3


def _near_obstacle_scenario(noise=(0.04, 0.04, 0.004)) -> sim.Scenario:
    # start 3 cm from C2's edge, facing its centre
    c = np.array([1.0, 2.0])
    d = np.array([np.cos(-0.6), np.sin(-0.6)])
    p = c + (0.5 + 0.03) * d
    heading = np.arctan2(*(c - p)[::-1])
    return sim.course().replace(x0=np.array([*p, heading]), steps=25, noise_std=noise)


def test_start_next_to_an_obstacle_stays_feasible_and_safe():
    """3 cm from C2's edge, facing its centre: every QP solved, no contact, backs off."""
    sc = _near_obstacle_scenario()
    ctrl = mpc.CEC(sc)
    plans = []

    class Recording:
        def reset(self):
            ctrl.reset()

        def __call__(self, k, x):
            u = ctrl(k, x)
            plans.append(ctrl.plan)
            return u

    res = sim.simulate(Recording(), sc, noise=False)
    assert res.collisions == 0
    assert res.min_clearance > 0
    assert all(p.success for p in plans)  # every QP feasible and solved
    assert plans[0].slacks[0] > 0  # the back-off could not be met at first ...
    assert res.clearances[-1] > ctrl.margins[0]  # ... and is restored
    # the first move does not drive into the obstacle
    assert sc.clearance(sim.step(sc.x0, res.controls[0], sc.dt)[:2]) >= sc.clearance(sc.x0[:2])


@pytest.mark.parametrize("seed", [0, 1])
def test_start_next_to_an_obstacle_with_noise_solves_every_qp(seed):
    sc = _near_obstacle_scenario()
    # the formulation's property: every QP solves (the escape check, which may replace
    # a plan here, is tested on its own)
    ctrl = mpc.CEC(sc, escape_steps=None)
    statuses = []

    class Recording:
        def reset(self):
            ctrl.reset()

        def __call__(self, k, x):
            u = ctrl(k, x)
            statuses.append(ctrl.plan.success)
            return u

    res = sim.simulate(Recording(), sc, seed=seed)
    assert all(statuses)
    assert np.all(np.isfinite(res.controls)) and res.clipped == 0


class _Failing:
    name = "failing"

    def __init__(self):
        self.calls = 0

    def solve(self, qp, warm_primal=None, warm_dual=None):
        self.calls += 1
        return QPResult(None, None, "injected failure", False, 0, 0.0)


def test_forced_failure_without_history_stops_and_turns():
    sc = sim.course()
    ctrl = mpc.CEC(sc, rescue_solver=None)
    ctrl.backend = _Failing()
    x = sc.x0.copy()
    u = ctrl(0, x)
    assert ctrl.plan.fallback == "stop" and not ctrl.plan.success
    assert u[0] == 0.0
    assert sc.w_range[0] <= u[1] <= sc.w_range[1]
    # it turns towards the next reference point
    r1 = sc.references(1)
    target = np.arctan2(r1[1] - x[1], r1[0] - x[0])
    assert np.sign(u[1]) == np.sign(sim.wrap_angle(target - x[2]))
    assert ctrl.fallback_count == 1


def test_forced_failure_uses_the_shifted_plan_then_stops():
    sc = sim.course()
    ctrl = mpc.CEC(sc, rescue_solver=None, solver_options={"max_iter": 4000})
    x = sc.x0.copy()
    ctrl(0, x)
    good = ctrl.plan
    failing = _Failing()
    real, ctrl.backend = ctrl.backend, failing
    x1 = good.states[1]  # exactly where the plan said the robot would be
    u = ctrl(1, x1)
    assert ctrl.plan.fallback == "shifted"
    np.testing.assert_allclose(u, good.controls[1])
    # after the horizon is used up, the plan has nothing left: stop and turn
    x = x1
    for k in range(2, ctrl.horizon + 2):
        x = sim.step(x, u, sc.dt)
        u = ctrl(k, x)
        assert np.all(np.isfinite(u))
    assert ctrl.plan.fallback == "stop"
    assert failing.calls >= ctrl.horizon
    # the real solver takes over again
    ctrl.backend = real
    ctrl(ctrl.horizon + 2, x)
    assert ctrl.plan.fallback is None and ctrl.plan.success


def test_forced_failure_is_rescued_by_the_second_solver():
    if "daqp" not in mpc.available_solvers():
        pytest.skip("daqp not installed")
    sc = sim.course()
    ctrl = mpc.CEC(sc, rescue_solver="daqp", sqp_iters=1)
    ref = mpc.CEC(sc, solver="daqp", rescue_solver=None, sqp_iters=1)
    ctrl.backend = _Failing()
    u = ctrl(0, sc.x0)
    assert ctrl.plan.fallback == "rescue" and ctrl.plan.success
    np.testing.assert_allclose(u, ref(0, sc.x0), atol=1e-6)


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    state=st.tuples(st.floats(-3.5, 3.5), st.floats(-3.5, 3.5), st.floats(-50.0, 50.0)),
    table=st.lists(
        st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(-10, 10)),
        min_size=2,
        max_size=12,
    ),
    k=st.integers(0, 10_000),
    solver_fails=st.booleans(),
)
def test_controls_are_finite_and_in_range(state, table, k, solver_fails):
    table = np.array(table)

    def reference(idx):
        return table[np.asarray(idx) % len(table)]

    reference.period = len(table)
    sc = sim.course().replace(reference=reference)
    ctrl = mpc.CEC(
        sc, rescue_solver=None, horizon=9, gap_backoff=False
    )  # (a fixed horizon: no probe runs)
    if solver_fails:
        ctrl.backend = _Failing()
    x = np.array(state)
    for step in range(3):
        u = ctrl(k + step, x)
        assert u.shape == (2,)
        assert np.all(np.isfinite(u))
        assert sc.v_range[0] <= u[0] <= sc.v_range[1]
        assert sc.w_range[0] <= u[1] <= sc.w_range[1]
        assert np.all(np.isfinite(ctrl.plan.states))
        x = sim.step(x, u, sc.dt)


BAD = [
    ({"horizon": 0}, r"horizon must be an int in \[1, 1000\], got 0"),
    ({"horizon": 2.5}, r"horizon must be an int in \[1, 1000\], got 2\.5"),
    ({"gamma": 0.0}, r"gamma must be a finite number in \(0, 1\], got 0\.0"),
    ({"gamma": 1.5}, r"gamma must be a finite number in \(0, 1\], got 1\.5"),
    ({"gamma": float("nan")}, r"gamma must be a finite number in \(0, 1\], got nan"),
    (
        {"Q": [[1.0, 0.0], [0.0, -1.0]]},
        r"Q must be positive definite, got \[\[1\.0, 0\.0\], \[0\.0, -1\.0\]\]",
    ),
    ({"Q": [[1.0, 2.0], [2.0, 1.0]]}, r"Q must be positive definite"),
    ({"Q": [[1.0, 0.5], [0.0, 1.0]]}, r"Q must be symmetric"),
    ({"Q": np.eye(3)}, r"Q must be a \(2, 2\) matrix or \(2,\) diagonal, got shape \(3, 3\)"),
    ({"R": [0.1, 0.0]}, r"R must be positive definite, got \[\[0\.1, 0\.0\], \[0\.0, 0\.0\]\]"),
    ({"R": [1.0, 2.0, 3.0]}, r"R must be a \(2, 2\) matrix or \(2,\) diagonal, got shape \(3,\)"),
    ({"q": -0.1}, r"q must be a finite number >= 0, got -0\.1"),
    ({"margin": -0.01}, r"margin must be a finite number >= 0, got -0\.01"),
    ({"backoff": -1.0}, r"backoff must be a finite number >= 0, got -1\.0"),
    ({"terminal": -2.0}, r"terminal must be a finite number >= 0, got -2\.0"),
    ({"sqp_iters": 0}, r"sqp_iters must be an int >= 1, got 0"),
    ({"slack_penalty": 0.0}, r"slack_penalty must be a finite number > 0, got 0\.0"),
    ({"backoff_steps": 0}, r"backoff_steps must be an int >= 1, got 0"),
    ({"linearization_speed": -0.1}, r"linearization_speed must be a finite number >= 0, got -0\.1"),
    ({"first_step_penalty": 0.0}, r"first_step_penalty must be a finite number > 0, got 0\.0"),
]


@pytest.mark.parametrize(("kwargs", "message"), BAD, ids=[next(iter(k)) for k, _ in BAD])
def test_bad_parameters_raise_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        mpc.CEC(sim.course(), **kwargs)


def test_bad_state_raises_value_error():
    ctrl = mpc.CEC()
    with pytest.raises(ValueError, match=r"x must be 3 finite numbers"):
        ctrl(0, np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"x must be 3 finite numbers"):
        ctrl(0, np.zeros(2))


def test_unknown_solver_lists_the_available_ones():
    with pytest.raises(mpc.SolverNotFound, match=r"solver 'nope' is not available") as info:
        mpc.CEC(solver="nope")
    assert isinstance(info.value, ValueError)
    for name in mpc.available_solvers():
        assert name in str(info.value)
    assert "pip install" in str(info.value)


def test_closed_loop_past_both_obstacles_is_safe_and_tracks():
    sc = sim.course().replace(steps=70)  # the reference crosses C1 around k = 57
    ctrl = mpc.CEC(sc)
    res = sim.simulate(ctrl, sc, seed=7)
    base = sim.simulate(sim.PController(sc), sc, seed=7)
    assert res.collisions == 0
    assert res.min_clearance > 0
    assert res.clipped == 0
    assert res.error_trans < 0.6 * base.error_trans


def test_same_seed_same_run():
    # equal up to floating-point reassociation (SIMD paths depend on memory alignment);
    # a different seed or a run that depended on the previous one would differ by far more
    sc = sim.course().replace(steps=40)
    a = sim.simulate(mpc.CEC(sc), sc, seed=3)
    b = sim.simulate(mpc.CEC(sc), sc, seed=3)
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-9)
    ctrl = mpc.CEC(sc)
    c1 = sim.simulate(ctrl, sc, seed=3)
    c2 = sim.simulate(ctrl, sc, seed=3)  # reset() between runs
    np.testing.assert_allclose(c1.states, c2.states, rtol=0, atol=1e-9)
    other = sim.simulate(ctrl, sc, seed=4)
    assert np.max(np.abs(other.states - c1.states)) > 1e-3


def test_plan_attributes():
    ctrl = mpc.CEC(horizon=7)
    u = ctrl(0, np.array([1.5, 0.0, np.pi / 2]))
    p = ctrl.plan
    assert p.states.shape == (8, 3) and p.controls.shape == (7, 2)
    assert p.references.shape == (7, 3) and p.slacks.shape == (7,)
    assert p.horizon == 7 and p.k == 0 and p.solver == "osqp"
    assert str(p.status) == "solved" and p.success and p.fallback is None
    assert p.status.qp == "solved" and p.status.events == ()
    assert p.qp_iterations > 0 and p.solve_time > 0 and np.isfinite(p.objective)
    np.testing.assert_array_equal(p.states[0], [1.5, 0.0, np.pi / 2])
    np.testing.assert_allclose(u, p.controls[0])
    ctrl.reset()
    assert ctrl.plan is None


def _median_step_time(ctrl, sc, steps):
    x = sc.x0.copy()
    times = []
    for k in range(steps):
        t0 = time.perf_counter()
        u = ctrl(k, x)
        times.append(time.perf_counter() - t0)
        x = sim.step(x, u, sc.dt)
    return float(np.median(times))


def test_osqp_path_is_at_least_5x_faster_than_cvxpy():
    sc = sim.course()
    fast = _median_step_time(mpc.CEC(sc, solver="osqp", horizon=9, gap_backoff=False), sc, 40)
    slow = _median_step_time(mpc.CEC(sc, solver="cvxpy", horizon=9, gap_backoff=False), sc, 15)
    assert slow / fast >= 5.0, f"osqp {fast * 1e3:.3f} ms vs cvxpy {slow * 1e3:.3f} ms"
