"""Issue 19 (the third trust review), item 5: a certification resumes only from rows that a
run could have written, and never opens a FIFO or a device as one of its files.

A row with a non-finite number, a negative count or a step outside the run is refused
naming the file and the line, as a duplicate seed already was, so that the report never
shows nan quantiles nor ``summary.json`` a ``NaN`` token. The results file, its metadata,
its log and its lock must be regular files: a FIFO would block the call, a link to
/dev/zero never end.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from functools import partial
from pathlib import Path

import pytest
from _scripts import load_example, run_script

import sim
from sim.lab.certify import COLUMNS, CertificationFileError, lock_path, metadata_path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = sim.course().replace(steps=3)
FACTORY = partial(sim.PController, SCENARIO)
COMMON = dict(runs=2, progress=False)


def _certified(folder: Path) -> Path:
    path = folder / "runs.csv"
    sim.certify(FACTORY, SCENARIO, path=path, **COMMON)
    return path


def _edit(path: Path, line: int, column: str, value: str) -> None:
    lines = path.read_text().splitlines()
    fields = lines[line - 1].split(",")
    fields[COLUMNS.index(column)] = value
    lines[line - 1] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("column", "value", "message"),
    [
        ("min_clearance", "nan", "min_clearance must be a finite number, got nan"),
        ("error_trans", "inf", "error_trans must be a finite number, got inf"),
        ("error_rot", "-1.5", "error_rot must be >= 0, got -1.5"),
        ("mean_ms", "-0.1", "mean_ms must be >= 0"),
        ("collisions", "-1", r"collisions must be an int in \[0, 3\], got -1"),
        ("collisions", "4", r"collisions must be an int in \[0, 3\], got 4"),
        ("min_clearance_step", "0", r"min_clearance_step must be an int in \[1, 3\]"),
        ("clipped", "99", r"clipped must be an int in \[0, 3\]"),
        ("stalled_steps", "-2", r"stalled_steps must be an int in \[0, 3\]"),
        ("first_collision_step", "2", "first_collision_step must be -1 for a run without"),
    ],
)
def test_a_row_no_run_could_write_is_refused_naming_file_and_line(tmp_path, column, value, message):
    path = _certified(tmp_path)
    _edit(path, 3, column, value)
    before = path.read_bytes()
    with pytest.raises(CertificationFileError, match=rf"runs\.csv, line 3: {message}"):
        sim.certify(FACTORY, SCENARIO, path=path, **COMMON)
    assert path.read_bytes() == before


def test_the_rows_a_run_writes_resume(tmp_path):
    path = _certified(tmp_path)
    resumed = sim.certify(FACTORY, SCENARIO, path=path, **COMMON)
    assert resumed.new_runs == 0 and resumed.n_runs == 2


def test_the_script_refuses_a_nan_row_in_one_line_and_writes_no_nan(tmp_path, capsys):
    script = load_example("certify")
    args = ["--solver", "p", "--runs", "2", "--steps", "3", "--worst", "0", "--no-progress"]
    args += ["--out", str(tmp_path)]
    assert run_script(script, args, capsys)[0] == 0
    summary = (tmp_path / "summary.json").read_text()
    _edit(tmp_path / "runs.csv", 2, "min_clearance", "nan")
    code, out, err = run_script(script, args, capsys)
    assert code == 2 and out == "" and len(err.splitlines()) == 1
    assert "runs.csv, line 2: min_clearance must be a finite number, got nan" in err
    assert (tmp_path / "summary.json").read_text() == summary
    json.loads(summary, parse_constant=lambda token: pytest.fail(f"{token} in summary.json"))


@pytest.mark.parametrize("which", ["csv", "meta", "sessions"])
def test_a_fifo_is_refused_without_blocking(tmp_path, which):
    path = tmp_path / "runs.csv"
    target = {
        "csv": path,
        "meta": metadata_path(path),
        "sessions": path.parent / "runs.sessions.jsonl",
    }
    os.mkfifo(target[which])
    code = (
        "import sys, sim; from functools import partial; s = sim.course().replace(steps=3)\n"
        "try:\n"
        f"    sim.certify(partial(sim.PController, s), s, runs=2, path={str(path)!r},\n"
        "                progress=False)\n"
        "except ValueError as exc:\n"
        "    print(exc); sys.exit(2)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
    )
    assert proc.returncode == 2, proc.stderr
    assert str(target[which]) in proc.stdout and "a FIFO, not a regular file" in proc.stdout


def test_a_link_to_dev_zero_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "runs.csv"
    metadata_path(path).symlink_to("/dev/zero")
    with pytest.raises(CertificationFileError, match=r"runs\.meta\.json is a device"):
        sim.certify(FACTORY, SCENARIO, path=path, **COMMON)
    path.unlink(missing_ok=True)
    metadata_path(path).unlink()
    path.symlink_to("/dev/zero")
    with pytest.raises(CertificationFileError, match=r"runs\.csv is a device"):
        sim.certify(FACTORY, SCENARIO, path=path, **COMMON)


def test_a_fifo_as_the_lock_file_is_refused_naming_it(tmp_path):
    path = tmp_path / "runs.csv"
    os.mkfifo(lock_path(path))
    with pytest.raises(CertificationFileError, match=r"cannot lock .*runs\.lock is a FIFO"):
        sim.certify(FACTORY, SCENARIO, path=path, **COMMON)
