"""The caches under concurrent writers and odd folders (sim.cache, the field, horizon and
policy files):

- a policy file is written atomically: a process loading it while another saves it reads
  the old file or the new one, never half of one;
- a FIFO in place of a cache file is a warning (and the computation), not a hang;
- a cache file replaced by a folder: the policy is solved and used, not cached, no error;
- ``$SAFE_TRACKING_CACHE_DIR`` a link to nothing: the GPI refuses it before solving,
  naming the variable and the link; the field's warning names the link;
- a relative ``$SAFE_TRACKING_CACHE_DIR``: the folder is made absolute, so a factory
  made before an ``os.chdir`` still loads its policy;
- the eviction never deletes the file it has just saved (files dated in the future);
- a cache file gets the mode ``open`` gives (the umask), not mkstemp's 0600.
"""

from __future__ import annotations

import os
import stat
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest

import gpi
import gpi.cache
import mpc
import sim
import sim.cache
from mpc.field import path_field
from mpc.horizon import choose_horizon

SMALL = gpi.Grid.small()


@pytest.fixture(autouse=True)
def isolated(isolated_cache, monkeypatch):
    """No test may touch the working directory or the real user cache; empty memos."""
    monkeypatch.setattr("mpc.field._MEMO", {})
    monkeypatch.setattr("mpc.horizon._MEMO", {})
    return isolated_cache


@pytest.fixture(scope="module")
def scenario():
    return sim.course()


@pytest.fixture(scope="module")
def policy(scenario):
    return gpi.solve(scenario, SMALL, progress=False)


def _in_thread(call, fifo: Path, seconds: float = 20.0):
    """``call()`` in a daemon thread: its result, or a failure if it is still blocked after
    ``seconds`` (then a writer opens ``fifo`` to release it)."""
    out: dict = {}

    def run():
        try:
            out["value"] = call()
        except BaseException as exc:  # re-raised below
            out["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))  # unblock the reader
        thread.join(5.0)
        pytest.fail(f"blocked on the FIFO {fifo}")
    if "error" in out:
        raise out["error"]
    return out["value"]


def test_a_policy_being_saved_is_never_read_half_written(policy, scenario, tmp_path):
    folder = tmp_path / "files"
    path = policy.save(folder / "p.npz")
    stop = threading.Event()
    errors: list[Exception] = []

    def save_again():
        while not stop.is_set():
            policy.save(path)

    writer = threading.Thread(target=save_again, daemon=True)
    writer.start()
    try:
        for _ in range(40):
            try:
                gpi.Policy.load(path, scenario)
            except gpi.PolicyFileError as exc:
                errors.append(exc)
    finally:
        stop.set()
        writer.join(30.0)
    assert errors == []
    assert [p.name for p in folder.iterdir()] == ["p.npz"]  # no temporary file left
    np.testing.assert_array_equal(gpi.Policy.load(path, scenario).values, policy.values)


def test_a_fifo_for_a_policy_file_is_solved_again_with_a_warning(scenario, tmp_path):
    path = gpi.cache_path(scenario, SMALL, None, tmp_path)
    os.mkfifo(path)
    with pytest.warns(UserWarning, match="FIFO"):
        _, saved, loaded = _in_thread(
            lambda: gpi.solve_cached(scenario, SMALL, cache_dir=tmp_path, progress=False), path
        )
    assert saved == path and not loaded and path.is_file()
    with pytest.raises(gpi.PolicyFileError, match="FIFO"):
        fifo = tmp_path / "f.npz"
        os.mkfifo(fifo)
        _in_thread(lambda: gpi.Policy.load(fifo, scenario), fifo)


def test_a_fifo_for_a_field_file_is_computed_again_with_a_warning(tmp_path, monkeypatch):
    sc = sim.course()
    first = path_field(sc, 0.2, cache_dir=tmp_path)
    first.path.unlink()
    os.mkfifo(first.path)
    monkeypatch.setattr("mpc.field._MEMO", {})
    with pytest.warns(RuntimeWarning, match="FIFO"):
        again = _in_thread(lambda: path_field(sc, 0.2, cache_dir=tmp_path), first.path)
    assert not again.loaded and np.array_equal(again.distances, first.distances)
    assert again.path.is_file()  # the FIFO replaced by the field file


def test_a_fifo_for_a_horizon_file_is_run_again_with_a_warning(tmp_path, monkeypatch):
    sc = sim.course()

    def choose():
        return choose_horizon(sc, mpc.CECSettings(), lambda s: mpc.CEC(sc, s), cache_dir=tmp_path)

    first = choose()
    first.path.unlink()
    os.mkfifo(first.path)
    monkeypatch.setattr("mpc.horizon._MEMO", {})
    with pytest.warns(RuntimeWarning, match="FIFO"):
        again = _in_thread(choose, first.path)
    assert not again.loaded and (again.horizon, again.runs) == (first.horizon, first.runs)


def test_a_folder_in_place_of_the_cached_policy_solves_and_does_not_cache(scenario, tmp_path):
    path = gpi.cache_path(scenario, SMALL, None, tmp_path)
    path.mkdir(parents=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        policy, saved, loaded = gpi.solve_cached(
            scenario, SMALL, cache_dir=tmp_path, progress=False
        )
    assert saved is None and not loaded and isinstance(policy, gpi.Policy)
    message = " ".join(str(w.message) for w in caught)
    assert "directory" in message and "cannot be written" in message
    with pytest.warns(UserWarning, match="not cached"):
        factory = gpi.cache.policy_factory(scenario, SMALL, cache_dir=tmp_path, progress=False)
    np.testing.assert_array_equal(factory().values, policy.values)


def test_a_cache_variable_linking_to_nothing_is_named(scenario, tmp_path, monkeypatch):
    link = tmp_path / "cache"
    link.symlink_to(tmp_path / "missing")
    monkeypatch.setenv(sim.cache.CACHE_DIR_ENV, str(link))

    def solve(*args, **kwargs):
        raise AssertionError("solved before the cache folder was checked")

    monkeypatch.setattr(gpi.cache, "solve", solve)
    with pytest.raises(ValueError, match="SAFE_TRACKING_CACHE_DIR.*is a link to.*missing"):
        gpi.solve_cached(scenario, SMALL, progress=False)
    with pytest.warns(RuntimeWarning, match="is a link to .*missing.*which does not exist"):
        field = path_field(scenario, 0.2)
    assert field.path is None and not (tmp_path / "missing").exists()


def test_a_relative_cache_variable_survives_a_change_of_folder(scenario, tmp_path, monkeypatch):
    monkeypatch.setenv(sim.cache.CACHE_DIR_ENV, "rel-cache")
    home = Path.cwd()
    assert gpi.cache_dir() == home / "rel-cache"
    factory = gpi.cache.policy_factory(scenario, SMALL, progress=False)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert isinstance(factory(), gpi.Policy)
    assert gpi.cache_dir() == elsewhere / "rel-cache"  # read at each call
    for file in (home / "rel-cache").iterdir():  # the working directory must stay empty
        file.unlink()
    (home / "rel-cache").rmdir()


def test_the_eviction_keeps_the_file_just_saved(tmp_path):
    future = 4e9  # 2096: files copied from a machine whose clock is ahead
    for i in range(3):
        old = tmp_path / f"field-{i}.npz"
        old.write_bytes(b"x")
        os.utime(old, (future, future))
    path = tmp_path / "field-new.npz"
    assert sim.cache.store(path, b"new", "field-*.npz", keep=2) is None
    assert path.read_bytes() == b"new"
    assert len(list(tmp_path.glob("field-*.npz"))) == 2


def test_a_cache_file_has_the_mode_open_gives(tmp_path):
    umask = os.umask(0o022)
    os.umask(umask)
    path = tmp_path / "field-a.npz"
    assert sim.cache.store(path, b"data", "field-*.npz", keep=4) is None
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask


def test_a_solve_beyond_the_machines_memory_is_refused_before_allocating(monkeypatch):
    import gpi.mdp

    need = gpi.mdp.solve_bytes(SMALL, 100)
    monkeypatch.setattr("gpi.mdp._physical_memory", lambda: need // 2)

    def build(*args, **kwargs):
        raise AssertionError("allocated before the size was checked")

    monkeypatch.setattr("gpi.solver.build", build)
    with pytest.raises(MemoryError) as info:
        gpi.solve(sim.course(), SMALL, progress=False)
    message = str(info.value)
    assert "out of memory solving on grid 11 x 11 x 12" in message
    assert "(gpi.mdp.solve_bytes), more than this machine's" in message
    assert "refused before allocating" in message
    # the Ray backend's actors may be on other machines: not this machine's memory
    assert gpi.mdp.check_solve_size(SMALL, 100, local=False) == need
    monkeypatch.setattr("gpi.mdp._physical_memory", lambda: None)  # unknown: not checked
    assert gpi.mdp.check_solve_size(SMALL, 100) == need


def test_the_policy_cache_keeps_the_most_recently_used_files(scenario, tmp_path, monkeypatch):
    """Like the field's and the horizon choice's caches: at most CACHE_FILES policies, the
    least recently used deleted when one is saved; a loaded file counts as used, and a
    policy file given as ``path`` is neither counted nor deleted."""
    monkeypatch.setattr("gpi.cache.CACHE_FILES", 2)
    mine = tmp_path / "mine.npz"
    gpi.solve_cached(scenario, SMALL, path=mine, progress=False)
    first = gpi.solve_cached(scenario, SMALL, cache_dir=tmp_path, progress=False)[1]
    os.utime(first, (1.0, 1.0))  # an old file ...
    second = gpi.solve_cached(scenario, SMALL, cache_dir=tmp_path, progress=False, tol=1e-3)[1]
    os.utime(second, (2.0, 2.0))
    _, again, loaded = gpi.solve_cached(scenario, SMALL, cache_dir=tmp_path, progress=False)
    assert loaded and again == first  # ... made the most recent by its use
    third = gpi.solve_cached(scenario, SMALL, cache_dir=tmp_path, progress=False, tol=1e-2)[1]
    assert sorted(p.name for p in tmp_path.glob("policy-*.npz")) == sorted([first.name, third.name])
    assert mine.exists() and not second.exists()
