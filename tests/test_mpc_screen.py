"""The CEC's screening of moving discs out of a QP (``CECSettings.moving_screen``)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpc
import sim


def _far_state(sc: sim.Scenario, distance: float = 2.5) -> tuple[int, np.ndarray]:
    """A step k and a state on the reference at k whose moving disc is ``distance`` away
    or more, at k and k + 10."""
    for k in range(0, sc.steps, 3):
        ref = sc.references(np.array([k]))[0]
        gaps = [
            np.hypot(*(ref[:2] - sc.obstacles_at(i)[-1, :2])) - sc.obstacles_at(i)[-1, 2]
            for i in (k, k + 10)
        ]
        if min(gaps) > distance:
            return k, ref.copy()
    raise AssertionError("no step of the reference is that far from every disc")


def _screen_rule(qp, x0, positions) -> list[int]:
    """The documented rule, computed with numpy: a moving disc is screened when its edge is
    beyond m_1 + max|v| dt from x0 at step 1 and beyond m_t + screen_distance from the
    nominal position at every step t, each where it is at that step."""
    discs = qp.step_obstacles[:, qp.n_static :]  # (N, m, 3)
    edge = np.hypot(positions[:, None, 0] - discs[..., 0], positions[:, None, 1] - discs[..., 1])
    edge -= discs[..., 2] + qp.margins[:, None]
    start = np.hypot(x0[0] - discs[0, :, 0], x0[1] - discs[0, :, 1]) - discs[0, :, 2]
    reach = max(abs(v) for v in qp.v_range) * qp.dt + qp.margins[0]
    keep = (edge.min(axis=0) > qp.screen_distance) & (start > reach)
    return [qp.n_static + j for j in np.flatnonzero(keep)]


def _update(ctrl: mpc.CEC, k: int, x0: np.ndarray, nominal: np.ndarray) -> None:
    """Update the controller's QP at step k about the nominal positions (N + 1, 2)."""
    sc, qp = ctrl.scenario, ctrl.qp
    N = qp.horizon
    states = np.zeros((N + 1, 3))
    states[:, :2] = nominal
    qp.set_obstacles(sc.obstacles_at(k + np.arange(1, N + 1)))
    qp.set_margins(ctrl.margins_for(ctrl.first_backoff(0.0)))
    qp.update(x0, states, np.zeros((N, 2)), sc.references(k + 1 + np.arange(N)))


@settings(max_examples=60, deadline=None)
@given(
    k=st.integers(0, 200),
    x=st.floats(-2.8, 2.8),
    y=st.floats(-2.8, 2.8),
    start=st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5)),
    step=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
)
def test_a_qp_screens_exactly_the_moving_discs_the_rule_names_and_relaxes_their_rows(
    k, x, y, start, step
):
    """A straight nominal from x0 + ``start`` (a cold start's nominal need not begin
    where the robot is)."""
    sc = sim.make_scenario("crossing")
    ctrl = mpc.CEC(sc)
    qp = ctrl.qp
    N = qp.horizon
    x0 = np.array([x, y, 0.0])
    nominal = x0[:2] + np.add(start, np.outer(np.arange(N + 1), step))
    nominal[0] = x0[:2]
    _update(ctrl, k, x0, nominal)
    states = np.zeros((N + 1, 3))
    states[:, :2] = nominal
    assert qp.screened == _screen_rule(qp, x0, states[1:, :2])
    rows = qp.layout.rows.obstacles.view(qp.lower)  # (N, n)
    for j in range(qp.n_obstacles):
        if j in qp.screened:
            assert np.all(rows[:, j] == -np.inf)
        else:
            np.testing.assert_array_equal(rows[:, j], qp.offsets[:, j] + qp.margins)


@pytest.mark.parametrize("name", ["patrol", "oncoming"])
@pytest.mark.parametrize("solver", ["daqp", "cvxpy"])
def test_a_screened_disc_gives_the_solution_of_the_scenario_without_it(name, solver):
    """From a state far from the disc, with an exact solver: the screened QP's control is
    the one of the same scenario with the disc removed, and the one of the QP that keeps
    the disc's rows (they are inactive there)."""
    if solver not in mpc.available_solvers():
        pytest.skip(f"{solver} is not installed")
    sc = sim.make_scenario(name)
    k, x = _far_state(sc)
    fixed = dict(
        solver=solver, horizon=9, gap_backoff=False
    )  # (the same horizon for the three, no probes)
    screened = mpc.CEC(sc, **fixed)
    kept = mpc.CEC(sc, moving_screen=None, **fixed)
    without = mpc.CEC(sc.replace(moving_obstacles=[]), **fixed)
    u = screened(k, x)
    assert screened.qp.n_obstacles == screened.qp.n_static  # the QP without the disc's rows
    assert kept.qp.screened == [] and kept.qp.n_obstacles == kept.qp.n_static + 1
    tol = 1e-6 if solver == "daqp" else 1e-3
    np.testing.assert_allclose(u, without(k, x), atol=tol)
    np.testing.assert_allclose(u, kept(k, x), atol=tol)


def test_no_disc_is_screened_within_reach_of_the_first_step():
    """Next to the disc the first step's rows are kept whatever the nominal (here one
    that stays 3 m away): the QP's first position keeps m_1 from it as without the
    screening; a step further out, the same nominal screens it."""
    sc = sim.make_scenario("patrol")
    ctrl = mpc.CEC(sc)
    k = 40
    cx, cy, r = sc.obstacles_at(k + 1)[-1]
    reach = max(abs(v) for v in sc.v_range) * sc.dt + ctrl.margins_for(ctrl.first_backoff(0.0))[0]
    away = np.tile([cx, cy + 3.0 + r], (ctrl.horizon + 1, 1))
    for gap, screened in ((0.95 * reach, []), (1.05 * reach, [0])):
        x0 = np.array([cx + r + gap, cy, 0.0])
        _update(ctrl, k, x0, np.vstack([x0[:2], away[1:]]))
        assert ctrl.qp.screened == screened


def test_moving_screen_is_checked_and_in_the_identity_only_with_moving_obstacles():
    with pytest.raises(ValueError, match="moving_screen"):
        mpc.CECSettings(moving_screen=-1.0)
    with pytest.raises(TypeError, match="moving_screen"):
        mpc.CECSettings(moving_screen="2")
    assert "moving_screen" not in mpc.CEC(sim.make_scenario("course")).identity()
    identity = mpc.CEC(sim.make_scenario("patrol"), moving_screen=None).identity()
    assert identity["moving_screen"] is None
    assert mpc.CEC(sim.make_scenario("patrol")).qp.screen_distance == pytest.approx(1.0)
    assert mpc.CEC(sim.make_scenario("patrol"), moving_screen=None).qp.screen_distance is None


@pytest.mark.parametrize("solver", ["daqp", "cvxpy"])
def test_one_disc_of_two_screened_has_its_rows_relaxed_in_the_full_qp(solver):
    """patrol with a second, parked disc in a far corner; the robot next to the
    patrolling one: the full QP is solved, the parked disc's rows relaxed, and the
    control is the one of the scenario without the parked disc (exact solver)."""
    if solver not in mpc.available_solvers():
        pytest.skip(f"{solver} is not installed")
    base = sim.make_scenario("patrol")
    parked = sim.MovingObstacle(0.2, sim.LinearPath((-2.7, 2.7), (0.0, 0.0)))
    sc = base.replace(moving_obstacles=[*base.moving_obstacles, parked])
    k = 40
    cx, cy, r = sc.obstacles_at(k)[0]
    x = np.array([cx + r + 0.3, cy, np.pi / 2])
    both = mpc.CEC(
        sc, solver=solver, horizon=9, gap_backoff=False
    )  # (a fixed horizon: no probe runs)
    u = both(k, x)
    assert both.qp.n_obstacles == 2 and both.qp.screened == [1]
    rows = both.qp.layout.rows.obstacles.view(both.qp.lower)
    assert np.all(rows[:, 1] == -np.inf) and np.all(np.isfinite(rows[:, 0]))
    one = mpc.CEC(base, solver=solver)
    tol = 1e-6 if solver == "daqp" else 1e-3
    np.testing.assert_allclose(u, one(k, x), atol=tol)
