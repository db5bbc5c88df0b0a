"""Tests of the GPI policy cache: where it lives, what its key covers, --no-cache."""

from __future__ import annotations

import numpy as np
import pytest

import gpi
import gpi.cache
import sim


@pytest.fixture(autouse=True)
def isolated(isolated_cache):
    """Nothing here may touch the working directory or the real user cache."""
    return isolated_cache


@pytest.fixture(scope="module")
def scenario():
    return sim.course()


def test_the_folder_is_the_user_cache_then_the_environment_then_the_argument(
    isolated, tmp_path, monkeypatch
):
    assert gpi.cache_dir() == isolated / "safe-tracking" / "gpi"
    monkeypatch.setenv(gpi.cache.CACHE_DIR_ENV, str(tmp_path / "env"))
    assert gpi.cache_dir() == tmp_path / "env"
    assert gpi.cache_dir(tmp_path / "given") == tmp_path / "given"
    monkeypatch.setenv(gpi.cache.CACHE_DIR_ENV, "")
    assert gpi.cache_dir() == isolated / "safe-tracking" / "gpi"
    with pytest.raises(TypeError, match="cache_dir"):
        gpi.cache_dir(3)


def test_solve_cached_writes_only_to_the_cache_folder(isolated, scenario, tmp_path, monkeypatch):
    small = gpi.Grid.small()
    policy, path, loaded = gpi.solve_cached(scenario, small, progress=False)
    assert not loaded and path.parent == isolated / "safe-tracking" / "gpi" and path.exists()
    monkeypatch.setenv(gpi.cache.CACHE_DIR_ENV, str(tmp_path / "env"))
    _, path2, loaded2 = gpi.solve_cached(scenario, small, progress=False)
    assert not loaded2 and path2.parent == tmp_path / "env"
    again, path3, loaded3 = gpi.solve_cached(scenario, small, progress=False)
    assert loaded3 and path3 == path2
    np.testing.assert_array_equal(again.values, policy.values)


def test_no_cache_reads_and_writes_nothing(isolated, scenario, tmp_path):
    policy, path, loaded = gpi.solve_cached(
        scenario, gpi.Grid.small(), cache_dir=tmp_path / "c", use_cache=False, progress=False
    )
    assert path is None and not loaded and isinstance(policy, gpi.Policy)
    assert not (tmp_path / "c").exists() and not isolated.exists()
    with pytest.raises(TypeError, match="use_cache"):
        gpi.solve_cached(scenario, gpi.Grid.small(), use_cache="no")


def test_the_key_is_a_sha256_of_what_the_policy_depends_on(scenario, monkeypatch):
    small = gpi.Grid.small()
    key = gpi.cache_key(scenario, small)
    assert len(key) == 64 and int(key, 16) >= 0
    # the same MDP: another run length, start, name, or how it is computed
    assert gpi.cache_key(scenario.replace(steps=100, name="short"), small) == key
    assert gpi.cache_key(scenario, small, progress=False, workers=2, backend="ray") == key
    different = {
        gpi.cache_key(scenario.replace(dt=0.4), small),
        gpi.cache_key(scenario.replace(noise_std=(0.05, 0.05, 0.004)), small),
        gpi.cache_key(scenario, gpi.Grid(n_x=11, n_y=11, n_theta=12, n_v=3, n_w=7)),
        gpi.cache_key(scenario, small, gpi.Parameters(gamma=0.9)),
        gpi.cache_key(scenario, small, tol=1e-5),
        gpi.cache_key(scenario, small, eval_sweeps=3),
    }
    monkeypatch.setattr(gpi.cache, "source_hash", lambda: "0" * 64)
    different.add(gpi.cache_key(scenario, small))
    monkeypatch.undo()
    monkeypatch.setattr(gpi.cache, "FORMAT_VERSION", 99)
    different.add(gpi.cache_key(scenario, small))
    assert len(different) == 8 and key not in different


def test_other_gpi_code_does_not_reuse_a_policy(scenario, tmp_path, monkeypatch):
    small = gpi.Grid.small()
    _, path, _ = gpi.solve_cached(scenario, small, cache_dir=tmp_path, progress=False)
    monkeypatch.setattr(gpi.cache, "source_hash", lambda: "f" * 64)
    _, path2, loaded = gpi.solve_cached(scenario, small, cache_dir=tmp_path, progress=False)
    assert not loaded and path2 != path


def test_an_unusable_cache_file_is_solved_again_with_a_warning(scenario, tmp_path):
    small = gpi.Grid.small()
    path = gpi.cache_path(scenario, small, None, tmp_path / "c")
    path.parent.mkdir(parents=True)
    path.write_bytes(b"garbage")
    with pytest.warns(UserWarning, match="not usable") as caught:
        _, path2, loaded = gpi.solve_cached(
            scenario, small, cache_dir=tmp_path / "c", progress=False
        )
    assert path2 == path and not loaded
    # says what is wrong with the file, not numpy's advice to unpickle it
    message = " ".join(str(w.message) for w in caught)
    assert "not an .npz archive" in message and "pickle" not in message
    gpi.Policy.load(path, scenario)


def test_the_package_version_is_known():
    assert gpi.cache.package_version() not in ("", "unknown")
