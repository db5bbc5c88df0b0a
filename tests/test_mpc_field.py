"""The path field (mpc.field, CECSettings.path_field): distances, targets, the CEC with it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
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
    if below and d[0] > straight + 0.5:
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
    assert mpc.CEC(sc).paths is not None  # on by default
    assert mpc.CEC(sc, path_field=False).paths is None


def test_the_field_ends_the_stall_behind_a_row_of_discs():
    """random-22: the default waits in front of discs whose back-offs close the gaps
    (5 of 5 runs stall, error_trans 80); with the field it goes round (17)."""
    sc = sim.make_scenario("random-22")
    base = sim.simulate(mpc.CEC(sc, path_field=False), sc, seed=0)
    with_field = sim.simulate(mpc.CEC(sc, path_field=True), sc, seed=0)
    assert with_field.collisions == 0
    assert with_field.stalled_steps == 0 < base.stalled_steps
    assert with_field.error_trans < 0.5 * base.error_trans
