"""Certification with ``--workers ray``: a SIGTERM is an interruption (exit 143, logged
"interrupted") as with processes, an unreachable ``RAY_ADDRESS`` is refused in seconds with
one ``error:`` line, and a call refused for Ray (missing, no cluster) leaves the filesystem
as it was (no ``--out`` folder, an existing one unchanged).

The tests marked ``ray`` start a local Ray (or import it) and are skipped without it; the
others fake Ray (``sys.modules``, a package that fails to import, a handler of Ray's).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from _scripts import load_example, run_script

import sim
from sim.lab.certify import Terminated, _Interrupts, lock_path, sessions_path
from sim.lab.parallel import _endpoint, check_ray_address, is_ray_signal_handler

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = sim.make_scenario("course", steps=20)
FACTORY = partial(sim.PController, SCENARIO)
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
ENV.pop("RAY_ADDRESS", None)
ARGS = ["--solver", "p", "--steps", "20", "--no-progress", "--worst", "0"]


@pytest.fixture(scope="module")
def script():
    return load_example("certify.py")


def _snapshot(folder: Path) -> dict[str, bytes | None]:
    """Every file's bytes and every folder (None) under ``folder``."""
    return {
        str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None
        for p in sorted(folder.rglob("*"))
    }


def _free_port() -> int:
    """A port of 127.0.0.1 where nothing listens (bound, then released)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _one_error_line(err: str) -> str:
    assert err.count("\n") == 1 and err.startswith("error: "), err
    assert "Traceback" not in err
    return err


# --------------------------------------------------------------------------- refused calls
def test_ray_missing_leaves_no_folder(tmp_path, script, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "a" / "b" / "cert"
    code, stdout, err = run_script(
        script, [*ARGS, "--runs", "4", "--workers", "ray", "--out", str(out)], capsys
    )
    assert code == 2 and stdout == ""
    assert "--workers ray needs Ray, which is not installed" in _one_error_line(err)
    assert list(tmp_path.iterdir()) == []


def test_ray_missing_leaves_an_existing_folder_as_it_was(tmp_path, script, capsys, monkeypatch):
    out = tmp_path / "cert"
    code, _, _ = run_script(script, [*ARGS, "--runs", "3", "--out", str(out)], capsys)
    assert code == 0 and (out / "runs.meta.json").exists()
    before = _snapshot(tmp_path)
    monkeypatch.setitem(sys.modules, "ray", None)
    code, _, err = run_script(
        script, [*ARGS, "--runs", "6", "--workers", "ray", "--out", str(out)], capsys
    )
    assert code == 2 and "needs Ray" in _one_error_line(err)
    assert _snapshot(tmp_path) == before  # no lock file, no session, the metadata unchanged
    assert not lock_path(out / "runs.csv").exists()


def test_a_package_ray_that_fails_to_import_leaves_no_folder(tmp_path):
    """The command line, with a ``ray`` that raises ImportError on import."""
    fake = tmp_path / "fakeray" / "ray"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text('raise ImportError("no ray here")\n')
    work = tmp_path / "work"
    work.mkdir()
    env = {**ENV, "PYTHONPATH": f"{fake.parent}{os.pathsep}{ROOT}"}
    command = [sys.executable, str(ROOT / "examples" / "certify.py"), *ARGS, "--runs", "4"]
    command += ["--workers", "ray", "--out", "cert/noray"]
    done = subprocess.run(command, env=env, cwd=work, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stdout == ""
    assert "needs Ray" in _one_error_line(done.stderr)
    assert list(work.iterdir()) == []


@pytest.mark.parametrize(
    "error",
    [ImportError("no ray"), ConnectionError("no cluster"), ValueError("bad"), OSError("disk")],
)
def test_a_refused_certification_removes_the_folders_the_call_created(
    tmp_path, script, capsys, monkeypatch, error
):
    def refuse(*args, **kwargs):
        raise error

    monkeypatch.setattr(sim, "certify", refuse)
    (tmp_path / "kept").mkdir()
    out = tmp_path / "kept" / "new" / "cert"
    code, stdout, err = run_script(script, [*ARGS, "--runs", "4", "--out", str(out)], capsys)
    assert code == 2 and stdout == "" and str(error) in _one_error_line(err)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["kept"]  # the parent was there


def test_a_folder_with_files_in_it_is_kept(tmp_path, script, capsys, monkeypatch):
    out = tmp_path / "cert"

    def write_then_fail(*args, path, **kwargs):
        Path(path).write_text("seed\n")
        raise OSError("disk full")

    monkeypatch.setattr(sim, "certify", write_then_fail)
    code, _, err = run_script(script, [*ARGS, "--runs", "4", "--out", str(out)], capsys)
    assert code == 2 and "disk full" in _one_error_line(err)
    assert (out / "runs.csv").read_text() == "seed\n"


# --------------------------------------------------------------------------- RAY_ADDRESS
@pytest.mark.parametrize(
    ("address", "endpoint"),
    [
        ("127.0.0.1:6379", ("127.0.0.1", 6379)),
        (" head.example:10001 ", ("head.example", 10001)),
        ("ray://10.0.0.1:10001", ("10.0.0.1", 10001)),
        ("[::1]:6379", ("::1", 6379)),
        ("auto", None),
        ("local", None),
        ("head.example", None),
        ("http://127.0.0.1:8265", None),
        ("127.0.0.1:", None),
        ("127.0.0.1:x", None),
    ],
)
def test_the_addresses_checked_are_host_port(address, endpoint):
    assert _endpoint(address) == endpoint


def test_an_address_where_nothing_listens_is_refused_at_once():
    address = f"127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    with pytest.raises(ConnectionError) as info:
        check_ray_address(address)
    assert time.monotonic() - t0 < 2
    assert f"RAY_ADDRESS={address!r}" in str(info.value) and "refused" in str(info.value)


def test_a_port_beyond_65535_is_refused_naming_it():
    with pytest.raises(ConnectionError, match=r"no Ray cluster at \[::1\]:70000 \(the port 70000"):
        check_ray_address("[::1]:70000")


def test_auto_and_local_are_not_checked(monkeypatch):
    def connect(*args, **kwargs):
        raise AssertionError("connected")

    monkeypatch.setattr(socket, "create_connection", connect)
    check_ray_address("auto")
    check_ray_address("local")


@pytest.mark.ray
def test_the_script_refuses_an_unreachable_ray_address_in_seconds(
    tmp_path, script, capsys, monkeypatch
):
    import ray

    if ray.is_initialized():  # init_ray would use it
        ray.shutdown()
    address = f"127.0.0.1:{_free_port()}"
    monkeypatch.setenv("RAY_ADDRESS", address)
    out = tmp_path / "cert"
    t0 = time.monotonic()
    code, stdout, err = run_script(
        script, [*ARGS, "--runs", "4", "--workers", "ray", "--out", str(out)], capsys
    )
    assert time.monotonic() - t0 < 10
    assert code == 2 and stdout == ""
    assert f"RAY_ADDRESS={address!r}" in _one_error_line(err)
    assert not ray.is_initialized() and list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- SIGTERM
def _ray_like_handler(signum, frame):  # ray.init's driver handler: sys.exit(signum)
    sys.exit(signum)


_ray_like_handler.__module__ = "ray._private.worker"


def test_certify_takes_sigterm_over_from_ray_and_gives_it_back():
    assert is_ray_signal_handler(_ray_like_handler)
    assert not is_ray_signal_handler(signal.SIG_DFL) and not is_ray_signal_handler(print)
    previous = signal.signal(signal.SIGTERM, _ray_like_handler)
    try:
        with _Interrupts() as interrupts:
            assert signal.getsignal(signal.SIGTERM) == interrupts._handle
        assert signal.getsignal(signal.SIGTERM) is _ray_like_handler
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_a_program_s_own_sigterm_handler_is_left_alone():
    def own(signum, frame):
        pass

    previous = signal.signal(signal.SIGTERM, own)
    try:
        with _Interrupts():
            assert signal.getsignal(signal.SIGTERM) is own
    finally:
        signal.signal(signal.SIGTERM, previous)


class _TermAt:
    """The P controller, but at step 1 of seed 5 it sends this process SIGTERM."""

    def __init__(self, scenario: sim.Scenario, state: bytes) -> None:
        self.p, self.state = sim.PController(scenario), state

    def __call__(self, k: int, x: np.ndarray) -> np.ndarray:
        if k == 1 and x.tobytes() == self.state:
            os.kill(os.getpid(), signal.SIGTERM)
        return self.p(k, x)


def test_sigterm_under_ray_s_handler_is_logged_as_interrupted(tmp_path):
    state = sim.simulate(FACTORY(), SCENARIO, seed=5).states[1].tobytes()
    path = tmp_path / "runs.csv"
    previous = signal.signal(signal.SIGTERM, _ray_like_handler)
    try:
        with pytest.raises(Terminated):
            sim.certify(
                partial(_TermAt, SCENARIO, state), SCENARIO, runs=8, batch_size=2, path=path,
                name="p", progress=False,
            )  # fmt: skip
        assert signal.getsignal(signal.SIGTERM) is _ray_like_handler
    finally:
        signal.signal(signal.SIGTERM, previous)
    (session,) = [json.loads(x) for x in sessions_path(path).read_text().splitlines()]
    assert session["status"] == "interrupted" and session["reason"] == "SIGTERM"
    assert session["runs_done"] == 4  # seeds 0-3: the batch of seed 5 was in flight


def _processes_with(marker: str) -> set[int]:
    """The live processes whose environment holds ``marker``."""
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if marker.encode() in (entry / "environ").read_bytes():
                    found.add(int(entry.name))
            except OSError:  # gone, or not ours
                pass
    return found


@pytest.mark.ray
@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc")
def test_sigterm_with_ray_workers_is_an_interruption_and_ray_is_shut_down(tmp_path):
    temp = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # short: Ray's socket paths live in it
    marker = f"RAY_TMPDIR={temp}"
    out = tmp_path / "cert"
    command = [sys.executable, str(ROOT / "examples" / "certify.py"), *ARGS]
    command += ["--runs", "200000", "--batch-size", "5", "--workers", "ray", "--out", str(out)]
    env = {**ENV, "RAY_TMPDIR": temp}
    run = subprocess.Popen(command, env=env, cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 60
        csv = out / "runs.csv"
        while not (csv.exists() and len(csv.read_text().splitlines()) > 5):
            assert run.poll() is None and time.monotonic() < end, "no first batch"
            time.sleep(0.1)
        assert len(_processes_with(marker)) > 1  # the driver and Ray's processes
        run.send_signal(signal.SIGTERM)
        _, err = run.communicate(timeout=60)
        end = time.monotonic() + 30
        while _processes_with(marker) and time.monotonic() < end:
            time.sleep(0.2)
        left = _processes_with(marker)
    finally:
        run.kill()
        for pid in _processes_with(marker):  # only what this test started
            os.kill(pid, signal.SIGKILL)
        shutil.rmtree(temp, ignore_errors=True)
    assert run.returncode == 143, err
    assert "interrupted by SIGTERM: the finished batches are in" in err
    assert "SIGTERM received" not in err and "Traceback" not in err
    (session,) = [json.loads(x) for x in sessions_path(csv).read_text().splitlines()]
    assert session["status"] == "interrupted" and session["reason"] == "SIGTERM"
    assert session["runs_done"] == len(csv.read_text().splitlines()) - 1
    assert not lock_path(csv).exists()
    assert not left, f"Ray processes left running: {sorted(left)}"
