"""sim.model.rollout and its unchecked kernel euler_states: repeated model steps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import sim
from sim.model import euler_states, rollout

finite = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    x=arrays(np.float64, 3, elements=finite),
    u=arrays(
        np.float64, st.tuples(st.integers(1, 4), st.integers(1, 8), st.just(2)), elements=finite
    ),
    dt=st.floats(0.01, 1.0),
)
def test_rollout_is_repeated_steps(x, u, dt):
    states = rollout(x, u, dt)
    assert states.shape == (*u.shape[:-1], 3)
    for c in range(u.shape[0]):
        state = x
        for t in range(u.shape[1]):
            state = sim.step(state, u[c, t], dt)
            np.testing.assert_allclose(states[c, t, :2], state[:2], rtol=1e-12, atol=1e-12)
            turn = sim.wrap_angle(states[c, t, 2] - state[2])  # step wraps, rollout does not
            assert abs(turn) < 1e-12


def test_rollout_refuses_bad_input():
    with pytest.raises(ValueError, match="dt"):
        rollout(np.zeros(3), np.zeros((2, 2)), 0.0)
    with pytest.raises(ValueError, match="controls"):
        rollout(np.zeros(3), np.zeros((0, 2)), 0.5)
    with pytest.raises(ValueError, match="finite"):
        rollout(np.zeros(3), np.full((2, 2), np.nan), 0.5)


@settings(max_examples=40, deadline=None)
@given(
    x=arrays(np.float64, st.sampled_from([(3,), (2, 3)]), elements=finite),
    u=arrays(np.float64, st.tuples(st.integers(1, 9), st.just(2)), elements=finite),
    dt=st.floats(0.01, 1.0),
)
def test_the_kernel_starts_at_x_and_is_the_rollout_bit_for_bit(x, u, dt):
    # the controllers' hot paths call the kernel; the checked rollout is its rows 1 ...
    states = euler_states(x, u, dt)
    assert states.shape == (*x.shape[:-1], len(u) + 1, 3)
    np.testing.assert_array_equal(states[..., 0, :], np.broadcast_to(x, states[..., 0, :].shape))
    np.testing.assert_array_equal(states[..., 1:, :], rollout(x, u, dt))
    if x.ndim == 1:  # and each row is one model step from the row before (unwrapped heading)
        for t in range(len(u)):
            after = sim.step(states[t], u[t], dt)
            np.testing.assert_allclose(states[t + 1, :2], after[:2], rtol=1e-12, atol=1e-12)
            assert abs(sim.wrap_angle(states[t + 1, 2] - after[2])) < 1e-12
