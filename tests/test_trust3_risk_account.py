"""track.py reports the CEC's risk account against its run budget, and says when a run
spent more than the budget (a scenario beyond what the controller can promise)."""

from __future__ import annotations

import json

from _scripts import load_example, run_script

import sim


def test_the_course_stays_within_its_budget(capsys):
    code, out, _ = run_script(load_example("track"), ["--steps", "30"], capsys)
    line = next(line for line in out.splitlines() if line.startswith("Risk account:"))
    assert code == 0 and "budget 0.0001" in line and "over the budget" not in line


def test_a_run_that_overspends_says_so(tmp_path, capsys):
    # the course with 7.5 x its noise: the guard books more than the run's budget
    noisy = sim.course().replace(noise_std=(0.3, 0.3, 0.03), steps=40, name="course-noisy")
    path = noisy.save(tmp_path / "noisy.toml")
    code, out, _ = run_script(load_example("track"), ["--scenario", str(path)], capsys)
    assert code == 0
    assert "over the budget, beyond what the controller can promise" in out
    code, out, _ = run_script(load_example("track"), ["--scenario", str(path), "--json"], capsys)
    summary = json.loads(out)
    assert summary["risk_spent"] > summary["risk_budget"] == 1e-4


def test_a_controller_without_an_account_prints_none(capsys):
    code, out, _ = run_script(load_example("track"), ["--solver", "p", "--steps", "10"], capsys)
    assert code == 0 and "Risk account" not in out
