"""The environment, the scenario registry, sim.evaluate and the compare/sweep scripts,
probed as a demanding new user (fourth trust pass).

- ``TrackingEnv``'s ``info`` costs the same at every step (it summed the whole episode so
  far again at each step: an episode of n steps took O(n²), 20,000 steps a minute), and
  still holds exactly :class:`sim.Result`'s metrics of the trajectory;
- ``render()`` before ``reset()`` draws the start (it drew uninitialised memory), and
  ``metadata["render_fps"]`` is ``1 / dt`` (it was 2 whatever the scenario's time step,
  so a recorded video of a dt = 0.1 s scenario played 5 times too slowly);
- ``examples/compare.py`` and ``examples/sweep.py`` refuse an output of ``--out`` that
  exists as a folder or a FIFO before running anything (they computed everything, then
  failed on the folder or blocked forever on the FIFO);
- ``sim.evaluate``'s extra metrics must return finite numbers: nan, a bool or a str is an
  error naming the metric and the seed (a nan was aggregated silently, a str failed with
  numpy's message);
- ``Evaluation.to_json``/``from_json``/``write_csv`` name ``path`` for a wrong type, and
  ``from_json`` of a file that is not an Evaluation (``compare.json``, a CSV) names the
  file and the missing keys (it was a bare ``KeyError: 'runs'``), and ``write_csv([])``
  is refused as ``markdown_table([])`` is (it wrote a header alone);
- the registry's messages quote a huge name cut short.
"""

from __future__ import annotations

import os
import time
from functools import partial

import numpy as np
import pytest
from _scripts import one_error, run_script
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim
from sim.model import wrap_angle
from sim.scenarios.registry import describe_scenario

gymnasium = pytest.importorskip("gymnasium")
import sim.env  # noqa: E402


# ------------------------------------------------------------------ the environment
def _metrics_of(scenario: sim.Scenario, states: np.ndarray) -> dict:
    """sim.Result's metrics of the trajectory ``states`` (x_0 ... x_k), from the public API."""
    k = len(states) - 1
    refs = scenario.references(np.arange(k + 1))
    steps = np.arange(k + 1)
    moving = bool(scenario.moving_obstacles)
    clear = scenario.clearance(states[:, :2], k=steps if moving else None)
    hits = scenario.in_collision(states[1:, :2], k=steps[1:] if moving else None)
    return {
        "error_trans": float(np.linalg.norm(states[1:, :2] - refs[1:, :2], axis=1).sum()),
        "error_rot": float(np.abs(wrap_angle(states[1:, 2] - refs[1:, 2])).sum()),
        "course_error_trans": float(np.linalg.norm(states[1:, :2] - refs[:-1, :2], axis=1).sum()),
        "course_error_rot": float(np.abs(wrap_angle(states[1:, 2] - refs[:-1, 2])).sum()),
        "collisions": int(np.count_nonzero(hits)),
        "min_clearance": float(clear[1:].min()) if k else float("inf"),
        "clearance": float(clear[-1]),
    }


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(["course", "crossing", "patrol", "oncoming", "random-3-open"]),
    seed=st.integers(0, 2**32),
    wild=st.booleans(),
)
def test_property_info_holds_the_metrics_of_the_trajectory_at_every_step(name, seed, wild):
    scenario = sim.make_scenario(name)
    env = sim.env.TrackingEnv(scenario)
    rng = np.random.default_rng(seed)
    controller = sim.PController(scenario)
    _, info = env.reset(seed=seed)
    states, done = [info["state"]], False
    while True:
        expected = _metrics_of(scenario, np.array(states))
        assert {key: info[key] for key in expected} == expected
        if done:
            break
        action = controller(info["step"], info["state"]) + rng.normal(0, 0.5 if wild else 0.05, 2)
        _, _, terminated, truncated, info = env.step(action)
        states.append(info["state"])
        done = terminated or truncated


def _block_ms(env, n):
    t0 = time.perf_counter()
    for _ in range(n):
        env.step([0.0, 0.0])
    return (time.perf_counter() - t0) / n * 1e3


def test_a_step_late_in_a_long_episode_costs_what_an_early_one_costs():
    scenario = sim.course().replace(
        steps=12_000, obstacles=np.zeros((0, 3)), bounds=(-1e3, 1e3, -1e3, 1e3)
    )
    env = sim.env.TrackingEnv(scenario)
    env.reset(seed=0)
    early = min(_block_ms(env, 100) for _ in range(3))
    for _ in range(scenario.steps - 600):
        env.step([0.0, 0.0])
    late = min(_block_ms(env, 100) for _ in range(3))
    # summing the whole episode again at each step made the last steps ~10x the first
    assert late < 3.0 * early, (early, late)


def test_render_before_reset_draws_the_start():
    env = sim.env.TrackingEnv("slalom", render_mode="rgb_array")
    before = env.render()
    env.reset(seed=0)
    assert np.array_equal(before, env.render())


def test_render_fps_is_one_frame_a_step_in_real_time():
    fast = sim.course().replace(dt=0.1, steps=20)
    assert sim.env.TrackingEnv(fast).metadata["render_fps"] == pytest.approx(10.0)
    env = gymnasium.make("SafeTracking-v0", render_mode="rgb_array")
    assert env.metadata["render_fps"] == pytest.approx(1 / sim.course().dt)
    assert sim.env.TrackingEnv.metadata["render_modes"] == ["rgb_array"]


# ------------------------------------------------------------------ the scripts' --out
@pytest.mark.parametrize(
    "script, output, extra",
    [
        ("compare", "compare.md", ["--controllers", "p"]),
        ("compare", "ms_per_step.png", ["--controllers", "p"]),
        ("sweep", "sweep.json", ["--controller", "p", "--grid", "k_v=0.5", "--grid", "k_w=1"]),
    ],
)
@pytest.mark.parametrize("kind", ["folder", "fifo"])
def test_an_output_that_is_a_folder_or_a_fifo_is_refused_before_running(
    request, capsys, tmp_path, nothing_run, script, output, extra, kind
):
    module = request.getfixturevalue(script)
    out = tmp_path / "out"
    out.mkdir()
    if kind == "folder":
        (out / output).mkdir()
    else:
        os.mkfifo(out / output)
    args = [*extra, "--seeds", "1", "--steps", "3", "--out", str(out)]
    line = one_error(*run_script(module, args, capsys), "--out", output)
    assert ("a folder" if kind == "folder" else "a FIFO") in line
    assert sorted(p.name for p in out.iterdir()) == [output]


def test_existing_regular_outputs_are_overwritten(compare, capsys, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "compare.md").write_text("old")
    args = ["--controllers", "p", "--seeds", "1", "--steps", "3", "--out", str(out)]
    code, _, err = run_script(compare, args, capsys)
    assert code == 0, err
    assert (out / "compare.md").read_text() != "old"


# ------------------------------------------------------------------ sim.evaluate
_SCENARIO = sim.course().replace(steps=4)


@pytest.mark.parametrize(
    "value, exc",
    [(float("nan"), ValueError), (float("inf"), ValueError), (True, TypeError), ("a", TypeError)],
)
def test_an_extra_metric_must_be_a_finite_number(value, exc):
    make = partial(sim.PController, _SCENARIO)
    with pytest.raises(exc, match=r"metric 'bad' \(of seed 3\) must be a finite number"):
        sim.evaluate(make, _SCENARIO, seeds=[3], metrics={"bad": lambda result: value})
    ev = sim.evaluate(make, _SCENARIO, seeds=[3], metrics={"ok": lambda result: 2})
    assert ev.stats["ok"].mean == 2.0


def test_evaluation_files_name_a_path_of_the_wrong_type():
    ev = sim.evaluate(partial(sim.PController, _SCENARIO), _SCENARIO, seeds=[0])
    for call in (ev.to_json, ev.to_csv, sim.Evaluation.from_json):
        with pytest.raises(TypeError, match="path must be a str or a path-like object, got 3"):
            call(3)


def test_write_csv_of_no_evaluation_is_refused_as_markdown_table_refuses(tmp_path):
    for call in (sim.markdown_table, partial(sim.write_csv, path=tmp_path / "runs.csv")):
        with pytest.raises(ValueError, match="at least one Evaluation, got none"):
            call([])
    assert not (tmp_path / "runs.csv").exists()


def test_from_json_of_another_file_names_the_file_and_the_missing_keys(tmp_path):
    ev = sim.evaluate(partial(sim.PController, _SCENARIO), _SCENARIO, seeds=[0])
    good = ev.to_json(tmp_path / "ev.json")
    assert sim.Evaluation.from_json(good).runs == ev.runs
    other = tmp_path / "compare.json"
    other.write_text('{"machine": "vm", "evaluations": {}}')
    with pytest.raises(ValueError, match=r"compare\.json.*has no name, .*runs.*its keys: machine"):
        sim.Evaluation.from_json(other)
    (tmp_path / "runs.csv").write_text("controller,seed\n")
    with pytest.raises(ValueError, match=r"runs\.csv"):
        sim.Evaluation.from_json(tmp_path / "runs.csv")
    with pytest.raises(ValueError, match="data must be a dict written by Evaluation.to_dict"):
        sim.Evaluation.from_dict([1, 2])


# ------------------------------------------------------------------ the registry
@pytest.mark.parametrize(
    "call",
    [
        lambda name: sim.make_scenario(name),
        lambda name: sim.register_scenario(name + "!", sim.course),
        lambda name: describe_scenario(name),
    ],
)
def test_a_huge_scenario_name_is_quoted_cut_short(call):
    name = "x" * 100_000
    with pytest.raises(ValueError) as info:
        call(name)
    assert len(str(info.value)) < 600 and "characters)" in str(info.value)


@pytest.mark.parametrize(
    "name",
    ["random-01", "random--1", "random-1e3", "RANDOM-1", "random-1 ", "random-١", "random-１",
     "random-1-noise2x-open", "random-1-Open", "random-+1", "random-1_0", "random-"],
)  # fmt: skip
def test_odd_random_names_are_unknown_scenarios(name):
    with pytest.raises(ValueError, match="unknown scenario"):
        sim.make_scenario(name)
