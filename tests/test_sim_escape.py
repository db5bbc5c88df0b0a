"""The escape check (sim.safety.escape) and its use by both controllers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gpi
import mpc
import sim
from sim.safety.escape import escape_margins, escape_sequences


def test_sequences_stay_within_the_limits_and_include_turn_then_drive():
    sc = sim.course()
    seqs = escape_sequences(sc, 4)
    assert seqs.shape == (25 + 2 * 3, 4, 2)
    assert np.all(seqs[..., 0] >= sc.v_range[0]) and np.all(seqs[..., 0] <= sc.v_range[1])
    assert np.all(seqs[..., 1] >= sc.w_range[0]) and np.all(seqs[..., 1] <= sc.w_range[1])
    turn_then_drive = [[0.0, 1.0], [0.0, 1.0], [1.0, 0.0], [1.0, 0.0]]
    assert any(np.array_equal(s, turn_then_drive) for s in seqs)
    with pytest.raises(ValueError, match="steps must be an int >= 1, got 0"):
        escape_sequences(sc, 0)


@settings(max_examples=25, deadline=None)
@given(
    x=st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5), st.floats(-np.pi, np.pi)),
    kappa=st.floats(0.0, 5.0),
    seed=st.integers(0, 2**16),
)
def test_margin_is_the_worst_step_of_an_explicit_rollout(x, kappa, seed):
    sc = sim.course()
    rng = np.random.default_rng(seed)
    seq = np.column_stack([rng.uniform(0, 1, 5), rng.uniform(-1, 1, 5)])
    state, worst = np.array(x, dtype=float), np.inf
    for t, u in enumerate(seq, start=1):
        state = sim.step(state, u, sc.dt)
        worst = min(worst, sc.clearance(state[:2]) - kappa * 0.04 * np.sqrt(t))
    assert escape_margins(sc, x, seq, kappa) == pytest.approx(worst, abs=1e-12)
    batch = escape_margins(sc, x, np.stack([seq, seq]), kappa)
    assert batch.shape == (2,) and batch[0] == pytest.approx(worst, abs=1e-12)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="controls of shape"):
        escape_margins(sim.course(), np.zeros(3), np.zeros((4, 3)), 3.0)


def test_cec_escape_margin_is_the_shared_one():
    sc = sim.course()
    ctrl = mpc.CEC(sc)
    x = np.array([0.3, 1.2, 0.1])
    seqs = ctrl.escape_candidates
    np.testing.assert_array_equal(ctrl.escape_margin(x, seqs), escape_margins(sc, x, seqs, 3.0))


def test_gpi_policy_with_no_safe_candidate_escapes_instead_of_turning_towards_the_obstacle():
    """Beside C1 at 0.17 m, facing 1.1 rad off its centre: every forward move comes closer,
    so no candidate keeps the 0.18 m margin. The policy must not pick a turn in place by a
    tie of the next clearance; the escape turns away (left here) to leave."""
    sc = sim.course()
    policy = gpi.solve(sc, gpi.Grid.small(), progress=False)
    centre, radius = sc.obstacles[1, :2], sc.obstacles[1, 2]
    d = radius + 0.17
    x = np.array([centre[0] + d, centre[1], sim.wrap_angle(np.pi + 1.1)])  # centre at π
    u = policy(0, x)
    info = policy.step_info()
    assert info["fallback"] == "escape" and info["candidates_safe"] == 0
    seqs = escape_sequences(sc, gpi.policy.ESCAPE_STEPS)
    margins = escape_margins(sc, x, seqs, gpi.policy.ESCAPE_BACKOFF)
    np.testing.assert_array_equal(u, seqs[int(np.argmax(margins)), 0])
    # the escape leaves more room than lingering (turning in place the other way)
    linger = np.tile([0.0, -1.0], (gpi.policy.ESCAPE_STEPS, 1))
    assert margins.max() > escape_margins(sc, x, linger, gpi.policy.ESCAPE_BACKOFF)


def test_regression_gpi_course_seed_101048_turned_in_place_into_c1():
    """Default policy, course seed 101048: at 0.18 m from C1 with no safe candidate it took
    the first of the tied turns in place, towards C1, for five steps (min clearance
    −0.015 m). With the escape the run keeps clear."""
    policy = gpi.solve(sim.course(), progress=False)
    res = sim.simulate(policy, sim.course().replace(steps=30), seed=101048)
    assert res.summary()["collisions"] == 0 and res.summary()["min_clearance"] > 0.05


BOX = (-3.0, 3.0, -3.0, 3.0)


@pytest.mark.parametrize(
    ("position", "discs", "expected"),
    [
        ((2.8, 0.0), [], np.pi),  # by the east wall: west
        ((-2.8, 0.5), [], 0.0),  # by the west wall: east
        ((0.3, 2.9), [], -np.pi / 2),  # by the north wall: south
        ((2.8, 2.8), [], -3 * np.pi / 4),  # in the north-east corner: out of it
        ((1.0, 0.0), [(0.0, 0.0, 0.5)], 0.0),  # east of a disc: further east
        ((0.0, -1.0), [(0.0, 0.0, 0.5)], -np.pi / 2),
    ],
)
def test_away_heading_points_away_from_the_nearest_walls_and_discs(position, discs, expected):
    away = sim.safety.escape.away_heading(position, BOX, np.array(discs).reshape(-1, 3), 0.04)
    assert away is not None
    assert abs(sim.wrap_angle(away - expected)) < 1e-6


def test_away_heading_is_none_where_the_pushes_cancel():
    assert sim.safety.escape.away_heading((0.0, 0.0), BOX, np.zeros((0, 3)), 0.04) is None


def test_best_escape_breaks_a_tie_of_turns_in_place_towards_the_open_side():
    """Standing still has the same margin whichever way the robot turns; the first-listed
    turn (clockwise) made a robot by the east wall of random-355 turn back and forth facing
    the wall until the noise pushed it in (collisions 8 -> 4 of 2,000 runs with the tie
    broken towards the open side)."""
    sc = sim.course()
    seqs = escape_sequences(sc, 4)
    standing = np.all(seqs[:, :, 0] == 0.0, axis=1)
    margins = np.where(standing, -0.1, -0.5)  # every turn in place ties; the rest is worse
    best = sim.safety.escape.best_escape(margins, seqs, 1.4, sc.dt, np.pi)
    assert standing[best] and seqs[best, 0, 1] == sc.w_range[1]  # counter-clockwise, to π
    best = sim.safety.escape.best_escape(margins, seqs, -1.4, sc.dt, -np.pi)
    assert standing[best] and seqs[best, 0, 1] == sc.w_range[0]
    # no tie, or no heading to prefer: the largest margin
    margins[7] = 0.0
    assert sim.safety.escape.best_escape(margins, seqs, 1.4, sc.dt, np.pi) == 7
    margins[7] = -0.5
    assert sim.safety.escape.best_escape(margins, seqs, 1.4, sc.dt, None) == int(np.argmax(margins))


def test_the_cec_escape_by_a_wall_turns_towards_the_open_side():
    """A robot inside m_1 of the east wall, facing it at 0.6 rad and standing (a plan that
    only turns in place): the escape turns it counter-clockwise, towards the room."""
    sc = sim.Scenario(
        reference=sim.Waypoints([(2.9, 0.0), (2.9, 0.5), (2.9, 1.0)], closed=False),
        obstacles=np.zeros((0, 3)),
        x0=np.array([2.9, 0.0, 0.6]),
        noise_std=(0.08, 0.08, 0.008),
        name="by-the-wall",
    )
    ctrl = mpc.CEC(sc)
    x = np.array([2.9, 0.0, 0.6])
    ctrl(0, x)
    guard = ctrl.guard
    here = float(sc.clearance(x[:2]))
    assert here < guard.first_margin
    escape = guard.escape(x, np.zeros((ctrl.settings.cost.horizon, 2)), here)
    assert escape is not None and escape.control[1] > 0.0


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_away_heading_refuses_a_scale_that_is_not_positive(scale):
    with pytest.raises(ValueError, match="scale must be a finite number > 0"):
        sim.safety.escape.away_heading((0.0, 0.0), BOX, np.zeros((0, 3)), scale)
