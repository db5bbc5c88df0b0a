"""The common tangent of a pair of obstacles with a closed gap (``gap_hull``)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import mpc
import sim
from mpc.linearize import halfspaces, hull_normals, obstacle_pairs

# two discs 0.6 m apart (centres), radii 0.2 and 0.3: a 0.1 m gap, closed by 0.1 m back-offs
PAIR = np.array([[0.0, 0.0, 0.2], [0.6, 0.0, 0.3]])


def _in_front(n_steps: int = 5, margin: float = 0.1):
    """A nominal stopped above the gap, in the corner of the two tangents."""
    positions = np.tile([0.3, 0.45], (n_steps, 1))
    margins = np.full(n_steps, margin)
    normals, _ = halfspaces(positions, PAIR)
    return positions, margins, normals


def _circle(c, r, k=64):
    a = np.linspace(0, 2 * np.pi, k)
    return np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)])


def test_hull_normals_take_the_common_tangent():
    positions, margins, normals = _in_front()
    out = hull_normals(positions, PAIR, margins, normals)
    np.testing.assert_array_equal(out[0], normals[0])  # the executed step keeps its own
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0)
    # both obstacles share one normal, pointing up (the nominal's side)
    np.testing.assert_allclose(out[1:, 0], out[1:, 1])
    assert np.all(out[1:, 0, 1] > 0.9)
    # the two rows are one line, tangent to both back-off discs, holding neither disc
    n = out[1]
    offsets = n[:, 0] * PAIR[:, 0] + n[:, 1] * PAIR[:, 1] + PAIR[:, 2]
    np.testing.assert_allclose(offsets[0], offsets[1])
    for j in range(2):
        assert np.all(_circle(PAIR[j, :2], PAIR[j, 2]) @ n[j] <= offsets[j] + 1e-12)


def test_hull_normals_leave_open_gaps_and_other_positions_alone():
    positions, margins, normals = _in_front(margin=0.01)  # 0.1 m gap, 0.02 m back-offs
    np.testing.assert_array_equal(hull_normals(positions, PAIR, margins, normals), normals)
    beside = np.tile([-0.6, 0.0], (5, 1))  # beside the pair, not in front of the gap
    normals, _ = halfspaces(beside, PAIR)
    out = hull_normals(beside, PAIR, np.full(5, 0.1), normals)
    np.testing.assert_array_equal(out, normals)
    one = PAIR[:1]
    normals, _ = halfspaces(positions, one)
    np.testing.assert_array_equal(hull_normals(positions, one, margins, normals), normals)


def test_setting_validated_default_on_and_in_the_identity_only_when_on():
    assert mpc.CECSettings().gap_hull is True
    assert mpc.CECSettings(gap_hull=False).sqp.gap_hull is False
    with pytest.raises(TypeError, match="gap_hull"):
        mpc.CECSettings(gap_hull=1)
    scenario = sim.make_scenario("circle")
    assert mpc.CEC(scenario).identity()["gap_hull"] is True
    assert "gap_hull" not in mpc.CEC(scenario, gap_hull=False).identity()


def test_gap_hull_removes_the_corner_stall_of_random_8():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        scenario = sim.make_scenario("random-8")
    # the path field and the horizon choice (on by default) end this stall too: off here,
    # the hull alone at horizon 9
    off = dict(path_field=False, horizon=9)
    guided = sim.simulate(mpc.CEC(scenario, gap_hull=False, **off), scenario, seed=0)
    hull = sim.simulate(mpc.CEC(scenario, **off), scenario, seed=0)
    assert guided.stalled_steps > 0
    assert hull.collisions == 0 and hull.stalled_steps == 0
    assert hull.error_trans < 0.5 * guided.error_trans


def test_the_precomputed_pairs_give_the_same_normals():
    positions, margins, normals = _in_front(margin=0.1)
    three = np.vstack([PAIR, [[3.0, 3.0, 0.2]]])
    normals3, _ = halfspaces(positions, three)
    for discs, base in ((PAIR, normals), (three, normals3)):
        alone = hull_normals(positions, discs, margins, base)
        kept = hull_normals(positions, discs, margins, base, obstacle_pairs(discs))
        np.testing.assert_array_equal(alone, kept)
    assert not np.array_equal(hull_normals(positions, PAIR, margins, normals), normals)
