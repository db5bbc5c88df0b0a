"""The fourth trust review: the benchmark scripts and docs/scenarios/measure.py as commands.

Refusals are checked before anything is computed (the entry points that compute are made
to fail loudly); the runs that compute are cut to a seed and a step or two. Ctrl-C is
checked where the solvers catch SIGINT themselves (OSQP in C, CasADi around IPOPT).
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from _scripts import one_error, run_script, strict_json

import sim

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
MEASURE = ROOT / "docs" / "scenarios" / "measure.py"
SCRIPTS = [*sorted(p for p in BENCHMARKS.glob("*.py") if not p.name.startswith("_")), MEASURE]


def load(path: Path) -> ModuleType:
    """A script loaded from its file as a module (a benchmark puts its folder on sys.path)."""
    spec = importlib.util.spec_from_file_location(f"{path.stem}_trust4", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def bench(name: str) -> ModuleType:
    return load(BENCHMARKS / f"{name}.py")


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    env.pop("SAFE_TRACKING_TRACEBACK", None)
    return env


# ------------------------------------------------------------------ options without effect
@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--closed-loop", "--tol", "1e-3"], ["--tol", "--closed-loop"]),
        (["--closed-loop", "--repeat", "1"], ["--repeat", "--closed-loop"]),
        (["--closed-loop", "--ray", "2"], ["--ray", "--closed-loop"]),
        (["--closed-loop", "--compare-grids", "micro"], ["--compare-grids", "--closed-loop"]),
        (["--seeds", "3"], ["--seeds", "--closed-loop"]),
        (["--workers", "2"], ["--workers", "--closed-loop"]),
        (["--no-compare", "--timeout", "300"], ["--timeout", "--no-compare"]),
        (["--no-compare", "--memory-gb", "6"], ["--memory-gb", "--no-compare"]),
    ],
)
def test_bench_gpi_refuses_options_its_mode_ignores(tmp_path, capsys, nothing_spawned, args, names):
    module = bench("bench_gpi")
    argv = ["--grids", "micro", *args, "--json", str(tmp_path / "g.json")]
    one_error(*run_script(module, argv, capsys), *names)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--random", "0", "--random-start", "0"], ["--random-start", "--random 0"]),
        (["--random", "0", "--random-options", "obstacles=2"], ["--random-options"]),
        (["--controllers", "default", "--fatrop-seeds", "1"], ["--fatrop-seeds", "fatrop"]),
        (["--controllers", "gpi", "--settings", "horizon=9"], ["--settings", "'default'"]),
    ],
)
def test_bench_quality_refuses_options_the_run_ignores(
    tmp_path, capsys, nothing_spawned, args, names
):
    module = bench("bench_quality")
    argv = ["--builtins", "circle", *args, "--json", str(tmp_path / "q.json")]
    one_error(*run_script(module, argv, capsys), *names)
    assert list(tmp_path.iterdir()) == []


def test_bench_quality_refuses_reuse_when_every_controller_runs(tmp_path, capsys, nothing_spawned):
    earlier = tmp_path / "earlier.json"
    earlier.write_text(json.dumps({"scenarios": {}}))
    module = bench("bench_quality")
    argv = ["--builtins", "circle", "--random", "0", "--reuse", str(earlier)]
    one_error(*run_script(module, argv, capsys), "--reuse", "--controllers")


@pytest.mark.parametrize(
    ("script", "args", "option"),
    [
        ("bench_horizons", ["--scenarios", "circle", "circle"], "--scenarios"),
        ("bench_horizons", ["--horizons", "9", "9"], "--horizons"),
        ("bench_gpi", ["--grids", "micro", "micro"], "--grids"),
        ("bench_gpi", ["--no-compare", "--ray", "2", "2"], "--ray"),
        ("bench_checkouts", ["course", "course", "--before", str(ROOT)], "names"),
        (
            "golden",
            ["--out", "x.npz", "--scenario", "circle", "--scenario", "circle"],
            "--scenario",
        ),
        ("measure", ["circle", "circle"], "names"),
    ],
)
def test_a_value_given_twice_is_refused(
    tmp_path, capsys, monkeypatch, nothing_spawned, script, args, option
):
    """It would be run twice (a table row twice) or overwrite its own row (a dict)."""
    module = load(MEASURE) if script == "measure" else bench(script)
    monkeypatch.chdir(tmp_path)
    line = one_error(*run_script(module, args, capsys), option, "given twice")
    assert "distinct" in line and list(tmp_path.iterdir()) == []


def test_every_option_of_every_script_has_a_help_text(capsys):
    for script in SCRIPTS:
        code, out, _ = run_script(load(script), ["--help"], capsys)
        assert code == 0, script.name
        body = out.split("options:", 1)[1].splitlines()[1:]
        for line, after in zip(body, [*body[1:], ""], strict=True):
            match = re.match(r"  (-\S+(?:, --\S+)?(?: \S+(?: \[\S+ \.\.\.\])?)?)$", line)
            if match:  # the option alone on its line: its help must follow, indented
                assert re.match(r" {20,}\S", after), f"{script.name}: {line.strip()} has no help"
            elif re.match(r"  -", line):
                assert re.search(r"\S {2,}\S", line.strip()), f"{script.name}: {line.strip()}"


# ------------------------------------------------------------------ outputs
def test_measure_checks_the_files_it_writes_before_running(tmp_path, capsys, nothing_spawned):
    out = tmp_path / "out"
    (out / "results.json").mkdir(parents=True)
    argv = ["circle", "--seeds", "1", "--out", str(out)]
    one_error(*run_script(load(MEASURE), argv, capsys), "--out", "results.json")
    assert [p.name for p in out.iterdir()] == ["results.json"]


def test_measure_creates_its_folder_only_when_it_writes(tmp_path, capsys, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sim, "evaluate", interrupted)
    out = tmp_path / "new" / "folder"
    code, _, err = run_script(load(MEASURE), ["circle", "--out", str(out)], capsys)
    assert code == 130 and err == "error: interrupted\n"
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize(
    ("script", "option", "name"),
    [
        ("bench_cec", "--out", "x.json"),
        ("bench_horizons", "--out", "x.json"),
        ("bench_quality", "--figure", "x.png"),
        ("bench_gpi", "--policy-file", "x.npz"),
    ],
)
def test_a_dangling_link_as_output_is_refused_before_running(
    tmp_path, capsys, nothing_spawned, script, option, name
):
    """Writing through the link would fail once the runs are done (its target's folder is
    missing)."""
    link = tmp_path / name
    link.symlink_to(tmp_path / "missing" / name)
    argv = [option, str(link)] + (["--closed-loop", "--grids", "micro"] * (script == "bench_gpi"))
    one_error(*run_script(bench(script), argv, capsys), option, "a link to", "does not exist")


def _run_for_json(script: str, argv: list[str], path: Path, capsys) -> tuple[dict, str]:
    """Run ``script`` with ``argv`` (writing ``path``): its JSON and its stdout."""
    code, out, _ = run_script(bench(script), [*argv, "--out", str(path)], capsys)
    assert code == 0
    return strict_json(path.read_text()), out


def test_bench_cec_json_names_the_scenario_and_the_machine(tmp_path, capsys):
    argv = ["--seeds", "1", "--steps", "2", "--solvers", "osqp"]
    payload, out = _run_for_json("bench_cec", argv, tmp_path / "cec.json", capsys)
    assert payload["scenario"] == "course"
    assert payload["machine"]["cpus"] == os.cpu_count() and payload["machine"]["python"]
    assert payload["table"] == out.strip()
    row = payload["results"]["osqp"]
    assert f"| osqp | {row['median_ms']:.3f} |" in out


def test_bench_moving_records_this_machine(tmp_path, capsys):
    argv = ["--seeds", "1", "--steps", "2", "--repeat", "1"]
    payload, out = _run_for_json("bench_moving", argv, tmp_path / "moving.json", capsys)
    machine = payload["machine"]
    assert machine["cpus"] == os.cpu_count() and "2-core shared VM" not in json.dumps(machine)
    assert payload["table"] == out.strip()


def test_no_benchmark_writes_a_machine_of_its_own():
    for script in SCRIPTS:
        text = script.read_text()
        assert "shared VM" not in text, script.name


def test_bench_gpi_policy_json_names_the_scenario_and_the_machine(tmp_path, capsys, monkeypatch):
    module = bench("bench_gpi_policy")
    monkeypatch.setattr(module, "collisions", lambda runs, use_cache: {"runs": runs})
    path = tmp_path / "collisions.json"
    code, _, _ = run_script(module, ["--collisions", "2", "--out", str(path)], capsys)
    assert code == 0
    payload = strict_json(path.read_text())
    assert payload["scenario"] == "course" and payload["collisions"] == {"runs": 2}
    assert payload["machine"]["cpus"] == os.cpu_count()


def test_bench_gpi_open_reports_a_failed_child_in_one_line(tmp_path, capsys, monkeypatch):
    module = bench("bench_gpi_open")
    monkeypatch.setattr(
        module, "_CHILD", "raise MemoryError('the solve needs 9 GB')  # {here} {n_random} {index}"
    )
    path = tmp_path / "open.json"
    code, out, err = run_script(module, ["--seeds", "1", "--json", str(path)], capsys)
    line = one_error(code, out, err, "GPI solve", "MemoryError: the solve needs 9 GB")
    assert "Traceback" not in line and not path.exists()


# ------------------------------------------------------------------ Ctrl-C
_OSQP_INTERRUPTED = """
import os, signal, threading
import numpy as np
import mpc, sim
from mpc.backends.osqp import OSQPBackend
signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal
cec = mpc.CEC(sim.course())
cec.reset()
cec(0, np.array(sim.course().x0, dtype=float))
slow = OSQPBackend(cec.qp, max_iter=2**31 - 1, eps_abs=1e-30, eps_rel=1e-30)
threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
try:
    result = slow.solve(cec.qp)
    print("returned", result.status)
except KeyboardInterrupt:
    print("KeyboardInterrupt")
"""


def test_a_ctrl_c_during_an_osqp_solve_interrupts_the_run():
    """OSQP catches SIGINT while it solves and returns a status: the run went on, the step
    taken for a failed QP (and the benchmark finished with exit status 0)."""
    proc = subprocess.run(
        [sys.executable, "-c", _OSQP_INTERRUPTED],
        capture_output=True,
        text=True,
        timeout=60,
        env=_env(),
    )
    assert proc.stdout.strip().splitlines()[-1] == "KeyboardInterrupt", proc.stdout + proc.stderr


class _SwallowingSolver:
    """An ``nlpsol`` that takes a Ctrl-C for a failed solve, as CasADi does around IPOPT."""

    def __init__(self, raises: bool) -> None:
        self.raises = raises

    def __call__(self, **kwargs):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            pass
        if self.raises:
            raise RuntimeError("Error in Function::call for 'seed_cec': KeyboardInterrupt")
        return {"x": np.full(1, np.nan), "f": np.nan}

    def stats(self) -> dict:
        return {"return_status": "NonIpopt_Exception_Thrown", "iter_count": 3}


@pytest.mark.parametrize("raises", [False, True])
def test_a_ctrl_c_casadi_swallows_still_interrupts_the_nlp(raises):
    pytest.importorskip("casadi")
    import mpc

    scenario = sim.course()
    nlp = mpc.NLP(scenario)
    nlp.reset()
    nlp.nlpsol = _SwallowingSolver(raises)
    # Python's own handler (a test run may have started with SIGINT ignored)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            nlp(0, np.array(scenario.x0, dtype=float))
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, before)


def test_pool_workers_leave_ctrl_c_to_the_parent():
    code = (
        "import os, signal\nfrom sim.lab.parallel import exit_with_parent\n"
        "exit_with_parent(os.getppid())\nprint(signal.getsignal(signal.SIGINT) is signal.SIG_IGN)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=_env()
    )
    assert proc.stdout.strip() == "True", proc.stderr
