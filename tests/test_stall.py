"""The stall metric: Result.stalled_steps, in summary() and in sim.Evaluation."""

from functools import partial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpc
import sim
from sim.stall import LEAD, MIN_ADVANCE, SHARE, WINDOW, stalled_mask

STILL = int((1 - SHARE) * WINDOW)  # steps standing still before the window counts a stall


class StopFor:
    """The default CEC, except that it stops (v = ω = 0) at steps ``start`` ... ``stop - 1``."""

    def __init__(self, scenario, start, stop):
        self.cec, self.start, self.stop = mpc.CEC(scenario), start, stop

    def reset(self):
        self.cec.reset()

    def __call__(self, k, x):
        u = self.cec(k, x)
        return np.zeros(2) if self.start <= k < self.stop else u


def test_a_controller_that_stops_for_100_steps_stalls_for_about_85():
    result = sim.simulate(StopFor(sim.course(), 80, 180), sim.course(), seed=0)
    stalled = np.flatnonzero(result.stalled)
    # stalled once 3/4 of the window stood still, until the robot has driven a few steps
    assert 100 - WINDOW <= result.stalled_steps <= 100 - STILL + 8
    assert stalled.min() >= 80 + STILL - 5 and stalled.max() <= 188
    assert result.summary()["stalled_steps"] == result.stalled_steps


def test_a_cec_with_horizon_15_stalls_behind_the_obstacles_of_random_5():
    """random-5: an open path between two discs 0.1 m apart; without the guide (the
    earlier defaults) the robot dithers there, with it (today's default) it goes round."""
    scenario = sim.make_scenario("random-5")
    before = dict(halfspace_guide=False, gap_hull=False, path_field=False)
    result = sim.simulate(mpc.CEC(scenario, horizon=15, **before), scenario, seed=0)
    assert result.collisions == 0 and result.stalled_steps >= 20
    guided = sim.simulate(mpc.CEC(scenario, horizon=15), scenario, seed=0)
    assert guided.collisions == 0 and guided.stalled_steps == 0


@pytest.mark.parametrize("name", ["course", "circle"])
def test_the_default_cec_does_not_stall_on_good_runs(name):
    scenario = sim.make_scenario(name)
    for seed in range(3):
        assert sim.simulate(mpc.CEC(scenario), scenario, seed=seed).stalled_steps == 0


def test_a_p_controller_on_an_obstacle_free_circle_does_not_stall():
    scenario = sim.make_scenario("circle", obstacles=[])
    for seed in range(5):
        assert sim.simulate(sim.PController(scenario), scenario, seed=seed).stalled_steps == 0


def test_the_evaluation_aggregates_it():
    scenario = sim.course().replace(steps=60)
    ev = sim.evaluate(partial(StopFor, scenario, 10, 50), scenario, seeds=range(2))
    assert "stalled_steps" in ev.metric_names and ev.stalled_runs == 2
    assert ev.stats["stalled_steps"].min >= 40 - WINDOW
    again = sim.Evaluation.from_dict(ev.to_dict())
    assert again.stalled_runs == 2


def _loop_refs(steps: int = 240) -> np.ndarray:
    return sim.Circle(radius=2.0, period=100)(np.arange(steps + 1))


@settings(max_examples=50, deadline=None)
@given(lag=st.integers(0, 10), offset=st.floats(-0.5, 0.5), seed=st.integers(0, 2**32 - 1))
def test_a_robot_that_follows_the_reference_late_or_beside_it_never_stalls(lag, offset, seed):
    refs = _loop_refs()
    late = np.vstack([np.repeat(refs[:1], lag, axis=0), refs[: len(refs) - lag]])
    normal = np.column_stack([-np.sin(late[:, 2]), np.cos(late[:, 2])])
    noise = np.random.default_rng(seed).normal(0.0, 0.05, (len(refs), 2))
    states = late.copy()
    states[:, :2] += offset * normal + noise
    assert not stalled_mask(states, refs).any()


@settings(max_examples=50, deadline=None)
@given(start=st.integers(0, 200), length=st.integers(0, 70))
def test_a_robot_that_stands_still_stalls_from_the_window_on(start, length):
    """(Standing for a whole lap of a loop, the robot is where it would be on time.)"""
    refs = _loop_refs()
    stop = min(start + length, len(refs))
    states = refs.copy()
    states[start:stop] = refs[start]  # stands at r_start until `stop`, then jumps back on
    count = int(stalled_mask(states, refs)[1:].sum())
    # stalled from (1 - SHARE) W steps into the stop (and not before step W) to its end
    expected = max(0, stop - max(start + STILL + 1, WINDOW))
    assert abs(count - expected) <= 1


def test_no_stall_when_the_reference_stops():
    """An open path that has ended: the robot waiting at its end is not stalled."""
    refs = np.zeros((100, 3))
    refs[:30, 0] = np.linspace(0.0, 4.0, 30)
    refs[30:, 0] = 4.0
    states = refs.copy()
    states[25:, :2] = refs[25, :2]  # stops 0.7 m short of the end
    assert stalled_mask(states, refs)[60:].sum() == 0


@settings(max_examples=30, deadline=None)
@given(step=st.floats(0.05, 0.3), ahead=st.floats(0.5, 5.0), heading=st.floats(-3.1, 3.1))
def test_a_robot_that_waits_ahead_of_its_reference_and_then_tracks_never_stalls(
    step, ahead, heading
):
    """The reference (a straight line, ``step`` m a step) reaches the robot, which waited
    ``ahead`` m along it, and the robot then tracks it on time. Before LEAD the point the
    robot was at banked the whole lead, and once tracking on time it looked stalled for
    up to 40 steps (slow references: a loop's nearest point carried ahead of a robot
    beside it did the same, random-769 at 0.1 m/s)."""
    n = 240
    direction = np.array([np.cos(heading), np.sin(heading)])
    refs = np.zeros((n + 1, 3))
    refs[:, :2] = np.minimum(np.arange(n + 1) * step, 30.0)[:, None] * direction
    refs[:, 2] = heading
    states = refs.copy()
    arrive = int(np.ceil(ahead / step))
    states[:arrive, :2] = ahead * direction
    assert not stalled_mask(states, refs).any()


def test_the_lead_keeps_a_robot_on_time_out_of_the_stalls():
    """LEAD <= (1 - SHARE) MIN_ADVANCE: a robot at or ahead of the reference's arc length
    at step k has made at least MIN_ADVANCE − LEAD >= SHARE x the advance (module docstring)."""
    assert 0.0 < LEAD <= (1.0 - SHARE) * MIN_ADVANCE


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="states and refs must have the same number of rows"):
        stalled_mask(np.zeros((5, 3)), np.zeros((6, 3)))
