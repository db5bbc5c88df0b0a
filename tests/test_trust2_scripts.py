"""Issue 18, class 8: every script goes through one error path.

Every script in ``examples/``, ``benchmarks/`` and ``docs/scenarios/`` is found by glob (a
new script is covered without editing this file). Its options are read from its
``--help``; every option that takes a value is given bad values from :data:`BAD` (an
option missing there fails the test: add its bad values). Each bad call must end with
exit status 2, exactly one stderr line starting ``error:`` that names the option, nothing
on stdout, no traceback, nothing computed and no file written, within LIMIT_S (10 s: a
hang guard).

The full matrix runs in this process (the script run as ``__main__`` by :mod:`runpy`,
with the simulation, evaluation, certification, solver and subprocess entry points made
to fail loudly, so "nothing computed" is checked, not assumed); each script is also run
as a real subprocess with a timeout for ``--help``, an unknown option and a bad value.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import io
import os
import re
import runpy
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim
import sim.lab.cli as cli

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(
    p
    for folder in ("examples", "benchmarks", "docs/scenarios")
    for p in (ROOT / folder).glob("*.py")
    if not p.name.startswith("_")  # a helper module of the scripts, not a script
)
IDS = [str(p.relative_to(ROOT)) for p in SCRIPTS]
#: A refusal must come at once: a hang guard, generous because the same machine kind has
#: been 3-4 x slower on some days (what is computed is checked by the patched entry points).
LIMIT_S = 10.0

#: Bad values per option (the same option means the same thing in every script).
BAD: dict[str, list[str]] = {
    "--seed": ["-1", "abc"],
    "--seeds": ["0", "abc"],
    "--other-seeds": ["1"],
    "--cvxpy-seeds": ["0"],
    "--runs": ["0"],
    "--collisions": ["0"],
    "--seed-start": ["-1"],
    "--steps": ["0", "1e3"],
    "--repeat": ["0"],
    "--workers": ["abc", "0"],
    "--batch-size": ["0"],
    "--worst": ["-1"],
    "--ray": ["0"],
    "--tol": ["-1", "nan"],
    "--eval-sweeps": ["0"],
    "--timeout": ["-1"],
    "--memory-gb": ["0"],
    "--margin": ["-1"],
    "--grids": ["nope"],
    "--compare-grids": ["nope"],
    "--scenario": ["nope"],
    "--solver": ["nope"],
    "--solvers": ["nope"],
    "--controller": ["nope"],
    "--controllers": ["warp"],
    "--grid": ["horizon="],
    "--out": ["afile/sub", "/proc/x.json"],
    "--json": ["afile/x.json", "x.txt"],
    "--figure": ["x.xyz", "nodir/x.png"],
    "--plot": ["x.xyz", "nodir/x.png"],
    "--gif": ["x.png"],
    "--policy-file": ["adir", "x.txt"],
    "--random": ["-1", "abc"],
    "--compare": ["nope.npz", "x.txt"],
    "--builtins": ["nope-scenario"],
    "--fatrop-seeds": ["-1", "abc"],
    "--random-start": ["-1", "abc"],
    "--random-options": ["foo=1", "obstacles=9", "closed=1", "speed"],
    "--markdown": ["nodir/x.md", "afile/x.md"],
    "--before": ["nodir", "afile"],
    "--after": ["nodir", "adir"],
    "--settings": ["horizon", "no_such=1", "horizon=0", "halfspace_guide=maybe"],
    "--reuse": ["nodir/x.json", "afile", "adir"],
    "--scenarios": ["nope-scenario"],
    "--horizons": ["0", "abc"],
    "names": ["nope-scenario"],  # positional scenario names
}
#: Options whose absence of a value is their meaning.
FLAGS = {
    "-h",
    "--help",
    "--list-scenarios",
    "--no-noise",
    "--no-cache",
    "--no-compare",
    "--no-progress",
    "--closed-loop",
    "--ray-only",
    "--scenarios",
    "--quality",
    "--json",  # examples/track.py: print JSON (a file elsewhere)
}


def _env(tmp: Path) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    env.pop("SAFE_TRACKING_TRACEBACK", None)
    env["SAFE_TRACKING_CACHE_DIR"] = str(tmp / "cache")
    return env


def _run(script: Path, args: list[str], cwd: Path) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(script), *args],
        cwd=cwd,
        env=_env(cwd),
        capture_output=True,
        text=True,
        timeout=20,
    )
    return proc, time.perf_counter() - t0


def options_of(help_text: str) -> tuple[set[str], set[str]]:
    """(options that take a value, flags) from an argparse ``--help``; a positional
    argument counts as a value option under its name."""
    takes, flags = set(), set()
    for option, value in re.findall(
        r"^ {2}(?:-\w, )?(--[a-z][a-z0-9-]*)( [^\s,]\S*)?", help_text, re.M
    ):
        (takes if value else flags).add(option)
    if re.search(r"^positional arguments:\n\s+names\b", help_text, re.M):
        takes.add("names")
    return takes, flags - takes


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("scripts")
    (root / "adir").mkdir()
    (root / "afile").write_text("a file\n")
    return root


@pytest.fixture(scope="module")
def helps(workdir) -> dict[Path, str]:
    """``--help`` of every script, run as subprocesses (two at a time)."""
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        runs = dict(zip(SCRIPTS, pool.map(lambda s: _run(s, ["--help"], workdir), SCRIPTS)))
    out = {}
    for script, (proc, _) in runs.items():
        assert proc.returncode == 0, f"{script.name} --help: {proc.stderr}"
        assert proc.stdout.startswith("usage:") and proc.stderr == "", script.name
        out[script] = proc.stdout
    return out


def _snapshot(*folders: Path) -> dict[str, float]:
    return {
        str(p): p.stat().st_mtime
        for f in folders
        for p in f.rglob("*")
        if "__pycache__" not in p.parts
    }


class Computed(AssertionError):
    """Raised by the patched entry points: something was computed."""


@pytest.fixture
def nothing_computed(monkeypatch):
    """Make every way of computing fail loudly (and so fail the test)."""

    def refuse(what):
        def call(*args, **kwargs):
            raise Computed(f"{what} was called before the options were checked")

        return call

    import gpi
    import mpc

    for owner, name in [
        (sim, "simulate"),
        (sim, "evaluate"),
        (sim, "evaluate_many"),
        (sim, "certify"),
        (gpi, "solve"),
        (gpi, "solve_cached"),
        (gpi, "build"),
        (mpc, "CEC"),
        (mpc, "NLP"),
        (subprocess, "run"),
    ]:
        monkeypatch.setattr(owner, name, refuse(f"{owner.__name__}.{name}"))
    import gpi.cache

    monkeypatch.setattr(gpi.cache, "solve", refuse("gpi.solve"))


def run_in_process(script: Path, args: list[str], cwd: Path) -> tuple[int, str, str, float]:
    """Run ``script`` as ``__main__`` with ``args``: (exit status, stdout, stderr, seconds)."""
    out, err = io.StringIO(), io.StringIO()
    argv, path, old_cwd = sys.argv, list(sys.path), Path.cwd()
    sys.argv = [str(script), *args]
    os.chdir(cwd)
    t0 = time.perf_counter()
    code: object = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:
        code = exc.code
    finally:
        sys.argv, sys.path[:] = argv, path
        os.chdir(old_cwd)
    return (
        (code if isinstance(code, int) else 1),
        out.getvalue(),
        err.getvalue(),
        (time.perf_counter() - t0),
    )


def bad_cases(help_text: str) -> list[tuple[str, list[str]]]:
    takes, flags = options_of(help_text)
    unknown_flags = flags - FLAGS
    missing = sorted(takes - set(BAD))
    assert not missing and not unknown_flags, (
        f"options without bad values in BAD: {missing}; flags not in FLAGS: {unknown_flags}"
    )
    cases = [("--no-such-option", ["--no-such-option"])]
    for option in sorted(takes):
        for value in BAD[option]:
            cases.append((option, [value] if option == "names" else [option, value]))
    return cases


@pytest.mark.parametrize("script", SCRIPTS, ids=IDS)
def test_every_bad_option_is_one_error_line_exit_2_before_computing(
    script, helps, workdir, nothing_computed
):
    results_before = _snapshot(ROOT / "benchmarks" / "results", ROOT / "docs")
    before = sorted(p.name for p in workdir.iterdir())
    failures = []
    for option, args in bad_cases(helps[script]):
        try:
            code, out, err, seconds = run_in_process(script, args, workdir)
        except Exception as exc:  # a traceback for the user
            failures.append(f"{args}: {type(exc).__name__}: {exc}")
            continue
        lines = [line for line in err.splitlines() if line.strip()]
        problems = []
        if code != 2:
            problems.append(f"exit {code}")
        if out:
            problems.append(f"stdout {out!r}")
        if len(lines) != 1 or not lines[0].startswith("error: "):
            problems.append(f"stderr {err!r}")
        elif option not in lines[0] and option != "--no-such-option":
            # (an unknown option may be reported after a missing required one)
            problems.append(f"the error does not name {option}: {lines[0]!r}")
        if seconds > LIMIT_S:
            problems.append(f"took {seconds:.1f} s")
        if problems:
            failures.append(f"{args}: {'; '.join(problems)}")
    assert failures == [], f"{script.name}:\n" + "\n".join(failures)
    assert sorted(p.name for p in workdir.iterdir()) == before, "a file was written"
    assert not any((workdir / "adir").iterdir())
    assert _snapshot(ROOT / "benchmarks" / "results", ROOT / "docs") == results_before


@pytest.mark.parametrize("script", SCRIPTS, ids=IDS)
def test_every_script_fails_fast_as_a_subprocess(script, helps, workdir):
    takes, _ = options_of(helps[script])
    option = sorted(takes - {"names"})[0] if takes - {"names"} else "names"
    bad = BAD[option][0]
    cases = [["--no-such-option"], [bad] if option == "names" else [option, bad]]
    for args in cases:
        proc, seconds = _run(script, args, workdir)
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert proc.returncode == 2, (args, proc.stderr)
        assert proc.stdout == "" and "Traceback" not in proc.stderr, (args, proc.stderr)
        assert len(lines) == 1 and lines[0].startswith("error: "), (args, proc.stderr)
        assert seconds < LIMIT_S, (args, seconds)


def test_the_scripts_are_found():
    names = {p.name for p in SCRIPTS}
    assert {"track.py", "compare.py", "sweep.py", "bench_gpi.py", "bench_nlp.py"} <= names
    assert {"draw.py", "measure.py", "bench_tradeoff.py", "bench_peers.py"} <= names


def test_the_gpi_cache_options_exclude_each_other(workdir, nothing_computed):
    for script in ("track", "compare"):
        code, out, err, _ = run_in_process(
            ROOT / "examples" / f"{script}.py",
            ["--policy-file", "p.npz", "--no-cache"],
            workdir,
        )
        assert code == 2 and out == "" and "--no-cache" in err and "--policy-file" in err


# ------------------------------------------------------------------ the types, property-based
@settings(max_examples=150, deadline=None)
@given(
    low=st.integers(-10, 10),
    span=st.integers(0, 20),
    value=st.one_of(st.integers(-50, 50).map(str), st.text(max_size=6)),
)
def test_int_in_accepts_exactly_the_ints_in_range(low, span, value):
    parse = cli.int_in(low, low + span)
    # ASCII digits with an optional sign only (int() also takes "1_0" and other scripts' digits)
    text = value.strip()
    number = int(text) if re.fullmatch(r"[+-]?[0-9]+", text) else None
    if number is not None and low <= number <= low + span:
        assert parse(value) == number
    else:
        with pytest.raises(Exception) as info:
            parse(value)
        assert info.type.__name__ == "ArgumentTypeError" and repr(value) in str(info.value)


@settings(max_examples=150, deadline=None)
@given(
    value=st.one_of(
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        st.sampled_from(["nan", "inf", "-inf", "1e400", "abc", "", "0", "-0.0"]),
    ),
    open_min=st.booleans(),
)
def test_float_in_accepts_exactly_finite_numbers_in_range(value, open_min):
    import math

    parse = cli.float_in(0.0, 10.0, open_min=open_min)
    try:
        number = float(value)
    except ValueError:
        number = None
    ok = (
        number is not None
        and math.isfinite(number)
        and (number > 0 if open_min else number >= 0)
        and number <= 10
    )
    if ok:
        assert parse(value) == number
    else:
        with pytest.raises(Exception, match=re.escape(repr(value))):
            parse(value)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(["p", "sqp", "gpi", "daqp", "nope", "", " "]), max_size=4))
def test_controller_names_accept_distinct_catalogue_names_only(names):
    import sim.lab.controllers as catalogue

    text = ",".join(names)
    given = [n.strip() for n in names if n.strip()]
    valid = (
        given and len(set(given)) == len(given) and set(given) <= set(catalogue.list_controllers())
    )
    if valid:
        assert cli.controller_names(text) == given
    else:
        with pytest.raises(Exception, match="must be|distinct"):
            cli.controller_names(text)
