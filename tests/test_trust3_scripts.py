"""Issue 19 (the third trust review), the shared CLI helpers and the example scripts.

Each test runs a script in this process (``run_script``: its exit code, stdout, stderr) the
way a user's command line would, or calls the :mod:`sim.lab.cli` type the scripts share,
and checks the project's standard: one ``error: ...`` line naming the option and the
value, exit status 2, nothing computed and nothing written, no option silently ignored.
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

import pytest
from _scripts import one_error, run_script

import sim
import sim.lab.cli as cli
import sim.lab.controllers as catalogue


# ------------------------------------------------------------------ integers (item 16)
@pytest.mark.parametrize("text", ["٣", "1_000", "３", "1e3", "0x10", " 1 2 ", "", "+-1"])
def test_int_in_takes_ascii_decimal_digits_only(text):
    with pytest.raises(argparse.ArgumentTypeError, match="must be an int"):
        cli.int_in(0, 10**6)(text)


@pytest.mark.parametrize(("text", "value"), [("3", 3), (" 7 ", 7), ("-2", -2), ("+4", 4)])
def test_int_in_takes_ascii_ints_with_a_sign(text, value):
    assert cli.int_in(-10, 10)(text) == value


@pytest.mark.parametrize("text", ["٣.5", "1_0.5", "١e2"])
def test_float_in_takes_ascii_numbers_only(text):
    with pytest.raises(argparse.ArgumentTypeError, match="must be a finite number"):
        cli.float_in(0, 1000)(text)


@pytest.mark.parametrize("seed", ["٣", "1_000"])
def test_track_refuses_a_seed_of_other_digits(track, capsys, nothing_run, seed):
    one_error(*run_script(track, ["--seed", seed, "--solver", "p"], capsys), "--seed", seed)


def test_sweep_refuses_grid_values_of_other_digits(sweep, capsys, tmp_path, nothing_run):
    args = ["--grid", "horizon=٥,8", "--grid", "q=1,2", "--out", str(tmp_path / "s")]
    one_error(*run_script(sweep, args, capsys), "--grid", "٥")


# ------------------------------------------------------------------ workers (item 11)
def test_workers_are_at_most_four_per_cpu():
    limit = cli.max_workers()
    assert limit == 4 * max(os.cpu_count() or 1, 1)
    assert cli.parse_workers(str(limit)) == limit and cli.parse_workers("ray") == "ray"
    assert cli.parse_workers("1") is None and cli.parse_processes("1") == 1
    for parse in (cli.parse_workers, cli.parse_processes):
        with pytest.raises(argparse.ArgumentTypeError, match=rf"\[1, {limit}\]"):
            parse(str(limit + 1))


@pytest.mark.parametrize("script", ["compare", "sweep", "certify"])
def test_the_examples_refuse_a_thousand_workers(request, capsys, tmp_path, nothing_run, script):
    module = request.getfixturevalue(script)
    many = str(max(1000, cli.max_workers() + 1))  # 1000 on this 2-CPU machine took 30 s
    args = ["--workers", many, "--out", str(tmp_path / "out")]
    one_error(*run_script(module, args, capsys), "--workers", f"'{many}'")
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ output paths (item 17)
def test_a_missing_folder_is_named_once_without_doubled_quotes(track, capsys, nothing_run):
    line = one_error(*run_script(track, ["--plot", "/nonexist/a.png"], capsys), "--plot")
    assert line == (
        "error: argument --plot: '/nonexist/a.png': the folder '/nonexist' does not exist"
    )


def test_an_unwritable_folder_says_so_without_a_misleading_reason(track, capsys, nothing_run):
    line = one_error(*run_script(track, ["--plot", "/proc/a.png"], capsys), "--plot")
    assert "cannot create a file in the folder '/proc'" in line
    assert "No such file" not in line


def test_a_fifo_is_refused_as_an_output_file(track, capsys, tmp_path, nothing_run):
    fifo = tmp_path / "run.png"
    os.mkfifo(fifo)
    line = one_error(*run_script(track, ["--plot", str(fifo)], capsys), "--plot")
    assert "a FIFO" in line


@pytest.mark.skipif(shutil.which("xelatex") is not None, reason="xelatex is installed")
def test_pgf_is_refused_up_front_without_its_tex_system(track, capsys, tmp_path, nothing_run):
    target = tmp_path / "a.pgf"
    line = one_error(*run_script(track, ["--steps", "5", "--plot", str(target)], capsys))
    assert "--plot" in line and "xelatex" in line and ".png" in line
    assert not target.exists()


# ------------------------------------------------------------------ policy files (item 17)
def test_a_text_file_is_not_a_policy_file(track, capsys, tmp_path, nothing_run):
    text = tmp_path / "notes.npz"
    text.write_text("hello\n")
    args = ["--solver", "gpi", "--policy-file", str(text), "--steps", "3"]
    line = one_error(*run_script(track, args, capsys), "--policy-file", "not a policy file")
    assert "pickled" not in line


@pytest.fixture(scope="module")
def other_policy(tmp_path_factory) -> Path:
    """A micro-grid policy of the course with its noise doubled (another MDP)."""
    gpi = pytest.importorskip("gpi")
    other = sim.course().replace(noise_std=(0.08, 0.08, 0.008))
    grid = gpi.Grid(n_x=5, n_y=5, n_theta=6, n_v=2, n_w=3)
    path = tmp_path_factory.mktemp("policy") / "other.npz"
    return gpi.solve(other, grid, progress=False).save(path)


@pytest.mark.parametrize("script", ["track", "compare", "certify"])
def test_a_policy_of_another_scenario_names_the_option(
    request, capsys, tmp_path, nothing_run, other_policy, script
):
    module = request.getfixturevalue(script)
    args = {
        "track": ["--solver", "gpi", "--steps", "3"],
        "compare": ["--controllers", "gpi", "--steps", "3", "--out", str(tmp_path / "c")],
        "certify": ["--solver", "gpi", "--steps", "3", "--out", str(tmp_path / "c")],
    }[script]
    args += ["--policy-file", str(other_policy)]
    one_error(*run_script(module, args, capsys), "--policy-file", str(other_policy))


# ------------------------------------------------------------------ ignored options (item 14)
def test_track_refuses_no_cache_without_gpi(track, capsys, nothing_run):
    args = ["--solver", "p", "--no-cache", "--steps", "3"]
    one_error(*run_script(track, args, capsys), "--no-cache", "--solver p")


def test_compare_refuses_no_cache_without_gpi(compare, capsys, tmp_path, nothing_run):
    args = ["--controllers", "p,sqp", "--no-cache", "--out", str(tmp_path / "c")]
    one_error(*run_script(compare, args, capsys), "--no-cache", "gpi")


# ------------------------------------------------------------------ sweep (items 3 and 4)
@pytest.mark.parametrize("axes", [("q=0.1,0.2", "q_scale=1,2"), ("q_scale=1,2", "q=3,4")])
def test_sweep_refuses_a_parameter_and_its_scale(sweep, capsys, tmp_path, nothing_run, axes):
    args = ["--grid", axes[0], "--grid", axes[1], "--out", str(tmp_path / "s")]
    names = [a.split("=")[0] for a in axes]
    one_error(*run_script(sweep, args, capsys), "--grid", *names)
    assert not (tmp_path / "s").exists()


def test_sweep_refuses_a_weight_its_controller_refuses_before_running(
    sweep, capsys, tmp_path, nothing_run
):
    # the settings bound the weights (sim.validation.MAGNITUDE_LIMIT); a grid point is built
    # before any run, so its refusal is an error line naming --grid
    for grid in (["horizon=5", "q=1e308"], ["horizon=5", "Q_scale=1e308,1e300"]):
        args = ["--grid", grid[0], "--grid", grid[1], "--seeds", "1", "--steps", "3"]
        args += ["--out", str(tmp_path / "s")]
        one_error(*run_script(sweep, args, capsys), "--grid", grid[1].split("=")[0][0])
    assert not (tmp_path / "s").exists()


# ------------------------------------------------------------------ --out (item 12)
@pytest.mark.parametrize("script", ["compare", "sweep"])
def test_compare_and_sweep_need_out_and_write_nothing_here(
    request, capsys, tmp_path, monkeypatch, nothing_run, script
):
    module = request.getfixturevalue(script)
    monkeypatch.chdir(tmp_path)
    one_error(*run_script(module, ["--seeds", "1", "--steps", "3"], capsys), "--out")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ certify (item 15)
@pytest.mark.parametrize(("flag", "shown"), [([], True), (["--no-progress"], False)])
def test_certify_no_progress_reaches_the_gpi_solve(
    certify, capsys, tmp_path, monkeypatch, nothing_run, flag, shown
):
    seen = {}

    def factory(name, scenario, **options):
        seen.update(options)
        raise cli.UsageError("stop here")

    monkeypatch.setattr(catalogue, "controller_factory", factory)
    args = ["--solver", "gpi", "--runs", "2", "--steps", "3", "--out", str(tmp_path / "c")]
    one_error(*run_script(certify, [*args, *flag], capsys), "stop here")
    assert seen["progress"] is shown


@pytest.mark.parametrize("name", ["runs.csv", "runs.meta.json", "summary.json", "report.md"])
def test_certify_refuses_a_fifo_in_out_before_building(
    certify, capsys, tmp_path, monkeypatch, nothing_run, name
):
    os.mkfifo(tmp_path / name)
    monkeypatch.setattr(catalogue, "controller_factory", None)  # not reached
    args = ["--solver", "p", "--runs", "2", "--steps", "3", "--out", str(tmp_path)]
    one_error(*run_script(certify, args, capsys), "--out", name, "not a regular file")
