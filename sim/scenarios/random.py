"""Procedural scenarios: random waypoint loops and open paths with obstacles on the way.

:func:`random_scenario` draws, from ``np.random.default_rng(seed)`` alone, a scenario of
the kind users bring: a closed loop or an open path through 4-10 waypoints in a box,
2-6 discs standing on or next to the path, a speed of 0.3-0.6 m/s and the course's noise
or twice it. Every scenario it returns is feasible by construction, checked as described
below; a draw that fails a check is redrawn (from the same generator, so the result
still depends on the seed alone).

What is drawn, in this order (an option given replaces its draw, the others are drawn
all the same, so e.g. ``closed=False`` changes only the shape):

- the box: width U(6, 8) m, height U(5, 7) m, centred on the origin;
- ``closed``: a closed loop or an open path, 1:1;
- ``points``: 4-10 waypoints, uniform; ``obstacles``: 2-6 discs, uniform;
- ``speed``: U(0.3, 0.6) m/s; ``noise_scale``: 1 or 2 (the course's noise
  σ = (0.04, 0.04, 0.004) or twice it), 1:1;
- the path (:class:`sim.Waypoints`): a loop through waypoints at jittered angles on a
  smooth closed curve round a centre near the box's, at 75-100 % of the room to
  0.7 m from the walls; or an open random
  walk of 1.2-2.4 m steps turning by at most 70°, never within 1.2 m of its earlier
  waypoints (a loop's lap is the nearest whole number of steps at ``speed``, the next
  longer one where that would be driven faster than v_max = 1 m/s);
- the obstacles: radius U(0.2, 0.5) m, each centred beside a random point of the path
  at least 1.5 m along it, its edge at most 0.3 m from that point (so about half of
  them stand on the path).

A draw is kept only if all of these hold, else everything but the first four items is
redrawn (up to :data:`MAX_ATTEMPTS` times; then, when ``points`` or ``obstacles`` was
drawn rather than given, with one waypoint fewer, down to 4, then one disc fewer, down to
2, and :data:`MAX_ATTEMPTS` draws again — so every seed gives a scenario):

- the path is drivable: its heading turns by at most 0.45 rad a step (0.9 ω_max Δ), it
  stays 0.5 m inside the box and does not pass within 1 m of itself (points more than
  2.5 m apart along it);
- the discs lie inside the box, do not overlap, and the start x0 (the path's first
  point and heading) has clearance >= :data:`X0_CLEARANCE` = 0.6 m;
- at least half of the run's reference points are clear, and a route with clearance
  >= :data:`CLEARANCE` = 0.3 m through x0 and every clear reference point exists
  (:func:`clearance_route_exists`: a grid of :data:`GRID_STEP` = 0.05 m, conservative).

The registry accepts the names ``random-SEED``, ``random-SEED-open``,
``random-SEED-closed`` and any of them followed by ``-noise1x`` or ``-noise2x``
(``sim.make_scenario("random-17-open-noise2x")``, ``--scenario random-17``); see
:func:`parse_random_name`.
"""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
from numpy.typing import NDArray

from sim.model import wrap_angle
from sim.references import Waypoints
from sim.scenario import Scenario
from sim.validation import check_bool, check_instance, check_int, check_number

__all__ = [
    "CLEARANCE",
    "GRID_STEP",
    "MAX_ATTEMPTS",
    "MAX_SEED",
    "X0_CLEARANCE",
    "clearance_route_exists",
    "parse_random_name",
    "random_scenario",
]

#: The clearance (m) of the route that every random scenario is checked to have.
CLEARANCE = 0.3
#: Grid spacing (m) of the route check.
GRID_STEP = 0.05
#: Smallest clearance (m) of the start x0 to the obstacles and the box.
X0_CLEARANCE = 0.6
#: Draws tried before :func:`random_scenario` gives up (ValueError).
MAX_ATTEMPTS = 400

_COURSE_NOISE = (0.04, 0.04, 0.004)
_WALL = 0.5  # smallest clearance of the reference path itself to the box, m
_SELF_GAP = 1.0  # parts of the path more than _SELF_ARC apart along it stay this far apart, m
_SELF_ARC = 2.5
_TURN = 0.45  # largest change of the reference heading per step, rad (0.9 omega_max dt)
_START_ARC = 1.5  # no obstacle is centred on the first metres of the path, m
_NEAR = CLEARANCE  # an obstacle's edge is at most this far from the path, m
_MIN_CLEAR_SHARE = 0.5  # at least this share of the run's reference points is clear

_NAME = re.compile(r"random-(0|[1-9][0-9]*)(?:-(open|closed))?(?:-noise([12])x)?\Z")
#: The largest seed of a random scenario (the registry's names and numpy's int64).
MAX_SEED = 2**63 - 1


def parse_random_name(name: str) -> dict | None:
    """The options of a registry name ``random-SEED[-open|-closed][-noise1x|-noise2x]``.

    Returns
    -------
    dict or None
        ``{"seed": int, "closed": bool or None, "noise_scale": float or None}``, or None
        if ``name`` does not have that form.

    Raises
    ------
    ValueError
        If the name has the form but the seed is larger than 2**63 - 1.
    """
    match = _NAME.match(name) if isinstance(name, str) else None
    if match is None:
        return None
    digits = match.group(1)
    if len(digits) > len(str(MAX_SEED)) or int(digits) > MAX_SEED:
        shown = digits if len(digits) <= 40 else f"{digits[:20]}... ({len(digits)} digits)"
        raise ValueError(f"the seed of scenario {name[:80]!r} must be <= 2**63 - 1, got {shown}")
    seed = int(digits)
    shape, noise = match.group(2), match.group(3)
    return {
        "seed": seed,
        "closed": None if shape is None else shape == "closed",
        "noise_scale": None if noise is None else float(noise),
    }


def _canonical_name(seed: int, closed: bool | None, noise_scale: float | None) -> str:
    name = f"random-{seed}"
    if closed is not None:
        name += "-closed" if closed else "-open"
    if noise_scale in (1.0, 2.0):
        name += f"-noise{int(noise_scale)}x"
    return name


def clearance_route_exists(
    scenario: Scenario,
    clearance: float = CLEARANCE,
    step: float = GRID_STEP,
    steps: int | None = None,
) -> bool:
    """Whether a route of clearance >= ``clearance`` visits every clear reference point.

    The check is conservative, on a grid of spacing ``h = step`` over the box:

    1. a grid node is *free* if its clearance (:meth:`sim.Scenario.clearance`: the
       distance to the nearest obstacle or wall) is >= ``clearance + h/2``. Clearance is
       1-Lipschitz, so every point of the segment between two 4-neighbour free nodes
       (length h, each point within h/2 of an end) has clearance >= ``clearance``;
    2. a reference point r_k (k = 0 ... ``steps``, the run's) is *clear* if its clearance
       is >= ``clearance + 1.25 h``; its nearest node, at most h/√2 away, is then free,
       and the segment to it keeps clearance >= ``clearance``;
    3. the route exists if the free nodes nearest to x0 and to every clear reference
       point lie in one 4-connected component of the free nodes: then consecutive clear
       points (and x0 to the first) are joined by grid paths with clearance >=
       ``clearance``. The reference points that are not clear (those inside or near an
       obstacle) are bypassed within the same component.

    Parameters
    ----------
    scenario : Scenario
    clearance : float
        Required clearance in metres, >= 0.
    step : float
        Grid spacing h in metres, > 0 (at most 10^7 nodes).
    steps : int, optional
        The reference points checked are r_0 ... r_steps; the scenario's ``steps`` by
        default.

    Returns
    -------
    bool
        False also if x0 or no reference point is clear.

    Raises
    ------
    ValueError
        For a bad parameter or a grid of more than 10^7 nodes.
    """
    from scipy import ndimage

    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    clearance = check_number("clearance", clearance, 0.0)
    h = check_number("step", step, 0.0, low_open=True)
    steps = scenario.steps if steps is None else check_int("steps", steps, 0)
    xmin, xmax, ymin, ymax = scenario.bounds
    nx, ny = int((xmax - xmin) / h) + 1, int((ymax - ymin) / h) + 1
    if nx * ny > 10**7:
        raise ValueError(
            f"step must give at most 10^7 grid nodes over the box, got {nx} x {ny} for step {h!r}"
        )
    gx, gy = xmin + h * np.arange(nx), ymin + h * np.arange(ny)
    nodes = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1)
    free = scenario.clearance(nodes) >= clearance + 0.5 * h
    labels, _ = ndimage.label(free)  # 4-connectivity (the default structure)
    refs = scenario.references(np.arange(steps + 1))[:, :2]
    clear = scenario.clearance(refs) >= clearance + 1.25 * h
    points = np.vstack([scenario.x0[None, :2], refs[clear]])
    if not clear.any() or scenario.clearance(scenario.x0[:2]) < clearance + 1.25 * h:
        return False
    ix = np.clip(np.rint((points[:, 0] - xmin) / h).astype(int), 0, nx - 1)
    iy = np.clip(np.rint((points[:, 1] - ymin) / h).astype(int), 0, ny - 1)
    components = labels[ix, iy]
    return bool(components[0] > 0 and np.all(components == components[0]))


# --------------------------------------------------------------------------- drawing


def _closed_points(rng: np.random.Generator, n: int, half: NDArray) -> NDArray:
    """A smooth loop: n points at jittered angles on r(φ) = 1 + a₂ cos(2φ + b₂) +
    a₃ cos(3φ + b₃) (|a| <= 0.15), scaled to 75-100 % of the room to 0.7 m
    from the walls (aspect ratio <= 1.5) round a
    centre near the box's, in either direction."""
    centre = rng.uniform(-0.15, 0.15, 2) * half
    room = (half - 0.7 - np.abs(centre)) * rng.uniform(0.75, 1.0, 2)
    room = np.minimum(room, 1.5 * room.min())  # aspect ratio <= 1.5
    a = rng.uniform(-0.15, 0.15, 2)
    b = rng.uniform(0.0, 2.0 * np.pi, 2)
    phi0 = rng.uniform(0.0, 2.0 * np.pi)
    phi = phi0 + 2.0 * np.pi * (np.arange(n) + rng.uniform(-0.15, 0.15, n)) / n
    r = 1.0 + a[0] * np.cos(2 * phi + b[0]) + a[1] * np.cos(3 * phi + b[1])
    r = r / (1.0 + np.abs(a).sum())
    points = centre + room * r[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])
    return points[::-1] if rng.random() < 0.5 else points


def _open_points(rng: np.random.Generator, n: int, half: NDArray) -> NDArray | None:
    """A random walk from a point of the box heading roughly to its centre: each step of
    1.0-2.0 m turns by at most 1 rad (57°), is picked at random among 40 candidates that
    stay 0.8 m inside the box and 1.2 m from the earlier waypoints; None if none does."""
    inner = half - 0.8
    p = rng.uniform(-0.8, 0.8, 2) * inner
    heading = math.atan2(-p[1], -p[0]) + rng.uniform(-0.8, 0.8)
    points = [p]
    for _ in range(n - 1):
        turn = rng.uniform(-1.0, 1.0, 40)
        length = rng.uniform(1.0, 2.0, 40)
        q = points[-1] + length[:, None] * np.column_stack(
            [np.cos(heading + turn), np.sin(heading + turn)]
        )
        ok = np.all(np.abs(q) <= inner, axis=1)
        if len(points) > 1:
            earlier = np.array(points[:-1])
            ok &= np.min(np.linalg.norm(q[:, None] - earlier[None], axis=-1), axis=1) >= 1.2
        valid = np.flatnonzero(ok)
        if valid.size == 0:
            return None
        i = int(rng.choice(valid))
        heading += turn[i]
        points.append(q[i])
    return np.array(points)


def _path_ok(table: NDArray, closed: bool, half: NDArray) -> bool:
    """Drivable (heading change per step <= _TURN), inside the box with _WALL to spare, and
    not passing near itself (points > _SELF_ARC apart along it stay >= _SELF_GAP apart)."""
    xy, heading = table[:, :2], table[:, 2]
    turns = np.abs(wrap_angle(np.diff(heading, append=heading[:1] if closed else [])))
    if not closed:
        turns = turns[:-1]
    if turns.size and turns.max() > _TURN:
        return False
    if np.any(np.abs(xy) > half - _WALL):
        return False
    seg = np.linalg.norm(np.diff(xy, axis=0, append=xy[:1] if closed else xy[-1:]), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    along = np.abs(arc[:, None] - arc[None, :])
    if closed:
        along = np.minimum(along, seg.sum() - along)
    dist = np.linalg.norm(xy[:, None] - xy[None, :], axis=-1)
    return not np.any((along > _SELF_ARC) & (dist < _SELF_GAP))


def _place_obstacles(
    rng: np.random.Generator, m: int, table: NDArray, x0: NDArray, half: NDArray
) -> NDArray | None:
    """m discs of radius 0.2-0.5 m, each centred beside a point of the path beyond its
    first _START_ARC m, its edge within _NEAR of that point (often overlapping the path),
    inside the box, not overlapping another disc, x0 at least X0_CLEARANCE from it."""
    xy, heading = table[:, :2], table[:, 2]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    candidates = np.flatnonzero((arc >= _START_ARC) & (arc <= arc[-1] - 0.5))
    if candidates.size == 0:
        return None
    discs: list[NDArray] = []
    for _ in range(m):
        for _ in range(50):
            i = int(rng.choice(candidates))
            radius = rng.uniform(0.2, 0.5)
            offset = rng.uniform(-(radius + _NEAR), radius + _NEAR)
            normal = np.array([-np.sin(heading[i]), np.cos(heading[i])])
            centre = xy[i] + offset * normal
            ok = np.all(np.abs(centre) <= half - radius)
            ok = ok and np.linalg.norm(centre - x0) - radius >= X0_CLEARANCE
            ok = ok and all(np.linalg.norm(centre - d[:2]) >= radius + d[2] + 0.05 for d in discs)
            if ok:
                discs.append(np.array([centre[0], centre[1], radius]))
                break
        else:
            return None
    return np.array(discs).reshape(-1, 3)


def _checked_options(
    seed: int,
    closed: bool | None,
    points: int | None,
    obstacles: int | None,
    speed: float | None,
    noise_scale: float | None,
    name: str | None,
) -> tuple:
    """:func:`random_scenario`'s options, validated, and the scenario's name."""
    if seed is None:
        raise TypeError("seed must be an int >= 0, got None")
    seed = check_int("seed", seed, 0, MAX_SEED)
    if closed is not None:
        closed = check_bool("closed", closed)
    if points is not None:
        points = check_int("points", points, 4, 10)
    if obstacles is not None:
        obstacles = check_int("obstacles", obstacles, 0, 6)
    if speed is not None:
        speed = check_number("speed", speed, 0.1, 1.0)
    if noise_scale is not None:
        noise_scale = check_number("noise_scale", noise_scale, 0.0, 4.0)
    if name is not None and not isinstance(name, str):
        raise TypeError(f"name must be a str, got {name!r}")
    if name is None:
        others = (points, obstacles, speed)
        name = (
            _canonical_name(seed, closed, noise_scale)
            if all(o is None for o in others) and noise_scale in (None, 1.0, 2.0)
            else f"random-{seed}-custom"
        )

    return seed, closed, points, obstacles, speed, noise_scale, name


def _one_draw(
    rng: np.random.Generator,
    closed: bool,
    points: int,
    obstacles: int,
    speed: float,
    noise_std: tuple,
    half: NDArray[np.float64],
    name: str,
) -> Scenario | None:
    """One draw of the path and the obstacles from ``rng``: the scenario, or None when it
    fails a check (see the module docstring)."""
    bounds = (-half[0], half[0], -half[1], half[1])
    waypoints = _closed_points(rng, points, half) if closed else _open_points(rng, points, half)
    if waypoints is None:
        return None
    try:
        with warnings.catch_warnings():  # a lap's whole number of steps moves the speed 1-2 %
            warnings.simplefilter("ignore", UserWarning)
            path = Waypoints(waypoints, speed=speed, dt=0.5, closed=closed)
            fastest = Scenario.v_range[1]
            if closed and path.step_speed > fastest:
                # the lap rounded to the nearer whole number of steps is driven faster
                # than the robot can (speed near v_max): the next longer lap instead
                lap = math.ceil(path.length / (speed * path.dt))
                slower = path.length / (lap * path.dt)
                path = Waypoints(waypoints, speed=slower, dt=0.5, closed=closed)
    except ValueError:  # a cusp, or too short a loop
        return None
    if closed:
        table = path(np.arange(path.period))
        steps = math.ceil(1.5 * path.period)
    else:
        table = path(np.arange(path.end_step + 1))
        steps = path.end_step + 10
    if not _path_ok(table, closed, half):
        return None
    x0 = table[0].copy()
    discs = _place_obstacles(rng, obstacles, table, x0[:2], half)
    if discs is None:
        return None
    scenario = Scenario(
        reference=path,
        obstacles=discs,
        x0=x0,
        dt=0.5,
        steps=steps,
        noise_std=noise_std,
        bounds=bounds,
        name=name,
    )
    if scenario.clearance(x0[:2]) < X0_CLEARANCE:
        return None
    refs = scenario.references(np.arange(steps + 1))[:, :2]
    clear = scenario.clearance(refs) >= CLEARANCE + 1.25 * GRID_STEP
    if clear.mean() < _MIN_CLEAR_SHARE or not clearance_route_exists(scenario):
        return None
    return scenario


def _draws(
    rng: np.random.Generator,
    closed: bool,
    points: int,
    obstacles: int,
    speed: float,
    noise_std: tuple,
    half: NDArray[np.float64],
    name: str,
    given: tuple,
) -> Scenario | None:
    """Up to :data:`MAX_ATTEMPTS` draws (:func:`_one_draw`); then, when the counts were
    drawn and not ``given``, as many again with one waypoint fewer (to 4), then one disc
    fewer (to 2): the drawn counts may not fit (ten waypoints of an open walk in a small
    box). The first feasible scenario, or None."""
    while True:
        for _ in range(MAX_ATTEMPTS):
            scenario = _one_draw(rng, closed, points, obstacles, speed, noise_std, half, name)
            if scenario is not None:
                return scenario
        if given[1] is None and points > 4:
            points -= 1
        elif given[2] is None and obstacles > 2:
            obstacles -= 1
        else:
            return None


def random_scenario(
    seed: int,
    *,
    closed: bool | None = None,
    points: int | None = None,
    obstacles: int | None = None,
    speed: float | None = None,
    noise_scale: float | None = None,
    name: str | None = None,
) -> Scenario:
    """A procedural scenario drawn from ``np.random.default_rng(seed)``, feasible by design.

    What is drawn and which draws are kept: the module docstring (:mod:`sim.scenarios.random`).

    Parameters
    ----------
    seed : int
        >= 0; the same seed (and options) gives the same scenario.
    closed : bool, optional
        A closed loop (True) or an open path (False); drawn by default.
    points : int, optional
        Waypoints, in [4, 10].
    obstacles : int, optional
        Discs, in [0, 6].
    speed : float, optional
        m/s, in [0.1, 1.0].
    noise_scale : float, optional
        Multiple of the course's noise deviations, in [0, 4] (at 4 the 0.3 m clearance is
        under 2 σ of a step: ``docs/design/tracking-quality.md``, ninth session).
    name : str, optional
        The scenario's name; by default its registry name (``random-SEED`` with
        ``-open``/``-closed`` and ``-noise1x``/``-noise2x`` for the options given), or
        ``random-SEED-custom`` when other options are given.

    Returns
    -------
    Scenario
        dt 0.5 s, the course's limits (v in [0, 1], ω in [-1, 1]); ``steps`` =
        ⌈1.5 × period⌉ for a loop (1.5 laps), the path's end step + 10 for an open path.

    Raises
    ------
    TypeError
        For a wrong type of ``seed``, ``closed`` or ``name``.
    ValueError
        For an option out of its range, or no feasible draw in :data:`MAX_ATTEMPTS`.

    Examples
    --------
    >>> import sim
    >>> s = sim.random_scenario(17)
    >>> s.name, s.fingerprint() == sim.make_scenario("random-17").fingerprint()
    ('random-17', True)
    """
    seed, closed, points, obstacles, speed, noise_scale, name = _checked_options(
        seed, closed, points, obstacles, speed, noise_scale, name
    )
    rng = np.random.default_rng(seed)
    half = np.array([rng.uniform(6.0, 8.0), rng.uniform(5.0, 7.0)]) / 2
    draws = (
        bool(rng.random() < 0.5),
        int(rng.integers(4, 11)),
        int(rng.integers(2, 7)),
        float(rng.uniform(0.3, 0.6)),
        float(rng.choice([1.0, 2.0])),
    )
    given = (closed, points, obstacles, speed, noise_scale)
    closed, points, obstacles, speed, noise_scale = (
        d if g is None else g for g, d in zip(given, draws)
    )
    noise_std = tuple(noise_scale * s for s in _COURSE_NOISE)

    scenario = _draws(rng, closed, points, obstacles, speed, noise_std, half, name, given)
    if scenario is None:
        raise ValueError(
            f"random_scenario(seed={seed}) found no feasible scenario in {MAX_ATTEMPTS} draws "
            f"with closed={closed}, points={points}, obstacles={obstacles}, speed={speed}, "
            f"noise_scale={noise_scale}"
        )
    return scenario
