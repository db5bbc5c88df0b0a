"""Linearisation of the unicycle about a nominal trajectory, and the obstacles' half-spaces.

What one SQP iteration of :class:`mpc.CEC` is built from: the affine model of the Euler
step (:func:`linearize`), the tangent half-spaces that keep a predicted position out of
each circular obstacle (:func:`halfspaces`) and the reference headings unwrapped along the
horizon (:func:`unwrap_headings`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.geometry import distances
from sim.model import jacobians

__all__ = [
    "HULL_PAIR_REACH",
    "ObstaclePairs",
    "SceneGaps",
    "closed_pairs",
    "gap_margins",
    "guided_normals",
    "halfspace_offsets",
    "halfspaces",
    "hull_normals",
    "linearize",
    "obstacle_pairs",
    "scene_gaps",
    "unwrap_headings",
]


#: A nominal position closer than this (m) to an obstacle's centre has no direction from
#: it; :func:`halfspaces` then uses the fallback direction.
_ON_CENTRE = 1e-9


def linearize(
    states: ArrayLike, controls: ArrayLike, dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Linearise the Euler unicycle about nominal states and controls.

    ``step(x, u) ≈ A x + B u + c`` near (x̄, ū), with the heading left unwrapped, so the
    affine model is exact in u for a fixed x̄ and first-order accurate in x.

    Parameters
    ----------
    states : array_like, shape (N, 3)
        Nominal states x̄_t.
    controls : array_like, shape (N, 2)
        Nominal controls ū_t.
    dt : float
        Time step.

    Returns
    -------
    A : ndarray, shape (N, 3, 3)
    B : ndarray, shape (N, 3, 2)
    c : ndarray, shape (N, 3)
        ``c_t = f(x̄_t, ū_t) − A_t x̄_t − B_t ū_t`` with f the unwrapped Euler step.
    """
    states = np.asarray(states, dtype=float)
    controls = np.asarray(controls, dtype=float)
    A, B = jacobians(states, controls, dt)
    # f(x̄, ū) − A x̄ − B ū, worked out: only the heading column of A contributes.
    theta, v = states[:, 2], controls[:, 0]
    c = np.zeros((len(states), 3))
    c[:, 0] = dt * v * np.sin(theta) * theta
    c[:, 1] = -dt * v * np.cos(theta) * theta
    return A, B, c


def halfspaces(
    positions: ArrayLike,
    obstacles: ArrayLike,
    fallback: ArrayLike | None = None,
    out: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tangent half-spaces that keep a position out of circular obstacles.

    For obstacle j (centre c_j, radius r_j) and nominal position p̄_t the half-space is
    ``n_tjᵀ p >= n_tjᵀ c_j + r_j`` with ``n_tj = (p̄_t − c_j) / ‖p̄_t − c_j‖``: it contains
    no point of the disc, and its boundary touches the circle at the point nearest p̄_t.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Nominal positions p̄_t.
    obstacles : array_like, shape (n, 3) or (N, n, 3)
        Circles (x, y, radius); with a leading axis, the circles at each position's step
        (moving obstacles: row t is where they are when p̄_t is reached).
    fallback : array_like, shape (2,), optional
        A position whose direction from the centre is used where p̄_t sits on a centre
        (the direction is then undefined); the x axis if it sits there too.
    out : (normals, offsets, distances), optional
        Float arrays of shapes (N, n, 2), (N, n) and (N, n) written in place (a QP's
        update allocates nothing); the first two are returned.

    Returns
    -------
    normals : ndarray, shape (N, n, 2)
        Unit normals n_tj.
    offsets : ndarray, shape (N, n)
        ``n_tjᵀ c_j + r_j``; add the margin to get the row's lower bound.
    """
    positions = np.asarray(positions, dtype=float)
    obstacles = np.asarray(obstacles, dtype=float)
    centers = obstacles[..., :2]
    if out is None:
        shape = (len(positions), obstacles.shape[-2])
        out = (np.empty((*shape, 2)), np.empty(shape), np.empty(shape))
    diff, offsets, dist = out  # the normals' array holds p̄_t − c_j first
    np.subtract(positions[:, None, :], centers, out=diff)
    np.hypot(diff[..., 0], diff[..., 1], out=dist)
    if dist.min(initial=np.inf) < _ON_CENTRE:  # (faster than .any() on a mask)
        degenerate = dist < _ON_CENTRE
        direction = np.broadcast_to(np.array([1.0, 0.0]), centers.shape).copy()
        if fallback is not None:
            alt = np.asarray(fallback, dtype=float) - centers
            alt_norm = np.linalg.norm(alt, axis=-1)
            ok = alt_norm >= _ON_CENTRE
            direction[ok] = alt[ok] / alt_norm[ok, None]
        diff[...] = np.where(degenerate[..., None], np.broadcast_to(direction, diff.shape), diff)
        dist[...] = np.where(degenerate, 1.0, dist)
    normals = np.divide(diff, dist[..., None], out=diff)
    return normals, halfspace_offsets(normals, obstacles, out=offsets)


def halfspace_offsets(
    normals: ArrayLike, obstacles: ArrayLike, out: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """``n_tjᵀ c_j + r_j``, the offset of the half-space of unit normal ``normals`` (N, n, 2)
    tangent to each disc of ``obstacles`` ((n, 3), or (N, n, 3) per step): add the margin
    to get the row's lower bound. ``out`` (N, n), if given, is written in place."""
    normals = np.asarray(normals, dtype=float)
    obstacles = np.asarray(obstacles, dtype=float)
    # n_x c_x + n_y c_y + r, in this order
    offsets = np.multiply(normals[..., 0], obstacles[..., 0], out=out)
    offsets += normals[..., 1] * obstacles[..., 1]
    offsets += obstacles[..., 2]
    return offsets


def unwrap_headings(heading: float, angles: ArrayLike) -> NDArray[np.float64]:
    """Unwrap ``angles`` along the horizon, the first within π of ``heading``.

    Each angle is moved by a multiple of 2π to lie within π of its predecessor, the first
    one's predecessor being ``heading`` (the measured heading, itself unwrapped or not).
    """
    angles = np.asarray(angles, dtype=float)
    steps = np.empty_like(angles)
    steps[0] = angles[0] - heading
    np.subtract(angles[1:], angles[:-1], out=steps[1:])
    steps = (steps + np.pi) % (2.0 * np.pi) - np.pi
    return heading + np.add.accumulate(steps)  # np.cumsum without its wrapper


def guided_normals(
    positions: ArrayLike,
    references: ArrayLike,
    obstacles: ArrayLike,
    margins: ArrayLike,
    normals: ArrayLike,
    reach: float | None = None,
    bounds: tuple[float, float, float, float] | None = None,
) -> NDArray[np.float64]:
    """Obstacle normals that lead the plan round an obstacle on one side.

    A nominal stopped in front of an obstacle the reference runs through gets the same
    tangent half-plane at every step, and staying at the line is then the QP's optimum
    (``docs/design/tracking-quality.md``). Here, for step t >= 2 and obstacle j whose
    back-off disc (radius ρ_tj = r_j + m_t) holds r_t, a guide point is put on that
    circle beside the reference:

    * the passage's direction d_j runs from the first to the last reference of the
      horizon inside the disc (the reference's heading when there is one), d_j⊥ its left
      normal;
    * the side s_j is the nominal's, the sign of Σ_t d_j⊥ᵀ (p̄_t − c_j) over those steps
      (+1 on a tie), so the shifted plan keeps it from step to step;
    * the along-track coordinate is the reference's, a = d_jᵀ (r_t − c_j), at most the
      nominal's plus ``reach``, and the normal ``n = (a d_j + s_j √(ρ² − a²) d_j⊥) / ρ``
      (a clipped to [−ρ, ρ]).

    With the box ``bounds``, a side whose way between the disc and a wall is closed (the
    room from c_j along s_j d_j⊥ to the box under r_j + 2 max_t m_t, t over those steps: the
    later back-offs of the disc and the wall meet) gives way to the other side, and with
    both closed the obstacle keeps the nominal's normals.

    The guide's normal replaces the nominal's only where it is less in the reference's
    way (nᵀ (r_t − c_j) larger), so a plan already sliding round on the reference's side
    keeps its own (exact) linearisation. Every unit normal gives a half-space that holds
    no point of the disc, so the constraint stays safe whatever the normal; the first
    step, the one executed, keeps the nominal's.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Nominal positions p̄_t.
    references : array_like, shape (N, 3)
        r_t with heading (the direction d_t).
    obstacles : array_like, shape (n, 3)
        Circles (x, y, radius).
    margins : array_like, shape (N,)
        Back-off m_t.
    normals : array_like, shape (N, n, 2)
        The nominal's normals (:func:`halfspaces`), used where no guide applies.
    reach : float, optional
        The guide point's largest lead over the nominal along the passage (m): its
        along-track coordinate is at most the nominal's plus this. None: the reference's.
    bounds : (xmin, xmax, ymin, ymax), optional
        The box whose walls can close a side (None: no walls). Without it the guide took
        the side towards a wall whose gap the back-offs close, and the robot turned in
        place there (random-15, seed 101585).

    Returns
    -------
    ndarray, shape (N, n, 2)
        Unit normals: ``normals``, with the guide's where it is used (a new array); the
        ``normals`` array itself where no guide applies.
    """
    positions = np.asarray(positions, dtype=float)
    references = np.asarray(references, dtype=float)
    obstacles = np.asarray(obstacles, dtype=float)
    normals = np.asarray(normals, dtype=float)
    margins = np.asarray(margins, dtype=float)
    refs, backoff = references.tolist(), margins.tolist()
    hits = _inside_backoff(references, refs, obstacles, margins, backoff)
    if not hits:
        return normals  # unchanged (the same object)
    # the few obstacles hit, in scalar arithmetic (a window holds one or two of them)
    out = normals.copy()
    nominal = positions.tolist()
    for j, steps in hits:
        _guide_obstacle(out, j, steps, nominal, refs, backoff, obstacles[j].tolist(), reach, bounds)
    return out


#: Up to this many (step, obstacle) pairs, :func:`_inside_backoff` tests them one by one
#: in scalar arithmetic (a few microseconds); beyond, with numpy over the (N − 1, n) grid.
_SCALAR_PAIRS = 40


def _inside_backoff(
    references: NDArray[np.float64],
    refs: list[list[float]],
    obstacles: NDArray[np.float64],
    margins: NDArray[np.float64],
    backoff: list[float],
) -> list[tuple[int, list[int]]]:
    """Per obstacle j with a reference r_t, t = 2 ... N, inside its back-off disc
    (‖r_t − c_j‖² < (r_j + m_t)², the same float operations either way): j and those
    steps t (0-based, in order). ``refs`` and ``backoff`` are the lists of ``references``
    and ``margins``."""
    n_steps = len(refs)
    if (n_steps - 1) * len(obstacles) <= _SCALAR_PAIRS:
        hits = []
        for j, (cx, cy, radius) in enumerate(obstacles.tolist()):
            steps = []
            for t in range(1, n_steps):
                ex, ey = refs[t][0] - cx, refs[t][1] - cy
                rho = radius + backoff[t]
                if ex * ex + ey * ey < rho * rho:
                    steps.append(t)
            if steps:
                hits.append((j, steps))
        return hits
    ex = references[1:, 0, None] - obstacles[:, 0]
    ey = references[1:, 1, None] - obstacles[:, 1]
    rho = obstacles[:, 2] + margins[1:, None]
    inside = ex * ex + ey * ey < rho * rho
    hit = np.flatnonzero(inside.any(axis=0))
    return [
        (j, [t for t, held in enumerate(column, start=1) if held])
        for j, column in zip(hit.tolist(), inside[:, hit].T.tolist())
    ]


def _wall_room(
    bounds: tuple[float, float, float, float], cx: float, cy: float, ux: float, uy: float
) -> float:
    """Distance from (cx, cy) along the unit direction (ux, uy) to the box ``bounds``
    (xmin, xmax, ymin, ymax)."""
    xmin, xmax, ymin, ymax = bounds
    tx = (xmax - cx) / ux if ux > 0.0 else (xmin - cx) / ux if ux < 0.0 else math.inf
    ty = (ymax - cy) / uy if uy > 0.0 else (ymin - cy) / uy if uy < 0.0 else math.inf
    return min(tx, ty)


def _guide_obstacle(
    out: NDArray[np.float64],
    j: int,
    steps: list[int],
    nominal: list[list[float]],
    refs: list[list[float]],
    backoff: list[float],
    obstacle: list[float],
    reach: float | None,
    bounds: tuple[float, float, float, float] | None = None,
) -> None:
    """Write into ``out`` (N, n, 2) the guide normals of :func:`guided_normals` for
    obstacle j, at ``steps`` (its references inside its back-off disc, in order), where
    they are less in the reference's way than the nominal's normals already there."""
    cx, cy, radius = obstacle
    own = out[:, j].tolist()  # the nominal's normals of obstacle j
    first, last = refs[steps[0]], refs[steps[-1]]
    chord_x, chord_y = last[0] - first[0], last[1] - first[1]
    length = float(np.hypot(chord_x, chord_y))
    if length < 1e-9:  # one reference inside: its heading
        chord_x, chord_y = float(np.cos(first[2])), float(np.sin(first[2]))
        length = float(np.hypot(chord_x, chord_y))
    dx, dy = chord_x / length, chord_y / length  # d_j; its left normal is (−dy, dx)
    lateral = 0.0  # Σ_t d⊥ᵀ (p̄_t − c), in step order
    for t in steps:
        lateral += -dy * (nominal[t][0] - cx) + dx * (nominal[t][1] - cy)
    side = -1.0 if lateral < 0.0 else 1.0
    if bounds is not None:  # a side whose way between the disc and a wall is closed
        widest = radius + 2.0 * max(backoff[t] for t in steps)
        if _wall_room(bounds, cx, cy, -side * dy, side * dx) < widest:
            if _wall_room(bounds, cx, cy, side * dy, -side * dx) < widest:
                return  # closed both ways: the nominal's normals
            side = -side
    for t in steps:
        ex, ey = refs[t][0] - cx, refs[t][1] - cy
        a = dx * ex + dy * ey
        if reach is not None:  # no further ahead of the nominal than the robot can get
            a = min(a, dx * (nominal[t][0] - cx) + dy * (nominal[t][1] - cy) + reach)
        ratio = min(max(a / (radius + backoff[t]), -1.0), 1.0)
        across = side * math.sqrt(1.0 - ratio * ratio)
        gx, gy = ratio * dx + across * -dy, ratio * dy + across * dx
        own_x, own_y = own[t]
        if gx * ex + gy * ey > own_x * ex + own_y * ey:
            out[t, j] = gx, gy


class ObstaclePairs(NamedTuple):
    """The geometry of the pairs i < j of a set of discs that :func:`hull_normals` needs
    (each array has one entry per pair, in the order of ``np.triu_indices``): indices,
    centres, radii, the centre distance, the radii's sum, whether neither disc is inside
    the other, the unit vector u from c_i to c_j, its left normal, s = (r_i − r_j) /
    ‖c_j − c_i‖ and √(1 − s²) (clipped); ``within`` (m): the pairs whose gap
    ‖c_j − c_i‖ − r_i − r_j is below it, the others left out (inf: every pair)."""

    i: NDArray[np.intp]
    j: NDArray[np.intp]
    ci: NDArray[np.float64]
    cj: NDArray[np.float64]
    ri: NDArray[np.float64]
    rj: NDArray[np.float64]
    dist: NDArray[np.float64]
    radii_sum: NDArray[np.float64]
    apart: NDArray[np.bool_]
    u: NDArray[np.float64]
    perp: NDArray[np.float64]
    s: NDArray[np.float64]
    across: NDArray[np.float64]
    within: float = math.inf


#: The pairs the hull keeps (:func:`obstacle_pairs`' ``within``) are those whose gap is
#: below this many first-step back-offs m_1: 2 m_1 closes a gap; m_1 grows with the spent
#: risk budget (by up to 6 / 4.4 at the default budget and cap), and a wider one recomputes
#: the pairs.
HULL_PAIR_REACH = 4.0


def obstacle_pairs(obstacles: ArrayLike, within: float = math.inf) -> ObstaclePairs:
    """:class:`ObstaclePairs` of the discs ``obstacles`` (n, 3): fixed for static discs.

    With a finite ``within`` (m), only the pairs whose gap is below it, found with a k-d
    tree (:class:`scipy.spatial.cKDTree`), so that many discs (up to
    :data:`sim.scenario.MAX_OBSTACLES`) do not make n²/2 pairs.
    """
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    if math.isfinite(within) and len(obstacles) > 1:
        from scipy.spatial import cKDTree

        reach = 2.0 * float(obstacles[:, 2].max()) + max(float(within), 0.0)
        found = cKDTree(obstacles[:, :2]).query_pairs(reach, output_type="ndarray")
        found = found[np.lexsort((found[:, 1], found[:, 0]))]  # np.triu_indices' order
        i, j = found[:, 0].astype(np.intp), found[:, 1].astype(np.intp)
        gap = np.hypot(*(obstacles[j, :2] - obstacles[i, :2]).T) - obstacles[i, 2] - obstacles[j, 2]
        i, j = i[gap < within], j[gap < within]
    else:
        i, j = np.triu_indices(len(obstacles), 1)
    ci, cj = obstacles[i, :2], obstacles[j, :2]
    ri, rj = obstacles[i, 2], obstacles[j, 2]
    chord = cj - ci  # (P, 2)
    dist = np.hypot(chord[:, 0], chord[:, 1])
    safe = np.where(dist > 0.0, dist, 1.0)
    u = chord / safe[:, None]
    s = (ri - rj) / safe
    return ObstaclePairs(
        i=i,
        j=j,
        ci=ci,
        cj=cj,
        ri=ri,
        rj=rj,
        dist=dist,
        radii_sum=ri + rj,
        apart=dist > np.abs(ri - rj),
        u=u,
        perp=np.stack([-u[:, 1], u[:, 0]], axis=1),
        s=s,
        across=np.sqrt(np.clip(1.0 - s**2, 0.0, 1.0)),
        within=float(within),
    )


def closed_pairs(pairs: ObstaclePairs, first_margin: float) -> NDArray[np.bool_]:
    """Per pair, whether its gap is closed for the executed step's back-off m_1 =
    ``first_margin`` (the later, wider back-offs would close gaps the robot does pass
    through), neither disc inside the other: the pairs :func:`hull_normals` acts on.
    ``pairs`` must hold every pair whose gap is below 2 m_1 (its ``within`` above it)."""
    if not 2.0 * first_margin < pairs.within:
        raise ValueError(
            f"pairs hold the gaps below {pairs.within} m only, not every gap below "
            f"2 first_margin = {2.0 * first_margin} m"
        )
    return (pairs.dist < pairs.radii_sum + 2.0 * first_margin) & pairs.apart


def hull_normals(
    positions: ArrayLike,
    obstacles: ArrayLike,
    margins: ArrayLike,
    normals: ArrayLike,
    pairs: ObstaclePairs | None = None,
) -> NDArray[np.float64]:
    """Normals of the common tangent of two obstacles whose back-offs close the gap.

    Two discs i, j whose back-off discs overlap at step t (‖c_i − c_j‖ < ρ_ti + ρ_tj,
    ρ = r + m_t) leave no way between them, but their two tangent half-spaces at a nominal
    p̄_t in front of the gap meet in a corner: a plan there sees every way out as moving
    away from the reference, and stays (the corner is a fixed point of the
    linearisation, as the tangent line of one obstacle is). Where p̄_t lies in front of
    the straight side of the pair's convex hull (its projection on the outer common
    tangent between the two tangent points, on p̄_t's side of the centre line), both
    obstacles take that tangent's normal ``n = s u + σ √(1 − s²) u⊥`` (u the unit vector
    c_i → c_j, s = (r_i − r_j) / ‖c_j − c_i‖, σ the side), so the plan slides along the
    pair instead. The half-space ``nᵀ p >= nᵀ c_i + ρ_ti = nᵀ c_j + ρ_tj`` holds neither
    disc (it excludes the hull), so each row stays safe; the first step, the one
    executed, keeps the nominal's normals.

    Parameters
    ----------
    positions, obstacles, margins
        As for :func:`guided_normals`.
    normals : array_like, shape (N, n, 2)
        The normals used elsewhere (:func:`halfspaces` or :func:`guided_normals`).
    pairs : ObstaclePairs, optional
        :func:`obstacle_pairs` of ``obstacles``, when the caller keeps it (static discs:
        computed once); else computed here.

    Returns
    -------
    ndarray, shape (N, n, 2)
        Unit normals: ``normals``, with the pair's common tangent's where it applies (a
        new array); the ``normals`` array itself where none does.
    """
    positions = np.asarray(positions, dtype=float)
    normals = np.asarray(normals, dtype=float)
    m = np.asarray(margins, dtype=float)
    if pairs is None or not 2.0 * m[0] < pairs.within:
        pairs = obstacle_pairs(obstacles, HULL_PAIR_REACH * m[0])
    p_idx = np.flatnonzero(closed_pairs(pairs, m[0]))
    if not p_idx.size or len(m) < 2:
        return normals  # unchanged (the same object); the executed step keeps its normals
    u, perp, s = pairs.u[p_idx], pairs.perp[p_idx], pairs.s[p_idx]
    ci, cj = pairs.ci[p_idx], pairs.cj[p_idx]
    ri, rj = pairs.ri[p_idx], pairs.rj[p_idx]
    rest = slice(1, None)  # steps 2 ... N
    rel = positions[rest, None, :] - ci[None, :, :]  # (N - 1, P, 2)
    side = np.where(np.einsum("pk,tpk->tp", perp, rel) >= 0.0, 1.0, -1.0)
    across = side * pairs.across[p_idx][None, :]
    n = s[None, :, None] * u[None, :, :] + across[..., None] * perp[None, :, :]  # (N - 1, P, 2)
    # the tangent points c + ρ n, and where p̄_t projects between them
    rho_i = ri[None, :] + m[rest, None]
    rho_j = rj[None, :] + m[rest, None]
    ti = ci[None, :, :] + rho_i[..., None] * n
    seg = cj[None, :, :] + rho_j[..., None] * n - ti
    along = np.einsum("tpk,tpk->tp", positions[rest, None, :] - ti, seg)
    use = (along >= 0.0) & (along <= np.einsum("tpk,tpk->tp", seg, seg))
    if not use.any():
        return normals
    t_idx, q_idx = np.nonzero(use)
    out = normals.copy()
    out[t_idx + 1, pairs.i[p_idx[q_idx]]] = n[t_idx, q_idx]
    out[t_idx + 1, pairs.j[p_idx[q_idx]]] = n[t_idx, q_idx]
    return out


class SceneGaps(NamedTuple):
    """The gaps of a static scene: between two discs, or a disc and a wall (one entry per
    gap). Sides are columns of :func:`sim.geometry.distances`, which :func:`gap_margins`
    takes: the walls x_min, x_max, y_min, y_max are columns 0 ... 3, disc j column 4 + j."""

    a: NDArray[np.intp]
    b: NDArray[np.intp]
    width: NDArray[np.float64]


def scene_gaps(obstacles: ArrayLike, bounds: tuple[float, float, float, float]) -> SceneGaps:
    """:class:`SceneGaps` of the discs ``obstacles`` (n, 3) in the box ``bounds``: every
    pair of discs and every disc with every wall, the width being the edges' distance
    (m; <= 0 where they touch or overlap)."""
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    n = len(obstacles)
    # each centre's distances to the walls and to the other discs' edges, less its radius
    edges = distances(obstacles[:, :2], bounds, obstacles) - obstacles[:, 2:]
    i, j = np.triu_indices(n, 1)
    disc, wall = np.divmod(np.arange(4 * n), 4)
    return SceneGaps(
        a=np.concatenate([4 + i, 4 + disc]).astype(np.intp),
        b=np.concatenate([4 + j, wall]).astype(np.intp),
        width=np.concatenate([edges[i, 4 + j], edges[:, :4].ravel()]),
    )


def gap_margins(
    nominal_clearances: ArrayLike,
    reference_clearances: ArrayLike,
    margins: ArrayLike,
    gaps: SceneGaps,
) -> NDArray[np.float64] | None:
    """Back-offs per step and side, capped in the gaps the robot can pass but the later
    back-offs close.

    A gap of width g with 2 m_1 <= g < 2 m_t is open to the executed step's back-off m_1
    but closed to step t's: a plan cannot enter it, and waits at its mouth while the
    robot could pass. At a step t whose nominal position or reference lies within m_t of
    both sides of such a gap, both sides' back-off is capped at max(m_1, g / 2), the
    most that lets the gap's middle keep it; elsewhere, and at the first step, m_t is
    kept (the per-step bound is m_1's, and the later back-offs are a heuristic for where
    the noise may have moved the robot by then).

    Parameters
    ----------
    nominal_clearances, reference_clearances : array_like, shape (N, 4 + n)
        The signed distances of the nominal positions p̄_1 ... p̄_N and of the references
        r_1 ... r_N to the four walls, then to each disc's edge
        (:func:`sim.geometry.distances`).
    margins : array_like, shape (N,)
        m_1 ... m_N.
    gaps : SceneGaps
        The scene's gaps (:func:`scene_gaps`).

    Returns
    -------
    ndarray, shape (N, 4 + n), or None
        Each side's back-off at each step; None where no cap applies (every side keeps
        m_t).
    """
    m = np.asarray(margins, dtype=float)
    first, widest = float(m[0]), float(m.max())
    open_ = (gaps.width >= 2.0 * first) & (gaps.width < 2.0 * widest)
    if not open_.any():
        return None
    a, b, width = gaps.a[open_], gaps.b[open_], gaps.width[open_]
    nominal = np.asarray(nominal_clearances, dtype=float)
    reference = np.asarray(reference_clearances, dtype=float)
    m_t = m[:, None]
    cap = np.maximum(first, 0.5 * width)  # (G,)
    within = (nominal[:, a] < m_t) & (nominal[:, b] < m_t)
    within |= (reference[:, a] < m_t) & (reference[:, b] < m_t)
    within &= m_t > cap
    if not within.any():
        return None
    capped = np.where(within, cap, m_t)  # (N, G)
    out = np.repeat(m_t, nominal.shape[1], axis=1)
    # each side takes the least of its gaps' (a disc may bound several): the columns of
    # ``out`` are gathered by side
    np.minimum.at(out.T, a, capped.T)
    np.minimum.at(out.T, b, capped.T)
    return out
