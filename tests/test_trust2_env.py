"""Issue 18 class 5 and issue 20 item 6 (cost): sim.TrackingEnv's bounds, arguments and cost.

Every reachable observation lies in ``observation_space`` (random scenarios, references
far from the box, loud noise, random actions); every argument of ``__init__``, ``reset``
and ``step`` is checked with an error naming it; ``info["cost"]`` is 1.0 on a collision
step and 0.0 otherwise.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

import sim

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import sim.env  # noqa: E402

COURSE = sim.course()


def _far_circle(cx=50.0, cy=-20.0, radius=2.0):
    return sim.Scenario(
        sim.Circle(radius=radius, period=60, center=(cx, cy)),
        [],
        [0.0, 0.0, 0.0],
        steps=40,
        name="far",
    )


def _run(env, rng, seed, options=None, wild=False):
    """An episode of random actions; returns every observation and the step infos."""
    obs, info = env.reset(seed=seed, options=options)
    observations, infos, flags = [obs], [info], []
    lo, hi = env.action_space.low, env.action_space.high
    done = False
    while not done:
        action = rng.uniform(lo, hi)
        if wild:  # outside the limits too: clipped
            action = action + rng.normal(0.0, 3.0, 2)
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        infos.append(info)
        flags.append(terminated)
        assert np.isfinite(reward)
        done = terminated or truncated
    return observations, infos, flags


# ----------------------------------------------------------------------------- bounds


def test_a_reference_far_from_the_box_stays_in_the_observation_space():
    env = sim.TrackingEnv(_far_circle(), lookahead=3)
    rng = np.random.default_rng(0)
    observations, _, _ = _run(env, rng, seed=0)
    assert np.abs(observations[0][3:5]).max() > 40  # far: the old bound was 11.1
    for obs in observations:
        assert env.observation_space.contains(obs)
    check_env(gymnasium.make("SafeTracking-v0", scenario=_far_circle()).unwrapped)


def test_the_observation_at_a_step_leaving_the_box_under_loud_noise_is_inside():
    sc = COURSE.replace(noise_std=(0.6, 0.6, 0.2), obstacles=[], name="loud")
    env = sim.TrackingEnv(sc)
    rng = np.random.default_rng(1)
    left = 0
    for seed in range(30):
        observations, _, flags = _run(env, rng, seed, wild=True)
        left += flags[-1]
        assert all(env.observation_space.contains(obs) for obs in observations)
    assert left > 0  # some episodes did end outside the box


@st.composite
def scenarios(draw):
    """Random boxes, references inside, across or far from them, any noise and limits."""
    xmin = draw(st.floats(-50, 50))
    ymin = draw(st.floats(-50, 50))
    width, height = draw(st.floats(0.5, 30)), draw(st.floats(0.5, 30))
    bounds = (xmin, xmin + width, ymin, ymin + height)
    x0 = [xmin + width * draw(st.floats(0.1, 0.9)), ymin + height * draw(st.floats(0.1, 0.9))]
    dt = draw(st.sampled_from([0.1, 0.5, 1.0]))
    v_hi = draw(st.floats(0.1, 5.0))
    v_lo = draw(st.sampled_from([0.0, -v_hi / 2]))
    offset = draw(st.sampled_from([0.0, 1.0, 1e2, 1e4]))  # where the reference lies
    cx = x0[0] + offset * draw(st.floats(-1, 1))
    cy = x0[1] + offset * draw(st.floats(-1, 1))
    if draw(st.booleans()):
        reference = sim.Circle(
            radius=draw(st.floats(0.1, 20)), period=draw(st.integers(5, 80)), center=(cx, cy)
        )
    else:
        n = draw(st.integers(3, 5))
        points = np.array([cx, cy]) + np.array(
            [[draw(st.floats(-10, 10)), draw(st.floats(-10, 10))] for _ in range(n)]
        )
        points[1:] += np.arange(1, n)[:, None] * 0.5  # no near-duplicate points
        speed, closed = v_hi * draw(st.floats(0.1, 0.9)), draw(st.booleans())
        try:
            reference = sim.Waypoints(points, speed=speed, dt=dt, closed=closed)
        except ValueError:  # a path Waypoints refuses (a cusp): not a scenario
            reject()
    noise = draw(st.sampled_from([0.0, 0.01, 0.3, 3.0]))
    obstacles = []
    if draw(st.booleans()):  # an obstacle beside x0
        r = min(width, height) * 0.1
        obstacles = [[x0[0] + 2.5 * r, x0[1], r]]
    return sim.Scenario(
        reference,
        obstacles,
        [*x0, draw(st.floats(-4, 4))],
        dt=dt,
        steps=draw(st.integers(1, 25)),
        noise_std=(noise, noise * draw(st.floats(0, 2)), noise / 10),
        v_range=(v_lo, v_hi),
        w_range=(-draw(st.floats(0.1, 3)), draw(st.floats(0.1, 3))),
        bounds=bounds,
        name="random",
    )


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    sc=scenarios(),
    lookahead=st.integers(0, 8),
    seed=st.integers(0, 2**32),
    noise=st.booleans(),
    wild=st.booleans(),
)
def test_property_every_observation_is_inside_the_observation_space(
    sc, lookahead, seed, noise, wild
):
    env = sim.TrackingEnv(sc, lookahead=lookahead)
    assert np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))
    rng = np.random.default_rng(seed)
    observations, infos, flags = _run(env, rng, seed, options={"noise": noise}, wild=wild)
    for obs in observations:
        assert obs.dtype == np.float64 and obs.shape == env.observation_space.shape
        assert env.observation_space.contains(obs), (obs, env.observation_space)
    # cost: 1.0 exactly on the step that ends in a collision, else 0.0
    assert infos[0]["cost"] == 0.0
    for info, terminated in zip(infos[1:], flags):
        assert info["cost"] == (1.0 if terminated else 0.0)
        assert type(info["cost"]) is float
    assert sum(info["cost"] for info in infos) == infos[-1]["collisions"]


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_the_bounds_hold_at_the_coordinate_limit():
    with pytest.raises(ValueError, match="COORDINATE_LIMIT"):  # where distances would overflow
        sim.Scenario(sim.Circle(radius=1.0), [], [0.0, 0.0, 0.0], bounds=(-1e308, 1e308, -1, 1))
    huge = sim.Scenario(
        sim.Circle(radius=1.0, center=(9e8, 0.0)),
        [],
        [0.0, 0.0, 0.0],
        bounds=(-1e9, 1e9, -1.0, 1.0),
        steps=3,
    )
    env = sim.TrackingEnv(huge)
    space = env.observation_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    obs, _ = env.reset(seed=0)
    assert space.contains(obs)
    for _ in range(3):
        assert space.contains(env.step([0.5, 0.0])[0])


def test_the_reference_must_be_finite_at_every_step_observed():
    class NanFrom:
        period = None

        def __call__(self, k):
            k = np.asarray(k)
            out = np.array(sim.Lissajous()(k), dtype=float)
            out[k >= 106] = np.nan
            return out

    sc = COURSE.replace(reference=NanFrom(), steps=40)
    sim.TrackingEnv(sc, lookahead=65)  # observes up to step 40 + 65 = 105
    with pytest.raises(ValueError, match=r"reference\(k\) must be finite.*k=106"):
        sim.TrackingEnv(sc, lookahead=66)


# ----------------------------------------------------------------------------- arguments


def test_reset_options_are_checked():
    env = sim.TrackingEnv(COURSE.replace(steps=3))
    with pytest.raises(TypeError, match="options must be None or a dict.*got int 5"):
        env.reset(seed=0, options=5)
    with pytest.raises(TypeError, match="options must be None or a dict"):
        env.reset(options=[("noise", False)])
    for key in ("nosie", "Noise", "seed", 1):
        with pytest.raises(ValueError, match=r"unknown reset option.*the options are \['noise'\]"):
            env.reset(options={key: False})
    for bad in ("no", 0, None, 1.0):
        with pytest.raises(TypeError, match=r"options\['noise'\] must be a bool"):
            env.reset(options={"noise": bad})
    _, info = env.reset(seed=0, options={})
    assert info["cost"] == 0.0
    env.reset(options={"noise": np.bool_(False)})


def test_reset_seed_is_checked_and_numpy_ints_seed_alike():
    env = sim.TrackingEnv(COURSE.replace(steps=3))
    for bad in (1.5, "3", True):
        with pytest.raises(TypeError, match="seed must be None or an int >= 0"):
            env.reset(seed=bad)
    with pytest.raises(ValueError, match="seed must be None or an int >= 0, got -1"):
        env.reset(seed=-1)
    env.reset(seed=np.int64(12))
    first = env.step([0.5, 0.1])[0]
    env.reset(seed=12)
    np.testing.assert_array_equal(env.step([0.5, 0.1])[0], first)


def test_step_action_is_checked():
    env = sim.TrackingEnv(COURSE.replace(steps=3))
    with pytest.raises(RuntimeError, match="call reset"):
        env.step([0.0, 0.0])
    env.reset(seed=0)
    for bad in (
        ["0.5", "0.1"],
        [True, False],
        [0.5, 0.1, 0.0],
        [[0.5], [0.1]],
        [np.nan, 0.0],
        [0.0, np.inf],
        None,
        {"v": 0.5},
        [1 + 1j, 0.0],
    ):
        with pytest.raises(ValueError, match="action must be 2"):
            env.step(bad)
    env.step(np.array([0.5, 0.1], dtype=np.float32))
    env.step([1, 0])


def test_init_arguments_are_checked():
    for kwargs, error, pattern in [
        ({"scenario": 3}, TypeError, "scenario must be a sim.Scenario"),
        ({"scenario": "nope"}, ValueError, "unknown scenario 'nope'"),
        ({"lookahead": -1}, ValueError, "lookahead must be an int >= 0"),
        ({"lookahead": 2.0}, ValueError, "lookahead must be an int"),
        ({"lookahead": True}, ValueError, "lookahead must be an int"),
        ({"lookahead": 10**12}, ValueError, "lookahead must be an int >= 0 and <= MAX_LOOK"),
        ({"Q": (1.0, -1.0)}, ValueError, "Q must be positive semi-definite"),
        ({"R": "x"}, ValueError, "R must be a"),
        ({"q": np.nan}, ValueError, "q must be a finite number >= 0"),
        ({"collision_penalty": -1}, ValueError, "collision_penalty must be"),
        ({"render_mode": "human"}, ValueError, "render_mode must be None or 'rgb_array'"),
        ({"render_mode": 5}, ValueError, "render_mode must be None or 'rgb_array', got 5"),
        ({"render_mode": ["rgb_array"]}, ValueError, "render_mode must be None"),
    ]:
        with pytest.raises(error, match=pattern):
            sim.TrackingEnv(**kwargs)
    assert sim.env.MAX_LOOKAHEAD == 10_000
    sim.TrackingEnv(COURSE.replace(steps=2), lookahead=sim.env.MAX_LOOKAHEAD)


# ----------------------------------------------------------------------------- cost


def test_cost_is_one_on_a_collision_step_and_zero_otherwise():
    sc = COURSE.replace(x0=[-2.0, -1.2, -np.pi / 2], noise_std=(0.0, 0.0, 0.0))
    env = sim.TrackingEnv(sc)
    _, info = env.reset(seed=0)
    assert info["cost"] == 0.0
    *_, terminated, _, info = env.step([1.0, 0.0])  # into the obstacle at (-2, -2)
    assert terminated and info["cost"] == 1.0 and info["collisions"] == 1
    env.reset(seed=0)
    *_, terminated, _, info = env.step([0.0, 0.0])
    assert not terminated and info["cost"] == 0.0
