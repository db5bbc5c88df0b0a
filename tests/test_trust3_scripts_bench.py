"""Issue 19 (the third trust review), the benchmark scripts.

Each benchmark is loaded from its file and run in this process (``run_script``), or as a
subprocess where a regression would hang or exhaust memory (a FIFO, /dev/zero); the runs
that compute are cut to a step or two on the smallest grids.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from _scripts import one_error, run_script, strict_json

import sim
import sim.lab.cli as cli

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
MICRO = {"n_x": 5, "n_y": 5, "n_theta": 6, "n_v": 2, "n_w": 3}


def load_bench(name: str) -> ModuleType:
    """``benchmarks/NAME.py`` loaded as a module (it puts its folder on ``sys.path``)."""
    spec = importlib.util.spec_from_file_location(f"{name}_trust3", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def micro_policy(tmp_path_factory) -> Path:
    """The course's GPI policy on bench_gpi's ``micro`` grid, saved."""
    gpi = pytest.importorskip("gpi")
    path = tmp_path_factory.mktemp("micro") / "micro.npz"
    return gpi.solve(sim.course(), gpi.Grid(**MICRO), progress=False).save(path)


# ------------------------------------------------------------------ bench_gpi (items 1, 8, 11)
def test_bench_gpi_refuses_one_policy_file_for_two_grids(tmp_path, capsys, nothing_spawned):
    bench = load_bench("bench_gpi")
    args = ["--closed-loop", "--grids", "micro", "tiny", "--seeds", "2", "--workers", "1"]
    args += ["--policy-file", str(tmp_path / "new.npz"), "--json", str(tmp_path / "g.json")]
    one_error(*run_script(bench, args, capsys), "--policy-file", "micro tiny")
    assert list(tmp_path.iterdir()) == []


def test_bench_gpi_refuses_a_policy_file_of_another_grid(
    tmp_path, capsys, nothing_spawned, micro_policy
):
    bench = load_bench("bench_gpi")
    args = ["--closed-loop", "--grids", "tiny", "--seeds", "1", "--workers", "1"]
    args += ["--policy-file", str(micro_policy), "--json", str(tmp_path / "g.json")]
    line = one_error(*run_script(bench, args, capsys), "--policy-file", "--grids tiny")
    assert "6x5x5" in line and "8x7x7" in line
    assert list(tmp_path.iterdir()) == []


def test_bench_gpi_loads_a_policy_file_of_its_grid(tmp_path, capsys, micro_policy):
    bench = load_bench("bench_gpi")
    out = tmp_path / "g.json"
    args = ["--closed-loop", "--grids", "micro", "--seeds", "1", "--workers", "1"]
    args += ["--policy-file", str(micro_policy), "--json", str(out)]
    assert run_script(bench, args, capsys)[0] == 0
    (row,) = strict_json(out.read_text())["closed_loop"]
    assert row["grid"] == "micro" and row["policy"] == f"loaded {micro_policy}", row


@pytest.mark.parametrize("option", ["--timeout", "--memory-gb"])
def test_bench_gpi_bounds_the_toolbox_limits_while_parsing(
    tmp_path, capsys, nothing_spawned, option
):
    bench = load_bench("bench_gpi")
    args = ["--grids", "micro", "--compare-grids", "micro", option, "1e300"]
    args += ["--json", str(tmp_path / "g.json")]
    one_error(*run_script(bench, args, capsys), option, "1e300")


@pytest.mark.parametrize(
    ("script", "args"),
    [("bench_gpi", ["--closed-loop"]), ("bench_cec", ["--quality"])],
)
def test_the_benchmarks_refuse_a_thousand_workers(
    capsys, monkeypatch, nothing_spawned, script, args
):
    bench = load_bench(script)
    for name in ("quality", "speed", "_spawn"):  # what they would run, with 1000 processes
        if hasattr(bench, name):
            monkeypatch.setattr(bench, name, lambda *a, **k: pytest.fail("it ran"))
    many = str(max(1000, cli.max_workers() + 1))
    one_error(*run_script(bench, [*args, "--workers", many], capsys), "--workers", many)


# ------------------------------------------------------------------ golden (item 2)
@pytest.fixture(scope="module")
def golden():
    return load_bench("golden")


@pytest.fixture
def no_record(golden, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the golden runs started before --compare was checked")

    monkeypatch.setattr(golden, "record", refuse)


def test_golden_refuses_out_and_compare_on_one_file(
    golden, tmp_path, capsys, no_record, nothing_spawned
):
    before = tmp_path / "gold.npz"
    np.savez(before, a=np.arange(3))
    link = tmp_path / "link.npz"
    link.symlink_to(before)
    data = before.read_bytes()
    for out in (before, link):
        args = ["--scenario", "oncoming", "--seeds", "1", "--out", str(out)]
        one_error(*run_script(golden, [*args, "--compare", str(before)], capsys), "--out")
    assert before.read_bytes() == data


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 truncated", b"text\n", "truncated"])
def test_golden_reads_the_compare_file_before_running(
    golden, tmp_path, capsys, no_record, nothing_spawned, content
):
    good = tmp_path / "good.npz"
    np.savez_compressed(good, a=np.arange(100.0))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(good.read_bytes()[:50] if content == "truncated" else content)
    args = ["--scenario", "oncoming", "--seeds", "1", "--compare", str(bad)]
    one_error(*run_script(golden, args, capsys), "--compare", str(bad))


def test_golden_compares_a_good_file(golden, tmp_path, capsys):
    before = tmp_path / "before.npz"
    args = ["--scenario", "oncoming", "--seeds", "1"]
    assert run_script(golden, [*args, "--out", str(before)], capsys)[0] == 0
    code, out, _ = run_script(golden, [*args, "--compare", str(before)], capsys)
    assert code == 0 and "IDENTICAL" in out


# ------------------------------------------------------------------ JSON (items 6, 13)
def test_write_json_writes_null_for_nan_and_lists_for_arrays(tmp_path):
    common = load_bench("_common")
    path = tmp_path / "x.json"
    payload = {"ci": math.nan, "v": np.array([1.0, np.inf]), "n": np.float32(2.5)}
    common.write_json(path, payload)
    assert strict_json(path.read_text()) == {"ci": None, "v": [1.0, None], "n": 2.5}


def test_no_benchmark_writes_json_around_write_json():
    """Every benchmark's JSON file goes through ``_common.write_json`` (or ``publish``)."""
    offenders = [
        p.name
        for p in sorted(BENCHMARKS.glob("*.py"))
        if ".write_text(json.dumps(" in p.read_text().replace("\n", "").replace(" ", "")
    ]
    assert offenders == []


def test_bench_gpi_open_writes_null_for_an_undefined_interval(tmp_path, capsys, monkeypatch):
    gpi = pytest.importorskip("gpi")
    bench = load_bench("bench_gpi_open")
    scenario = bench.open_lab().replace(steps=3)
    path = gpi.solve(scenario, gpi.Grid(**MICRO), progress=False).save(tmp_path / "p.npz")
    monkeypatch.setattr(bench, "open_scenarios", lambda n_random: [scenario])
    monkeypatch.setattr(bench, "measure_solve", lambda i, n: {"solve_s": 0.1, "peak_mb": 1.0})
    monkeypatch.setattr(gpi, "solve_cached", lambda s, **kw: (None, path, True))
    out = tmp_path / "go.json"
    assert run_script(bench, ["--seeds", "1", "--json", str(out)], capsys)[0] == 0
    (row,) = strict_json(out.read_text())["rows"]
    assert row["gpi_ci"] is None and row["cec_ci"] is None  # one seed: no interval


def test_bench_nlp_writes_valid_json(tmp_path, capsys):
    pytest.importorskip("casadi")
    bench = load_bench("bench_nlp")
    out = tmp_path / "nlp.json"
    assert run_script(bench, ["--seeds", "1", "--steps", "2", "--out", str(out)], capsys)[0] == 0
    kwargs = strict_json(out.read_text())["nlp_matched_kwargs"]
    assert kwargs["Q"] == [[1.0, 0.0], [0.0, 1.0]] and kwargs["horizon"] == 9
    assert kwargs["heading_cost"] == "quadratic"


# ------------------------------------------------------------------ bench_peers (item 9)
def test_bench_peers_bounds_the_margin_while_parsing(tmp_path, capsys, nothing_spawned):
    bench = load_bench("bench_peers")
    args = ["--margin", "1e300", "--out", str(tmp_path / "p.json")]
    one_error(*run_script(bench, args, capsys), "--margin", "1e300")


# ------------------------------------------------------------------ bench_quality (items 7, 10)
@pytest.fixture(scope="module")
def quality():
    return load_bench("bench_quality")


@pytest.mark.parametrize(
    ("payload", "where"),
    [
        ({"scenarios": {"course": 5}}, "scenarios.course"),
        ({"scenarios": {"course": {"fingerprint": "f", "controllers": 5}}}, "controllers"),
        ({"scenarios": {"s": {"fingerprint": "f", "controllers": {"gpi": 5}}}}, "gpi"),
        ({"scenarios": {"s": {"fingerprint": "f", "controllers": {"gpi": {}}}}}, "seeds"),
        ({"scenarios": {"s": {"fingerprint": "f", "controllers": {"x": {"same_as": "y"}}}}}, "x"),
        ({"scenarios": []}, "scenarios"),
        ([1, 2], "scenarios"),
    ],
)
def test_bench_quality_checks_the_shape_of_reuse(
    quality, tmp_path, capsys, nothing_spawned, payload, where
):
    path = tmp_path / "old.json"
    path.write_text(json.dumps(payload))
    one_error(*run_script(quality, ["--reuse", str(path)], capsys), "--reuse", where)


def test_bench_quality_caps_the_size_of_reuse(
    quality, tmp_path, capsys, monkeypatch, nothing_spawned
):
    monkeypatch.setattr(quality, "MAX_REUSE_BYTES", 10)
    path = tmp_path / "old.json"
    path.write_text(json.dumps({"scenarios": {}}))
    one_error(*run_script(quality, ["--reuse", str(path)], capsys), "--reuse", "larger than 10")


@pytest.mark.parametrize("kind", ["fifo", "zero"])
def test_bench_quality_refuses_a_fifo_or_a_device_as_reuse(tmp_path, kind):
    path = tmp_path / "old.json"
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to("/dev/zero")

    def limit_memory() -> None:  # a regression would read /dev/zero until memory runs out
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, resource.RLIM_INFINITY))

    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, str(BENCHMARKS / "bench_quality.py"), "--reuse", str(path)],
        capture_output=True, text=True, timeout=60, env=env, preexec_fn=limit_memory,
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith("error: argument --reuse:") and "regular file" in proc.stderr


@pytest.mark.skipif(shutil.which("xelatex") is not None, reason="xelatex is installed")
def test_bench_quality_refuses_pgf_up_front(quality, tmp_path, capsys, nothing_spawned):
    args = ["--builtins", "circle", "--random", "0", "--figure", str(tmp_path / "x.pgf")]
    one_error(*run_script(quality, args, capsys), "--figure", "xelatex")


# ------------------------------------------------------------------ ignored options (item 14)
@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--collisions", "2", "--seeds", "7"], ["--seeds", "--collisions"]),
        (["--collisions", "2", "--other-seeds", "9"], ["--other-seeds", "--scenarios"]),
        (["--other-seeds", "9"], ["--other-seeds", "--scenarios"]),
    ],
)
def test_bench_gpi_policy_refuses_seed_options_its_mode_ignores(
    tmp_path, capsys, nothing_spawned, args, names
):
    bench = load_bench("bench_gpi_policy")
    one_error(*run_script(bench, [*args, "--out", str(tmp_path / "x.json")], capsys), *names)


@pytest.mark.parametrize(
    ("args", "shown"),
    [(["--solvers"], "expected at least one"), (["--solvers", "osqp", "osqp"], "distinct")],
)
def test_bench_cec_refuses_no_solver_and_duplicates(tmp_path, capsys, nothing_spawned, args, shown):
    bench = load_bench("bench_cec")
    one_error(*run_script(bench, [*args, "--out", str(tmp_path / "c.json")], capsys), shown)


def test_bench_horizons_runs_a_row_and_writes_its_table(tmp_path, capsys):
    """One scenario at one horizon, two seeds: the row the table and the JSON hold is the
    runs' own (the same as sim.simulate of the default CEC at that horizon)."""
    import mpc

    bench = load_bench("bench_horizons")
    out = tmp_path / "h.json"
    args = ["--scenarios", "random-5", "--horizons", "3", "--seeds", "2", "--out", str(out)]
    code, stdout, _ = run_script(bench, args, capsys)
    assert code == 0 and "| random-5 | 3 | 2 |" in stdout
    row = json.loads(out.read_text())["results"][0]
    sc = sim.make_scenario("random-5")
    runs = [sim.simulate(mpc.CEC(sc, horizon=3), sc, seed=s) for s in (100_000, 100_001)]
    assert row["worst"] == min(r.min_clearance for r in runs)
    assert row["max_stalled"] == max(r.stalled_steps for r in runs)
    assert row["coll"] == sum(r.collisions > 0 for r in runs)
    code, _, err = run_script(bench, ["--horizons", "0", "--out", str(out)], capsys)
    assert code == 2 and err.startswith("error: argument --horizons")
