"""The Gymnasium environment with moving obstacles: observation, bounds, cost at the step."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium")

import sim
from sim.env import MOVING_FEATURES, TrackingEnv


def _walker_scenario(**changes) -> sim.Scenario:
    walkers = [
        sim.MovingObstacle(0.3, sim.LinearPath((-2.5, 0.3), (0.4, 0.05), bounce=True)),
        sim.MovingObstacle(0.2, sim.LinearPath((0.0, -2.5), (0.0, 0.3), bounce=True)),
    ]
    return sim.course().replace(moving_obstacles=walkers, **changes)


def test_a_static_scenario_keeps_its_observation():
    env = TrackingEnv("course")
    assert env.observation_space.shape == (6 + 3 * 5,)


@pytest.mark.parametrize("m", [1, 2, 4])
def test_the_nearest_moving_obstacles_are_observed_padded_and_in_bounds(m):
    sc = _walker_scenario(steps=60)
    env = TrackingEnv(sc, moving_observed=m)
    assert env.observation_space.shape == (6 + 15 + MOVING_FEATURES * m,)
    rng = np.random.default_rng(0)
    for episode in range(3):
        obs, _ = env.reset(seed=episode)
        done = False
        k = 0
        while not done:
            assert env.observation_space.contains(obs)
            rows = obs[21:].reshape(m, MOVING_FEATURES)
            x = env._states[k]
            discs = sc.obstacles_at(k)[len(sc.obstacles) :]
            edge = np.hypot(*(discs[:, :2] - x[:2]).T) - discs[:, 2]
            order = np.argsort(edge)[:m]
            np.testing.assert_allclose(rows[: len(order), 4], discs[order, 2])
            rel = discs[order[0], :2] - x[:2]
            assert np.hypot(*rows[0, :2]) == pytest.approx(np.hypot(*rel))
            assert np.all(rows[len(order) :] == 0.0)  # padding
            velocity = (sc.obstacles_at(k + 1)[-2:] - sc.obstacles_at(k)[-2:])[:, :2] / sc.dt
            assert np.hypot(*rows[0, 2:4]) == pytest.approx(np.hypot(*velocity[order[0]]))
            obs, _, terminated, truncated, info = env.step(rng.uniform([0, -1], [1, 1]))
            k += 1
            done = terminated or truncated
            assert info["cost"] == float(terminated)


def test_cost_is_one_on_the_step_a_moving_disc_hits_the_robot():
    walker = sim.MovingObstacle(0.3, sim.LinearPath((-2.0, 0.0), (0.4, 0.0)))
    sc = sim.course().replace(
        obstacles=np.zeros((0, 3)),
        x0=np.array([0.0, 0.0, 0.0]),
        steps=40,
        noise_std=(0.0, 0.0, 0.0),
        moving_obstacles=[walker],
    )
    env = TrackingEnv(sc)
    env.reset(seed=0)
    costs = []
    for _ in range(40):
        *_, terminated, truncated, info = env.step([0.0, 0.0])
        costs.append(info["cost"])
        if terminated or truncated:
            break
    # the disc's edge reaches the standing robot after 1.7 m: step 9 (centre at -0.2)
    assert costs == [0.0] * 8 + [1.0]
    assert info["collisions"] == 1 and info["min_clearance"] < 0


def test_moving_observed_is_validated():
    with pytest.raises(ValueError, match="moving_observed"):
        TrackingEnv(_walker_scenario(), moving_observed=-1)
    with pytest.raises(ValueError, match="moving_observed"):
        TrackingEnv(_walker_scenario(), moving_observed=1.5)


def test_render_draws_the_discs_at_the_step():
    env = TrackingEnv(_walker_scenario(steps=10), render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(5):
        env.step([0.5, 0.0])
    assert np.abs(first.astype(int) - env.render().astype(int)).sum() > 0
