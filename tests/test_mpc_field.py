"""The path field (mpc.field, CECSettings.path_field): distances, targets, the CEC with it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import mpc
import sim
from mpc.field import path_field

FREE = sim.course().replace(obstacles=np.zeros((0, 3)), name="course-free")


def _wall_of_discs() -> sim.Scenario:
    """A course whose circle is cut by a row of discs from the wall x = 3 to x = -0.4
    at y = 0.6 (gaps of 0.1 m, closed to m_1): the way from below to above is round the
    row's west end."""
    xs = np.arange(-0.2, 3.01, 0.5)
    discs = np.stack([xs, np.full_like(xs, 0.6), np.full_like(xs, 0.2)], axis=1)
    return sim.course().replace(obstacles=discs, name="wall-of-discs")


def test_in_free_space_the_distances_are_the_straight_ones_within_the_grid_metric():
    f = path_field(FREE, 0.2)
    rng = np.random.default_rng(0)
    j = rng.integers(0, len(f.references), 200)
    p = rng.uniform(-2.5, 2.5, (200, 2))
    d, g = f.lookup(j, p)
    straight = np.hypot(*(p - f.references[j]).T)
    # 8-connected: at most 8.3 % longer, plus a cell to the source's centre
    assert np.all(d >= straight - 0.15) and np.all(d <= 1.083 * straight + 0.15)
    far = straight > 0.5
    cos = np.einsum("ij,ij->i", g[far], (p - f.references[j])[far])
    cos /= np.hypot(*g[far].T) * straight[far]
    assert np.all(cos > 0.9)  # the gradient points away from the source


def test_the_targets_are_the_references_themselves_where_no_detour():
    f = path_field(FREE, 0.2)
    refs = FREE.references(np.arange(1, 10))[:, :2]
    nominal = refs + 0.3
    assert f.targets(0, nominal, refs, detour=0.5) is refs


def test_without_obstacles_the_cec_with_the_field_runs_as_without():
    a = sim.simulate(mpc.CEC(FREE, path_field=False), FREE, seed=3)
    b = sim.simulate(mpc.CEC(FREE, path_field=True), FREE, seed=3)
    np.testing.assert_array_equal(a.states, b.states)


@settings(max_examples=25, deadline=None)
@given(x=st.floats(-2.5, 2.5), y=st.floats(1.2, 2.5), j=st.integers(0, 99))
@example(x=0.0, y=1.5, j=25)  # 9 mm past the detour, bilinear; not at the nearest cell
def test_a_replaced_target_is_as_far_as_the_reference_and_along_the_path(x, y, j):
    """From above the row of discs to a reference below it: where replaced, the target is
    at the reference's distance from the nominal, in the direction −∇D."""
    sc = _wall_of_discs()
    f = path_field(sc, 0.2)
    below = f.references[j, 1] < 0.0 and f.free[j]
    p = np.array([[x, y]])
    r = f.references[j : j + 1]
    out = f.indices  # (k chosen so that step 1 reads index j)
    k = (j - 1) % 100
    assert out(k, 1)[0] == j
    t = f.targets(k, p, r, detour=0.5)
    d, g = f.lookup(np.array([j]), p)
    straight = float(np.hypot(*(p - r)[0]))
    # the test reads the nearest cell centre, within half a cell's diagonal of the
    # bilinear D in the free space (PathField.targets): clearly past the detour, replaced
    half_cell = 0.5 * np.hypot(*f.spacing)
    if below and d[0] > straight + 0.5 + half_cell:
        assert not np.array_equal(t, r)
        assert np.hypot(*(t - p)[0]) == pytest.approx(straight)
        step = (t - p)[0] / straight
        assert step @ (-g[0] / np.hypot(*g[0])) == pytest.approx(1.0)
    if not f.free[j]:
        assert t is r


def test_behind_a_row_of_discs_the_distance_goes_round_its_open_end():
    sc = _wall_of_discs()
    f = path_field(sc, 0.2)
    j = int(np.argmin(np.hypot(f.references[:, 0] - 2.0, f.references[:, 1] + 0.0)))
    p = np.array([[2.0, 1.6]])
    d, g = f.lookup(np.array([j]), p)
    straight = float(np.hypot(*(p[0] - f.references[j])))
    assert d[0] > straight + 2.0  # round the west end at x = -0.6
    assert -g[0, 0] < 0.0  # the way starts westwards


def test_the_field_is_memoised_and_timed():
    sc = _wall_of_discs()
    a = path_field(sc, 0.2)
    assert path_field(sc, 0.2) is a and path_field(sc, 0.25) is not a
    assert 0.0 < a.seconds < 2.0
    assert a.distances.dtype == np.float32 and np.all(np.isfinite(a.distances))


@pytest.mark.parametrize(
    ("overrides", "error"),
    [
        ({"path_field": 1}, TypeError),
        ({"path_detour": 0.0}, ValueError),
        ({"path_resolution": -0.1}, ValueError),
        ({"path_resolution": float("nan")}, ValueError),
        ({"path_corridor": -0.1}, ValueError),
        ({"path_corridor": float("nan")}, ValueError),
        ({"path_corridor": "0.25"}, TypeError),
    ],
)
def test_bad_path_settings_are_refused(overrides, error):
    name = next(iter(overrides))
    with pytest.raises(error, match=name):
        mpc.CECSettings(**overrides)


def test_bad_field_arguments_are_refused():
    with pytest.raises(ValueError, match="clearance"):
        path_field(FREE, -1.0)
    with pytest.raises(ValueError, match="points"):
        path_field(FREE.replace(reference=sim.Waypoints([[0, 0], [1, 0]], speed=0.5)), 0.1, 0.1, 0)


def test_the_identity_has_the_path_fields_only_when_on():
    """Off, the fields are left out (a certification recorded before they existed
    resumes); on (the default), they are part of it."""
    sc = _wall_of_discs()
    assert "path_field" not in mpc.CEC(sc, path_field=False).identity()
    on = mpc.CEC(sc, path_field=True, path_detour=0.75).identity()
    assert on["path_field"] is True and on["path_detour"] == 0.75
    assert on["path_corridor"] == 0.25
    assert mpc.CEC(sc).paths is not None  # on by default
    assert mpc.CEC(sc, path_field=False).paths is None


def test_the_field_ends_the_stall_behind_a_row_of_discs():
    """random-22: the default waits in front of discs whose back-offs close the gaps
    (5 of 5 runs stall, error_trans 80, with the later back-offs 2.5 everywhere: today's
    2.0 where the plan moves passes without the field too); with the field it goes round
    (17)."""
    sc = sim.make_scenario("random-22")
    closing = {"backoff": 2.5, "turn_backoff": None, "gap_backoff": False}  # (the field alone)
    base = sim.simulate(mpc.CEC(sc, path_field=False, **closing), sc, seed=0)
    with_field = sim.simulate(mpc.CEC(sc, path_field=True, **closing), sc, seed=0)
    assert with_field.collisions == 0
    assert with_field.stalled_steps == 0 < base.stalled_steps
    assert with_field.error_trans < 0.5 * base.error_trans


def test_the_field_keeps_its_corridor_share_of_the_later_back_off():
    """The paths keep m_1 + path_corridor (m_2 − m_1) of the start-of-run back-offs."""
    sc = _wall_of_discs()
    m = mpc.CEC(sc).margins
    assert mpc.CEC(sc).paths.clearance == pytest.approx(m[0] + 0.25 * (m[1] - m[0]))
    assert mpc.CEC(sc, path_corridor=0.0).paths.clearance == pytest.approx(m[0])
    assert mpc.CEC(sc, path_corridor=1.0).paths.clearance == pytest.approx(m[1])
    one = mpc.CEC(sc, horizon=1)  # no second step: m_1
    assert one.paths.clearance == pytest.approx(one.margins[0])


def test_the_corridor_keeps_the_field_out_of_a_gap_the_later_back_offs_close():
    """random-22 with the budget 1e-4: the gap between two discs on its reference is
    0.43 m, 2 m_1 = 0.36 m, 2 m_2 = 0.55 m. A field keeping m_1 goes through it and the
    plan, whose later rows the gap closes, waits at its mouth (12 steps stalled at seed
    0); keeping m_1 + 0.25 (m_2 − m_1) (0.40 m) it goes round, as the plan can."""
    sc = sim.make_scenario("random-22")
    alone = {"risk": 1e-4, "gap_backoff": False}  # (the field alone, without the gap cap)
    into = sim.simulate(mpc.CEC(sc, path_corridor=0.0, **alone), sc, seed=0)
    round_ = sim.simulate(mpc.CEC(sc, **alone), sc, seed=0)
    assert into.stalled_steps > 0 and round_.stalled_steps == 0
    assert round_.collisions == 0 and round_.error_trans < 0.5 * into.error_trans


def _fresh(monkeypatch):
    """Empty the in-process memo, so that path_field reads the cache folder."""
    monkeypatch.setattr("mpc.field._MEMO", {})


def test_the_field_is_cached_on_disk_and_loaded_identical(tmp_path, monkeypatch):
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(tmp_path))
    sc = _wall_of_discs()
    _fresh(monkeypatch)
    a = path_field(sc, 0.2)
    assert not a.loaded and a.path is not None and a.path.parent == tmp_path
    assert a.path.name.startswith("field-") and a.path.suffix == ".npz"
    assert [p.name for p in tmp_path.iterdir()] == [a.path.name]  # no temporary file left
    _fresh(monkeypatch)
    b = path_field(sc, 0.2)
    assert b.loaded and b.path == a.path and b.seconds < 2.0
    assert np.array_equal(a.distances, b.distances) and a.distances.dtype == b.distances.dtype
    np.testing.assert_array_equal(a.free, b.free)
    # another clearance, resolution or scenario is another file
    _fresh(monkeypatch)
    names = {
        path_field(sc, 0.25).path.name,
        path_field(sc, 0.2, 0.12).path.name,
        path_field(sc.replace(x0=sc.x0 + 0.01), 0.2).path.name,
    }
    assert len(names | {a.path.name}) == 4


def test_a_cached_cec_runs_bit_identical_to_a_computed_one(tmp_path, monkeypatch):
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(tmp_path))
    sc = _wall_of_discs()
    _fresh(monkeypatch)
    first = mpc.CEC(sc)
    _fresh(monkeypatch)
    again = mpc.CEC(sc)
    assert not first.paths.loaded and again.paths.loaded
    a = sim.simulate(first, sc, seed=5)
    b = sim.simulate(again, sc, seed=5)
    np.testing.assert_array_equal(a.states, b.states)


@pytest.mark.parametrize("damage", ["truncate", "alter", "text"])
def test_a_corrupt_or_altered_field_file_is_computed_again(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(tmp_path))
    sc = _wall_of_discs()
    _fresh(monkeypatch)
    a = path_field(sc, 0.2)
    if damage == "truncate":
        a.path.write_bytes(a.path.read_bytes()[:100])
    elif damage == "text":
        a.path.write_text("not a field\n")
    else:
        with np.load(a.path) as data:
            meta = data["meta"]
        np.savez(a.path, distances=a.distances + np.float32(1.0), meta=meta)
    _fresh(monkeypatch)
    with pytest.warns(RuntimeWarning, match="computing it again") as caught:
        b = path_field(sc, 0.2)
    assert not b.loaded and np.array_equal(a.distances, b.distances)
    assert not any("pickle" in str(w.message) for w in caught)
    _fresh(monkeypatch)
    assert path_field(sc, 0.2).loaded  # the file was written again


def test_an_unusable_cache_folder_warns_and_the_field_is_kept_in_memory(tmp_path, monkeypatch):
    afile = tmp_path / "afile"
    afile.write_text("")
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(afile / "cache"))
    _fresh(monkeypatch)
    with pytest.warns(RuntimeWarning, match="cannot be written"):
        f = path_field(_wall_of_discs(), 0.2)
    assert f.path is None and not f.loaded and np.all(np.isfinite(f.distances))
    # an explicit cache_dir that cannot be a folder is an error naming it
    _fresh(monkeypatch)
    with pytest.raises(ValueError, match="cache_dir"):
        path_field(_wall_of_discs(), 0.2, cache_dir=afile)
    with pytest.raises(TypeError, match="cache"):
        path_field(_wall_of_discs(), 0.2, cache=1)


def test_without_the_cache_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.setenv("SAFE_TRACKING_CACHE_DIR", str(tmp_path))
    _fresh(monkeypatch)
    f = path_field(_wall_of_discs(), 0.2, cache=False)
    assert f.path is None and list(tmp_path.iterdir()) == []


def test_the_cache_folder_keeps_the_most_recently_used_files(tmp_path, monkeypatch):
    monkeypatch.setattr("mpc.field.CACHE_FILES", 2)
    _fresh(monkeypatch)
    sc = _wall_of_discs()
    files = [path_field(sc, c, cache_dir=tmp_path).path for c in (0.20, 0.21, 0.22)]
    assert sorted(p.name for p in tmp_path.glob("field-*.npz")) == sorted(p.name for p in files[1:])


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10_000), clearance=st.floats(0.05, 0.4))
def test_a_loaded_field_is_the_computed_one_on_random_scenarios(seed, clearance):
    """On the scenarios users bring (random_scenario), the field saved and loaded again is
    the one computed without the cache, to the bit, and gives the same targets."""
    import tempfile

    sc = sim.random_scenario(seed)
    with tempfile.TemporaryDirectory() as folder:
        mpc.field._MEMO.clear()
        computed = path_field(sc, clearance, cache=False)
        mpc.field._MEMO.clear()
        saved = path_field(sc, clearance, cache_dir=folder)
        mpc.field._MEMO.clear()
        loaded = path_field(sc, clearance, cache_dir=folder)
    assert not saved.loaded and loaded.loaded and saved.path == loaded.path
    assert np.array_equal(computed.distances, loaded.distances)
    rng = np.random.default_rng(seed)
    xmin, xmax, ymin, ymax = sc.bounds
    nominal = rng.uniform([xmin, ymin], [xmax, ymax], (9, 2))
    refs = computed.references[computed.indices(0, 9)]
    np.testing.assert_array_equal(
        computed.targets(0, nominal, refs, 0.5), loaded.targets(0, nominal, refs, 0.5)
    )
