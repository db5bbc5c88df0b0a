"""The fourth trust review, small defects: an action held as a huge int, blank controller
names, the closest step of a plot, certify's --out, a moving obstacle's path, 1-seed
tables, an open-loop gap with no solved step, and the benchmarks' long mains."""

from __future__ import annotations

import ast
import importlib.util
import json
import os
from functools import partial
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from _scripts import load_example, one_error, run_script, strict_json

import sim
from sim.env import TrackingEnv
from sim.lab.evaluation import mean_spread_cell, number_cell
from sim.validation import check_array, check_label, float_array

ROOT = Path(__file__).resolve().parents[1]


def _load(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"{path.stem}_trust4_small", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _tiny() -> sim.Scenario:
    return sim.course().replace(steps=3)


# ------------------------------------------------------------------ 1. huge ints are numbers
def test_an_action_of_a_huge_int_is_a_number_clipped_like_its_float():
    env = TrackingEnv(_tiny())
    env.reset(seed=0)
    info = env.step([2**70, 0])[4]  # was "must be 2 numbers"
    assert info["clipped"] == 1
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be 2 finite numbers") as caught:
        env.step([2**1100, 0])  # beyond the float range: not finite
    assert not isinstance(caught.value, TypeError)
    assert str(2**1100)[:20] in str(caught.value)


def test_float_array_converts_huge_ints_and_still_refuses_objects():
    np.testing.assert_array_equal(float_array([2**70, np.int64(3)]), [2.0**70, 3.0])
    assert float_array([-(2**1100), 1])[0] == -np.inf
    assert float_array([2**70, "a"]) is None
    assert float_array([2**70, True]) is None
    assert float_array([2**70, None]) is None
    np.testing.assert_array_equal(check_array("p", [2**70, 1], (2,)), [2.0**70, 1.0])
    with pytest.raises(ValueError, match="p must be finite"):
        check_array("p", [2**1100, 1], (2,))


# ------------------------------------------------------------------ 2. blank names
@pytest.mark.parametrize("name", ["", "   ", "\t\n"])
def test_a_blank_controller_name_is_refused_everywhere(name):
    factory = partial(sim.PController, _tiny())
    with pytest.raises(ValueError, match="name must be a non-empty label"):
        sim.evaluate(factory, _tiny(), seeds=[0], name=name)
    with pytest.raises(ValueError, match="controllers keys must be a non-empty label"):
        sim.evaluate_many({name: factory}, _tiny(), seeds=[0])
    with pytest.raises(ValueError, match="name must be a non-empty label"):
        sim.certify(factory, _tiny(), runs=1, name=name, progress=False)
    with pytest.raises(ValueError, match="name must be a non-empty label"):
        sim.Evaluation(name, "s", "f", (), (), {})


def test_check_label():
    assert check_label("name", "sqp") == "sqp"
    assert check_label("name", None, optional=True) is None
    with pytest.raises(TypeError, match="name must be a str or None, got 5"):
        check_label("name", 5, optional=True)
    with pytest.raises(TypeError, match="name must be a str, got None"):
        check_label("name", None)


# ------------------------------------------------------------------ 3. the closest step
def test_the_plot_marks_the_closest_step_of_min_clearance_not_step_0():
    sc = sim.course()
    x0 = np.asarray(sc.x0)
    away = sim.MovingObstacle(0.2, sim.LinearPath((x0[0] + 0.3, x0[1]), (0.0, 5.0)))
    result = sim.simulate(lambda k, x: np.zeros(2), sc.replace(steps=6, moving_obstacles=[away]))
    clearances = result.clearances
    assert np.argmin(clearances) == 0  # the disc starts beside x_0 and leaves
    step = result.min_clearance_step
    assert step == int(np.argmin(clearances[1:])) + 1
    assert clearances[step] == result.min_clearance
    fig = sim.plot.plot_trajectory(result)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert f"step {step}" in labels and "step 0" not in labels


# ------------------------------------------------------------------ 4. certify --out
def test_certify_checks_its_out_files_with_the_shared_check(tmp_path, capsys, nothing_run):
    script = load_example("certify")
    os.mkfifo(tmp_path / "runs.lock")
    line = one_error(*run_script(script, ["--out", str(tmp_path), "--runs", "2"], capsys))
    assert "argument --out" in line and "runs.lock" in line and "a FIFO" in line
    (tmp_path / "runs.lock").unlink()
    (tmp_path / "summary.json").mkdir()
    line = one_error(*run_script(script, ["--out", str(tmp_path), "--runs", "2"], capsys))
    assert "summary.json" in line and "a folder" in line


# ------------------------------------------------------------------ 5. a moving obstacle's path
@pytest.mark.parametrize(
    ("path", "words"),
    [
        (sim.Circle(), "the reference Circle("),
        (sim.Lemniscate(), "the reference Lemniscate("),
        (sim.LinearPath, "the class LinearPath"),
        (sim.Waypoints, "the class Waypoints"),
    ],
)
def test_a_path_that_gives_no_centre_is_refused_at_construction(path, words):
    with pytest.raises(TypeError, match="path must be") as caught:
        sim.MovingObstacle(0.3, path)
    assert words in str(caught.value)


def test_the_paths_that_give_centres_are_still_taken():
    sim.MovingObstacle(0.3, sim.LinearPath((0.0, 0.0), (0.1, 0.0)))
    sim.MovingObstacle(0.3, lambda k: np.zeros((*np.shape(k), 2)))
    sim.MovingObstacle(0.3, sim.Waypoints([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]))


# ------------------------------------------------------------------ 6. 1-seed tables
def test_a_missing_spread_is_a_dash_in_every_table():
    assert mean_spread_cell(1.234, None, 2) == "1.23 ± –"
    assert mean_spread_cell(1.234, float("nan"), 2) == "1.23 ± –"
    assert mean_spread_cell(1.234, 0.5, 2) == "1.23 ± 0.50"
    assert number_cell(float("inf"), 3) == "–"
    ev = sim.evaluate(partial(sim.PController, _tiny()), _tiny(), seeds=[0])
    measure = _load(ROOT / "docs" / "scenarios" / "measure.py")
    for text in (measure.table({"course": ev}), sim.markdown_table([ev])):
        assert "nan" not in text and "± –" in text
    bench_cec = _load(ROOT / "benchmarks" / "bench_cec.py")
    row = {m: {"mean": 1.0, "std": None} for m in bench_cec.METRICS}
    row.update(
        runs=1, collisions_total=0, runs_with_collision=0, min_clearance=0.5,
        risk_bound_per_run=1e-3, median_ms=1.0, p99_ms=2.0, rescue_fraction=0.0,
        inaccurate_fraction=0.0, fallbacks=0,
    )  # fmt: skip
    text = bench_cec.quality_table({"course": row})
    assert "nan" not in text and "1.00 ± –" in text


# ------------------------------------------------------------------ 7. no solved NLP step
class _FailingNLP:
    """An NLP whose IPOPT fails at every step."""

    def __init__(self, *args, **kwargs):
        self.plan = None

    def reset(self):
        pass

    def __call__(self, k, x):
        from types import SimpleNamespace

        self.plan = SimpleNamespace(success=False, controls=None)
        return np.zeros(2)


def test_the_open_loop_gap_with_ipopt_failing_everywhere(monkeypatch, tmp_path):
    pytest.importorskip("casadi")
    import mpc.nlp

    bench = _load(ROOT / "benchmarks" / "bench_nlp.py")
    monkeypatch.setattr(mpc.nlp, "NLP", _FailingNLP)
    gap = bench.open_loop_gap(_tiny(), seed=0)  # was IndexError
    assert gap["steps_compared"] == 0 and "IPOPT failed" in gap["note"]
    assert all(gap[key] is None for key in bench.GAP_KEYS)
    assert "none, IPOPT failed at all 3 steps" in bench.gap_line(gap)
    bench.write_json(tmp_path / "gap.json", gap)
    assert strict_json((tmp_path / "gap.json").read_text())["relative_gap_mean"] is None
    json.dumps(gap, allow_nan=False)


# ------------------------------------------------------------------ 8. short mains
@pytest.mark.parametrize("script", ["bench_quality.py", "bench_nlp.py"])
def test_the_benchmarks_functions_are_at_most_80_lines(script):
    tree = ast.parse((ROOT / "benchmarks" / script).read_text())
    long = {
        node.name: node.end_lineno - node.lineno + 1
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef) and node.end_lineno - node.lineno + 1 > 80
    }
    assert long == {}


# --------------------------------------------------------------------------- interrupted pool
def test_an_interrupted_pool_reports_no_cancelled_futures_from_its_manager_thread():
    """Python 3.11's pool sets an exception on the futures ``close(wait=False)`` cancelled
    when its terminated workers break it: ``InvalidStateError: CANCELLED`` printed after a
    clean interrupt (``certify.py --workers 2`` stopped by SIGTERM). Other thread errors
    still reach the hook."""
    import concurrent.futures
    import threading

    from sim.lab.controllers import controller_factory
    from sim.lab.runner import Executor, SeedRunner, _cancelled_futures_quiet

    seen: list[BaseException] = []
    previous = threading.excepthook
    threading.excepthook = lambda args: seen.append(args.exc_value)
    try:
        scenario = sim.course().replace(steps=40)
        runner = SeedRunner(controller_factory("p", scenario), scenario)
        for _ in range(3):
            executor = Executor(2)
            stream = executor.stream([(runner, (s,)) for s in range(40)])
            next(iter(stream))
            executor.close(wait=False)
        with _cancelled_futures_quiet():
            for error in (concurrent.futures.InvalidStateError("CANCELLED"), KeyError("k")):
                thread = threading.Thread(target=_raise, args=(error,))
                thread.start()
                thread.join()
    finally:
        threading.excepthook = previous
    assert [type(e) for e in seen] == [KeyError]


def _raise(error: BaseException) -> None:
    raise error
