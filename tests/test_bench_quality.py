"""benchmarks/bench_quality.py: rows of an earlier run reused where nothing changed."""

from __future__ import annotations

import contextlib
import importlib.util
import json
from pathlib import Path

import pytest

import sim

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


def test_random_options_draw_the_family_asked_and_are_recorded(tmp_path):
    bench = _bench()
    out = tmp_path / "family.json"
    args = ["--builtins", "none", "--random", "2", "--random-start", "300", "--seeds", "1"]
    options = ["--random-options", "obstacles=2,noise_scale=2,closed=false"]
    assert bench.main([*args, *options, "--controllers", "default", "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["random_options"] == {"obstacles": 2, "noise_scale": 2, "closed": False}
    assert set(payload["scenarios"]) == {"random-300-custom", "random-301-custom"}
    for seed, entry in zip((300, 301), payload["scenarios"].values(), strict=True):
        drawn = sim.random_scenario(seed, obstacles=2, noise_scale=2.0, closed=False)
        assert entry["fingerprint"] == drawn.fingerprint() and entry["obstacles"] == 2
        assert entry["period"] is None


@pytest.mark.parametrize(
    ("options", "names"),
    [
        ("foo=1", ("--random-options", "'foo'", "noise_scale")),
        ("obstacles=9", ("--random-options", "obstacles", "9")),
        ("closed=1", ("--random-options", "closed", "bool")),
        ("speed", ("--random-options", "KEY=VALUE")),
    ],
)
def test_random_options_out_of_range_are_one_error_line(options, names, tmp_path, capsys):
    bench = _bench()
    out = tmp_path / "never.json"
    argv = ["--builtins", "none", "--random", "1", "--random-options", options, "--json", str(out)]
    with contextlib.suppress(SystemExit):
        assert bench.run_main(bench.main, argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and err[-1].startswith("error:")
    assert all(n in err[-1] for n in names), err[-1]
    assert not out.exists()
