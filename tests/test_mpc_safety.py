"""The CEC's risk budget: per-step bound, per-run account, floor, reproducibility, fallbacks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.stats import norm

import mpc
import sim
from mpc.backends import QPResult


def _obstacle_on_path() -> sim.Scenario:
    """A circle reference with an obstacle centred on it (the plan must go round)."""
    ref = sim.Circle(radius=2.0, period=100)
    obstacles = np.array([[2.0 * np.cos(np.pi / 3), 2.0 * np.sin(np.pi / 3), 0.4]])
    return sim.course().replace(
        reference=ref,
        obstacles=obstacles,
        x0=np.array([1.5, 0.0, np.pi / 2]),
        steps=60,
        name="circle-obstacle",
    )


class _Recording:
    def __init__(self, ctrl):
        self.ctrl = ctrl
        self.infos: list[dict] = []
        self.plans: list[mpc.Plan] = []
        self.spent_before: list[float] = []

    def reset(self):
        self.ctrl.reset()
        self.infos, self.plans, self.spent_before = [], [], []

    def __call__(self, k, x):
        self.spent_before.append(self.ctrl.risk_spent)
        u = self.ctrl(k, x)
        self.infos.append(self.ctrl.step_info())
        self.plans.append(self.ctrl.plan)
        return u


def test_first_backoff_follows_the_budget_and_is_capped():
    sc = sim.course()
    ctrl = mpc.CEC(sc, risk=1e-5, risk_steps=20, max_backoff=6.0)
    assert ctrl.first_backoff(0.0) == pytest.approx(norm.isf(1e-5 / 20))
    spent = np.linspace(0.0, 1e-5, 11)
    kappas = [ctrl.first_backoff(s) for s in spent]
    assert np.all(np.diff(kappas) > 0)  # spending the budget raises the back-off
    assert kappas[-1] == 6.0 and ctrl.first_backoff(1.0) == 6.0
    fixed = mpc.CEC(sc, risk=None, backoff=3.0)
    assert fixed.first_backoff(0.5) == 3.0
    assert ctrl.margins[0] == pytest.approx(ctrl.margin + kappas[0] * 0.04)


def test_step_risk_bounds_a_monte_carlo_of_one_noisy_step():
    sc = sim.course()
    ctrl = mpc.CEC(sc)
    c, r = sc.obstacles[1, :2], sc.obstacles[1, 2]
    rng = np.random.default_rng(1)
    for d in (0.05, 0.08, 0.12):
        p = c + (r + d) * np.array([np.cos(0.3), np.sin(0.3)])
        bound = ctrl.step_risk(p)
        assert bound == pytest.approx(norm.sf(d / 0.04), rel=1e-6)  # others are far
        hits = sc.in_collision(p + rng.standard_normal((400_000, 2)) * 0.04).mean()
        assert hits <= bound  # the tangent half-plane holds the disc
        assert hits >= 0.8 * bound  # and is tight for a radius much larger than σ
    noise_free = mpc.CEC(sc.replace(noise_std=(0.0, 0.0, 0.0)))
    assert noise_free.step_risk(c + (r + 0.01) * np.array([1.0, 0.0])) == 0.0
    assert noise_free.step_risk(c) == 1.0


@pytest.mark.parametrize("seed", [0, 3])
def test_each_step_spends_at_most_its_allowance_when_its_back_off_is_met(seed):
    sc = sim.course()
    ctrl = mpc.CEC(sc)
    rec = _Recording(ctrl)
    sim.simulate(rec, sc, seed=seed)
    risks = np.array([i["risk"] for i in rec.infos])
    assert ctrl.risk_spent == pytest.approx(risks.sum(), rel=1e-12, abs=0)
    assert [i["risk_spent"] for i in rec.infos] == pytest.approx(np.cumsum(risks))
    keys = {frozenset(i) for i in rec.infos}
    assert len(keys) == 1  # the same keys at every call
    met = 0
    for spent, info, plan in zip(rec.spent_before, rec.infos, rec.plans):
        allowance = max(ctrl.risk - spent, 0.0) / ctrl.risk_steps
        assert info["backoff"] == pytest.approx(ctrl.first_backoff(spent))
        if plan.success and plan.slacks[0] <= 1e-4:  # met, within the tolerance
            met += 1
            assert info["risk"] <= allowance  # one obstacle at a time on the course
    assert met > 0.9 * len(rec.infos)
    assert ctrl.risk_spent <= ctrl.risk


def test_a_reused_controller_repeats_a_run_bit_for_bit():
    sc = sim.course()
    loud = sc.replace(noise_std=tuple(5 * s for s in sc.noise_std), steps=120)
    for scenario in (loud, _obstacle_on_path()):
        reused = mpc.CEC(scenario)
        first = sim.simulate(reused, scenario, seed=7)
        sim.simulate(reused, scenario, seed=8)  # another run in between
        again = sim.simulate(reused, scenario, seed=7)
        fresh = sim.simulate(mpc.CEC(scenario), scenario, seed=7)
        assert np.array_equal(first.states, again.states)
        assert np.array_equal(first.states, fresh.states)
        assert np.array_equal(first.controls, fresh.controls)


@pytest.mark.parametrize("scenario", [sim.course(), _obstacle_on_path()], ids=["course", "circle"])
def test_noise_free_runs_keep_the_clearance_floor(scenario):
    quiet = scenario.replace(noise_std=(0.0, 0.0, 0.0))
    ctrl = mpc.CEC(quiet)
    np.testing.assert_allclose(ctrl.margins, ctrl.margin)
    res = sim.simulate(ctrl, quiet, noise=False)
    assert res.collisions == 0
    # the floor covers OSQP's tolerance: never closer than a fraction of it
    assert res.min_clearance > 0.5 * ctrl.margin


class _Failing:
    name = "failing"

    def solve(self, qp, warm_primal=None, warm_dual=None):
        return QPResult(None, None, "injected failure", False, 0, 0.0)


def test_stop_fallback_inside_the_back_off_drives_away_when_facing_away():
    sc = sim.course()
    c, r = sc.obstacles[1, :2], sc.obstacles[1, 2]
    direction = np.array([np.cos(-0.4), np.sin(-0.4)])
    p = c + (r + 0.08) * direction  # inside m_1 (about 0.2 m)
    ctrl = mpc.CEC(sc, rescue_solver=None)
    ctrl.backend = _Failing()
    u = ctrl(0, np.array([*p, -0.4]))  # facing straight away from the centre
    assert ctrl.plan.fallback == "stop"
    assert u[0] > 0.0
    nxt = sim.step(np.array([*p, -0.4]), u, sc.dt)
    assert sc.clearance(nxt[:2]) > sc.clearance(p)
    assert ctrl.step_info()["fallback"] == "stop"
    # facing the obstacle it stands still (any forward speed would come closer)
    ctrl.reset()
    ctrl.backend = _Failing()
    u = ctrl(0, np.array([*p, -0.4 + np.pi]))
    assert u[0] == 0.0


def test_regression_seed_40231_stop_and_turn_at_c2_keeps_clear():
    """With the later-step back-off of 1.5 everywhere this run hit C2 (stop-and-turn at
    0.30 m); with 1.5 where the plan moves and ``turn_backoff`` 2.5 where it turns in
    place it keeps clear."""
    sc = sim.course()
    res = sim.simulate(mpc.CEC(sc), sc, seed=40231)
    assert res.collisions == 0
    assert res.min_clearance > 0.03  # 0.070 m measured (0.053 m without the guide)
    assert sim.simulate(mpc.CEC(sc, backoff=1.5), sc, seed=40231).collisions > 0
    turning = sim.simulate(mpc.CEC(sc, backoff=1.5, turn_backoff=2.5), sc, seed=40231)
    assert turning.collisions == 0 and turning.min_clearance > 0.03  # 0.068 m


def test_regression_seed_102902_turning_in_place_next_to_c2_with_the_back_off_2():
    """With the later-step back-off 2.0 everywhere the plan turned in place for five steps
    0.25 m from C2 and the noise pushed the robot into it (22 um with the guide and the
    hull, 1 of 7,300 course runs; 1.1 mm without): the reason the default stays 2.5, and
    the reason for ``turn_backoff``, which keeps 2.5 at the steps the plan turns in place."""
    sc = sim.course().replace(steps=20)
    assert sim.simulate(mpc.CEC(sc, backoff=2.0), sc, seed=102902).collisions > 0
    res = sim.simulate(mpc.CEC(sc), sc, seed=102902)
    # 0.027 m with the default budget 1e-4 (0.043 m at 1e-5); the certification's floor
    # for the 0.1 % clearance quantile is 0.02 m
    assert res.collisions == 0 and res.min_clearance > 0.02
    # (``turn_backoff`` as measured, at the budget 1e-5: 0.035 m; 0.021 m at 1e-4)
    turning = sim.simulate(mpc.CEC(sc, backoff=2.0, turn_backoff=2.5, risk=1e-5), sc, seed=102902)
    assert turning.collisions == 0 and turning.min_clearance > 0.03


def test_escape_margin_matches_an_explicit_rollout():
    sc = sim.course()
    ctrl = mpc.CEC(sc)
    x = np.array([0.2, 1.1, 0.3])
    seq = np.array([[0.4, 1.0], [0.0, -1.0], [1.0, 0.5], [0.7, 0.0]])
    state, expected = x.copy(), []
    for t, u in enumerate(seq, start=1):
        state = sim.step(state, u, sc.dt)
        expected.append(sc.clearance(state[:2]) - 3.0 * 0.04 * np.sqrt(t))
    assert ctrl.escape_margin(x, seq) == pytest.approx(min(expected), abs=1e-12)
    # a batch of sequences gives each one's margin
    both = ctrl.escape_margin(x, np.stack([seq, seq[::-1]]))
    assert both[0] == pytest.approx(min(expected), abs=1e-12) and both.shape == (2,)


def test_a_plan_lingering_next_to_an_obstacle_is_replaced_by_an_escape():
    """Stopped 0.17 m from C1 and facing it: the plan's own controls would leave less room
    after the noise of 4 steps than the best escape sequence, which is executed."""
    sc = sim.course()
    ctrl = mpc.CEC(sc)
    centre, radius = sc.obstacles[1, :2], sc.obstacles[1, 2]
    x = np.array([centre[0] - (radius + 0.17), centre[1], 0.2])  # facing C1, 0.2 rad off
    u = ctrl(0, x)
    info = ctrl.step_info()
    assert info["fallback"] == "escape" and "escape (margin" in info["status"]
    margins = ctrl.escape_margin(x, ctrl.escape_candidates)
    taken = [i for i, seq in enumerate(ctrl.escape_candidates) if np.array_equal(seq[0], u)]
    assert max(margins[taken]) == pytest.approx(margins.max())  # the best (turns in place tie)
    assert u[1] > 0.0  # of the tied turns, the one towards the open side (west, from 0.2 rad)
    planned = float(info["status"].split("escape (margin ")[1].split(" ")[0])
    assert margins.max() > planned
    assert ctrl.plan.controls[0].tolist() == u.tolist()
    # far from everything the plan is executed as it is
    ctrl.reset()
    ctrl(0, np.array([0.0, 0.0, 0.0]))
    assert ctrl.step_info()["fallback"] != "escape"


def test_escape_can_be_switched_off_and_is_validated():
    sc = sim.course()
    centre, radius = sc.obstacles[1, :2], sc.obstacles[1, 2]
    x = np.array([centre[0] - (radius + 0.17), centre[1], 0.2])  # where the default escapes
    ctrl = mpc.CEC(sc, escape_steps=None)
    ctrl(0, x)
    assert ctrl.step_info()["fallback"] != "escape" and ctrl.escape_candidates is None
    for bad in ({"escape_steps": 0}, {"escape_steps": 2.5}, {"escape_backoff": -1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            mpc.CECSettings(**bad)


def test_regression_lemniscate_seed_263_turning_in_place_next_to_the_centre_obstacle():
    """Stopped beside the lemniscate's centre obstacle, the plan turned back towards it for
    several steps while the noise pushed the robot in (1 of 300 runs); with the escape
    check the run keeps clear."""
    sc = sim.make_scenario("lemniscate")
    res = sim.simulate(mpc.CEC(sc), sc, seed=263)
    assert res.summary()["collisions"] == 0
    assert res.summary()["min_clearance"] > 0.03
    # what the escape check fixes, with the settings of the run that collided (every QP
    # solved to OSQP's tolerance or rescued, no iteration budget; neither the guide nor the
    # hull: with them the plan goes round the obstacle and does not linger beside it; the
    # horizon 9 it had, not one chosen for these settings)
    solver_then = dict(
        accept_inaccurate=False,
        iteration_budget=None,
        halfspace_guide=False,
        gap_hull=False,
        horizon=9,
    )
    off = sim.simulate(mpc.CEC(sc, escape_steps=None, **solver_then), sc, seed=263)
    assert off.summary()["collisions"] > 0
    fixed = sim.simulate(mpc.CEC(sc, **solver_then), sc, seed=263)
    assert fixed.summary()["collisions"] == 0


def test_regression_noise2x_seed_100155_the_escape_does_not_fight_the_plan():
    """With the course's noise doubled the open-loop escape margins (3 σ √4 = 0.48 m) are
    negative half a metre from a wall; checked everywhere, the escape fought the plan in
    the top-right corner for 40 steps and came within 7 mm of the wall. It is checked only
    inside the first-step back-off, and this run is the same as without it."""
    sc = sim.make_scenario("course-noise2x")
    with_escape = sim.simulate(mpc.CEC(sc), sc, seed=100155)
    without = sim.simulate(mpc.CEC(sc, escape_steps=None), sc, seed=100155)
    assert with_escape.summary()["min_clearance"] > 0.3
    np.testing.assert_array_equal(with_escape.states, without.states)


_NEAR_SCENARIOS = {
    name: sim.make_scenario(name) for name in ("course", "course-noise2x", "random-13", "slalom")
}


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    name=st.sampled_from(sorted(_NEAR_SCENARIOS)),
    k=st.integers(0, 100),
    which=st.integers(0, 10),
    gap=st.floats(0.0, 0.4),
    angle=st.floats(-np.pi, np.pi),
    towards=st.floats(-1.3, 1.3),
    guide=st.booleans(),
)
def test_the_executed_step_does_not_come_closer_from_inside_the_first_back_off(
    name, k, which, gap, angle, towards, guide
):
    """Whatever the plan (QP, rescue, fallback, escape), the noise-free next position of the
    executed control keeps min(here, m_1 − margin): outside m_1 it stays out, inside it does
    not step towards an obstacle or wall (random-13 seed 101373 did, from 0.17 m to 0.06 m
    with σ_p = 0.08 m, and collided)."""
    sc = _NEAR_SCENARIOS[name]
    obstacle = sc.obstacles[which % len(sc.obstacles)]
    p = obstacle[:2] + (obstacle[2] + gap) * np.array([np.cos(angle), np.sin(angle)])
    here = float(sc.clearance(p))
    assume(here > 0.0)
    ctrl = mpc.CEC(sc, halfspace_guide=guide, gap_hull=guide)
    x = np.array([*p, angle + np.pi + towards])  # facing the obstacle, give or take
    u = ctrl(k, x)
    keep = ctrl.margins[0] - ctrl.settings.safety.margin
    there = float(sc.clearance(sim.step(x, u, sc.dt)[:2]))
    assert there >= min(here, keep) - 1e-9, (ctrl.step_info()["fallback"], here, there, keep)


def test_regression_random_13_seed_101373_a_rescued_step_towards_the_obstacle_from_inside():
    """With the guide and the hull, the plan turned in place for six steps, was pushed to
    0.17 m from an obstacle (inside m_1 = 0.39 m, σ_p = 0.08 m), and a rescued plan then
    stepped at full speed to 0.06 m: the noise ended it 37 mm inside (1 of 2,000 runs).
    The first step is now slowed so as not to come closer, and the escape check keeps the
    same rule."""
    sc = sim.make_scenario("random-13").replace(steps=90)
    res = sim.simulate(mpc.CEC(sc, halfspace_guide=True, gap_hull=True), sc, seed=101373)
    assert res.collisions == 0 and res.min_clearance > 0.08  # 0.131 m measured


def _pressing_setup(gap: float, angle: float):
    """A course CEC with its margins set, and a state ``gap`` from the first obstacle's
    edge facing its centre (give or take ``angle``)."""
    sc = sim.course()
    ctrl = mpc.CEC(sc)
    disc = sc.obstacles[0]
    out = np.array([np.cos(angle), np.sin(angle)])
    x = np.array([*(disc[:2] + (disc[2] + gap) * out), angle + np.pi])
    ctrl(0, x)  # sets the guard's margins of a step
    return sc, ctrl, x


@settings(max_examples=30, deadline=None)
@given(
    extra=st.floats(0.0, 0.3),
    angle=st.floats(-np.pi, np.pi),
    speed=st.floats(0.05, 1.0),
)
def test_a_plan_that_presses_into_the_first_back_off_is_held_at_the_second(extra, angle, speed):
    """A QP plan whose first or second position enters m_1 (a robot waiting at the edge of
    m_1, its plan pushing in: random-9 at horizon 20 was pushed inside by the noise and
    collided in 6 of 300 runs) is slowed so that the executed step keeps
    min(here, m_2 − margin), and one that does not press keeps m_1 as before."""
    sc, ctrl, x = _pressing_setup(1.0, angle)
    guard = ctrl.guard
    m1, m2 = guard.first_margin, guard.second_margin
    assert m2 > m1
    floor = ctrl.settings.safety.margin
    # on the line to the obstacle's centre, at m_1 + extra from its edge
    disc = sc.obstacles[0]
    out = np.array([np.cos(angle), np.sin(angle)])
    x = np.array([*(disc[:2] + (disc[2] + m1 + extra) * out), angle + np.pi])
    here = float(sc.clearance(x[:2]))
    assume(here == pytest.approx(m1 + extra))  # the disc is the nearest, not a wall
    plan = np.array([[speed, 0.0], [1.0, 0.0]])
    presses = guard.presses(x, plan)
    positions = sim.model.rollout(x, plan[:2], sc.dt)[:, :2]
    assert presses == bool(np.min(sc.clearance(positions)) < m1 - floor)
    keep = guard.step_keep(here, presses)
    assert keep == pytest.approx(min(here, (m2 if presses else m1) - floor))
    there = float(sc.clearance(guard.next_position(x, speed)))
    slowed = guard.slowed(x, plan[0], keep, there)
    executed = speed if slowed is None else slowed
    assert float(sc.clearance(guard.next_position(x, executed))) >= keep - 1e-9


def test_a_plan_through_a_gap_its_back_offs_close_presses():
    """random-352 (6 discs, speed 0.9): the plan ran through the 0.30 m gap between two
    discs that m_1 (0.18 m each side) closes, its first position inside the gap and its
    second beyond it; slowed to a stop at 0.19-0.22 m step after step, the robot was pushed
    in by the noise (6 of 2,000 runs collided). Its first position counts: it presses."""
    sc = sim.Scenario(
        reference=sim.Waypoints([(-2.0, 0.0), (0.0, 0.0), (2.0, 0.0)], closed=False),
        obstacles=np.array([(0.0, 0.5, 0.35), (0.0, -0.5, 0.35)]),  # a 0.30 m gap at x = 0
        x0=np.array([-2.0, 0.0, 0.0]),
        name="gap",
    )
    ctrl = mpc.CEC(sc)
    x = np.array([-0.3, 0.0, 0.0])
    ctrl(0, x)
    guard = ctrl.guard
    plan = np.array([[0.6, 0.0], [1.0, 0.0]])  # into the gap, then 0.5 m past its middle
    first, second = sim.model.rollout(x, plan, sc.dt)[:, :2]
    assert float(sc.clearance(first)) < guard.first_keep() <= float(sc.clearance(second))
    assert guard.presses(x, plan)


def test_presses_is_false_without_a_second_step_and_far_from_everything():
    sc, ctrl, x = _pressing_setup(1.5, 0.3)
    guard = ctrl.guard
    assert not guard.presses(x, np.array([[0.0, 0.0], [0.0, 0.0]]))
    assert not guard.presses(x, np.array([[1.0, 0.0]]))  # one row: no second step
    short = mpc.CEC(sc, horizon=1)
    short(0, x)
    assert short.guard.second_margin == np.inf
    assert short.guard.step_keep(0.5, True) == pytest.approx(min(0.5, short.guard.first_keep()))


@pytest.mark.parametrize("seed", [100119, 100140])
def test_regression_random_9_at_horizon_20_waiting_at_the_edge_of_the_first_back_off(seed):
    """At horizon 20 the plan ran between obstacles whose back-offs overlap (slack up to
    1 m); the guard held the robot at the edge of m_1 while the plan pushed in, the noise
    pushed it inside, and it could not turn away (-0.031 m and -0.019 m). Held at m_2
    while its plan presses, it keeps 0.224 m and 0.154 m."""
    sc = sim.make_scenario("random-9")
    res = sim.simulate(mpc.CEC(sc, horizon=20), sc, seed=seed)
    assert res.collisions == 0 and res.min_clearance > 0.1


def test_the_escape_check_runs_inside_the_second_back_off_when_the_plan_presses():
    """Held at m_2 while its plan presses, a robot the noise pushes inside m_2 is checked
    for lingering (random-9 at horizons 12 and 15 random-walked in from there, 1 run in
    300 each); without pressing, the check waits until it is inside m_1."""
    sc = sim.make_scenario("random-9")  # σ_p = 0.08 m
    ctrl = mpc.CEC(sc)
    disc = sc.obstacles[2]  # nothing else within a metre
    out = np.array([1.0, 0.0])  # east of the disc, facing it
    x = np.array([*(disc[:2] + (disc[2] + 0.43) * out), np.pi])
    ctrl(0, x)
    guard = ctrl.guard
    here = float(sc.clearance(x[:2]))
    assert guard.first_margin < here < guard.second_margin
    standing = np.zeros((ctrl.settings.cost.horizon, 2))
    guard.pressing = False
    assert guard.escape(x, standing, here) is None
    guard.pressing = True
    escape = guard.escape(x, standing, here)
    assert escape is not None and escape.margin > escape.own
    there = float(sc.clearance(guard.next_position(x, escape.control[0])))
    assert there >= here - 1e-9  # its first step does not come closer


def test_turn_backoff_applies_where_the_nominal_turns_in_place():
    """κ_t is ``turn_backoff`` at a step whose nominal control moves less than σ_p (the
    course: 0.04 m, below 0.08 m/s) while turning at half ω_max or more, else ``backoff``."""
    sc = sim.course()
    ctrl = mpc.CEC(sc, backoff=2.0, turn_backoff=2.5)
    controls = np.array(
        [[0.5, 0.0], [0.0, 1.0], [0.05, -0.8], [0.01, 0.2], [0.3, 1.0], [0.079, 0.5]]
        + [[0.5, 0.0]] * 3
    )
    kappa = ctrl.later_backoffs(controls)
    np.testing.assert_array_equal(kappa, [2.0, 2.5, 2.5, 2.0, 2.0, 2.5, 2.0, 2.0, 2.0])
    first = ctrl.first_backoff(0.0)
    margins = ctrl.margins_for(first, kappa)
    low, high = ctrl.margins_for(first, 2.0), ctrl.margins_for(first, 2.5)
    np.testing.assert_allclose(margins, np.where(kappa == 2.5, high, low), rtol=0, atol=1e-15)
    assert margins[0] == low[0] == high[0]  # m_1 does not depend on the later κ
    # the default: no turn_backoff, ``backoff`` everywhere
    assert mpc.CECSettings().turn_backoff is None
    assert mpc.CEC(sc).later_backoffs(controls) == mpc.CECSettings().backoff == 2.5
    with pytest.raises(ValueError, match=r"turn_backoff must be a finite number >= 0, got -1"):
        mpc.CECSettings(turn_backoff=-1.0)
    with pytest.raises(ValueError, match="turn_backoff"):
        mpc.CECSettings(turn_backoff=float("nan"))
