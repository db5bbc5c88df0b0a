"""Issue 18, certification folders: one call at a time per results file (a lock), every
call logged (SIGTERM included), limits checked before anything is written, refused calls
leave the folder as it was, options that do not apply to the solver refused, and any
interleaving of interrupts and resumes gives the rows of an uninterrupted run."""

from __future__ import annotations

import csv
import fcntl
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from _scripts import load_example, run_script
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
from sim.lab.certify import (
    MAX_RUNS,
    MAX_SEED,
    TIMING_COLUMNS,
    CertificationFileError,
    CertificationLockedError,
    lock_path,
    metadata_path,
    sessions_path,
)

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = sim.make_scenario("course", steps=20)
FACTORY = partial(sim.PController, SCENARIO)
SETTINGS = {"controller": "P defaults"}  # lets an interrupting wrapper share the file
COMMON = dict(name="p", settings=SETTINGS, progress=False)
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}


class _StopAt:
    """The P controller, but when step 1 sees one of ``states`` it raises KeyboardInterrupt."""

    def __init__(self, scenario: sim.Scenario, states: tuple[bytes, ...]) -> None:
        self.p = sim.PController(scenario)
        self.states = states

    def __call__(self, k: int, x: np.ndarray) -> np.ndarray:
        if k == 1 and x.tobytes() in self.states:
            raise KeyboardInterrupt
        return self.p(k, x)


_STATE_1 = {s: sim.simulate(FACTORY(), SCENARIO, seed=s).states[1].tobytes() for s in range(16)}


def _seed_rows(path: Path) -> list[tuple[str, ...]]:
    """The CSV's rows without the timing columns, in seed order."""
    lines = list(csv.reader(path.read_text().splitlines()))
    keep = [i for i, c in enumerate(lines[0]) if c not in TIMING_COLUMNS]
    return sorted((tuple(r[i] for i in keep) for r in lines[1:]), key=lambda r: int(r[0]))


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _wait_for(predicate, process: subprocess.Popen, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end or process.poll() is not None:
            raise AssertionError(f"timed out or ended ({process.returncode})")
        time.sleep(0.05)


def _rows_in(path: Path) -> int:
    return max(0, len(path.read_text().splitlines()) - 1) if path.exists() else 0


# A certification in another process whose controller waits at seed 3 until ``release`` exists
_HOLDER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    import sim

    SCENARIO = sim.make_scenario("course", steps=20)
    release = Path(sys.argv[2])

    class Waiting(sim.PController):
        def __call__(self, k, x):
            while k == 1 and not release.exists() and self.seed_marker:
                time.sleep(0.02)
            return super().__call__(k, x)

    class Factory:
        def __init__(self):
            self.n = 0
        def __call__(self):
            c = Waiting(SCENARIO)
            c.seed_marker = self.n == 4  # the probe, then seeds 0, 1, 2: seed 3 waits
            self.n += 1
            return c

    sim.certify(Factory(), SCENARIO, runs=6, batch_size=1, path=sys.argv[1], name="p",
                settings={"controller": "P defaults"}, progress=False)
    """
)


# --------------------------------------------------------------------------- the lock
def test_a_second_call_fails_at_once_naming_the_folder_and_the_holder(tmp_path):
    path, release = tmp_path / "runs.csv", tmp_path / "release"
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(path), str(release)], env=ENV, cwd=tmp_path
    )
    try:
        _wait_for(lambda: _rows_in(path) == 3, holder)
        before = _snapshot(tmp_path)
        t0 = time.monotonic()
        with pytest.raises(CertificationLockedError) as err:
            sim.certify(FACTORY, SCENARIO, runs=6, path=path, **COMMON)
        assert time.monotonic() - t0 < 5  # at once, not waiting
        message = str(err.value)
        assert str(tmp_path) in message and f"pid {holder.pid}" in message
        assert _snapshot(tmp_path) == before  # the refused call changed nothing
        release.touch()
        assert holder.wait(timeout=60) == 0
    finally:
        release.touch()
        holder.kill()
    assert not lock_path(path).exists()  # removed by the holder
    resumed = sim.certify(FACTORY, SCENARIO, runs=6, path=path, **COMMON)
    assert resumed.new_runs == 0 and _rows_in(path) == 6
    direct = sim.certify(FACTORY, SCENARIO, runs=6, progress=False)
    np.testing.assert_array_equal(resumed.rows["min_clearance"], direct.rows["min_clearance"])


def test_a_stale_lock_file_does_not_block(tmp_path):
    path = tmp_path / "runs.csv"
    lock_path(path).write_text("999999999\n")  # left by a killed process: no flock held
    cert = sim.certify(FACTORY, SCENARIO, runs=3, path=path, **COMMON)
    assert cert.new_runs == 3 and not lock_path(path).exists()


def test_the_lock_is_released_when_the_call_fails(tmp_path):
    path = tmp_path / "runs.csv"
    stop = partial(_StopAt, SCENARIO, (_STATE_1[1],))
    with pytest.raises(KeyboardInterrupt):
        sim.certify(stop, SCENARIO, runs=3, batch_size=1, path=path, **COMMON)
    assert not lock_path(path).exists()
    assert sim.certify(FACTORY, SCENARIO, runs=3, path=path, **COMMON).new_runs == 2


# --------------------------------------------------------------------------- the script
def _script(out: Path, *args: str) -> subprocess.Popen:
    command = [sys.executable, str(ROOT / "examples" / "certify.py"), "--solver", "p"]
    command += ["--steps", "20", "--no-progress", "--worst", "0", "--out", str(out), *args]
    return subprocess.Popen(command, env=ENV, cwd=out.parent, stderr=subprocess.PIPE, text=True)


def test_two_script_calls_into_one_folder_and_sigterm_is_logged(tmp_path):
    out = tmp_path / "cert"
    first = _script(out, "--runs", "200000", "--batch-size", "5")
    try:
        _wait_for(lambda: _rows_in(out / "runs.csv") >= 10, first)
        second = _script(out, "--runs", "200000", "--batch-size", "5")
        _, err = second.communicate(timeout=60)
        assert second.returncode == 2
        assert err.count("\n") == 1 and err.startswith("error: ")
        assert f"{out} is in use" in err and f"pid {first.pid}" in err
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=60)
    finally:
        first.kill()
    assert first.returncode == 143 and "interrupted by SIGTERM" in err
    rows = _rows_in(out / "runs.csv")
    (session,) = [json.loads(x) for x in sessions_path(out / "runs.csv").read_text().splitlines()]
    assert session["status"] == "interrupted" and session["reason"] == "SIGTERM"
    assert session["interrupted"] and session["new_runs"] == session["runs_done"] == rows
    assert session["runs"] == 200000
    seeds = [r[0] for r in _seed_rows(out / "runs.csv")]
    assert len(set(seeds)) == len(seeds) == rows  # none twice
    assert not lock_path(out / "runs.csv").exists()


@pytest.fixture(scope="module")
def script():
    return load_example("certify.py")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--runs", "100000000"], f"argument --runs: must be an int in [1, {MAX_RUNS}]"),
        (["--batch-size", str(MAX_RUNS + 1)], "argument --batch-size: must be an int in"),
        (["--seed-start", str(MAX_SEED), "--runs", "2"], f"exceeds {MAX_SEED}"),
        (["--solver", "p", "--policy-file", "x.npz"], "only used with --solver gpi"),
        (["--solver", "sqp", "--policy-file", "x.npz"], "only used with --solver gpi"),
        (["--solver", "nlp", "--policy-file", "x.npz"], "only used with --solver gpi"),
    ],
)
def test_the_script_refuses_before_writing(tmp_path, script, capsys, args, message):
    out = tmp_path / "cert"
    code, _, err = run_script(script, [*args, "--steps", "20", "--out", str(out)], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and err.startswith("error: ")
    assert message in err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # not even x.npz


def test_a_refused_script_call_leaves_no_folder(tmp_path, script, capsys, monkeypatch):
    out = tmp_path / "cert"
    base = ["--solver", "p", "--steps", "20", "--worst", "0", "--no-progress", "--runs", "2"]
    monkeypatch.setattr(sim, "certify", _refuse)
    code, _, err = run_script(script, [*base, "--out", str(out)], capsys)
    assert code == 2 and err == "error: refused\n" and not out.exists()


def _refuse(*args, **kwargs):
    raise CertificationFileError("refused")


@pytest.mark.parametrize("solver", ["p", "sqp", "gpi", pytest.param("nlp", marks=pytest.mark.nlp)])
def test_every_solver_prints_replay_commands_that_reproduce_the_row(
    tmp_path, script, capsys, monkeypatch, solver
):
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "cert"
    args = ["--solver", solver, "--steps", "20", "--runs", "2", "--worst", "1", "--no-progress"]
    if solver == "gpi":
        args += ["--policy-file", str(tmp_path / "policy.npz")]
    code, printed, err = run_script(script, [*args, "--out", str(out)], capsys)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    worst = summary["worst"][0]
    (line,) = [x for x in printed.splitlines() if x.startswith("worst #1")]
    command = line.split(" m: ", 1)[1]
    assert command in (out / "report.md").read_text()
    assert command.startswith(f"python examples/track.py --solver {solver} --seed {worst['seed']}")
    code, replay, err = run_script(
        load_example("track.py"), [*command.split()[2:], "--json"], capsys
    )
    assert code == 0, err
    assert json.loads(replay)["min_clearance"] == worst["min_clearance"]


# --------------------------------------------------------------------------- limits
@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        (dict(runs=MAX_RUNS + 1), ValueError, rf"runs must be an int in \[1, {MAX_RUNS}\]"),
        (dict(runs=10**8), ValueError, "runs must be an int in"),
        (dict(runs=True), TypeError, "runs must be an int"),
        (dict(seed_start=MAX_SEED, runs=2), ValueError, "seed_start must be an int in"),
        (dict(seed_start=2**64), ValueError, "seed_start must be an int in"),
        (dict(batch_size=MAX_RUNS + 1), ValueError, "batch_size must be an int in"),
        (dict(batch_size=1.0), TypeError, "batch_size must be an int in"),
    ],
)
def test_limits_are_checked_before_anything_is_written(tmp_path, kwargs, error, message):
    path = tmp_path / "runs.csv"
    args = dict(make_controller=FACTORY, scenario=SCENARIO, runs=2, path=path, progress=False)
    with pytest.raises(error, match=message):
        sim.certify(**{**args, **kwargs})
    assert list(tmp_path.iterdir()) == []


def test_a_file_without_rows_does_not_block_other_arguments(tmp_path):
    path = tmp_path / "runs.csv"
    stop = partial(_StopAt, SCENARIO, (_STATE_1[0],))
    with pytest.raises(KeyboardInterrupt):  # stopped before its first row
        sim.certify(stop, SCENARIO, runs=5, path=path, **COMMON)
    assert _rows_in(path) == 0 and metadata_path(path).exists()
    cert = sim.certify(FACTORY, SCENARIO, runs=3, seed_start=2, path=path, progress=False)
    assert cert.new_runs == 3
    assert json.loads(metadata_path(path).read_text())["runs"] == 3
    logged = [json.loads(x) for x in sessions_path(path).read_text().splitlines()]
    assert [(x["status"], x["new_runs"]) for x in logged] == [("interrupted", 0), ("complete", 3)]


# --------------------------------------------------------------------------- properties
_INVALID = [  # refused whatever the folder holds
    dict(runs=MAX_RUNS + 1),
    dict(runs=0),
    dict(seed_start=MAX_SEED, runs=2),
    dict(seed_start=-1),
    dict(batch_size=0),
    dict(workers=0),
    dict(confidence=2.0),
    dict(noise="yes"),
    "locked",
]
_OTHER = [  # refused when the file holds rows of other arguments
    dict(seed_start=1),
    dict(noise=False),
    dict(fresh=False),
    dict(name="other"),
    dict(scenario=SCENARIO.replace(steps=21)),
    "more runs",
]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 4), st.data())
def test_refused_calls_leave_the_folder_as_it_was(tmp_path_factory, rows, data):
    folder = tmp_path_factory.mktemp("refused")
    path = folder / "runs.csv"
    if rows:
        sim.certify(FACTORY, SCENARIO, runs=rows, path=path, **COMMON)
    choices = _INVALID + (_OTHER if rows else [])
    before = _snapshot(folder)
    for change in data.draw(st.lists(st.sampled_from(choices), min_size=1, max_size=3)):
        kwargs = dict(make_controller=FACTORY, scenario=SCENARIO, runs=max(rows, 1), path=path)
        if change == "more runs":
            change = dict(runs=rows + 1)
        if change == "locked":
            fd = os.open(lock_path(path), os.O_RDWR | os.O_CREAT)
            fcntl.flock(fd, fcntl.LOCK_EX)
            before = _snapshot(folder)
            with pytest.raises(CertificationLockedError, match=str(folder)):
                sim.certify(**kwargs, **COMMON)
            assert _snapshot(folder) == before
            os.unlink(lock_path(path))
            os.close(fd)
            before = _snapshot(folder)
            continue
        with pytest.raises((ValueError, TypeError)):
            sim.certify(**{**kwargs, **COMMON, **change})
        assert _snapshot(folder) == before


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_any_interleaving_of_interrupts_and_resumes_gives_the_uninterrupted_rows(
    tmp_path_factory, data
):
    runs = data.draw(st.integers(6, 12), label="runs")
    seed_start = data.draw(st.integers(0, 16 - runs), label="seed_start")
    seeds = list(range(seed_start, seed_start + runs))
    folder = tmp_path_factory.mktemp("resume")
    whole = sim.certify(FACTORY, SCENARIO, runs=runs, seed_start=seed_start, path=folder / "a.csv",
                        **COMMON)  # fmt: skip
    path = folder / "b.csv"
    calls = data.draw(st.integers(1, 4), label="interrupted calls")
    for _ in range(calls):
        stops = data.draw(st.lists(st.sampled_from(seeds), min_size=1, max_size=2), label="stop")
        batch = data.draw(st.integers(1, 5), label="batch_size")
        stop = partial(_StopAt, SCENARIO, tuple(_STATE_1[s] for s in stops))
        try:
            sim.certify(stop, SCENARIO, runs=runs, seed_start=seed_start, batch_size=batch,
                        path=path, **COMMON)  # fmt: skip
        except KeyboardInterrupt:
            pass
        assert not lock_path(path).exists()
    final = sim.certify(FACTORY, SCENARIO, runs=runs, seed_start=seed_start, path=path, **COMMON)
    assert _seed_rows(path) == _seed_rows(folder / "a.csv")
    for column in ("min_clearance", "collisions", "error_trans"):
        np.testing.assert_array_equal(final.rows[column], whole.rows[column])
    logged = [json.loads(x) for x in sessions_path(path).read_text().splitlines()]
    assert sum(x["new_runs"] for x in logged) == runs  # every call logged, no seed twice
    assert logged[-1]["status"] == "complete" or final.new_runs == 0


# --------------------------------------------------------------------------- one executor
def test_one_executor_streams_the_records_of_evaluate_and_certify():
    from sim.lab.runner import Executor, SeedRunner, run_batches

    runner = SeedRunner(FACTORY, SCENARIO)
    tasks = [(runner, (0, 1)), (runner, (2,)), (runner, (3, 4))]
    expected = [runner.run(seeds) for _, seeds in tasks]
    with Executor(2) as executor:
        assert executor.parallel == 2
        streamed = dict(executor.stream(tasks))
        first = next(iter(executor.stream(tasks)))  # the pool serves several calls; the
        assert first[0] in range(len(tasks))  # rest of an abandoned stream is cancelled
    for got in (run_batches(tasks, 2), [streamed[i] for i in range(len(tasks))]):
        for records, want in zip(got, expected):
            assert [r.seed for r in records] == [r.seed for r in want]
            assert [r.summary["min_clearance"] for r in records] == [
                r.summary["min_clearance"] for r in want
            ]
    with Executor(None, keep_controllers=True) as executor:
        assert [i for i, _ in executor.stream(tasks)] == [0, 1, 2]  # in order here


def test_an_unusable_lock_file_is_a_value_error_naming_it(tmp_path):
    path = tmp_path / "runs.csv"
    lock_path(path).mkdir()
    with pytest.raises(CertificationFileError, match=r"cannot lock .*runs\.csv.*runs\.lock"):
        sim.certify(FACTORY, SCENARIO, runs=2, path=path, **COMMON)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.lock"]


@pytest.mark.parametrize(
    ("tail", "message"),
    [
        (b"1,2\n", "line 4 is corrupt"),
        (b"\x00\x00,1\n", "corrupt"),
        (b"\xff\xfe\n", "not a text file"),
    ],
)
def test_a_corrupt_file_with_a_torn_last_line_is_refused_and_left_as_it_was(
    tmp_path, tail, message
):
    path = tmp_path / "runs.csv"
    sim.certify(FACTORY, SCENARIO, runs=4, path=path, **COMMON)
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:3]) + tail + lines[3][:9])  # + a torn last line
    before = _snapshot(tmp_path)
    with pytest.raises(CertificationFileError, match=message):
        sim.certify(FACTORY, SCENARIO, runs=4, path=path, **COMMON)
    assert _snapshot(tmp_path) == before


def test_ray_missing_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` raise ImportError
    with pytest.raises(ImportError, match="needs Ray"):
        sim.certify(FACTORY, SCENARIO, runs=2, workers="ray", path=tmp_path / "runs.csv")
    assert list(tmp_path.iterdir()) == []
