"""The CEC against moving obstacles: rows at k + t, the guard at k + 1, the per-step bound."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import norm

import mpc
import sim
from mpc.linearize import halfspaces

SIGMA = 0.04


def _crossing(bounce: bool = True) -> sim.Scenario:
    """The course with a disc of radius 0.3 walking across it at 0.4 m/s (bouncing)."""
    walker = sim.MovingObstacle(0.3, sim.LinearPath((-2.5, 0.3), (0.4, 0.05), bounce=bounce))
    return sim.course().replace(moving_obstacles=[walker], name="moving-test")


#: States and 4-step control sequences near the crossing disc's path, for the escape
#: check's property tests.
_ROLLOUTS = dict(
    k=st.integers(0, 200),
    px=st.floats(-2.8, 2.8),
    py=st.floats(-2.8, 2.8),
    theta=st.floats(-np.pi, np.pi),
    speeds=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
    turns=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
)


def _guard_at(k: int) -> tuple[sim.Scenario, mpc.guard.Guard, np.ndarray]:
    """The crossing CEC's guard at step k (discs tabulated, m_1 = 0.15 m), and the discs
    at k + 1 ... k + H."""
    sc = _crossing()
    guard = mpc.CEC(sc).guard
    ahead = sc.obstacles_at(k + np.arange(1, guard.escape_steps + 1))
    guard.set_step(k, np.swapaxes(sc.obstacles_at(np.array([k, k + 1])), 1, 2), ahead)
    guard.first_margin = 0.15
    return sc, guard, ahead


def test_the_qp_rows_of_a_moving_disc_take_its_centre_at_k_plus_t():
    sc = _crossing()
    ctrl = mpc.CEC(sc, moving_screen=None)  # (screened, it may be left out: test_mpc_screen)
    N = ctrl.horizon
    x = sc.x0.copy()
    for k in range(12):
        u = ctrl(k, x)
        x = sim.step(x, u, sc.dt)
    k = 12
    ctrl(k, x)
    expected = sc.obstacles_at(k + np.arange(1, N + 1))
    np.testing.assert_array_equal(ctrl.qp.step_obstacles, expected)
    normals, offsets = halfspaces(ctrl.qp.nominal_states[1:, :2], expected, fallback=x[:2])
    np.testing.assert_array_equal(ctrl.qp.normals, normals)
    np.testing.assert_array_equal(ctrl.qp.offsets, offsets)
    n_rows = ctrl.qp.layout.n_rows
    assert ctrl.qp.layout.rows.obstacles.width == len(sc.obstacles) + 1  # rows per step
    ctrl(k + 1, x)
    assert ctrl.qp.layout.n_rows == n_rows  # the pattern is fixed


def test_a_static_scenario_gets_no_step_obstacles():
    ctrl = mpc.CEC(sim.course())
    ctrl(0, sim.course().x0.copy())
    assert ctrl.qp.step_obstacles is None


def test_step_risk_is_against_the_disc_at_the_next_step_and_bounds_a_monte_carlo():
    sc = _crossing(bounce=False)
    ctrl = mpc.CEC(sc)
    k = 20
    ctrl(k, np.array([2.0, -2.0, 0.0]))  # sets the step; the robot is far from the disc
    disc = sc.obstacles_at(k + 1)[-1]
    now = sc.obstacles_at(k)[-1]
    assert np.hypot(*(disc[:2] - now[:2])) > 0.19  # it moved 0.2 m in the step
    rng = np.random.default_rng(3)
    for d in (0.05, 0.08, 0.12):
        p = disc[:2] + (disc[2] + d) * np.array([np.cos(2.0), np.sin(2.0)])
        bound = ctrl.step_risk(p)
        assert bound == pytest.approx(norm.sf(d / SIGMA), rel=1e-6)  # the rest are far
        hits = sc.in_collision(p + rng.standard_normal((300_000, 2)) * SIGMA, k=k + 1).mean()
        assert hits <= bound
        assert hits >= 0.8 * bound


def test_one_step_trials_near_a_moving_disc_collide_no_more_than_the_bound_claims():
    """Many states near the moving disc, one CEC step each, many noise draws per step.

    From each state the CEC books the bound p_k = Σ Φ(−d_j / σ) of the executed step's
    next position against every disc where it is at k + 1; the empirical collision
    frequency of the noisy step is at most that (within 3 binomial deviations), the
    trials' total at most their bounds' total, and a step whose QP met the first
    back-off (no slack; the main or the rescue solver's solution) ends outside m_1 of the
    disc where it then is (the first predicted position is exact, its row the disc at
    k + 1). A disc coming at the robot
    faster than it can leave (it cannot reverse) may leave no such step: then the bound
    booked is larger, and the account pays for it.
    """
    sc = _crossing()
    ctrl = mpc.CEC(sc)
    rng = np.random.default_rng(11)
    draws = 4000
    total_hits, total_bound, met = 0.0, 0.0, 0
    for _ in range(160):
        k = int(rng.integers(0, 200))
        disc = sc.obstacles_at(k)[-1]
        angle = rng.uniform(0.0, 2.0 * np.pi)
        x = np.array(
            [
                *(
                    disc[:2]
                    + (disc[2] + rng.uniform(0.1, 0.8)) * np.array([np.cos(angle), np.sin(angle)])
                ),
                rng.uniform(-np.pi, np.pi),
            ]
        )
        if sc.clearance(x[:2], k=k) <= 0.05:
            continue
        ctrl.reset()
        u = ctrl(k, x)
        info = ctrl.step_info()
        noise = rng.standard_normal((draws, 3)) * np.asarray(sc.noise_std)
        nxt = sim.step(np.broadcast_to(x, (draws, 3)), np.broadcast_to(u, (draws, 2)), sc.dt, noise)
        hits = sc.in_collision(nxt[:, :2], k=k + 1).mean()
        bound = info["risk"]
        assert hits <= bound + 3.0 * np.sqrt(max(bound, 1e-12) / draws) + 1e-12
        total_hits += hits
        total_bound += bound
        clean = sim.step(x, u, sc.dt)
        plan = ctrl.plan
        solved = plan.fallback in (None, mpc.Fallback.RESCUE)  # a QP solution (cold starts)
        if solved and plan.slacks[0] <= 1e-7:
            met += 1
            assert sc.clearance(clean[:2], k=k + 1) >= ctrl.margins[0] - 1e-4
            assert bound <= 5 * norm.sf(info["backoff"])  # at most a few discs and walls near
    assert met > 20
    assert total_hits > 0  # the trials come close enough to see collisions
    assert total_hits <= total_bound + 1e-9


@pytest.mark.parametrize("seed", [0, 1])
def test_closed_loop_runs_keep_clear_of_a_crossing_disc(seed):
    sc = _crossing()
    result = sim.simulate(mpc.CEC(sc), sc, seed=seed)
    assert result.collisions == 0
    assert result.min_clearance > 0.0
    assert np.all(np.isfinite(result.controls))


def test_the_nlp_refuses_moving_obstacles():
    with pytest.raises(ValueError, match="moving obstacles"):
        mpc.NLP(_crossing())


def test_a_controller_for_the_moving_scenario_is_refused_on_the_static_one():
    sc = _crossing()
    ctrl = mpc.CEC(sc)
    with pytest.raises(ValueError, match="moving obstacles differ"):
        sim.simulate(ctrl, sc.replace(moving_obstacles=[]), seed=0)
    with pytest.raises(ValueError, match="moving obstacles differ"):
        sim.simulate(mpc.CEC(sim.course()), sc, seed=0)
    sim.simulate(ctrl, sc.replace(steps=30), seed=0)  # a shorter run of the same problem


def test_the_guide_and_the_gap_hull_leave_moving_discs_alone():
    """With moving obstacles the guided and hull half-spaces are not used (static only):
    the runs equal those without the settings, and keep their clearance."""
    sc = sim.make_scenario("crossing", steps=60)
    plain = sim.simulate(mpc.CEC(sc), sc, seed=3)
    both = sim.simulate(mpc.CEC(sc, halfspace_guide=True, gap_hull=True), sc, seed=3)
    np.testing.assert_array_equal(plain.states, both.states)
    assert plain.summary()["collisions"] == 0


@settings(max_examples=40, deadline=None)
@given(**_ROLLOUTS)
def test_a_disc_judged_out_of_reach_keeps_m1_plus_the_spread_from_every_rollout_step(
    k, px, py, theta, speeds, turns
):
    """Guard.moving_near(x, seq) False: at every step t of the rollout of ``seq`` the
    moving disc (where it is at k + t) is at least m_1 + κ_e σ_p √t away."""
    sc, guard, ahead = _guard_at(k)
    H = guard.escape_steps
    x = np.array([px, py, theta])
    seq = np.column_stack([speeds, turns])
    if guard.moving_near(x, seq):
        return
    positions = sim.model.euler_states(x, seq, sc.dt)[1:, :2]
    disc = ahead[:, -1]
    gap = np.hypot(*(positions - disc[:, :2]).T) - disc[:, 2]
    spread = guard.escape_backoff * SIGMA * np.sqrt(np.arange(1, H + 1))
    assert np.all(gap - spread >= guard.first_margin - 1e-12)


@settings(max_examples=60, deadline=None)
@given(
    k=st.integers(0, 200),
    gap=st.floats(0.0, 2.5),
    angle=st.floats(-np.pi, np.pi),
    speeds=st.lists(st.floats(-0.5, 1.5), min_size=1, max_size=9),
)
def test_moving_near_is_the_rollout_bound_computed_independently(k, gap, angle, speeds):
    """Guard.moving_near (scalar arithmetic, the controls clipped and padded to H) says
    True exactly where the rollout bound, computed here with numpy, lets the moving disc
    come within m_1 (up to rounding at the boundary): it never skips a check the bound
    asks for, and never asks for one it does not. The robot is put ``gap`` from the
    disc's edge, so that many cases sit near the bound's boundary."""
    sc, guard, ahead = _guard_at(k)
    H = guard.escape_steps
    cx, cy, r = sc.obstacles_at(k)[-1]
    px, py = cx + (r + gap) * np.cos(angle), cy + (r + gap) * np.sin(angle)
    x = np.array([px, py, 0.3])
    controls = np.column_stack([speeds, np.zeros(len(speeds))])
    seq = np.clip(controls[:H], guard.u_lo, guard.u_hi)
    seq = np.vstack([seq, np.repeat(seq[-1:], H - len(seq), axis=0)])
    path = sc.dt * np.cumsum(np.abs(seq[:, 0]))  # the farthest position t can be
    disc = ahead[:, -1]
    edge = np.hypot(*(x[:2] - disc[:, :2]).T) - disc[:, 2]
    spread = guard.escape_backoff * SIGMA * np.sqrt(np.arange(1, H + 1))
    slack = (edge - path - spread - guard.first_margin).min()
    if abs(slack) > 1e-12:
        assert guard.moving_near(x, controls) == (slack < 0)


@settings(max_examples=60, deadline=None)
@given(**_ROLLOUTS)
def test_the_escape_check_s_own_margin_is_escape_margin_of_the_plan(
    k, px, py, theta, speeds, turns
):
    """The escape check's margin of the plan about to be executed (scalar arithmetic, the
    discs tabulated) is Guard.escape_margin of the same sequence (sim.safety.escape), to
    the last bits: the same float operations."""
    _, guard, _ = _guard_at(k)
    x = np.array([px, py, theta])
    seq = np.column_stack([speeds, turns])
    assert guard._own_margin(x, seq) == pytest.approx(float(guard.escape_margin(x, seq)), abs=1e-12)
