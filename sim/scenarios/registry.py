"""A registry of named scenarios, in the style of Gymnasium's ``register``/``make``.

``make_scenario("slalom")`` builds a registered scenario (or loads a ``.toml`` scenario
file), ``list_scenarios()`` names them, ``register_scenario(name, factory)`` adds one. The
built-ins are documented with pictures in ``docs/scenarios/``. The names
``random-SEED[-open|-closed][-noise1x|-noise2x]`` are procedural scenarios
(:func:`sim.random_scenario`), built on demand and not listed.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable

import numpy as np

from sim.obstacles import LinearPath, MovingObstacle
from sim.references import Circle, Lemniscate, Waypoints
from sim.scenario import Scenario, check_scenario_fields, course
from sim.scenarios.random import parse_random_name, random_scenario

__all__ = ["describe_scenario", "list_scenarios", "make_scenario", "register_scenario"]

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*\Z")
_REGISTRY: dict[str, Callable[[], Scenario]] = {}


def _shown(name: object) -> str:
    """``repr(name)`` for a message, cut to 80 characters when it is longer than 100."""
    text = repr(name)
    return text if len(text) <= 100 else f"{text[:80]}... ({len(text)} characters)"


def register_scenario(name: str, factory: Callable[[], Scenario]) -> None:
    """Register ``factory`` (called without arguments, returns a Scenario) as ``name``.

    Parameters
    ----------
    name : str
        Letters, digits, ``-``, ``_`` and ``.``, starting with a letter or digit, not
        ending in ``.toml`` (that is how files are told apart from names).
    factory : callable
        ``factory() -> Scenario``; called afresh by every :func:`make_scenario`.

    Raises
    ------
    ValueError
        For a malformed name or one that is already registered.
    TypeError
        If ``factory`` is not callable.
    """
    if not isinstance(name, str) or not _NAME.match(name) or name.lower().endswith(".toml"):
        raise ValueError(
            "scenario name must be letters, digits, '-', '_' or '.', starting with a letter "
            f"or digit and not ending in '.toml', got {_shown(name)}"
        )
    if name in _REGISTRY:
        raise ValueError(f"scenario {name!r} is already registered")
    if parse_random_name(name) is not None:
        raise ValueError(f"scenario name {name!r} is reserved for sim.random_scenario")
    if not callable(factory):
        raise TypeError(f"factory must be callable (returning a sim.Scenario), got {factory!r}")
    _REGISTRY[name] = factory


def list_scenarios() -> list[str]:
    """The registered scenario names, sorted."""
    return sorted(_REGISTRY)


def describe_scenario(name: str) -> str:
    """The first line of the docstring of the registered scenario ``name``'s factory ("" if none).

    Raises
    ------
    ValueError
        If ``name`` is not registered.
    """
    if name not in _REGISTRY:
        raise ValueError(
            f"name must be a registered scenario ({', '.join(list_scenarios())}), "
            f"got {_shown(name)}"
        )
    doc = (_REGISTRY[name].__doc__ or "").strip().splitlines()
    return doc[0] if doc else ""


def _is_file_name(name: str | os.PathLike) -> bool:
    return isinstance(name, os.PathLike) or str(name).lower().endswith(".toml")


def make_scenario(name: str | os.PathLike, /, **overrides) -> Scenario:
    """Build the scenario registered as ``name``, or load a ``.toml`` scenario file.

    Parameters
    ----------
    name : str or path
        A registered name (see :func:`list_scenarios`), ``random-SEED`` optionally
        followed by ``-open`` or ``-closed`` and then ``-noise1x`` or ``-noise2x``
        (:func:`sim.random_scenario` with that seed and options), or the path of a
        scenario file (a path-like object, or a str ending in ``.toml`` in any case:
        ``LAB.TOML`` is the scenario ``LAB``; see :func:`sim.load_scenario`).
    **overrides
        Scenario fields to change (``steps=100``, ``noise_std=(...)``, ...), validated.

    Returns
    -------
    Scenario
        A fresh scenario; its ``name`` is the registered name (or the file's) unless
        overridden.

    Raises
    ------
    ValueError
        For an unknown name (the message lists the known ones), an unknown override field,
        or a bad override value or file (one that is not a readable regular file, or is
        too large, deep or wrong; the message names the file).
    FileNotFoundError
        For a missing file (also a ``ValueError``).
    TypeError
        If a factory does not return a Scenario.
    """
    check_scenario_fields(overrides, "the overrides")
    if _is_file_name(name):
        from sim.scenarios.files import load_scenario

        scenario = load_scenario(name)
    else:
        if not isinstance(name, str):
            raise TypeError(f"scenario name must be a str or a path, got {_shown(name)}")
        factory = _REGISTRY.get(name)
        random_options = parse_random_name(name) if factory is None else None
        if random_options is not None:
            factory = lambda: random_scenario(**random_options)  # noqa: E731
        if factory is None:
            raise ValueError(
                f"unknown scenario {_shown(name)}; registered: {', '.join(list_scenarios())} "
                "(or random-SEED[-open|-closed][-noise1x|-noise2x], or give the path of a "
                ".toml scenario file)"
            )
        scenario = factory()
        if not isinstance(scenario, Scenario):
            raise TypeError(
                f"the factory of scenario {name!r} must return a sim.Scenario, "
                f"got {type(scenario).__name__}"
            )
        if scenario.name != name:
            scenario = scenario.replace(name=name)
    return scenario.replace(**overrides) if overrides else scenario


# --------------------------------------------------------------------------- built-ins


def _course_noise2x() -> Scenario:
    """The course with the motion noise's standard deviations doubled, (0.08, 0.08, 0.008)."""
    base = course()
    return base.replace(noise_std=tuple(2.0 * s for s in base.noise_std))


def _circle() -> Scenario:
    """A radius-2 circle (period 100 steps, 0.25 m/s) with two obstacles centred on the path.

    Obstacles (1, 1.732, 0.4) at 60° and (-1.879, -0.684, 0.3) at 200°; the rest is the
    course's (x0 = (1.5, 0, π/2), noise, limits, box).
    """
    obstacles = np.array(
        [
            [2.0 * np.cos(np.pi / 3), 2.0 * np.sin(np.pi / 3), 0.4],
            [2.0 * np.cos(10 * np.pi / 9), 2.0 * np.sin(10 * np.pi / 9), 0.3],
        ]
    )
    return course().replace(
        reference=Circle(radius=2.0, period=100),
        obstacles=obstacles,
        x0=np.array([1.5, 0.0, np.pi / 2]),
    )


def _lemniscate() -> Scenario:
    """A figure eight (half-width 2.5, period 120) with obstacles on the crossing and a lobe.

    Obstacles (0, 0, 0.25) on the crossing and a disc of radius 0.3 on the path an eighth
    of a period in (step 15); x0 = (2.2, 0, π/2), the rest is the course's.
    """
    ref = Lemniscate(A=2.5, period=120)
    lobe = ref(np.array([15]))[0, :2]
    obstacles = np.array([[0.0, 0.0, 0.25], [lobe[0], lobe[1], 0.3]])
    return course().replace(reference=ref, obstacles=obstacles, x0=np.array([2.2, 0.0, np.pi / 2]))


def _slalom() -> Scenario:
    """A closed path weaving between 8 poles on alternating sides (a slalom on a ring).

    The path is a :class:`~sim.Waypoints` spline through 48 points of the wavy circle
    r(φ) = 2 + 0.45 sin 4φ, driven at 0.5 m/s (period 59 steps). The poles, of radius
    0.25 m, stand at the 8 extremes of the wave on the inner side of the bends: at radius
    2.45 − 0.35 = 2.1 where the path swings out and 1.55 + 0.35 = 1.9 where it swings in,
    so the reference passes 0.10 m from each pole's edge, less than the CEC's back-off
    (0.15 m for the next step, 0.37 m from 6 steps ahead): the controller has to cut each
    bend wide. Course noise, limits and box; x0 is the path's first point and heading.
    """
    waves, radius, amplitude, pole, gap = 4, 2.0, 0.45, 0.25, 0.1
    phi = np.linspace(0.0, 2.0 * np.pi, 12 * waves, endpoint=False)
    r = radius + amplitude * np.sin(waves * phi)
    reference = Waypoints(np.column_stack([r * np.cos(phi), r * np.sin(phi)]), speed=0.5)
    extremes = (np.pi / 2 + np.pi * np.arange(2 * waves)) / waves
    swing_out = np.arange(2 * waves) % 2 == 0
    centres = np.where(swing_out, radius + amplitude - gap - pole, radius - amplitude + gap + pole)
    obstacles = np.column_stack(
        [centres * np.cos(extremes), centres * np.sin(extremes), np.full(2 * waves, pole)]
    )
    return course().replace(reference=reference, obstacles=obstacles, x0=reference(0).copy())


def _narrow_gap() -> Scenario:
    """A figure eight whose crossing runs through a 1.1 m passage between two discs.

    Reference: :class:`~sim.Lemniscate` (half-width 2.5 m, period 60 steps, about
    0.44 m/s), crossed twice a period at ±45°. Obstacles: discs of radius 0.5 at
    (0, ±1.05), so the passage at x = 0 is 1.1 m wide. The CEC's noise back-off with its
    defaults on the course noise (σ = 0.04, 0.04, 0.004; ``mpc.CEC(scenario).margins``)
    grows from about 0.20 m for the next step to m_max = 0.424 m: the passage is
    1.1 / 0.424 = 2.6 back-offs wide (2.96 with the back-off of the previous release,
    0.372 m), leaving a 0.25 m
    band for the planned positions. The diagonal reference passes only 0.28 m from the
    discs' edges, inside the back-off, so the controller has to straighten the crossing
    through the middle of the gap. Course noise, limits and box; x0 = the path's start
    (2.5, 0) heading up.
    """
    width, disc = 1.1, 0.5
    reference = Lemniscate(A=2.5, period=60)
    offset = width / 2 + disc
    obstacles = np.array([[0.0, offset, disc], [0.0, -offset, disc]])
    return course().replace(reference=reference, obstacles=obstacles, x0=reference(0).copy())


def _waypoints_lab() -> Scenario:
    """A closed waypoint tour of an 8 m x 6 m room with six obstacles (sim.Waypoints).

    The path is a periodic spline through 9 waypoints round a central table (radius 0.9 m
    at (4, 2.8), 0.70 m from the path), driven at 0.5 m/s (period 81 steps). Five pillars
    of radius 0.25-0.35 m stand 0.09-0.22 m from the path, inside the CEC's back-off,
    on both sides of it. Box (0, 8, 0, 6), course noise and limits, x0 = the first
    waypoint (1, 1) with the path's heading.
    """
    points = [
        (1.0, 1.0), (3.0, 0.7), (5.0, 1.3), (7.0, 0.9), (7.3, 3.0),
        (6.2, 5.0), (4.0, 4.4), (2.2, 5.2), (0.8, 3.6),
    ]  # fmt: skip
    reference = Waypoints(points, speed=0.5)
    obstacles = np.array(
        [
            [4.0, 2.8, 0.9],
            [3.0, 1.05, 0.25],
            [6.5, 4.0, 0.3],
            [1.25, 3.2, 0.35],
            [5.3, 1.75, 0.3],
            [3.0, 5.3, 0.3],
        ]
    )
    return course().replace(
        reference=reference,
        obstacles=obstacles,
        x0=reference(0).copy(),
        bounds=(0.0, 8.0, 0.0, 6.0),
    )


#: The pedestrian speed of the moving built-ins' discs, m/s.
_WALK = 0.4


def _crossing() -> Scenario:
    """The course with a pedestrian (a disc of radius 0.3 m at 0.4 m/s) crossing its path.

    The disc walks straight across the reference, perpendicular to it, through the point
    the reference reaches at step 18 (0.85, −0.50) exactly at step 18, so it meets the
    robot there; it then walks on and bounces off the walls (``bounce = true``), crossing
    the course again and again over the run. The rest is the course's (static discs,
    noise, limits, x0).
    """
    base = course()
    k_meet = 18
    point, heading = base.references(np.int64(k_meet))[:2], float(base.reference(k_meet)[2])
    normal = np.array([-np.sin(heading), np.cos(heading)])
    velocity = _WALK * normal
    start = point - k_meet * base.dt * velocity
    walker = MovingObstacle(0.3, LinearPath(tuple(start), tuple(velocity), bounce=True))
    return base.replace(moving_obstacles=[walker])


def _oncoming() -> Scenario:
    """A 12 m x 3 m corridor: the robot drives down it, a disc comes the other way.

    The reference is an open :class:`~sim.Waypoints` path along y = 1.7 from x = 1 to
    x = 11 at 0.5 m/s (20 s; then held at its end). The disc (radius 0.3 m) walks from
    (11, 0.8) towards the robot at 0.4 m/s, in the other lane (its centre 0.9 m from the
    path, its edge 0.6 m: inside the CEC's later back-offs, so the robot edges away as
    they pass), and leaves the corridor at its far end. They meet near x = 6.6 after
    11 s; 1.9 m stay free between the disc and the far wall. 120 steps (60 s), course
    noise and limits. (Head-on on the robot's own line the CEC passes too, but the detour
    then costs about 1.3 times the tracking error of the empty corridor.)
    """
    reference = Waypoints([(1.0, 1.7), (6.0, 1.7), (11.0, 1.7)], speed=0.5, closed=False)
    walker = MovingObstacle(0.3, LinearPath((11.0, 0.8), (-_WALK, 0.0)))
    return course().replace(
        reference=reference,
        obstacles=np.zeros((0, 3)),
        x0=reference(0).copy(),
        bounds=(0.0, 12.0, 0.0, 3.0),
        steps=120,
        moving_obstacles=[walker],
    )


def _patrol() -> Scenario:
    """A closed waypoint loop crossed twice a lap by a disc patrolling the line x = 0.

    The reference is a periodic :class:`~sim.Waypoints` spline through 8 points of the
    ellipse with half-axes 2.2 m and 1.8 m, at 0.4 m/s; it crosses the line x = 0 at its
    top and bottom. The disc (radius 0.3 m) walks up and down that line at 0.3 m/s,
    bouncing off the walls (``bounce = true``), so the robot meets it at either crossing
    depending on the lap. No static obstacles; course noise, limits and box; x0 the
    path's start (2.2, 0) with its heading.
    """
    phi = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    reference = Waypoints(np.column_stack([2.2 * np.cos(phi), 1.8 * np.sin(phi)]), speed=0.4)
    guard = MovingObstacle(0.3, LinearPath((0.0, -2.0), (0.0, 0.3), bounce=True))
    return course().replace(
        reference=reference,
        obstacles=np.zeros((0, 3)),
        x0=reference(0).copy(),
        moving_obstacles=[guard],
    )


for _name, _factory in (
    ("course", course),
    ("course-noise2x", _course_noise2x),
    ("circle", _circle),
    ("lemniscate", _lemniscate),
    ("slalom", _slalom),
    ("narrow-gap", _narrow_gap),
    ("waypoints-lab", _waypoints_lab),
    ("crossing", _crossing),
    ("oncoming", _oncoming),
    ("patrol", _patrol),
):
    register_scenario(_name, _factory)
