"""benchmarks/bench_quality.py: rows of an earlier run reused where nothing changed."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    path = ROOT / "benchmarks" / "bench_quality.py"
    spec = importlib.util.spec_from_file_location("bench_quality_under_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_reuse_adds_the_rows_of_the_same_scenario_and_seeds_only(tmp_path, capsys):
    bench = _bench()
    first, second, third = (tmp_path / f"{n}.json" for n in ("first", "second", "third"))
    small = ["--builtins", "circle", "--random", "0"]
    assert (
        bench.main([*small, "--seeds", "1", "--controllers", "cec-h15", "--json", str(first)]) == 0
    )
    earlier = json.loads(first.read_text())["scenarios"]["circle"]["controllers"]["cec-h15"]
    assert (
        bench.main(
            [
                *small,
                "--seeds",
                "1",
                "--controllers",
                "default",
                "--reuse",
                str(first),
                "--json",
                str(second),
            ]
        )
        == 0
    )
    out = json.loads(second.read_text())
    rows = out["scenarios"]["circle"]["controllers"]
    assert set(rows) == {"default", "cec-h15"} and rows["cec-h15"]["reused"] == str(first)
    assert rows["cec-h15"]["error_trans"] == earlier["error_trans"]
    assert out["ratio"]["per_scenario"]["circle"]["best_other"] == "cec-h15"
    assert "cec-h15 (reused)" in capsys.readouterr().out
    # other noise seeds: not the same comparison, nothing reused
    assert (
        bench.main(
            [
                *small,
                "--seeds",
                "2",
                "--controllers",
                "default",
                "--reuse",
                str(first),
                "--json",
                str(third),
            ]
        )
        == 0
    )
    assert set(json.loads(third.read_text())["scenarios"]["circle"]["controllers"]) == {"default"}


def test_reuse_skips_a_scenario_whose_fingerprint_changed():
    bench = _bench()
    row = {"seeds": [0, 1], "error_trans": {"mean": 1.0}}
    reuse = {
        "path": "x.json",
        "scenarios": {"s": {"fingerprint": "a", "controllers": {"gpi": row}}},
    }
    seeds = {"fatrop": [0], "others": [0, 1]}
    assert bench.reused_rows(reuse, "s", "a", ["default"], seeds)["gpi"]["reused"] == "x.json"
    assert bench.reused_rows(reuse, "s", "b", ["default"], seeds) == {}
    assert bench.reused_rows(reuse, "s", "a", ["default", "gpi"], seeds) == {}  # run now
    assert bench.reused_rows(reuse, "t", "a", ["default"], seeds) == {}
    # a row that was the same runs as another's is that one's, under its own name
    alias = {"seeds": [0, 1], "error_trans": {"mean": 3.0}}
    entry = {"default": alias, "cec-h9": {"same_as": "default"}}
    reuse["scenarios"]["s"]["controllers"] = entry
    got = bench.reused_rows(reuse, "s", "a", ["default"], seeds)
    assert got["cec-h9"]["error_trans"] == {"mean": 3.0} and "same_as" not in got["cec-h9"]
