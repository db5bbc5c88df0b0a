"""The guided half-spaces (``halfspace_guide``, ``guide_reach``): geometry, settings, runs."""

from __future__ import annotations

import importlib
import warnings
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mpc
import sim
from mpc.linearize import guided_normals, halfspaces

linearize = importlib.import_module(
    "mpc.linearize"
)  # the module (mpc.linearize is also a function)

OBSTACLE = np.array([[0.0, 0.0, 0.3]])


def _stalled_case(n_steps: int = 6):
    """A nominal stopped on top of the obstacle while the reference runs down through it."""
    margins = np.full(n_steps, 0.2)
    rho = 0.3 + 0.2
    positions = np.tile([0.001, rho], (n_steps, 1))
    y = np.linspace(rho - 0.1, -rho - 0.3, n_steps)
    references = np.column_stack([np.zeros(n_steps), y, np.full(n_steps, -np.pi / 2)])
    normals, _ = halfspaces(positions, OBSTACLE)
    return positions, references, margins, normals


def test_guided_normals_lead_round_one_side():
    positions, references, margins, normals = _stalled_case()
    out = guided_normals(positions, references, OBSTACLE, margins, normals)
    assert out.shape == normals.shape
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0)
    np.testing.assert_array_equal(out[0], normals[0])  # the executed step keeps its own
    inside = np.hypot(references[:, 0], references[:, 1]) < 0.5
    changed = np.abs(out - normals).sum(-1)[:, 0] > 1e-9
    assert changed[1:].any() and not changed[~inside].any()
    # every guided normal turns to the same side (here x < 0 or x > 0, not both)
    sides = np.sign(out[changed, 0, 0])
    assert len(set(sides.tolist())) == 1
    # a normal's half-space holds no point of the disc: n.(p - c) >= r fails inside it
    angles = np.linspace(0, 2 * np.pi, 64)
    disc = 0.3 * np.column_stack([np.cos(angles), np.sin(angles)])
    assert np.all(disc @ out[:, 0].T <= 0.3 + 1e-12)


def test_guided_normals_reach_bounds_the_lead():
    positions, references, margins, normals = _stalled_case()
    free = guided_normals(positions, references, OBSTACLE, margins, normals)
    near = guided_normals(positions, references, OBSTACLE, margins, normals, reach=0.05)
    # the nominal sits at the top (along-track -rho along the downward passage): a short
    # reach keeps the guide near the top, so its normal points further up
    assert np.all(near[1:, 0, 1] >= free[1:, 0, 1] - 1e-12)


def test_guided_normals_leave_clear_references_alone():
    positions, references, margins, normals = _stalled_case()
    far = references.copy()
    far[:, 0] += 3.0
    shifted = positions + np.array([3.0, 0.0])
    out = guided_normals(shifted, far, OBSTACLE, margins, normals)
    np.testing.assert_array_equal(out, normals)


def _wall_room(bounds, centers, u):
    """Per row, the distance from centers[i] along u[i] to the box."""
    xmin, xmax, ymin, ymax = bounds
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(u[:, 0] > 0, (xmax - centers[:, 0]) / u[:, 0], np.inf)
        tx = np.where(u[:, 0] < 0, (xmin - centers[:, 0]) / u[:, 0], tx)
        ty = np.where(u[:, 1] > 0, (ymax - centers[:, 1]) / u[:, 1], np.inf)
        ty = np.where(u[:, 1] < 0, (ymin - centers[:, 1]) / u[:, 1], ty)
    return np.minimum(tx, ty)


def _guided_normals_vectorised(
    positions, references, obstacles, margins, normals, reach, bounds=None
):
    """guided_normals as its docstring states it, over every (step, obstacle) at once:
    the oracle of the scalar implementation."""
    centers = obstacles[:, :2]
    rho = obstacles[None, :, 2] + margins[:, None]
    e = references[:, None, :2] - centers[None]
    inside = np.einsum("tjk,tjk->tj", e, e) < rho**2
    inside[0] = False
    if not inside.any():
        return normals
    n_steps = len(references)
    first = np.argmax(inside, axis=0)
    last = n_steps - 1 - np.argmax(inside[::-1], axis=0)
    chord = references[last, :2] - references[first, :2]
    length = np.hypot(chord[:, 0], chord[:, 1])
    short = length < 1e-9
    heading = references[first, 2]
    chord[short] = np.column_stack([np.cos(heading), np.sin(heading)])[short]
    d = chord / np.hypot(chord[:, 0], chord[:, 1])[:, None]
    perp = np.column_stack([-d[:, 1], d[:, 0]])
    nominal = positions[:, None, :] - centers[None]
    a = np.einsum("jk,tjk->tj", d, e)
    if reach is not None:
        a = np.minimum(a, np.einsum("jk,tjk->tj", d, nominal) + reach)
    side = np.sign(np.where(inside, np.einsum("jk,tjk->tj", perp, nominal), 0.0).sum(axis=0))
    side[side == 0] = 1.0
    skip = np.zeros(len(obstacles), dtype=bool)
    if bounds is not None:  # a side closed by a wall gives way; both closed: no guide
        widest = obstacles[:, 2] + 2.0 * np.where(inside, margins[:, None], -np.inf).max(axis=0)
        here = _wall_room(bounds, centers, side[:, None] * perp) < widest
        there = _wall_room(bounds, centers, -side[:, None] * perp) < widest
        skip = here & there
        side = np.where(here & ~there, -side, side)
    ratio = np.clip(a / rho, -1.0, 1.0)
    across = side * np.sqrt(1.0 - ratio**2)
    guide = ratio[..., None] * d[None] + across[..., None] * perp[None]
    use = inside & (np.einsum("tjk,tjk->tj", guide, e) > np.einsum("tjk,tjk->tj", normals, e))
    use &= ~skip[None, :]
    out = normals.copy()
    out[use] = guide[use]
    return out


_coords = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=80, deadline=None)
@given(
    n_steps=st.integers(2, 12),
    n_obstacles=st.integers(1, 8),
    data=st.data(),
    reach=st.one_of(st.none(), st.floats(0.01, 1.0)),
)
def test_guided_normals_equal_their_vectorised_statement(n_steps, n_obstacles, data, reach):
    """The scalar implementation gives the vectorised statement's normals, bit for bit,
    on random windows (references crossing discs, on their back-off circles, all on one
    point; nominals anywhere; few and many (step, obstacle) pairs)."""
    floats = lambda *shape: np.array(  # noqa: E731
        data.draw(st.lists(_coords, min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))
    ).reshape(shape)
    obstacles = np.column_stack([floats(n_obstacles, 2), 0.1 + np.abs(floats(n_obstacles)) / 4])
    positions = floats(n_steps, 2)
    references = np.column_stack([floats(n_steps, 2), floats(n_steps) * 2])
    margins = 0.05 + np.abs(floats(n_steps)) / 4
    if data.draw(st.booleans()):  # references on obstacle 0's back-off circles: the boundary
        angles = floats(n_steps) * 2
        rho = obstacles[0, 2] + margins
        references[:, 0] = obstacles[0, 0] + rho * np.cos(angles)
        references[:, 1] = obstacles[0, 1] + rho * np.sin(angles)
    if data.draw(st.booleans()):  # every reference on one point: the heading's branch
        references[:, :2] = references[0, :2]
    bounds = None
    if data.draw(st.booleans()):  # walls near obstacle 0: one side closed, or both
        room = [data.draw(st.floats(0.1, 2.0)) for _ in range(4)]
        cx, cy = obstacles[0, :2]
        bounds = (cx - room[0], cx + room[1], cy - room[2], cy + room[3])
    normals, _ = halfspaces(positions, obstacles)
    want = _guided_normals_vectorised(
        positions, references, obstacles, margins, normals, reach, bounds
    )
    for pairs in (0, 10**9):  # the inside test with numpy, then one pair at a time
        with mock.patch.object(linearize, "_SCALAR_PAIRS", pairs):
            got = guided_normals(positions, references, obstacles, margins, normals, reach, bounds)
        np.testing.assert_array_equal(got, want)


def test_settings_validated_and_default_on():
    s = mpc.CECSettings()
    assert s.halfspace_guide is True and s.guide_reach == 0.25
    assert s.sqp.halfspace_guide is True
    assert mpc.CECSettings(halfspace_guide=True, guide_reach=1.0).guide_reach == 1.0
    with pytest.raises(TypeError, match="halfspace_guide"):
        mpc.CECSettings(halfspace_guide="yes")
    for bad in (0, -1, float("nan"), "a"):
        with pytest.raises(ValueError, match="guide_reach"):
            mpc.CECSettings(guide_reach=bad)


def test_guide_tracks_the_circle_better_and_safely():
    scenario = sim.make_scenario("circle")
    # without the guide the plan stops at the tangent line of each obstacle on the circle
    unguided = sim.simulate(mpc.CEC(scenario, halfspace_guide=False), scenario, seed=0)
    guided = sim.simulate(mpc.CEC(scenario), scenario, seed=0)
    assert guided.collisions == 0 and guided.stalled_steps == 0
    assert guided.error_trans < 0.9 * unguided.error_trans


def test_identity_unchanged_while_the_guide_is_off():
    scenario = sim.make_scenario("circle")
    off = mpc.CEC(scenario, halfspace_guide=False).identity()
    assert "halfspace_guide" not in off and "guide_reach" not in off
    on = mpc.CEC(scenario).identity()
    assert on["halfspace_guide"] is True and on["guide_reach"] == 0.25


@pytest.mark.parametrize("name", ["circle", "course", "random-5"])
def test_the_guide_is_skipped_only_at_steps_where_it_would_change_nothing(name):
    """At every step of a run whose table says the guide cannot apply (no reference of
    steps 2 ... N in a back-off disc at the largest back-off), guided_normals of that
    step's QP returns the nominal's normals unchanged; the others run it."""
    sc = sim.make_scenario(name)
    sc = sc.replace(steps=min(sc.steps, 120))
    ctrl = mpc.CEC(sc, halfspace_guide=True)
    x = sc.x0.copy()
    rng = np.random.default_rng(0)
    skipped = applied = 0
    for k in range(sc.steps):
        u = ctrl(k, x)
        qp = ctrl.qp
        if not qp.guide_applies:
            skipped += 1
            tangents, _ = halfspaces(qp.nominal_states[1:, :2], qp.obstacles, fallback=x[:2])
            guided = guided_normals(
                qp.nominal_states[1:, :2],
                qp.references,
                qp.obstacles,
                qp.margins,
                tangents,
                qp.guide_reach,
            )
            assert guided is tangents, k
        else:
            applied += 1
        x = sim.step(x, u, sc.dt, rng.standard_normal(3) * np.asarray(sc.noise_std))
    assert skipped > 0 and applied > 0


def test_the_hull_is_left_out_where_no_gap_can_close():
    """course's two discs are 5 m apart: no back-off the run can take closes their gap,
    so its QP has no hull; random-8's pair can close, so its QP keeps it."""
    assert mpc.CEC(sim.make_scenario("course"), gap_hull=True).qp.gap_hull is False
    assert mpc.CEC(sim.make_scenario("random-8"), gap_hull=True).qp.gap_hull is True
    assert mpc.CEC(sim.make_scenario("course"), gap_hull=True).gap_hull is True  # the setting


def test_the_guide_keeps_clear_of_the_wall_on_random_15_seed_101585():
    """The guide's one certification collision (1 of 2,000 runs, before it knew the
    walls): with the doubled
    noise the reference runs through obstacle 0, the guide takes the nominal's side, the
    one towards the wall, and there the later steps' back-offs (0.85 m each) close the
    1.47 m between the disc and the wall; the plan turns in place 0.7 m from the wall for
    eight steps and the noise pushed the robot 60 mm through it. Without the guide the
    run keeps 0.14 m; with the walls' test (the other side) 0.33 m."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        sc = sim.make_scenario("random-15")
    guided = sim.simulate(mpc.CEC(sc, halfspace_guide=True, gap_hull=True), sc, seed=101585)
    assert guided.collisions == 0 and guided.min_clearance > 0.2


def test_a_side_closed_by_a_wall_gives_way_to_the_other():
    """The stalled case (nominal on top, reference running down through the disc, back-off
    0.2 m) with a wall to the left: the guide goes round the nominal's side, the left,
    until the wall closes it (room from the centre under r + 2 max m_t = 0.7 m), then
    round the right; with both sides closed it leaves the nominal's normals."""
    positions, references, margins, normals = _stalled_case()
    positions = positions - np.array([0.002, 0.0])  # the nominal a hair to the left: side x < 0
    normals, _ = halfspaces(positions, OBSTACLE)
    free = guided_normals(positions, references, OBSTACLE, margins, normals)
    changed = np.abs(free - normals).sum(-1)[:, 0] > 1e-9
    assert changed.any() and np.all(free[changed, 0, 0] < 0)  # round the left
    # r + 2 max m = 0.7: a wall 0.65 m to the left closes that side, the right is open
    left_closed = guided_normals(
        positions, references, OBSTACLE, margins, normals, bounds=(-0.65, 3.0, -3.0, 3.0)
    )
    changed = np.abs(left_closed - normals).sum(-1)[:, 0] > 1e-9
    assert changed.any() and np.all(left_closed[changed, 0, 0] > 0)  # round the right
    # a wall 0.75 m away leaves it open
    open_wall = guided_normals(
        positions, references, OBSTACLE, margins, normals, bounds=(-0.75, 3.0, -3.0, 3.0)
    )
    np.testing.assert_array_equal(open_wall, free)
    # both sides closed: the nominal's normals
    both = guided_normals(
        positions, references, OBSTACLE, margins, normals, bounds=(-0.65, 0.65, -3.0, 3.0)
    )
    np.testing.assert_array_equal(both, normals)


def test_the_unguided_cec_keeps_clear_of_the_wall_on_random_15_seed_101585():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        sc = sim.make_scenario("random-15")
    res = sim.simulate(mpc.CEC(sc, halfspace_guide=False, gap_hull=False), sc, seed=101585)
    assert res.collisions == 0 and res.min_clearance > 0.1  # 0.144 m measured
