"""The third trust review, the scripts' options: a ``--policy-file`` name without ``.npz``,
options the call would not use, and the ``--help`` descriptions.

Each test runs a script in this process (``run_script``: its exit code, stdout, stderr) the
way a user's command line would and checks the project's standard: one ``error: ...`` line
naming the option, exit status 2, nothing computed and nothing written; no option silently
ignored, given with its default value or not.
"""

from __future__ import annotations

import pytest
from _scripts import load_example, one_error, run_script

import sim
import sim.lab.cli as cli
import sim.lab.controllers as catalogue

SCRIPTS = ("track", "compare", "sweep", "certify")


@pytest.fixture(scope="module")
def scripts():
    return {name: load_example(name) for name in SCRIPTS}


def gpi_args(script: str, tmp_path) -> list[str]:
    """The arguments of a short ``script`` call with the gpi controller."""
    return {
        "track": ["--solver", "gpi", "--steps", "5"],
        "compare": ["--controllers", "gpi", "--seeds", "1", "--steps", "5"],
        "certify": ["--solver", "gpi", "--runs", "1", "--steps", "5", "--no-progress"],
    }[script] + ([] if script == "track" else ["--out", str(tmp_path / "out")])


# ------------------------------------------------------------------ --policy-file NAME
def test_track_appends_npz_to_a_policy_name_as_policy_save_does(scripts, capsys, tmp_path):
    pytest.importorskip("gpi")
    name, file = tmp_path / "pol", tmp_path / "pol.npz"
    args = [*gpi_args("track", tmp_path), "--policy-file", str(name)]
    code, out, err = run_script(scripts["track"], args, capsys)
    assert code == 0, err
    assert file.is_file() and not name.exists()
    assert f"saved to {file}" in out.splitlines()[0]
    code, out, err = run_script(scripts["track"], args, capsys)  # the same name loads it
    assert code == 0, err
    assert out.splitlines()[0] == f"gpi: GPI policy loaded from {file}"


@pytest.mark.parametrize("script", ["track", "compare", "certify"])
def test_every_script_gives_the_library_the_npz_file(
    scripts, capsys, tmp_path, monkeypatch, nothing_run, script
):
    seen = {}

    def build(name, scenario, **options):
        seen.update(options)
        raise cli.UsageError("stop here")

    monkeypatch.setattr(catalogue, "make_controller", build)
    monkeypatch.setattr(catalogue, "controller_factory", build)
    args = [*gpi_args(script, tmp_path), "--policy-file", str(tmp_path / "pol")]
    one_error(*run_script(scripts[script], args, capsys), "stop here")
    assert seen["path"] == tmp_path / "pol.npz"


@pytest.mark.parametrize("script", ["track", "compare", "certify"])
@pytest.mark.parametrize("name", ["pol.txt", "pol.NPZ"])
def test_a_policy_name_of_another_extension_is_refused(
    scripts, capsys, tmp_path, nothing_run, script, name
):
    args = [*gpi_args(script, tmp_path), "--policy-file", str(tmp_path / name)]
    suffix = name.partition(".")[2]
    one_error(*run_script(scripts[script], args, capsys), "--policy-file", name, f"not .{suffix}")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_policy_name_is_checked_as_its_npz_file(scripts, capsys, tmp_path, nothing_run):
    (tmp_path / "notes.npz").write_text("hello\n")
    args = [*gpi_args("track", tmp_path), "--policy-file", str(tmp_path / "notes")]
    one_error(*run_script(scripts["track"], args, capsys), "notes.npz", "not a policy file")
    (tmp_path / "adir.npz").mkdir()
    args[-1] = str(tmp_path / "adir")
    one_error(*run_script(scripts["track"], args, capsys), "adir.npz", "is a folder")
    args[-1] = str(tmp_path / "nodir" / "pol")
    one_error(*run_script(scripts["track"], args, capsys), "pol.npz", "does not exist")
    args[-1] = f"{tmp_path}/pol/"  # a folder's name, not a file's
    one_error(*run_script(scripts["track"], args, capsys), "pol/", "is a folder")


# ------------------------------------------------------------------ unused options
@pytest.mark.parametrize("seed", ["5", "0"])  # 0 is the default: given is given
def test_track_refuses_a_seed_without_noise(scripts, capsys, nothing_run, seed):
    args = ["--solver", "p", "--steps", "5", "--no-noise", "--seed", seed]
    one_error(*run_script(scripts["track"], args, capsys), "--seed", "--no-noise")


@pytest.mark.parametrize(("args", "seed"), [(["--no-noise"], 0), (["--seed", "5"], 5), ([], 0)])
def test_track_runs_without_noise_or_with_a_seed(scripts, capsys, monkeypatch, args, seed):
    seen = {}
    simulate = sim.simulate

    def spy(controller, scenario, **options):
        seen.update(options)
        return simulate(controller, scenario, **options)

    monkeypatch.setattr(sim, "simulate", spy)
    code, _, err = run_script(scripts["track"], ["--solver", "p", "--steps", "5", *args], capsys)
    assert code == 0, err
    assert seen == {"seed": seed, "noise": "--no-noise" not in args}


@pytest.mark.parametrize("seeds", ["3", "5"])  # 5 is the default: given is given
def test_compare_refuses_cvxpy_seeds_without_cvxpy(scripts, capsys, tmp_path, nothing_run, seeds):
    out = tmp_path / "c0"
    args = ["--controllers", "p,sqp", "--seeds", "1", "--steps", "5", "--cvxpy-seeds", seeds]
    line = one_error(*run_script(scripts["compare"], [*args, "--out", str(out)], capsys))
    assert line == (
        "error: argument --cvxpy-seeds: only used with the cvxpy controller, "
        "got --controllers p,sqp"
    )
    assert not out.exists()


@pytest.mark.parametrize(("given", "runs"), [([], 3), (["--cvxpy-seeds", "2"], 2)])
def test_compare_runs_cvxpy_on_the_first_cvxpy_seeds(
    scripts, capsys, tmp_path, monkeypatch, given, runs
):
    pytest.importorskip("cvxpy")
    seen = []

    def evaluate_many(factories, scenario, seeds, workers=None):
        seen.append((sorted(factories), list(seeds)))
        raise cli.UsageError("stop here")

    monkeypatch.setattr(sim, "evaluate_many", evaluate_many)
    args = ["--controllers", "cvxpy", "--seeds", "3", "--steps", "5", *given]
    one_error(*run_script(scripts["compare"], [*args, "--out", str(tmp_path / "c")], capsys))
    assert seen == [(["cvxpy"], list(range(runs)))]


def test_certify_refuses_a_policy_file_without_gpi(scripts, capsys, tmp_path, nothing_run):
    args = ["--solver", "p", "--runs", "1", "--steps", "5", "--out", str(tmp_path / "k")]
    args += ["--policy-file", str(tmp_path / "pol.npz")]
    one_error(*run_script(scripts["certify"], args, capsys), "--policy-file", "--solver p")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ --help
@pytest.mark.parametrize("script", SCRIPTS)
def test_the_help_description_is_the_docstring_s_first_paragraph(scripts, capsys, script):
    module = scripts[script]
    code, out, err = run_script(module, ["--help"], capsys)
    assert code == 0 and err == ""
    shown = " ".join(out.split("\n\n")[1].split())  # after the usage, argparse-wrapped
    assert shown == " ".join(module.__doc__.split("\n\n")[0].split())
    assert shown.endswith(".")
