"""sim.lab.certify: rows equal direct runs, whatever the workers and across interruptions and
resumes; files of other arguments are refused; the bounds are exact Clopper–Pearson."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from _scripts import load_example, run_script
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

import mpc
import sim
from sim.lab.certify import (
    COLUMNS,
    TIMING_COLUMNS,
    CertificationFileError,
    clopper_pearson,
    metadata_path,
)
from sim.lab.cli import max_workers

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = sim.course().replace(steps=20)
RUNS = 6
SEED_START = 40
FACTORY = partial(mpc.CEC, SCENARIO)
SEED_COLUMNS = [c for c in COLUMNS if c not in TIMING_COLUMNS]
SETTINGS = {"controller": "CEC defaults"}  # lets an interrupting wrapper share the file


def _table(cert: sim.Certification) -> np.ndarray:
    return np.column_stack([cert.rows[c].astype(float) for c in SEED_COLUMNS])


@pytest.fixture(scope="module")
def reference() -> sim.Certification:
    return sim.certify(FACTORY, SCENARIO, runs=RUNS, seed_start=SEED_START, progress=False)


class _StopAt:
    """The CEC, but when step 1 sees ``state`` (seed ``seed``'s state x_1) it raises or dies."""

    def __init__(self, scenario: sim.Scenario, state: np.ndarray, how: str) -> None:
        self.cec = mpc.CEC(scenario)
        self.state, self.how = state, how

    def reset(self) -> None:
        self.cec.reset()

    def __call__(self, k: int, x: np.ndarray) -> np.ndarray:
        if k == 1 and np.array_equal(x, self.state):
            if self.how == "die":
                os._exit(3)  # a killed worker process
            raise KeyboardInterrupt
        return self.cec(k, x)


def _state_1(seed: int) -> np.ndarray:
    return sim.simulate(FACTORY(), SCENARIO, seed=seed).states[1]


# --------------------------------------------------------------------------- statistics
@settings(max_examples=40, deadline=None)
@given(st.integers(1, 30000), st.data())
def test_clopper_pearson_is_the_exact_binomial_bound(n, data):
    k = data.draw(st.integers(0, min(n, 50)))
    upper, low, high = clopper_pearson(k, n)
    if k < n:  # seeing k or fewer has probability 5 % at the one-sided upper bound
        assert stats.binom.cdf(k, n, upper) == pytest.approx(0.05, rel=1e-6)
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    assert (low, high) == pytest.approx((ci.low, ci.high), rel=1e-6, abs=1e-15)
    assert low <= k / n <= upper <= high


def test_zero_in_n_bound_is_the_rule_of_three_family():
    for n in (100, 20000):
        assert clopper_pearson(0, n)[0] == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)
    assert clopper_pearson(0, 20000)[0] < 1.5e-4  # issue 12's target needs 20,000 runs
    with pytest.raises(ValueError, match="6 in 5"):
        clopper_pearson(6, 5)


# --------------------------------------------------------------------------- rows
def test_rows_equal_direct_runs(reference):
    assert reference.n_runs == RUNS and reference.new_runs == RUNS
    assert reference.seeds.tolist() == list(range(SEED_START, SEED_START + RUNS))
    for i, seed in enumerate(reference.seeds):
        result = sim.simulate(FACTORY(), SCENARIO, seed=int(seed))
        row = reference.row(i)
        assert row["error_trans"] == result.error_trans
        assert row["course_error_rot"] == result.course_error_rot
        assert row["min_clearance"] == result.min_clearance
        assert result.clearances[row["min_clearance_step"]] == result.min_clearance
        assert row["collisions"] == result.collisions == 0
        assert row["first_collision_step"] == -1
    assert reference.collision_runs == 0 and reference.collision_steps == 0
    assert reference.run_bound == pytest.approx(1 - 0.05 ** (1 / RUNS))


def test_collision_columns_count_steps_and_the_first_hit():
    cert = sim.certify(partial(sim.PController, SCENARIO), SCENARIO, runs=3, progress=False)
    for i in range(3):
        result = sim.simulate(sim.PController(SCENARIO), SCENARIO, seed=i)
        hits = np.flatnonzero(SCENARIO.in_collision(result.states[1:, :2])) + 1
        assert cert.rows["collisions"][i] == len(hits) > 0
        assert cert.rows["first_collision_step"][i] == hits[0]
    assert cert.collision_runs == 3
    assert cert.collision_steps == int(cert.rows["collisions"].sum())
    assert cert.step_bound == clopper_pearson(cert.collision_steps, 3 * SCENARIO.steps)[0]


def test_a_process_pool_gives_the_same_rows(reference):
    pooled = sim.certify(
        FACTORY, SCENARIO, runs=RUNS, workers=2, seed_start=SEED_START, batch_size=4,
        progress=False,
    )  # fmt: skip
    assert pooled.workers == "2"
    np.testing.assert_array_equal(_table(pooled), _table(reference))


@pytest.mark.ray
def test_ray_gives_the_same_rows(reference):
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = sim.certify(
            FACTORY, SCENARIO, runs=RUNS, workers="ray", seed_start=SEED_START, batch_size=3,
            progress=False,
        )  # fmt: skip
    finally:
        ray.shutdown()
    assert remote.workers == "ray"
    np.testing.assert_array_equal(_table(remote), _table(reference))


def test_reused_controllers_match_within_rounding(reference):
    reused = sim.certify(
        FACTORY, SCENARIO, runs=RUNS, seed_start=SEED_START, fresh=False, progress=False
    )
    np.testing.assert_allclose(_table(reused), _table(reference), rtol=0, atol=1e-6)


# --------------------------------------------------------------------------- resume
def test_ctrl_c_keeps_finished_batches_and_a_pool_resume_completes_them(tmp_path, reference):
    path = tmp_path / "runs.csv"
    stop = SEED_START + 3  # in the second batch of 2
    interrupting = partial(_StopAt, SCENARIO, _state_1(stop), "raise")
    common = dict(seed_start=SEED_START, path=path, name="cec", settings=SETTINGS, progress=False)
    with pytest.raises(KeyboardInterrupt):
        sim.certify(interrupting, SCENARIO, runs=RUNS, batch_size=2, **common)
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(COLUMNS)
    assert [int(line.split(",")[0]) for line in lines[1:]] == [SEED_START, SEED_START + 1]

    resumed = sim.certify(FACTORY, SCENARIO, runs=RUNS, workers=2, batch_size=2, **common)
    assert resumed.new_runs == RUNS - 2
    log = [(x["new_runs"], x["workers"], x["interrupted"]) for x in resumed.sessions]
    assert log == [(2, "1", True), (RUNS - 2, "2", False)]
    assert resumed.overall_runs_per_second > 0
    np.testing.assert_array_equal(_table(resumed), _table(reference))
    seeds = [int(line.split(",")[0]) for line in path.read_text().splitlines()[1:]]
    assert sorted(seeds) == list(range(SEED_START, SEED_START + RUNS))  # none twice or lost

    again = sim.certify(FACTORY, SCENARIO, runs=RUNS, **common)  # complete: nothing to run
    assert again.new_runs == 0
    np.testing.assert_array_equal(_table(again), _table(reference))
    assert len(path.read_text().splitlines()) == RUNS + 1


def test_a_killed_pool_worker_loses_only_its_batch(tmp_path, reference):
    path = tmp_path / "runs.csv"
    dying = partial(_StopAt, SCENARIO, _state_1(SEED_START + 4), "die")
    common = dict(seed_start=SEED_START, path=path, name="cec", settings=SETTINGS, progress=False)
    with pytest.raises(RuntimeError, match="worker process died.*4 of 6 runs are saved"):
        sim.certify(dying, SCENARIO, runs=RUNS, workers=2, batch_size=2, **common)
    resumed = sim.certify(FACTORY, SCENARIO, runs=RUNS, **common)
    assert resumed.new_runs == 2
    np.testing.assert_array_equal(_table(resumed), _table(reference))


def test_a_torn_last_line_is_cut_and_rerun(tmp_path, reference):
    path = tmp_path / "runs.csv"
    common = dict(seed_start=SEED_START, path=path, progress=False)
    sim.certify(FACTORY, SCENARIO, runs=RUNS, batch_size=2, **common)
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:4]) + lines[4][:17])  # killed while writing seed 43
    resumed = sim.certify(FACTORY, SCENARIO, runs=RUNS, **common)
    assert resumed.new_runs == 3
    np.testing.assert_array_equal(_table(resumed), _table(reference))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(seed_start=SEED_START + 1), "seed_start 41 here, 40 in the file"),
        (dict(runs=3), "runs 3 here, 2 in the file"),
        (dict(scenario=SCENARIO.replace(steps=21)), "scenario fingerprint"),
        (dict(make_controller=partial(mpc.CEC, SCENARIO, horizon=5)), "differs in horizon"),
        (dict(name="other"), "controller name 'other' here, 'CEC' in the file"),
        (dict(noise=False), "noise False here, True in the file"),
        (dict(fresh=False), "fresh False here, True in the file"),
    ],
)
def test_a_file_of_other_arguments_is_refused(tmp_path, change, message):
    path = tmp_path / "runs.csv"
    args = dict(
        make_controller=FACTORY, scenario=SCENARIO, runs=2, seed_start=SEED_START, path=path,
        progress=False,
    )  # fmt: skip
    sim.certify(**args)
    before = path.read_bytes()
    with pytest.raises(CertificationFileError, match=message):
        sim.certify(**{**args, **change})
    assert path.read_bytes() == before
    assert json.loads(metadata_path(path).read_text())["seed_start"] == SEED_START


def test_a_csv_without_metadata_or_with_bad_rows_is_refused(tmp_path):
    path = tmp_path / "runs.csv"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(CertificationFileError, match="without its metadata"):
        sim.certify(FACTORY, SCENARIO, runs=2, path=path, progress=False)
    other = tmp_path / "other.csv"
    sim.certify(FACTORY, SCENARIO, runs=2, path=other, progress=False)
    text = other.read_text().splitlines()
    other.write_text("\n".join([*text, text[1]]) + "\n")  # a seed twice
    with pytest.raises(CertificationFileError, match="seed 0 appears twice"):
        sim.certify(FACTORY, SCENARIO, runs=2, path=other, progress=False)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        (dict(runs=0), ValueError, r"runs must be an int in \[1, 1000000\], got 0"),
        (dict(runs=2.5), TypeError, r"runs must be an int in \[1, 1000000\], got 2.5"),
        (dict(seed_start=-1), ValueError, r"seed_start must be an int in \[0, \d+\], got -1"),
        (dict(batch_size=0), ValueError, r"batch_size must be an int in \[1, 1000000\], got 0"),
        (dict(workers="dask"), ValueError, "workers must be None, an int >= 1 or 'ray'"),
        (dict(name=5), TypeError, "name must be a str or None, got 5"),
        (dict(workers=0), ValueError, "workers must be None, an int >= 1 or 'ray', got 0"),
        (dict(confidence=1.0), ValueError, "confidence must be a number in"),
        (dict(fresh="yes"), TypeError, "fresh must be a bool"),
        (dict(make_controller=lambda: mpc.CEC(SCENARIO), workers=2), TypeError, "picklable"),
        (dict(scenario="course"), TypeError, "scenario must be a sim.Scenario"),
        (dict(path=Path("/nonexistent-dir/runs.csv")), ValueError, "folder does not exist"),
    ],
)
def test_bad_arguments_name_the_parameter(kwargs, error, message):
    args = dict(make_controller=FACTORY, scenario=SCENARIO, runs=2, progress=False)
    with pytest.raises(error, match=message):
        sim.certify(**{**args, **kwargs})


def test_path_must_not_be_a_folder(tmp_path):
    with pytest.raises(ValueError, match="must be a file"):
        sim.certify(FACTORY, SCENARIO, runs=2, path=tmp_path, progress=False)


# --------------------------------------------------------------------------- reports
def test_report_worst_runs_histogram_and_replay(reference):
    worst = reference.worst(3)
    clearance = [r["min_clearance"] for r in worst]
    assert clearance == sorted(reference.rows["min_clearance"])[:3]
    replayed = reference.replay(FACTORY, worst[0]["seed"])
    assert replayed.min_clearance == worst[0]["min_clearance"]
    q = reference.clearance_quantiles
    assert list(q) == [0.001, 0.01, 0.5]
    assert q[0.5] == pytest.approx(np.median(reference.rows["min_clearance"]))
    assert reference.rows["min_clearance"].min() <= q[0.001] <= q[0.01] <= q[0.5]
    summary = json.loads(json.dumps(reference.summary()))
    assert summary["runs"] == RUNS and summary["collision_runs"] == 0
    assert summary["seeds"] == [SEED_START, SEED_START + RUNS - 1]
    assert summary["settings"]["class"] == "mpc.cec.CEC"
    assert summary["settings"]["attributes"]["horizon"] == 9
    table = reference.to_markdown()
    assert f"| course | CEC | {RUNS} | 0 | {reference.run_bound:.2e} |" in table
    fig = reference.plot_histogram(worst=3)
    assert fig.axes[0].get_xlabel().startswith("minimum clearance")


def test_importing_sim_does_not_import_tqdm():
    code = "import sys, sim; print('tqdm' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# --------------------------------------------------------------------------- the script
@pytest.fixture(scope="module")
def certify_script():
    return load_example("certify.py")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--runs", "0"], "argument --runs: must be an int in [1, 1000000], got '0'"),
        (["--workers", "x"], f"argument --workers: must be an int in [1, {max_workers()}] ("),
        (["--solver", "lqr"], "argument --solver: must be one of "),
        (["--scenario", "moon"], "argument --scenario: unknown scenario 'moon'; registered:"),
        (["--steps", "-3"], "argument --steps: must be an int in [1, 1000000], got '-3'"),
    ],
)
def test_script_bad_arguments_one_error_line(tmp_path, certify_script, capsys, args, message):
    out_dir = tmp_path / "out"
    code, _, err = run_script(certify_script, [*args, "--out", str(out_dir)], capsys)
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith(f"error: {message}")
    assert not out_dir.exists() or not any(out_dir.iterdir())


def test_script_refuses_a_file_as_out_before_computing(tmp_path, certify_script, capsys):
    target = tmp_path / "file"
    target.write_text("")
    code, _, err = run_script(certify_script, ["--out", str(target), "--runs", "2"], capsys)
    assert (
        code == 2 and err == f"error: argument --out: {str(target)!r} exists and is not a folder\n"
    )


def test_script_refuses_other_arguments_in_out(tmp_path, certify_script, capsys):
    args = ["--runs", "2", "--steps", "20", "--worst", "0", "--no-progress", "--out", str(tmp_path)]
    assert run_script(certify_script, args, capsys)[0] == 0
    code, _, err = run_script(certify_script, [*args, "--seed-start", "5"], capsys)
    assert (
        code == 2 and err.startswith("error: ") and "seed_start 5 here, 100000 in the file" in err
    )


def test_script_writes_the_report_and_track_replays_the_worst_seed(
    tmp_path, certify_script, capsys
):
    out_dir = tmp_path / "cert"
    args = ["--runs", "4", "--steps", "20", "--seed-start", "7", "--worst", "2", "--no-progress"]
    code, out, err = run_script(certify_script, [*args, "--out", str(out_dir)], capsys)
    assert code == 0, err
    for name in ("runs.csv", "runs.meta.json", "report.md", "summary.json", "min_clearance.png"):
        assert (out_dir / name).is_file()
    summary = json.loads((out_dir / "summary.json").read_text())
    worst = summary["worst"][0]
    assert (out_dir / f"worst_1_seed{worst['seed']}.png").is_file()
    command = f"python examples/track.py --solver sqp --seed {worst['seed']} --steps 20"
    assert command in out and command in (out_dir / "report.md").read_text()
    track = load_example("track.py")
    code, replay, _ = run_script(track, [*command.split()[2:], "--json"], capsys)
    assert code == 0 and json.loads(replay)["min_clearance"] == worst["min_clearance"]
    code, _, err = run_script(certify_script, [*args, "--out", str(out_dir)], capsys)  # resumes
    assert code == 0 and "resumed: 4 runs read from" in err
    assert len((out_dir / "runs.csv").read_text().splitlines()) == 5


class _StandsStillAfter:
    """The CEC, standing still (u = 0) from step ``k0`` on: a stall in every run."""

    def __init__(self, scenario: sim.Scenario, k0: int) -> None:
        self.inner = mpc.CEC(scenario)
        self.k0 = k0

    def __call__(self, k: int, x: np.ndarray) -> np.ndarray:
        return np.zeros(2) if k >= self.k0 else self.inner(k, x)


def test_the_certification_counts_the_stalled_runs_as_simulate_does():
    scenario = sim.course().replace(obstacles=np.zeros((0, 3)), steps=60, name="open-course")
    factory = partial(_StandsStillAfter, scenario, 20)
    cert = sim.certify(factory, scenario, runs=3, seed_start=0, progress=False)
    expected = [sim.simulate(factory(), scenario, seed=s).stalled_steps for s in range(3)]
    assert list(cert.rows["stalled_steps"]) == expected
    assert min(expected) > 15 and cert.stalled_runs == 3
    summary = cert.summary()
    assert summary["stalled_runs"] == 3 and summary["stalled_steps_max"] == max(expected)
    assert "stalled runs" in cert.to_markdown()
    # the CEC, which tracks, does not stall
    tracked = sim.certify(partial(mpc.CEC, scenario), scenario, runs=2, progress=False)
    assert tracked.stalled_runs == 0 and tracked.summary()["stalled_steps_max"] == 0
