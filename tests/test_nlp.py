"""Tests of mpc.NLP, the seed's CasADi/IPOPT CEC used as the reference baseline."""

from __future__ import annotations

import sys
from functools import partial

import numpy as np
import pytest

import mpc
import sim
from mpc.nlp import NLP, NLPSettings

COURSE = sim.course()
nlp_only = pytest.mark.nlp


@pytest.fixture(scope="module")
def controller() -> NLP:
    return NLP(COURSE)


def _in_limits(u: np.ndarray, scenario: sim.Scenario) -> bool:
    return bool(
        u.shape == (2,)
        and np.all(np.isfinite(u))
        and scenario.v_range[0] <= u[0] <= scenario.v_range[1]
        and scenario.w_range[0] <= u[1] <= scenario.w_range[1]
    )


@nlp_only
def test_controls_finite_and_in_range_from_many_states(controller):
    rng = np.random.default_rng(1)
    states = np.column_stack(
        [rng.uniform(-3, 3, 25), rng.uniform(-3, 3, 25), rng.uniform(-np.pi, np.pi, 25)]
    )
    hard = np.array(
        [
            [1.0, 1.45, -np.pi / 2],  # inside the margin of C2, heading into it
            [-2.0, -1.6, 0.0],  # inside C1 (a collision already happened)
            [2.99, 0.0, 0.0],  # at the box edge, heading out
            [3.2, 0.5, np.pi],  # outside the box
            [0.0, 0.0, np.pi - 1e-9],  # heading at the wrap
        ]
    )
    for k, x in enumerate(np.vstack([states, hard])):
        controller.reset()
        u = controller(k * 7, x)
        assert _in_limits(u, COURSE), (k, x, u)


@nlp_only
def test_plan_satisfies_model_and_obstacle_constraints(controller):
    controller.reset()
    x = COURSE.x0.copy()
    controller(0, x)
    plan = controller.plan
    assert plan.success and plan.fallback is None and plan.iterations > 0
    assert plan.states.shape == (14, 3) and plan.controls.shape == (13, 2)
    np.testing.assert_array_equal(plan.states[0], x)
    predicted = sim.step(plan.states[:-1], plan.controls, COURSE.dt)
    dtheta = sim.wrap_angle(predicted[:, 2] - plan.states[1:, 2])
    np.testing.assert_allclose(predicted[:, :2], plan.states[1:, :2], atol=1e-6)
    np.testing.assert_allclose(dtheta, 0.0, atol=1e-6)
    assert COURSE.clearance(plan.states[1:, :2]).min() >= controller.margin - 1e-6
    assert plan.solve_time > 0 and np.isfinite(plan.cost)


@nlp_only
def test_hard_obstacle_constraint_bends_the_plan_around_c1(controller):
    # Around k = 57 the reference runs through C1: without the obstacle the plan would too.
    free = NLP(COURSE.replace(obstacles=np.zeros((0, 3))))
    k = 53
    x = COURSE.references(k)
    free(k, x)
    controller.reset()
    controller(k, x)
    assert free.plan.success and controller.plan.success
    assert COURSE.clearance(free.plan.states[1:, :2]).min() < 0  # runs through C1
    assert COURSE.clearance(controller.plan.states[1:, :2]).min() >= controller.margin - 1e-6


@nlp_only
def test_warm_start_is_the_shifted_previous_plan(controller):
    controller.reset()
    x = COURSE.x0.copy()
    controller(0, x)
    plan = controller.plan
    x1 = plan.states[1].copy()
    guess = controller.initial_guess(x1, COURSE.references(2 + np.arange(13))).reshape(13, 5)
    np.testing.assert_allclose(guess[:-1, :2], plan.controls[1:])
    np.testing.assert_allclose(guess[-1, :2], plan.controls[-1])
    np.testing.assert_allclose(guess[:-1, 2:], plan.states[2:])
    expected_last = sim.step(plan.states[-1], plan.controls[-1], COURSE.dt)
    np.testing.assert_allclose(guess[-1, 2:4], expected_last[:2])


@nlp_only
def test_short_closed_loop_run_is_collision_free():
    scenario = COURSE.replace(steps=30)
    ctrl = NLP(scenario)
    result = sim.simulate(ctrl, scenario, seed=4)
    assert result.collisions == 0 and result.min_clearance > 0
    assert result.clipped == 0
    assert ctrl.stats["steps"] == 30 and ctrl.stats["failures"] == 0
    # It actually tracks: far better than standing still.
    standing = sim.simulate(lambda k, x: np.zeros(2), scenario, seed=4)
    assert result.error_trans < 0.5 * standing.error_trans


@nlp_only
def test_iteration_limit_failure_takes_the_safe_stop():
    ctrl = NLP(COURSE, max_iter=1)
    u = ctrl(0, COURSE.x0.copy())
    assert ctrl.plan.status == "Maximum_Iterations_Exceeded" and not ctrl.plan.success
    assert ctrl.plan.fallback == "stop"  # no previous plan to shift
    assert u[0] == 0.0 and _in_limits(u, COURSE)
    assert ctrl.stats["failures"] == 1 and ctrl.stats["stops"] == 1


class _FailingSolver:
    """Stands in for the IPOPT function: NaN iterate, a failure status."""

    def __init__(self, status: str = "Infeasible_Problem_Detected"):
        self.status = status

    def __call__(self, **kwargs):
        n = len(kwargs["x0"])
        return {"x": np.full(n, np.nan), "f": np.nan}

    def stats(self):
        return {"return_status": self.status, "iter_count": 3}


@nlp_only
@pytest.mark.parametrize("status", ["Infeasible_Problem_Detected", "Solve_Succeeded"])
def test_solver_failure_uses_shifted_plan_then_stop(status, monkeypatch):
    ctrl = NLP(COURSE, horizon=4)
    x = COURSE.x0.copy()
    ctrl(0, x)
    good = ctrl.plan
    monkeypatch.setattr(ctrl, "nlpsol", _FailingSolver(status))  # NaN even if "succeeded"
    for i in range(1, 4):
        u = ctrl(i, good.states[i])
        assert ctrl.plan.fallback == "shifted"
        np.testing.assert_array_equal(u, good.controls[i])
    u = ctrl(4, good.states[4])
    assert ctrl.plan.fallback == "stop" and u[0] == 0.0 and _in_limits(u, COURSE)
    assert ctrl.stats == {
        "steps": 5,
        "failures": 4,
        "shifted": 3,
        "stops": 1,
        "iterations": 12 + good.iterations,
    }
    ctrl.reset()
    assert ctrl.stats["steps"] == 0 and ctrl.plan.k == -1


@nlp_only
def test_per_step_margins_and_quadratic_heading():
    margins = np.linspace(0.05, 0.6, 6)
    ctrl = NLP(COURSE, horizon=6, margin=margins, heading_cost="quadratic")
    flat = NLP(COURSE, horizon=6, margin=0.05, heading_cost="quadratic")
    k = 51  # the reference heads into C1
    ctrl(k, COURSE.references(k))
    flat(k, COURSE.references(k))
    clear = COURSE.clearance(ctrl.plan.states[1:, :2])
    assert ctrl.plan.success and flat.plan.success
    assert np.all(clear >= margins - 1e-6)
    assert clear[-1] == pytest.approx(margins[-1], abs=1e-4)  # the growing margin binds
    assert COURSE.clearance(flat.plan.states[-1, :2]) < margins[-1] - 0.1
    # Inside a margin (k = 53) or even inside C1 (k = 55): "get no closer than now".
    for k in (53, 55):
        x = COURSE.references(k)
        ctrl.reset()
        ctrl(k, x)
        now = COURSE.clearance(x[:2])
        clear = COURSE.clearance(ctrl.plan.states[1:, :2])
        assert ctrl.plan.success
        assert now < margins[-1]
        assert np.all(clear >= np.minimum(margins, now - 1e-3) - 1e-6)
    # The quadratic heading term sees the 2π-nearest reference heading: a robot facing the
    # reference heading up to 2π barely turns (a naive (θ − α)² would spin it at ω_max).
    ref = COURSE.references(0)
    x = np.array([ref[0], ref[1], ref[2] - 2 * np.pi])
    ctrl.reset()
    u = ctrl(0, x)
    assert abs(u[1]) < 0.3


@nlp_only
def test_same_numbers_in_process_and_in_worker_processes():
    scenario = COURSE.replace(steps=20)
    make = partial(NLP, scenario)
    a = sim.evaluate(make, scenario, seeds=[0, 1, 2], workers=None)
    b = sim.evaluate(make, scenario, seeds=[0, 1, 2], workers=2)
    for m in ("error_trans", "course_error_rot", "min_clearance"):
        np.testing.assert_array_equal(a.values(m), b.values(m))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon": 0}, r"horizon must be an int in \[1, 1000\], got 0"),
        ({"horizon": 2.5}, r"horizon must be an int in \[1, 1000\], got 2\.5"),
        ({"gamma": 0.0}, r"gamma must be a finite number in \(0, 1\], got 0\.0"),
        ({"gamma": 1.5}, r"gamma must .* got 1\.5"),
        ({"q": -1}, r"q must be a finite number >= 0, got -1"),
        ({"risk": 1.0}, r"risk must be a finite number in \(0, 1\), got 1\.0"),
        ({"backoff": -1.0}, r"backoff must be a finite number >= 0, got -1\.0"),
        ({"backoff_steps": 0}, r"backoff_steps must be an int >= 1, got 0"),
        ({"Q": [[1, 0], [0, -1]]}, r"Q must be positive definite"),
        ({"Q": [[1, 2], [0, 1]]}, r"Q must be symmetric"),
        ({"R": np.eye(3)}, r"R must be a \(2, 2\) matrix or \(2,\) diagonal, got shape \(3, 3\)"),
        ({"R": "big"}, r"R must be a \(2, 2\) matrix or \(2,\) diagonal, got 'big'"),
        ({"margin": -0.1}, r"margin must be a finite number >= 0, got -0\.1"),
        ({"terminal": float("nan")}, r"terminal must be a finite number .* got nan"),
        ({"max_iter": 0}, r"max_iter must be an int >= 1, got 0"),
        ({"margin": [0.1, 0.2]}, r"margin must be a number >= 0 or an array of shape \(13,\)"),
        ({"margin": np.full(13, -0.1)}, r"margin must be .* got \[-0\.1"),
        ({"heading_cost": "cos"}, r"heading_cost must be 'seed' or 'quadratic', got 'cos'"),
        ({"tol": 0}, r"tol must be a finite number > 0, got 0"),
    ],
)
def test_bad_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        NLP(COURSE, **kwargs)


def test_bad_scenario_and_state():
    with pytest.raises(TypeError, match="scenario must be a sim.Scenario, got dict"):
        NLP({})
    pytest.importorskip("casadi")
    with pytest.raises(ValueError, match="x must be 3 finite numbers"):
        NLP(COURSE, horizon=2)(0, np.array([0.0, np.nan, 0.0]))


def test_missing_casadi_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)  # makes `import casadi` fail
    with pytest.raises(ImportError, match=r"pip install safe-tracking\[nlp\]"):
        NLP(COURSE)


@nlp_only
def test_a_reused_nlp_repeats_a_run_bit_for_bit():
    loud = COURSE.replace(noise_std=tuple(5 * s for s in COURSE.noise_std), steps=25)
    reused = NLP(loud)
    first = sim.simulate(reused, loud, seed=3)
    sim.simulate(reused, loud, seed=4)
    again = sim.simulate(reused, loud, seed=3)
    fresh = sim.simulate(NLP(loud), loud, seed=3)
    assert np.array_equal(first.states, again.states)
    assert np.array_equal(first.states, fresh.states)


# --------------------------------------------------------------------- settings, indexing
SEED_Q, SEED_QH, SEED_R, SEED_GAMMA = np.diag([0.8, 0.3]), 0.7, np.diag([0.4, 0.1]), 0.6


def test_settings_defaults_and_from_cec():
    s = NLPSettings()
    assert (s.horizon, s.gamma, s.terminal, s.margin) == (13, 0.6, 1.0, 0.15)
    assert s.heading_cost == "seed" and s.backoff == 0.0 and s.risk is None
    # the seed's state weights, scored on x_{t+1} with γ^t: times γ
    np.testing.assert_allclose(s.Q, SEED_GAMMA * SEED_Q)
    assert s.q == pytest.approx(SEED_GAMMA * SEED_QH)
    np.testing.assert_allclose(s.R, SEED_R)
    cec = mpc.CECSettings(horizon=7, Q=(2.0, 3.0), q=0.2, gamma=0.8, terminal=5.0, margin=0.01)
    m = NLPSettings.from_cec(cec, tol=1e-7)
    for name in NLPSettings.SHARED:
        np.testing.assert_array_equal(getattr(m, name), getattr(cec, name), err_msg=name)
    assert m.heading_cost == "quadratic" and m.tol == 1e-7 and m.max_iter == 100
    assert set(NLPSettings.SHARED) <= set(mpc.CECSettings.names())
    assert m.cost is cec.cost and m.safety is cec.safety  # the CEC's groups themselves
    with pytest.raises(TypeError, match=r"unknown NLP settings \['sqp_iters'\]"):
        s.replace(sqp_iters=3)
    with pytest.raises(TypeError, match="settings must be an mpc.CECSettings, got 3"):
        NLPSettings.from_cec(3)


@nlp_only
def test_nlp_takes_cec_settings_and_overrides():
    scenario = COURSE.replace(steps=20)
    cec = mpc.CEC(scenario, horizon=6, q=0.3, terminal=4.0)
    nlp = NLP(scenario, settings=cec.settings)
    assert isinstance(nlp.settings, NLPSettings)
    for name in ("horizon", "q", "gamma", "terminal", "margin"):
        assert getattr(nlp, name) == getattr(cec, name), name
    np.testing.assert_array_equal(nlp.Q, cec.Q)
    np.testing.assert_array_equal(nlp.R, cec.R)
    assert nlp.heading_cost == "quadratic"
    # the CEC's back-off m_t at the start of a run (risk budget unspent)
    np.testing.assert_allclose(nlp.margins, cec.margins, rtol=1e-12)
    assert nlp.margins[-1] > nlp.margins[0] > cec.margin
    over = NLP(scenario, settings=cec.settings, horizon=4, heading_cost="seed")
    assert over.horizon == 4 and over.heading_cost == "seed" and over.q == 0.3
    again = NLP(scenario, settings=nlp.settings)
    assert again.settings is nlp.settings
    seed = NLP(scenario)
    assert seed.horizon == 13 and seed.heading_cost == "seed"
    np.testing.assert_array_equal(seed.margins, np.full(13, 0.15))  # no noise back-off
    risk_free = NLP(scenario, settings=cec.settings, risk=None)  # κ₁ = backoff
    kappa = mpc.CEC(scenario, settings=cec.settings, risk=None).margins
    np.testing.assert_allclose(risk_free.margins, kappa, rtol=1e-12)
    with pytest.raises(TypeError, match=r"unknown NLP settings \['sqp_iters'\]"):
        NLP(scenario, settings=cec.settings, sqp_iters=3)  # a CEC-only field
    with pytest.raises(TypeError, match="settings must be an mpc.NLPSettings or an mpc.CEC"):
        NLP(scenario, settings={"horizon": 3})


def _hand_cost(nlp: NLP, k: int, states: np.ndarray, controls: np.ndarray) -> float:
    """Σ_t γ^t [w_t ((p_{t+1} − r_{k+t+1})ᵀ Q (…) + q h(θ̃_{t+1})) + u_tᵀ R u_t], by hand."""
    total = 0.0
    for t in range(nlp.horizon):
        r = COURSE.references(k + t + 1)
        dp = states[t + 1, :2] - r[:2]
        dth = states[t + 1, 2] - r[2]
        if nlp.heading_cost == "seed":
            h = (1 - np.cos(dth)) ** 2
        else:
            h = sim.wrap_angle(dth) ** 2  # the headings stay within π of the reference here
        w = nlp.terminal if t == nlp.horizon - 1 else 1.0
        u = controls[t]
        total += nlp.gamma**t * (w * (dp @ nlp.Q @ dp + nlp.q * h) + u @ nlp.R @ u)
    return total


@nlp_only
@pytest.mark.parametrize("heading_cost", ["seed", "quadratic"])
def test_objective_is_the_cec_indexed_cost(heading_cost):
    nlp = NLP(COURSE, horizon=5, terminal=7.0, heading_cost=heading_cost, tol=1e-10)
    k = 20
    x = COURSE.references(k) + np.array([0.1, -0.05, 0.2])
    nlp(k, x)
    plan = nlp.plan
    assert plan.success
    assert plan.cost == pytest.approx(_hand_cost(nlp, k, plan.states, plan.controls), rel=1e-9)
    if heading_cost == "seed":
        # The defaults pose the seed's problem: Σ_{t<N} γ^t ℓ(x_t, u_t) + γ^N ℓ(x_N) with
        # the seed's weights on x_t, less the constant term of x_0.
        seed = 0.0
        for t in range(nlp.horizon + 1):
            r = COURSE.references(k + t)
            dp = plan.states[t, :2] - r[:2]
            ell = dp @ SEED_Q @ dp + SEED_QH * (1 - np.cos(plan.states[t, 2] - r[2])) ** 2
            w = 7.0 if t == nlp.horizon else 1.0
            u = plan.controls[t] if t < nlp.horizon else np.zeros(2)
            seed += SEED_GAMMA**t * (w * ell * (t > 0) + u @ SEED_R @ u)
        assert plan.cost == pytest.approx(seed, rel=1e-9)


@nlp_only
@pytest.mark.parametrize("k", [14, 28, 63])
def test_first_plan_agrees_with_a_converged_cec(k):
    # Without noise, away from the obstacles, SQP iterated to convergence with a tight QP
    # solves the NLP's problem: same indexing, same weights, so the same plan and cost.
    scenario = COURSE.replace(noise_std=(0, 0, 0))
    tight = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100000}
    cec = mpc.CEC(
        scenario,
        sqp_iters=30,
        sqp_tol=1e-9,
        iteration_budget=None,
        solver_options=tight,
        escape_steps=None,
        linearization_speed=0.0,
    )
    x = scenario.references(k)
    cec(k, x)
    nlp = NLP(scenario, settings=cec.settings, tol=1e-10)
    nlp(k, x)
    assert cec.plan.success and cec.plan.fallback is None and nlp.plan.success
    assert cec.plan.sqp_step <= 1e-9 and cec.plan.max_slack < 1e-9
    np.testing.assert_allclose(nlp.plan.controls, cec.plan.controls, atol=1e-5)
    np.testing.assert_allclose(nlp.plan.states, cec.plan.states, atol=1e-5)
    assert nlp.plan.cost == pytest.approx(cec.plan.objective, rel=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"horizon": "9"}, ValueError, r"horizon must be an int in \[1, 1000\], got '9'"),
        ({"heading_cost": None}, ValueError, r"heading_cost must be .* got None"),
        ({"max_iter": 1.5}, ValueError, r"max_iter must be an int >= 1, got 1\.5"),
        ({"margin": [0.1] * 12}, ValueError, r"margin must be .* shape \(13,\)"),
        ({"max_backoff": -2}, ValueError, r"max_backoff must be a finite number >= 0, got -2"),
        ({"risk_steps": 0}, ValueError, r"risk_steps must be an int >= 1, got 0"),
        ({"solver": "osqp"}, TypeError, r"unknown NLPSettings fields \['solver'\]"),
    ],
)
def test_bad_settings_raise_naming_the_parameter(kwargs, error, match):
    with pytest.raises(error, match=match):
        NLPSettings(**kwargs)
    with pytest.raises(ValueError if error is ValueError else TypeError):
        NLP(COURSE, **kwargs)
