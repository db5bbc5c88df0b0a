"""The scripts' user errors: one ``error: ...`` line naming the option, exit 2, no traceback.

Each case runs a script as a subprocess, as a user would. Argument errors are found while
parsing, before anything is computed, so these runs are short; where a controller must be
built, ``--steps`` is small.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sim

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


#: The scripts whose ``--out`` is required: the cases give one (never created: they fail).
NEEDS_OUT = ("compare", "sweep")


def run(script: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    if script in NEEDS_OUT and "--out" not in args:
        args = (*args, "--out", "out")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    env.pop("SAFE_TRACKING_TRACEBACK", None)
    return subprocess.run(
        [sys.executable, str(EXAMPLES / f"{script}.py"), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """A folder with a sub-folder ``adir``, a plain file, a corrupt policy file and a policy
    solved for another scenario."""
    root = tmp_path_factory.mktemp("cli")
    (root / "adir").mkdir()
    (root / "afile").write_text("not a folder\n")
    (root / "corrupt.npz").write_bytes(b"this is not an npz archive")
    (root / "adir.npz").mkdir()  # a folder with a policy file's name
    gpi = pytest.importorskip("gpi")
    other = sim.course().replace(noise_std=(0.08, 0.08, 0.008))
    gpi.solve(other, gpi.Grid.small()).save(root / "other.npz")
    return root


# (script, arguments, text the error line must contain)
CASES = [
    # --seed, --steps, --workers, --seeds
    ("track", ["--seed", "-1"], "--seed"),
    ("track", ["--seed", "abc"], "--seed"),
    ("track", ["--seed", "1.5"], "--seed"),
    ("track", ["--steps", "1000000000000"], "--steps"),
    ("track", ["--steps", "0"], "--steps"),
    ("track", ["--steps", "1e3"], "--steps"),
    ("compare", ["--seeds", "0"], "--seeds"),
    ("compare", ["--seeds", "-3"], "--seeds"),
    ("compare", ["--cvxpy-seeds", "0"], "--cvxpy-seeds"),
    ("compare", ["--workers", "0"], "--workers"),
    ("sweep", ["--workers", "two"], "--workers"),
    ("sweep", ["--seeds", "many"], "--seeds"),
    # output files: missing folder, unknown format, a folder, no extension
    ("track", ["--plot", "nodir/x.png"], "--plot"),
    ("track", ["--plot", "x.xyz"], "--plot"),
    ("track", ["--plot", "adir"], "--plot"),
    ("track", ["--plot", "x"], "--plot"),
    ("track", ["--plot", ""], "--plot"),
    ("track", ["--plot", "afile/x.png"], "--plot"),
    ("track", ["--plot", "/proc/x.png"], "--plot"),
    ("track", ["--gif", "adir"], "--gif"),
    ("track", ["--gif", "x.png"], "--gif"),
    ("track", ["--gif", "nodir/x.gif"], "--gif"),
    # policy files: a folder, another extension, corrupt, for another scenario, misuse
    ("track", ["--solver", "gpi", "--policy-file", "adir"], "--policy-file"),
    ("track", ["--solver", "gpi", "--policy-file", "adir.npz"], "--policy-file"),
    ("track", ["--solver", "gpi", "--policy-file", "x.txt"], "--policy-file"),
    ("track", ["--solver", "gpi", "--policy-file", "nodir/p.npz"], "--policy-file"),
    ("track", ["--solver", "gpi", "--policy-file", "corrupt.npz", "--steps", "3"], "corrupt.npz"),
    ("track", ["--solver", "gpi", "--policy-file", "other.npz", "--steps", "3"], "other.npz"),
    ("track", ["--solver", "p", "--policy-file", "other.npz"], "--policy-file"),
    ("compare", ["--controllers", "p", "--policy-file", "other.npz"], "--policy-file"),
    ("compare", ["--controllers", "gpi", "--policy-file", "corrupt.npz"], "corrupt"),
    # controllers
    ("track", ["--solver", "nope", "--steps", "3"], "--solver"),
    ("compare", ["--controllers", "warp"], "--controllers"),
    ("compare", ["--controllers", ""], "--controllers"),
    ("compare", ["--controllers", "p,p"], "--controllers"),
    ("sweep", ["--controller", "nope"], "--controller"),
    ("track", ["--bogus"], "--bogus"),
    # output folders
    ("compare", ["--out", "/proc/x"], "--out"),
    ("compare", ["--out", "afile"], "--out"),
    ("compare", ["--out", "afile/sub"], "--out"),
    ("sweep", ["--out", "/proc/x"], "--out"),
    ("sweep", ["--out", "afile"], "--out"),
    # sweep grids: values the controller refuses, bad numbers, duplicates, shape of the grid
    ("sweep", ["--grid", "horizon=0,5", "--grid", "q=0.1,1"], "horizon"),
    ("sweep", ["--grid", "horizon=5,8", "--grid", "q=nan,1"], "--grid"),
    ("sweep", ["--grid", "horizon=5,8", "--grid", "q=inf,1"], "--grid"),
    ("sweep", ["--grid", "horizon=5.5,8", "--grid", "q=0.1,1"], "horizon"),
    ("sweep", ["--grid", "solver=1,2", "--grid", "q=0.1,1"], "solver"),
    ("sweep", ["--grid", "horizon=5,5", "--grid", "q=0.1,1"], "--grid"),
    ("sweep", ["--grid", "horizon=5,8"], "--grid"),
    ("sweep", ["--grid", "q=1,2", "--grid", "q=3,4"], "--grid"),
    ("sweep", ["--grid", "horizon=", "--grid", "q=1,2"], "--grid"),
    ("sweep", ["--grid", "=1,2", "--grid", "q=1,2"], "--grid"),
    ("sweep", ["--grid", "horizon=a,b", "--grid", "q=1,2"], "--grid"),
    ("sweep", ["--grid", "bogus=1,2", "--grid", "q=1,2"], "bogus"),
    # a switch's words, mixed with numbers or repeated; a word the parameter refuses
    ("sweep", ["--grid", "gap_backoff=true,1", "--grid", "q=1,2"], "--grid"),
    ("sweep", ["--grid", "gap_backoff=true,TRUE", "--grid", "q=1,2"], "--grid"),
    ("sweep", ["--grid", "horizon=true,false", "--grid", "q=1,2"], "horizon"),
    ("sweep", ["--controller", "p", "--grid", "k_v=-1,1", "--grid", "k_w=1,2"], "k_v"),
    ("sweep", ["--controller", "p", "--grid", "scenario=1,2", "--grid", "k_w=1,2"], "scenario"),
    ("sweep", ["--controller", "p", "--grid", "x0_scale=1,2", "--grid", "k_w=1,2"], "x0"),
]


@pytest.mark.parametrize(
    "script, args, names", CASES, ids=[f"{s}:{' '.join(a) or 'empty'}" for s, a, _ in CASES]
)
def test_user_error_is_one_line_exit_2_without_traceback(workdir, script, args, names):
    before = sorted(p.name for p in workdir.iterdir())
    proc = run(script, *args, cwd=workdir)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr + proc.stdout
    assert "Traceback" not in proc.stderr + proc.stdout
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert names in lines[0], lines[0]
    # nothing is written: e.g. `--plot adir` must not leave adir.png behind
    assert sorted(p.name for p in workdir.iterdir()) == before
    assert not any(p.is_file() for p in (workdir / "adir").iterdir())


def test_scripts_run_and_write_what_they_say(tmp_path):
    proc = run("track", "--solver", "p", "--steps", "4", "--plot", "run.pdf", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Saved trajectory to run.pdf" in proc.stdout
    assert (tmp_path / "run.pdf").stat().st_size > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.pdf"]

    args = ["--controller", "p", "--grid", "k_v=0.3,0.8", "--grid", "k_w=1,2"]
    proc = run("sweep", *args, "--seeds", "1", "--steps", "4", "--out", "sw/deep", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp_path / "sw" / "deep").iterdir()) == sorted(
        ("sweep.png", "sweep.json", "sweep.md")
    )


def test_run_main_turns_library_errors_into_one_line(capsys):
    from sim.lab.cli import UsageError, blame, run_main

    def main(argv):
        with blame("--solver", "x"):
            raise ValueError("solver must be one of\n a, b")

    assert run_main(main) == 2
    assert capsys.readouterr().err == "error: --solver 'x': solver must be one of a, b\n"

    def missing(argv):
        raise FileNotFoundError(2, "No such file or directory", "p.npz")

    assert run_main(missing) == 2
    assert capsys.readouterr().err.startswith("error: [Errno 2] No such file or directory")

    def bug(argv):
        raise RuntimeError("a bug keeps its traceback")

    with pytest.raises(RuntimeError):
        run_main(bug)
    assert issubclass(UsageError, Exception)


def test_output_checks_accept_what_the_writers_write(tmp_path):
    from sim.lab.cli import check_output_dir, check_output_file

    for ext in ("png", "pdf", "svg", "jpg"):
        assert check_output_file(tmp_path / f"a.{ext}", ["png", "pdf", "svg", "jpg"])
    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checking creates nothing
    with pytest.raises(ValueError, match="is a folder"):
        check_output_file(tmp_path, ["png"])
    assert np.all([p.name != "a.png" for p in tmp_path.iterdir()])


@pytest.mark.parametrize("name", ["cec", "osqp", "daqp"])
def test_catalogue_names_run_in_track(tmp_path, name):
    if name == "daqp":
        pytest.importorskip("daqp")
    proc = run("track", "--solver", name, "--steps", "2", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert '"solver": "' + name + '"' in proc.stdout
