"""Tests of sim.evaluate: aggregation, worker independence, Ray, files and bad input."""

from __future__ import annotations

import csv
import json
import math
import sys
from functools import partial

import numpy as np
import pytest
from _scripts import load_example
from scipy import stats

import mpc
import sim
from sim.lab.evaluate import METRICS, Evaluation, MetricStats

SCENARIO = sim.course().replace(steps=60)
SEEDS = (3, 0, 7, 11, 5)


def _p_factory(k_v: float = 0.55):
    return partial(sim.PController, SCENARIO, k_v=k_v)


def _final_x(result: sim.Result) -> float:
    return float(result.states[-1, 0])


@pytest.fixture(scope="module")
def in_process() -> Evaluation:
    return sim.evaluate(_p_factory(), SCENARIO, seeds=SEEDS, metrics={"final_x": _final_x})


def test_aggregates_match_numpy_and_scipy(in_process):
    ev = in_process
    direct = [sim.simulate(sim.PController(SCENARIO), SCENARIO, seed=s) for s in SEEDS]
    assert ev.seeds == SEEDS
    assert [run["seed"] for run in ev.runs] == list(SEEDS)
    for metric in ("error_trans", "course_error_rot", "min_clearance", "collisions"):
        values = np.array([getattr(r, metric) for r in direct], dtype=float)
        np.testing.assert_array_equal(ev.values(metric), values)
        s = ev.stats[metric]
        assert s.n == len(SEEDS)
        assert s.mean == pytest.approx(values.mean(), rel=1e-12)
        assert s.std == pytest.approx(values.std(ddof=1), rel=1e-12)
        lo, hi = stats.t.interval(0.95, len(values) - 1, loc=values.mean(), scale=stats.sem(values))
        if values.std() > 0:
            assert (s.ci_low, s.ci_high) == pytest.approx((lo, hi), rel=1e-10)
        else:
            assert s.ci_low == s.ci_high == s.mean
        assert (s.min, s.max) == (values.min(), values.max())
    hits = np.array([r.collisions > 0 for r in direct])
    assert ev.collision_rate == pytest.approx(hits.mean())
    # Extra metric computed per run.
    np.testing.assert_array_equal(ev.values("final_x"), [r.states[-1, 0] for r in direct])
    assert ev.metric_names == (*METRICS, "final_x")
    # Timing percentiles over all steps of all runs.
    assert ev.step_ms.shape == (len(SEEDS), SCENARIO.steps)
    all_ms = ev.step_ms.ravel()
    assert ev.timing["median_ms"] == pytest.approx(np.median(all_ms))
    assert ev.timing["p95_ms"] == pytest.approx(np.percentile(all_ms, 95))
    assert ev.timing["p99_ms"] == pytest.approx(np.percentile(all_ms, 99))
    np.testing.assert_allclose(ev.values("mean_ms"), ev.step_ms.mean(axis=1))


def test_collision_rate_counts_runs_not_steps(in_process):
    runs = tuple(
        {**in_process.runs[0], "seed": i, "collisions": c} for i, c in enumerate([0, 3, 0, 1])
    )
    ev = Evaluation(
        name="x", scenario="s", fingerprint="f", seeds=(0, 1, 2, 3), runs=runs, timing={}
    )
    assert ev.collision_rate == 0.5
    assert ev.stats["collisions"].mean == 1.0


def test_confidence_level_changes_interval():
    values = [1.0, 2.0, 4.0, 8.0]
    s90, s99 = MetricStats.of(values, 0.90), MetricStats.of(values, 0.99)
    assert s90.half_width < s99.half_width
    lo, hi = stats.t.interval(0.99, 3, loc=np.mean(values), scale=stats.sem(values))
    assert (s99.ci_low, s99.ci_high) == pytest.approx((lo, hi))
    single = MetricStats.of([2.5])
    assert single.mean == 2.5 and math.isnan(single.std) and math.isnan(single.ci_low)


def _metric_table(ev: Evaluation) -> np.ndarray:
    """Every per-seed metric except timings, which legitimately differ between runs."""
    return np.array([[run[m] for m in METRICS if m != "mean_ms"] for run in ev.runs])


def test_process_pool_gives_identical_numbers(in_process):
    pooled = sim.evaluate(
        _p_factory(), SCENARIO, seeds=SEEDS, workers=2, metrics={"final_x": _final_x}
    )
    assert pooled.workers == "2"
    np.testing.assert_array_equal(_metric_table(pooled), _metric_table(in_process))
    for m in ("error_trans", "error_rot", "min_clearance", "collisions"):
        assert pooled.stats[m] == in_process.stats[m]


def test_evaluate_many_labels_and_order():
    grid = {f"k_v={k}": _p_factory(k) for k in (0.3, 0.8)}
    out = sim.evaluate_many(grid, SCENARIO, seeds=[1, 2], workers=None)
    assert list(out) == list(grid)
    slow, fast = out["k_v=0.3"], out["k_v=0.8"]
    assert slow.name == "k_v=0.3"
    assert not np.array_equal(slow.values("error_trans"), fast.values("error_trans"))
    table = sim.markdown_table(out)
    assert "| k_v=0.3 | 2 |" in table and "| k_v=0.8 | 2 |" in table


@pytest.mark.ray
def test_ray_local_equals_in_process(in_process):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        # No extra metric here: Ray workers cannot import this test module.
        remote = sim.evaluate(_p_factory(), SCENARIO, seeds=SEEDS, workers="ray")
    finally:
        ray.shutdown()
    assert remote.workers == "ray"
    np.testing.assert_array_equal(_metric_table(remote), _metric_table(in_process))


def test_ray_missing_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` raise ImportError
    with pytest.raises(ImportError, match=r"pip install -e \"\.\[ray\]\""):
        sim.evaluate(_p_factory(), SCENARIO, seeds=[0], workers="ray")


def test_json_round_trip(in_process, tmp_path):
    path = in_process.to_json(tmp_path / "ev.json")
    data = json.loads(path.read_text())
    assert data["stats"]["error_trans"]["mean"] == pytest.approx(
        in_process.stats["error_trans"].mean
    )
    back = Evaluation.from_json(path)
    assert back.runs == in_process.runs
    assert back.seeds == in_process.seeds and back.timing == in_process.timing
    assert back.stats == in_process.stats
    assert back.step_ms is None
    assert back.to_markdown() == in_process.to_markdown()
    with_times = Evaluation.from_json(in_process.to_json(tmp_path / "t.json", step_times=True))
    np.testing.assert_array_equal(with_times.step_ms, in_process.step_ms)


def test_csv_round_trip(in_process, tmp_path):
    path = in_process.to_csv(tmp_path / "ev.csv")
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(SEEDS)
    for row, run in zip(rows, in_process.runs):
        assert row["controller"] == in_process.name
        assert int(row["seed"]) == run["seed"]
        for m in ("error_trans", "min_clearance", "final_x", "p99_ms"):
            assert float(row[m]) == run[m]  # repr-exact floats


def test_markdown_table_contents(in_process):
    table = sim.markdown_table([in_process])
    header, rule, row = table.splitlines()[:3]
    assert header.count("|") == rule.count("|") == row.count("|")
    s = in_process.stats["error_trans"]
    assert f"{s.mean:.1f} ± {s.half_width:.1f}" in row
    hits = int(np.count_nonzero(in_process.values("collisions")))
    assert f"{hits}/{len(SEEDS)}" in row
    with pytest.raises(ValueError, match="at least one"):
        sim.markdown_table([])
    with pytest.raises(TypeError, match="sim.Evaluation"):
        sim.markdown_table([in_process, "row"])


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"seeds": []}, ValueError, r"seeds must contain at least one seed"),
        ({"seeds": [0, 1.5]}, TypeError, r"seeds must be ints, got 1\.5"),
        ({"seeds": [True]}, TypeError, r"seeds must be ints, got True"),
        ({"seeds": [2, -1]}, ValueError, r"seeds must be ints >= 0, got -1"),
        ({"seeds": [1, 2, 1]}, ValueError, r"seeds must be distinct, got duplicates \[1\]"),
        ({"seeds": "012"}, TypeError, r"seeds must be an iterable of ints, got '012'"),
        ({"workers": 0}, ValueError, r"workers must be None, an int >= 1 or 'ray', got 0"),
        ({"workers": "threads"}, ValueError, r"workers .* got 'threads'"),
        ({"workers": 2.0}, TypeError, r"workers .* got 2\.0"),
        ({"workers": True}, TypeError, r"workers .* got True"),
        ({"noise": "yes"}, TypeError, r"noise must be a bool, got 'yes'"),
        ({"confidence": 1.5}, ValueError, r"confidence must be a number in \(0, 1\), got 1\.5"),
    ],
)
def test_bad_inputs(kwargs, exc, match):
    args = {"seeds": [0], **kwargs}
    with pytest.raises(exc, match=match):
        sim.evaluate(_p_factory(), SCENARIO, **args)


def test_bad_factory_and_scenario():
    with pytest.raises(TypeError, match="make_controller must be callable, got 3"):
        sim.evaluate(3, SCENARIO, seeds=[0])
    # a controller where its factory belongs: told so before any run
    controller = sim.PController(SCENARIO)
    with pytest.raises(TypeError, match=r"factory called without arguments.*lambda: controller"):
        sim.evaluate(controller, SCENARIO, seeds=[0])
    with pytest.raises(TypeError, match="factory called without arguments"):
        sim.evaluate_many({"p": controller}, SCENARIO, seeds=[0])
    assert sim.evaluate(lambda: controller, SCENARIO, seeds=[0]).n_runs == 1
    with pytest.raises(TypeError, match="scenario must be a sim.Scenario, got str"):
        sim.evaluate(_p_factory(), "course", seeds=[0])
    # Lambdas work in-process but cannot be sent to worker processes.
    ev = sim.evaluate(lambda: sim.PController(SCENARIO), SCENARIO, seeds=[0], name="p")
    assert ev.name == "p" and ev.n_runs == 1
    with pytest.raises(TypeError, match=r"make_controller \('<lambda>'\) must be picklable"):
        sim.evaluate(lambda: sim.PController(SCENARIO), SCENARIO, seeds=[0], workers=2)


def test_sweep_example_maps_each_cell_to_its_parameters(tmp_path):
    sweep = load_example("sweep")
    argv = ["--controller", "p", "--grid", "k_v=0.3,0.8", "--grid", "k_w=0.5,1.5"]
    argv += ["--seeds", "2", "--steps", "40", "--out", str(tmp_path)]
    assert sweep.main(argv) == 0
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert (tmp_path / "sweep.png").stat().st_size > 0
    scenario = sim.course().replace(steps=40)
    # the files say which scenario the grid ran on
    assert data["scenario"] == "course"
    assert data["scenario_fingerprint"] == scenario.fingerprint()
    assert "on course" in (tmp_path / "sweep.md").read_text().splitlines()[0]
    for i, k_v in enumerate((0.3, 0.8)):
        for j, k_w in enumerate((0.5, 1.5)):
            ev = sim.evaluate(
                partial(sim.PController, scenario, k_v=k_v, k_w=k_w), scenario, seeds=[0, 1]
            )
            assert data["mean_error_trans"][i][j] == pytest.approx(ev.stats["error_trans"].mean)
            assert data["collision_rate"][i][j] == ev.collision_rate


def test_sweep_grid_reaches_the_settings_of_cec_and_nlp():
    # mpc.CEC and mpc.NLP take their parameters as settings fields (keywords): a grid
    # names those, and <name>_scale scales the settings' default.
    import mpc

    sweep = load_example("sweep")
    for cls, settings in ((mpc.CEC, mpc.CECSettings()), (mpc.NLP, mpc.NLPSettings())):
        params = sweep.resolve_params(cls, {"horizon": 5, "Q_scale": 2.0, "gamma": 0.8})
        assert params["horizon"] == 5 and params["gamma"] == 0.8
        np.testing.assert_allclose(params["Q"], 2.0 * settings.Q)
        with pytest.raises(ValueError, match=r"has no parameter 'bogus'"):
            sweep.resolve_params(cls, {"bogus": 1})
    with pytest.raises(ValueError, match=r"CEC\.solver_options has no numeric default"):
        sweep.resolve_params(mpc.CEC, {"solver_options_scale": 2})
    with pytest.raises(ValueError, match=r"NLP\.heading_cost has no numeric default"):
        sweep.resolve_params(mpc.NLP, {"heading_cost_scale": 2})


def test_compare_example_skips_missing_dependencies_and_saves_outputs(
    tmp_path, capsys, monkeypatch
):
    compare = load_example("compare")
    monkeypatch.setitem(sys.modules, "casadi", None)  # `import casadi` raises ImportError
    argv = ["--controllers", "p,nlp", "--seeds", "2", "--steps", "30", "--out", str(tmp_path)]
    assert compare.main(argv) == 0
    out, err = capsys.readouterr()
    assert "| p | 2 |" in out
    assert "skipped nlp:" in err and "casadi" in err.lower()
    for name in compare.OUTPUTS:
        assert (tmp_path / name).stat().st_size > 0
    data = json.loads((tmp_path / "compare.json").read_text())
    assert list(data["evaluations"]) == ["p"] and "nlp" in data["skipped"]
    # the CSV is the library's: one row per seed, the same numbers as the Evaluation
    rows = list(csv.DictReader((tmp_path / "compare.csv").open()))
    ev = sim.Evaluation.from_dict(data["evaluations"]["p"])
    assert [float(r["error_trans"]) for r in rows] == pytest.approx(ev.values("error_trans"))


def test_sweep_takes_a_switch_axis_and_maps_each_cell_to_its_parameters(tmp_path):
    """``--grid gap_backoff=true,false,none``: the switch's three values (None: chosen per
    scenario), each cell the CEC of that setting."""
    sweep = load_example("sweep")
    argv = ["--grid", "gap_backoff=true,false,none", "--grid", "horizon=9"]
    argv += ["--scenario", "random-22", "--seeds", "1", "--steps", "30", "--out", str(tmp_path)]
    assert sweep.main(argv) == 0
    data = json.loads((tmp_path / "sweep.json").read_text())
    scenario = sim.make_scenario("random-22").replace(steps=30)
    for i, cap in enumerate((True, False, None)):
        ev = sim.evaluate(
            partial(mpc.CEC, scenario, gap_backoff=cap, horizon=9), scenario, seeds=[0]
        )
        assert data["mean_error_trans"][i][0] == pytest.approx(ev.stats["error_trans"].mean)
