"""The later back-offs capped in a gap that m_1 leaves open (``gap_backoff``)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpc
import sim
from mpc.linearize import gap_margins, scene_gaps
from sim.geometry import clearance, distances, point_distances

BOX = (-2.0, 2.0, -1.5, 1.5)
# two discs with a 0.45 m gap between their edges, centred on the x axis
PAIR = np.array([[-0.55, 0.0, 0.3], [0.55, 0.0, 0.35]])
GAP = 1.1 - 0.3 - 0.35
MARGINS = np.array([0.2, 0.3, 0.35, 0.4, 0.4])


def _clearances(points, discs=PAIR, box=BOX):
    """Signed distances of ``points`` (N, 2) to the four walls, then each disc's edge."""
    p = np.asarray(points, dtype=float)
    d = [[np.hypot(x - cx, y - cy) - r for cx, cy, r in discs] for x, y in p]
    xmin, xmax, ymin, ymax = box
    walls = np.column_stack([p[:, 0] - xmin, xmax - p[:, 0], p[:, 1] - ymin, ymax - p[:, 1]])
    return np.hstack([walls, np.array(d)])


def test_distances_are_point_distances_for_a_batch():
    points = np.array([[0.1, -0.2], [1.9, 1.4], [-0.55, 0.0]])
    batch = distances(points, BOX, PAIR)
    for p, row in zip(points, batch):
        np.testing.assert_allclose(
            row, point_distances(*p, BOX, np.ascontiguousarray(PAIR.T)), atol=1e-15
        )
    np.testing.assert_allclose(batch, _clearances(points), atol=1e-15)
    np.testing.assert_allclose(batch.min(axis=1), clearance(points, BOX, PAIR))


def test_scene_gaps_lists_every_pair_and_every_disc_with_every_wall():
    gaps = scene_gaps(PAIR, BOX)
    assert len(gaps.width) == 1 + 2 * 4
    assert gaps.a[0] == 4 and gaps.b[0] == 5 and gaps.width[0] == pytest.approx(GAP)
    # disc 1 (x = 0.55, r = 0.35; column 5) and the wall x_max = 2 (column 1): 1.1 m of room
    k = np.flatnonzero((gaps.a == 5) & (gaps.b == 1))[0]
    assert gaps.width[k] == pytest.approx(2.0 - 0.55 - 0.35)


def test_a_gap_open_to_m1_and_closed_to_m_t_is_capped_where_the_plan_is_in_it():
    middle = np.tile([-0.025, 0.0], (5, 1))  # the middle of the gap
    sides = gap_margins(_clearances(middle), _clearances(middle), MARGINS, scene_gaps(PAIR, BOX))
    cap = GAP / 2  # 0.225 > m_1 = 0.2
    np.testing.assert_allclose(sides[0], MARGINS[0])  # the executed step keeps m_1
    np.testing.assert_allclose(sides[1:, 4:], cap)  # both discs, the later steps
    np.testing.assert_allclose(sides[:, :4], np.tile(MARGINS[:, None], 4))  # the walls keep theirs
    # the middle keeps the cap from both discs: the plan can go through
    assert np.all(_clearances(middle)[1:, 4:] >= sides[1:, 4:] - 1e-12)


def test_closed_wide_or_distant_gaps_keep_their_back_offs():
    gaps = scene_gaps(PAIR, BOX)
    middle = np.tile([-0.025, 0.0], (5, 1))
    here = _clearances(middle)
    assert gap_margins(here, here, np.full(5, 0.25), gaps) is None  # 2 m_1 > 0.45: closed
    assert gap_margins(here, here, np.full(5, 0.1), gaps) is None  # 2 m_t < 0.45: open
    far = np.tile([0.0, 1.2], (5, 1))  # above the pair, within m_t of neither disc's gap
    assert gap_margins(_clearances(far), _clearances(far), MARGINS * 0.5 + 0.1, gaps) is None
    # the reference in the gap is enough, the nominal elsewhere
    sides = gap_margins(_clearances(far), here, MARGINS, gaps)
    np.testing.assert_allclose(sides[1:, 4:], GAP / 2)


def test_a_disc_and_a_wall():
    disc = np.array([[0.0, 0.9, 0.2]])  # 0.4 m of room under the wall y_max = 1.5
    gaps = scene_gaps(disc, BOX)
    between = np.tile([0.0, 1.3], (4, 1))
    m = np.array([0.15, 0.25, 0.3, 0.3])
    sides = gap_margins(_clearances(between, disc), _clearances(between, disc), m, gaps)
    np.testing.assert_allclose(sides[1:, 4], 0.2)  # the disc
    np.testing.assert_allclose(sides[1:, 3], 0.2)  # the wall y_max
    np.testing.assert_allclose(sides[1:, :3], np.tile(m[1:, None], 3))  # the other walls


@settings(max_examples=40, deadline=None)
@given(
    discs=st.lists(
        st.tuples(st.floats(-1.8, 1.8), st.floats(-1.3, 1.3), st.floats(0.05, 0.5)),
        min_size=1,
        max_size=5,
    ),
    points=st.lists(st.tuples(st.floats(-2, 2), st.floats(-1.5, 1.5)), min_size=4, max_size=4),
    first=st.floats(0.02, 0.4),
    growth=st.floats(0.0, 0.5),
)
def test_side_back_offs_lie_between_m1_and_m_t_and_a_cap_leaves_the_middle_room(
    discs, points, first, growth
):
    discs = np.array(discs)
    m = first + growth * np.sqrt(np.arange(4.0))
    gaps = scene_gaps(discs, BOX)
    sides = gap_margins(_clearances(points, discs), _clearances(points, discs), m, gaps)
    if sides is None:
        return
    assert sides.shape == (4, len(discs) + 4)
    np.testing.assert_array_equal(sides[0], m[0])
    assert np.all(sides >= m[0]) and np.all(sides <= m[:, None])
    # a side below its m_t bounds a gap wide enough for the capped back-offs of both sides
    n = len(discs)
    for t, s in zip(*np.nonzero(sides < m[:, None])):
        widths = [
            w
            for a, b, w in zip(gaps.a, gaps.b, gaps.width)
            if s in (a, b) and 2 * m[0] <= w < 2 * m[t]
        ]
        assert widths and sides[t, s] >= m[0] and sides[t, s] <= max(widths) / 2 + 1e-12
        assert s < 4 + n


def _qp_bounds(qp):
    return qp.lower.copy(), qp.upper.copy()


def test_the_box_rows_are_restored_when_the_nominal_leaves_the_gap():
    sc = sim.make_scenario("random-13")
    ctrl = mpc.CEC(sc, gap_backoff=True, halfspace_guide=True, gap_hull=True)
    qp = ctrl.qp
    assert qp.gap_backoff and qp._gaps is not None
    fresh = mpc.CEC(sc, gap_backoff=True, halfspace_guide=True, gap_hull=True).qp
    N = qp.horizon
    # a nominal and reference along the top wall next to obstacle 1 (its gap to the
    # wall is open to m_1 and closed to the later back-offs)
    c, r = sc.obstacles[1, :2], sc.obstacles[1, 2]
    y = (c[1] + r + sc.bounds[3]) / 2
    along = np.column_stack([np.linspace(c[0] - 0.3, c[0] + 0.3, N + 1), np.full(N + 1, y)])
    states = np.column_stack([along, np.zeros(N + 1)])
    controls = np.tile([0.3, 0.0], (N, 1))
    qp.set_margins(ctrl.margins)
    qp.update(states[0], states, controls, states[1:])
    capped = _qp_bounds(qp)
    # far from every gap: the same bounds as a QP that never saw the gap
    away = states.copy()
    away[:, :2] = [0.0, 0.0]
    # (a step's second SQP iteration updates again without setting the margins)
    qp.update(away[0], away, controls, away[1:])
    fresh.set_margins(ctrl.margins)
    fresh.update(away[0], away, controls, away[1:])
    assert not np.array_equal(capped[0], _qp_bounds(fresh)[0]) or not np.array_equal(
        capped[1], _qp_bounds(fresh)[1]
    )
    for a, b in zip(_qp_bounds(qp), _qp_bounds(fresh)):
        np.testing.assert_array_equal(a, b)


def test_setting_validated_default_chosen_and_in_the_identity_only_when_on():
    assert mpc.CECSettings().gap_backoff is None  # (chosen per scenario: mpc.horizon)
    assert mpc.CECSettings(gap_backoff=True).sqp.gap_backoff is True
    with pytest.raises(TypeError, match="gap_backoff"):
        mpc.CECSettings(gap_backoff=1)
    scenario = sim.make_scenario("random-13")
    assert "gap_backoff" not in mpc.CEC(scenario, horizon=9, gap_backoff=False).identity()
    assert mpc.CEC(scenario, gap_backoff=True).identity()["gap_backoff"] is True
    # off where no gap can be capped (one small disc in a wide box), and with moving obstacles
    alone = sim.course().replace(obstacles=np.array([[0.0, 0.0, 0.1]]), name="alone")
    assert not mpc.CEC(alone, gap_backoff=True).qp.gap_backoff
    assert not mpc.CEC(sim.make_scenario("crossing"), gap_backoff=True).qp.gap_backoff


def test_the_plan_enters_the_gap_of_random_22_instead_of_waiting_at_its_mouth():
    """The reference runs through a 0.43 m gap between two discs, open to m_1 = 0.2 m and
    closed to the later back-offs (0.3-0.42 m): the plan waited at its mouth for 28 steps;
    with the cap it passes (the path field, on by default, also ends that wait: off here,
    the cap alone is tested; so do today's later back-offs, 2.0 where the plan moves:
    2.5 everywhere here)."""
    sc = sim.make_scenario("random-22")
    closing = {"backoff": 2.5, "turn_backoff": None, "path_field": False, "horizon": 9}
    base = sim.simulate(mpc.CEC(sc, gap_backoff=False, **closing), sc, seed=0)
    capped = mpc.CEC(sc, gap_backoff=True, **closing)
    res = sim.simulate(capped, sc, seed=0)
    assert base.stalled_steps > 10
    assert res.collisions == 0 and res.stalled_steps == 0
    assert res.error_trans < 0.3 * base.error_trans
