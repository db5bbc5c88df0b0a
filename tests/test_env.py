"""sim.TrackingEnv (Gymnasium): the same closed loop as sim.simulate, check_env-clean."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mpc
import sim

needs_gym = pytest.mark.skipif(
    importlib.util.find_spec("gymnasium") is None,
    reason="gymnasium not installed (pip install -e '.[gym]')",
)
ROOT = Path(__file__).resolve().parents[1]
FILE = ROOT / "examples" / "scenarios" / "lab-tour.toml"


def test_importing_sim_does_not_import_gymnasium():
    code = "import sys, sim; sim.make_scenario('slalom'); print('gymnasium' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "False"


def _episode(env, controller, seed):
    obs, info = env.reset(seed=seed)
    if hasattr(controller, "reset"):
        controller.reset()
    k, done, rewards = 0, False, []
    while not done:
        obs, reward, terminated, truncated, info = env.step(controller(k, obs[:3]))
        rewards.append(reward)
        done = terminated or truncated
        k += 1
    return info, k, np.array(rewards), terminated, truncated


@needs_gym
@pytest.mark.parametrize("name", ["course", "waypoints-lab"])
def test_cec_inside_the_env_scores_what_simulate_scores(name):
    sc = sim.make_scenario(name)
    env = sim.TrackingEnv(sc)
    for seed in (0, 7):
        info, steps, _, terminated, truncated = _episode(env, mpc.CEC(sc), seed)
        result = sim.simulate(mpc.CEC(sc), sc, seed=seed)
        assert steps == sc.steps and truncated and not terminated
        assert info["error_trans"] == result.error_trans
        assert info["error_rot"] == result.error_rot
        assert info["course_error_trans"] == result.course_error_trans
        assert info["min_clearance"] == result.min_clearance
        assert info["collisions"] == result.collisions == 0


@needs_gym
def test_noise_is_the_noise_simulate_draws():
    sc = sim.make_scenario("slalom", steps=60)
    env = sim.TrackingEnv(sc)
    for seed in (0, 1, 12345):
        controller = mpc.CEC(sc)
        obs, _ = env.reset(seed=seed)
        states = [obs[:3]]
        for k in range(sc.steps):
            obs, *_ = env.step(controller(k, obs[:3]))
            states.append(obs[:3])
        result = sim.simulate(mpc.CEC(sc), sc, seed=seed)
        np.testing.assert_array_equal(states, result.states)
    # no noise: the noise-free model
    obs, _ = env.reset(seed=3, options={"noise": False})
    obs, *_ = env.step([0.5, 0.1])
    np.testing.assert_array_equal(obs[:3], sim.step(sc.x0, [0.5, 0.1], sc.dt))


@needs_gym
@pytest.mark.parametrize("name", sim.list_scenarios())
def test_passes_gymnasium_check_env(name):
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("sim.env:SafeTracking-v0", scenario=name, render_mode="rgb_array")
    check_env(env.unwrapped)
    env.close()


@needs_gym
def test_make_takes_a_name_a_file_or_a_scenario():
    import gymnasium

    import sim.env  # registers SafeTracking-v0

    assert gymnasium.spec("SafeTracking-v0").entry_point == "sim.env:TrackingEnv"
    assert gymnasium.make("SafeTracking-v0").unwrapped.scenario.name == "course"
    assert gymnasium.make("SafeTracking-v0", scenario=str(FILE)).unwrapped.scenario.name == (
        "lab-tour"
    )
    own = sim.course().replace(steps=5, name="mine")
    env = gymnasium.make("SafeTracking-v0", scenario=own)
    assert env.unwrapped.scenario is own
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        sim.TrackingEnv("nope")
    with pytest.raises(TypeError, match="scenario must be a sim.Scenario"):
        sim.TrackingEnv(3)
    with pytest.raises(ValueError, match="lookahead must be an int >= 0"):
        sim.TrackingEnv(lookahead=-1)
    with pytest.raises(ValueError, match="render_mode must be None or 'rgb_array'"):
        sim.TrackingEnv(render_mode="human")


@needs_gym
def test_observation_reward_and_spaces():
    sc = sim.make_scenario("slalom")
    env = sim.TrackingEnv(sc, lookahead=3, Q=(2.0, 1.0), q=0.5, R=(0.1, 0.2))
    assert env.observation_space.shape == (6 + 9,)
    np.testing.assert_array_equal(env.action_space.low, [sc.v_range[0], sc.w_range[0]])
    np.testing.assert_array_equal(env.action_space.high, [sc.v_range[1], sc.w_range[1]])
    obs, info = env.reset(seed=4)
    for _ in range(3):
        obs, reward, *_, info = env.step([0.4, 0.3])
    k = info["step"]
    x = info["state"]
    np.testing.assert_array_equal(obs[:3], x)
    refs = sc.references(np.arange(k, k + 4))
    c, s = np.cos(x[2]), np.sin(x[2])
    for i, r in enumerate(refs):
        d = r[:2] - x[:2]
        np.testing.assert_allclose(
            obs[3 + 3 * i : 5 + 3 * i], [c * d[0] + s * d[1], -s * d[0] + c * d[1]]
        )
        assert obs[5 + 3 * i] == pytest.approx(float(sim.wrap_angle(r[2] - x[2])))
    e = x[:2] - refs[0, :2]
    cost = 2 * e[0] ** 2 + e[1] ** 2 + 0.5 * sim.wrap_angle(x[2] - refs[0, 2]) ** 2
    cost += 0.1 * 0.4**2 + 0.2 * 0.3**2
    assert reward == pytest.approx(-cost, rel=1e-12)
    assert env.observation_space.contains(obs)


@needs_gym
def test_collision_terminates_with_a_penalty_and_clipping_is_counted():
    sc = sim.course().replace(x0=[-2.0, -1.2, -np.pi / 2], noise_std=(0.0, 0.0, 0.0))
    env = sim.TrackingEnv(sc, collision_penalty=50.0)
    env.reset(seed=0)
    terminated = False
    steps = 0
    while not terminated:
        _, reward, terminated, truncated, info = env.step([5.0, 0.0])  # clipped to v = 1
        steps += 1
        assert not truncated
    assert steps == 1 and info["collisions"] == 1 and info["min_clearance"] < 0
    assert info["clipped"] == 1 and reward < -50.0
    with pytest.raises(RuntimeError, match="call reset"):
        env.step([0.0, 0.0])
    env.reset()
    for bad in ([np.nan, 0.0], [1.0], "go"):
        with pytest.raises(ValueError, match="action must be 2"):
            env.step(bad)


@needs_gym
def test_truncated_at_steps_and_render():
    sc = sim.make_scenario("waypoints-lab", steps=4)
    env = sim.TrackingEnv(sc, render_mode="rgb_array")
    _, steps, rewards, terminated, truncated = _episode(env, sim.PController(sc), 0)
    assert steps == 4 and truncated and not terminated and rewards.shape == (4,)
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert sim.TrackingEnv(sc).render() is None
