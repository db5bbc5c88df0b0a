"""Issue 18, class 7 (the GPI cache) and issue 17's cache key.

- an unusable cache folder (a file, an unwritable folder, a path under a file) is a
  ValueError naming its origin and the path, raised before anything is solved;
- ``solve_cached(path="x")`` reads, writes and returns one file (``x.npz``), so a second
  call loads it;
- ``path`` with ``use_cache=False`` is refused;
- the key covers the ``gpi`` sources (a SHA-256 of the files), not the package version.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gpi
import gpi.cache
import sim

ROOT = Path(__file__).resolve().parents[1]
SMALL = gpi.Grid.small()


@pytest.fixture(autouse=True)
def isolated(isolated_cache):
    """No test may touch the working directory or the real user cache."""
    return isolated_cache


@pytest.fixture(scope="module")
def scenario():
    return sim.course()


@pytest.fixture
def no_solve(monkeypatch):
    """Make any solve fail loudly: the checks must come first."""

    def solve(*args, **kwargs):
        raise AssertionError("solved before the cache folder was checked")

    monkeypatch.setattr(gpi.cache, "solve", solve)


def _unusable_folders(tmp_path: Path) -> dict[str, Path]:
    afile = tmp_path / "afile"
    afile.write_text("a file\n")
    if hasattr(os, "geteuid") and os.geteuid() == 0:  # root writes to read-only folders
        locked = Path("/proc")
    else:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(stat.S_IRUSR | stat.S_IXUSR)
    return {"file": afile, "under a file": afile / "sub" / "gpi", "unwritable": locked / "gpi"}


@pytest.mark.parametrize("kind", ["file", "under a file", "unwritable"])
def test_an_unusable_environment_folder_is_refused_before_solving(
    scenario, tmp_path, monkeypatch, no_solve, kind
):
    folder = _unusable_folders(tmp_path)[kind]
    monkeypatch.setenv(gpi.cache.CACHE_DIR_ENV, str(folder))
    with pytest.raises(ValueError) as info:
        gpi.solve_cached(scenario, SMALL, progress=False)
    message = str(info.value)
    assert gpi.cache.CACHE_DIR_ENV in message and str(folder) in message


@pytest.mark.parametrize("kind", ["file", "under a file", "unwritable"])
def test_an_unusable_cache_dir_or_user_folder_is_refused_before_solving(
    scenario, tmp_path, monkeypatch, no_solve, kind
):
    folder = _unusable_folders(tmp_path)[kind]
    with pytest.raises(ValueError, match="cache_dir") as info:
        gpi.solve_cached(scenario, SMALL, cache_dir=folder, progress=False)
    assert str(folder) in str(info.value)
    monkeypatch.setattr("platformdirs.user_cache_dir", lambda name: str(folder))
    with pytest.raises(ValueError, match="user cache folder") as info:
        gpi.solve_cached(scenario, SMALL, progress=False)
    assert str(folder) in str(info.value) and gpi.cache.CACHE_DIR_ENV in str(info.value)


def test_an_unusable_folder_of_a_given_path_is_refused_before_solving(scenario, tmp_path, no_solve):
    folders = _unusable_folders(tmp_path)
    for folder in (folders["file"], folders["unwritable"]):
        with pytest.raises(ValueError, match="path") as info:
            gpi.solve_cached(scenario, SMALL, path=folder / "p.npz", progress=False)
        assert str(folder) in str(info.value)
    (tmp_path / "adir.npz").mkdir()
    with pytest.raises(ValueError, match="is a folder"):
        gpi.solve_cached(scenario, SMALL, path=tmp_path / "adir.npz", progress=False)


def test_check_cache_dir_accepts_a_new_folder_and_creates_nothing(tmp_path):
    assert gpi.cache.check_cache_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert not (tmp_path / "a").exists()


def test_a_path_without_npz_is_the_same_file_each_call(scenario, tmp_path):
    policy, path, loaded = gpi.solve_cached(scenario, SMALL, path=tmp_path / "x", progress=False)
    assert not loaded and path == tmp_path / "x.npz" and path.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work", "x.npz"]
    again, path2, loaded2 = gpi.solve_cached(scenario, SMALL, path=tmp_path / "x")
    assert loaded2 and path2 == path
    # the returned path loads, and naming the .npz file directly is the same file
    _, path3, loaded3 = gpi.solve_cached(scenario, SMALL, path=path)
    assert loaded3 and path3 == path
    assert (again.values == policy.values).all()


@settings(max_examples=60, deadline=None)
@given(st.from_regex(r"[a-z][a-z0-9_.-]{0,12}", fullmatch=True))
def test_the_policy_path_rule_is_the_save_rule(name):
    got = gpi.cache.policy_path(name)
    assert got.name.endswith(".npz")
    assert got == (Path(name) if name.endswith(".npz") else Path(name + ".npz"))
    assert gpi.cache.policy_path(got) == got  # idempotent: the returned path is final


def test_a_path_with_use_cache_false_is_refused(scenario, tmp_path, no_solve):
    with pytest.raises(ValueError, match="use_cache=False"):
        gpi.solve_cached(scenario, SMALL, path=tmp_path / "p.npz", use_cache=False)
    assert not (tmp_path / "p.npz").exists()


def test_the_key_is_the_same_when_nothing_in_gpi_changes(scenario):
    key = gpi.cache_key(scenario, SMALL)
    assert gpi.cache_key(scenario, SMALL) == key
    code = (
        "import gpi, sim\n"
        "print(gpi.cache_key(sim.course(), gpi.Grid.small()))\n"
        "print(gpi.cache.source_hash())\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [key, gpi.cache.source_hash()]


def test_the_key_does_not_depend_on_the_package_version(scenario, monkeypatch):
    key = gpi.cache_key(scenario, SMALL)
    monkeypatch.setattr(gpi.cache, "package_version", lambda: "999.0")
    assert gpi.cache_key(scenario, SMALL) == key


def test_changed_gpi_sources_change_the_key(scenario, tmp_path, monkeypatch):
    key = gpi.cache_key(scenario, SMALL)
    files = gpi.cache.source_files()
    assert {p.name for p in files} >= {"mdp.py", "policy.py", "solver.py", "sweeps.py"}
    assert files == sorted(files, key=lambda p: p.name)
    # a copy of the sources with one byte changed in one file
    copies = []
    for path in files:
        copy = tmp_path / path.name
        data = path.read_bytes()
        copy.write_bytes(data + b"\n" if path.name == "sweeps.py" else data)
        copies.append(copy)
    assert gpi.cache.source_hash(copies) != gpi.cache.source_hash()
    monkeypatch.setattr(gpi.cache, "source_files", lambda: copies)
    assert gpi.cache_key(scenario, SMALL) != key
    monkeypatch.undo()
    monkeypatch.setattr(gpi.cache, "source_hash", lambda files=None: "0" * 64)
    assert gpi.cache_key(scenario, SMALL) != key


def test_the_catalogue_entry_points_report_where_the_policy_came_from(scenario, tmp_path):
    notes: list[str] = []
    policy = gpi.cache.cached_policy(scenario, SMALL, path=tmp_path / "p", report=notes.append)
    assert isinstance(policy, gpi.Policy)
    assert notes[-1].startswith("GPI policy solved") and str(tmp_path / "p.npz") in notes[-1]
    make = gpi.cache.policy_factory(scenario, SMALL, path=tmp_path / "p", report=notes.append)
    assert notes[-1] == f"GPI policy loaded from {tmp_path / 'p.npz'}"
    assert (make().values == policy.values).all()


def test_track_reports_an_unusable_cache_folder_before_solving(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("a file\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT), gpi.cache.CACHE_DIR_ENV: str(afile / "gpi")}
    env.pop("SAFE_TRACKING_TRACEBACK", None)
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "track.py"), "--solver", "gpi", "--steps", "3"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2 and proc.stdout == "" and len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and gpi.cache.CACHE_DIR_ENV in lines[0]
    assert str(afile) in lines[0] and "gpi:" not in proc.stderr  # nothing was solved
