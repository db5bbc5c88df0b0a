"""The CEC's horizon and gap cap chosen per scenario: noise-free runs of the candidates.

No fixed horizon tracks every scenario well (``docs/design/horizon-choice.md``): 9 steps
(4.5 s on the course) track the course, the loops and most random scenarios best, and are
the fastest; a plan that sees 7.5-12.5 s ahead goes round a cluster of obstacles the
short one waits in front of, and tracks some scenarios two to four times better — while
on others it cuts across and stalls. Nor does the gap cap (``gap_backoff``): it lets the
plan through a gap the robot can pass and its later back-offs close (random-13, random-22
three to six times better), and into dead ends elsewhere. Which is which shows in one
noise-free run of the scenario (the controller's own back-offs and guard, the noise left
out), so :func:`choose_horizon` runs the CEC once at each of ``horizon_candidates`` (9,
15, 25 by default) and keeps the first, unless a longer one is *clearly better*: its
mean position error below :data:`SHARE` of the first's and smaller by at least
:data:`MIN_GAIN` a step, without more stalled steps, without more escapes
(:attr:`sim.safety.Fallback.ESCAPE`: steps at which the plan left the robot where the
noise could push it into an obstacle) and without a collision; then the one of least
error. Where the scene has a gap the cap can act on, it runs the horizon so chosen once
more with the cap, and keeps the cap when that run is clearly better than the one
without.

Computed once per scenario and settings when ``mpc.CEC`` is built with ``horizon=None``
or ``gap_backoff=None`` (the defaults; 0.1-2 s on the built-ins, 2-core VM), memoised in
the process and cached on disk (:mod:`sim.cache`: ``$SAFE_TRACKING_CACHE_DIR`` or the
user cache folder, files ``horizon-*.json``), keyed by the scenario's fingerprint, the
settings and the code.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import sim.scenario
from mpc.settings import CECSettings
from sim.cache import cache_folder, digest_files, mark_used, read_regular, remember, store
from sim.safety.fallback import Fallback
from sim.scenario import Scenario
from sim.simulate import Controller, simulate
from sim.validation import check_instance, check_writable_folder

__all__ = [
    "CACHE_FILES",
    "FORMAT_VERSION",
    "MIN_GAIN",
    "PROBE_STEPS",
    "SHARE",
    "HorizonChoice",
    "ProbeRun",
    "choose_horizon",
]

#: A candidate is taken only when its noise-free mean position error is below this share
#: of the first candidate's (a clear gain, not the rounding of one run).
SHARE = 0.8
#: ... and smaller by at least this much (m per step): on a scenario tracked to a few
#: millimetres a step the shares are noise.
MIN_GAIN = 0.01
#: The runs are cut at this many steps (200 s at dt 0.5 s; every built-in has 240 or
#: fewer): a longer scenario's choice is made on its first ones, at a bounded cost.
PROBE_STEPS = 400
#: The version of the cache files' format (part of their key).
FORMAT_VERSION = 4
#: Choice files kept in the cache folder at most (under 1 kB each).
CACHE_FILES = 256
#: The memo of :func:`choose_horizon`, by cache key.
_MEMO: dict[str, HorizonChoice] = {}
_MEMO_SIZE = 64


@dataclass(frozen=True)
class ProbeRun:
    """One candidate's noise-free run.

    Attributes
    ----------
    error : float
        The mean position error per step (m).
    stalled : int
        Its stalled steps (:attr:`sim.Result.stalled_steps`).
    escapes : int
        Its escapes (steps whose ``step_info()["fallback"]`` is ``"escape"``).
    collided : bool
        Whether it collided.
    """

    error: float
    stalled: int
    escapes: int
    collided: bool


@dataclass(frozen=True)
class HorizonChoice:
    """The horizon and gap cap :func:`choose_horizon` chose, and the runs it chose by.

    Attributes
    ----------
    horizon : int
        The chosen horizon (steps).
    gap_backoff : bool
        The chosen ``gap_backoff`` (the settings' own when set).
    runs : dict of (int, bool) to ProbeRun
        Each candidate's run, by (horizon, ``gap_backoff``), in the order run: the
        horizon candidates, then, when ``gap_backoff`` was None and the cap acts in the
        scene, the horizon they chose with the cap. A candidate the scenario's reference
        is too short for is left out.
    seconds : float
        The time it took to compute, or to load from the cache (s).
    path : Path or None
        The cache file it was loaded from or saved to; None without the cache.
    loaded : bool
        Whether it was loaded from the cache file rather than computed.
    """

    horizon: int
    gap_backoff: bool
    runs: dict[tuple[int, bool], ProbeRun]
    seconds: float
    path: Path | None = None
    loaded: bool = False

    def _by_horizon(self, name: str) -> dict:
        """Field ``name`` of the horizon candidates' runs (the first run's cap), by horizon."""
        cap = next(iter(self.runs))[1]
        return {h: getattr(run, name) for (h, c), run in self.runs.items() if c == cap}

    @property
    def errors(self) -> dict[int, float]:
        """The horizon candidates' errors (m per step), by horizon."""
        return self._by_horizon("error")

    @property
    def stalled(self) -> dict[int, int]:
        """The horizon candidates' stalled steps, by horizon."""
        return self._by_horizon("stalled")

    @property
    def escapes(self) -> dict[int, int]:
        """The horizon candidates' escapes, by horizon."""
        return self._by_horizon("escapes")

    @property
    def collided(self) -> dict[int, bool]:
        """Whether each horizon candidate's run collided, by horizon."""
        return self._by_horizon("collided")

    def describe(self) -> str:
        """One line: the chosen horizon and cap, where they came from, each run's error."""

        def note(run: ProbeRun) -> str:
            n = run.escapes
            parts = [f"{run.stalled} stalled"] * bool(run.stalled)
            parts += [f"{n} escape" + "s" * (n > 1)] * bool(n)
            parts += ["collided"] * run.collided
            return f" ({', '.join(parts)})" if parts else ""

        runs = ", ".join(
            f"{h}{' with the gap cap' * cap}: {run.error:.3f} m{note(run)}"
            for (h, cap), run in self.runs.items()
        )
        if self.loaded:
            how = f"loaded from {self.path}"
        else:
            how = "chosen, " + ("not cached" if self.path is None else f"saved to {self.path}")
        cap = ", gap cap on" if self.gap_backoff else ""
        return (
            f"Horizon {self.horizon}{cap}: {how}, in {self.seconds:.3f} s (noise-free mean "
            f"position error per step, {runs})"
        )


def _clearly_better(run: ProbeRun, base: ProbeRun) -> bool:
    """The rule's test of ``run`` against ``base``: no collision, no more stalled steps or
    escapes, an error below :data:`SHARE` of the base's and smaller by :data:`MIN_GAIN`."""
    if run.collided or run.stalled > base.stalled or run.escapes > base.escapes:
        return False
    return run.error < SHARE * base.error and base.error - run.error >= MIN_GAIN


def _pick(runs: dict[tuple[int, bool], ProbeRun]) -> tuple[int, bool]:
    """The rule of the module docstring: among the horizon runs (the first one's cap),
    the first, or the one of least error of those clearly better than it; then the cap
    run at that horizon, when there is one and it is clearly better than that one."""
    first = next(iter(runs))
    cap = first[1]
    best = first
    for key, run in runs.items():
        if key[1] == cap and _clearly_better(run, runs[first]):
            if run.error < runs[best].error:
                best = key
    capped = (best[0], True)
    if not cap and capped in runs and _clearly_better(runs[capped], runs[best]):
        return capped
    return best


def _horizons(settings: CECSettings) -> tuple[int, ...]:
    """The horizons the choice runs: the candidates, or the horizon set."""
    if settings.cost.horizon is not None:
        return (int(settings.cost.horizon),)
    return tuple(int(h) for h in settings.horizon_candidates)


def choose_horizon(
    scenario: Scenario,
    settings: CECSettings,
    build: Callable[[CECSettings], Controller],
    *,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
) -> HorizonChoice:
    """The horizon of ``settings.horizon_candidates``, and whether to cap the gaps'
    back-offs (``gap_backoff``), that the CEC tracks ``scenario`` best with.

    Each candidate (H, cap) is run once without noise, ``build(settings.replace(horizon=H,
    gap_backoff=cap))`` in :func:`sim.simulate`: the horizon candidates (or the horizon
    set) with ``gap_backoff`` as set (off when None); when it is None, then the horizon
    those choose with the cap on, unless the controller says the cap does not act there
    (``caps_gaps`` False: the same run). The rule is the module docstring's. Memoised in
    the process and cached on disk.

    Parameters
    ----------
    scenario : Scenario
        The scenario the CEC will run.
    settings : CECSettings
        Its settings: a ``horizon`` set is kept (only the cap is chosen), a
        ``gap_backoff`` set is kept (only the horizon is chosen).
    build : callable
        ``build(settings)``: the controller of those settings for ``scenario`` (the CEC
        passes ``lambda s: mpc.CEC(scenario, s)``).
    cache : bool
        Read the choice from, and save it to, the cache folder (default True; a corrupt
        file is computed again, a folder that cannot be written gives a
        ``RuntimeWarning`` and the choice kept in memory).
    cache_dir : path-like, optional
        The cache folder (default: :func:`sim.cache.cache_folder`'s ``horizon``).

    Raises
    ------
    TypeError, ValueError
        For a bad argument, naming it; ``cache_dir`` given but not a writable folder;
        when no candidate can run the scenario (the ValueError of the first).
    """
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    check_instance("settings", settings, CECSettings, "an mpc.CECSettings")
    if not callable(build):
        raise TypeError(f"build must be a callable settings -> controller, got {build!r}")
    if not isinstance(cache, bool):
        raise TypeError(f"cache must be a bool, got {cache!r}")
    folder = cache_folder("horizon", cache_dir) if cache else None
    if folder is not None and cache_dir is not None:
        check_writable_folder(folder, "cache_dir", create=True)
    key = _file_key(scenario, settings)
    memo = _MEMO.get(key)
    if memo is not None:
        return memo
    start = time.perf_counter()
    path = None if folder is None else folder / f"horizon-{key[:32]}.json"
    record = None if path is None else _load(path, key, settings)
    loaded = record is not None
    if record is None:
        record = _runs(scenario, settings, build)
        if path is not None:
            text = json.dumps(
                {"key": key, "runs": record, "sha256": _runs_digest(record)}, sort_keys=True
            )
            path = _save(path, text)
    runs = _probe_runs(record)
    horizon, cap = _pick(runs)
    choice = HorizonChoice(
        horizon=horizon,
        gap_backoff=cap,
        runs=runs,
        seconds=time.perf_counter() - start,
        path=path,
        loaded=loaded,
    )
    remember(_MEMO, key, choice, _MEMO_SIZE)
    return choice


def _runs(
    scenario: Scenario, settings: CECSettings, build: Callable[[CECSettings], Controller]
) -> list[list]:
    """The candidates' noise-free runs, [[H, cap, error, stalled, escapes, collided], ...]:
    each horizon with the cap set (off when None), then, when it is None, the horizon
    those choose with the cap, unless the cap does not act in the scene; each run the
    scenario's first :data:`PROBE_STEPS` steps at most."""
    rows: list[list] = []
    first_error: ValueError | None = None
    cap = bool(settings.sqp.gap_backoff)
    probe = scenario
    if scenario.steps > PROBE_STEPS:
        probe = scenario.replace(steps=PROBE_STEPS)

    def run(h: int, capped: bool, controller: Controller) -> None:
        result = simulate(controller, probe, noise=False)
        fallbacks = result.info.get("fallback", np.array([], dtype=str))
        rows.append(
            [
                h,
                capped,
                float(result.error_trans) / max(result.steps, 1),
                int(result.stalled_steps),
                int(np.count_nonzero(fallbacks == Fallback.ESCAPE.value)),
                bool(result.collisions > 0),
            ]
        )

    for h in _horizons(settings):
        try:
            controller = build(settings.replace(horizon=h, gap_backoff=cap))
        except ValueError as exc:  # e.g. an open reference too short for this horizon
            first_error = first_error or exc
            continue
        run(h, cap, controller)
    if not rows:
        raise first_error  # type: ignore[misc]  # (there was at least one candidate)
    if settings.sqp.gap_backoff is None:
        h, _ = _pick(_probe_runs(rows))
        try:
            controller = build(settings.replace(horizon=h, gap_backoff=True))
        except ValueError:  # (a build that refuses the cap: the choice is without it)
            return rows
        if getattr(controller, "caps_gaps", True):  # (else the same run as without)
            run(h, True, controller)
    return rows


def _probe_runs(rows: list[list]) -> dict[tuple[int, bool], ProbeRun]:
    """The runs of ``rows`` (as :func:`_runs` makes them and the cache files hold)."""
    return {
        (int(h), bool(cap)): ProbeRun(float(e), int(st), int(n), bool(c))
        for h, cap, e, st, n, c in rows
    }


@functools.cache
def _code_digest() -> str:
    """The digest of the code a choice depends on: ``mpc``'s and ``sim``'s modules."""
    mpc_dir = Path(__file__).resolve().parent
    sim_dir = Path(sim.scenario.__file__).resolve().parent
    files = [*sorted(mpc_dir.rglob("*.py")), *sorted(sim_dir.rglob("*.py"))]
    return digest_files(files)


def _file_key(scenario: Scenario, settings: CECSettings) -> str:
    """The SHA-256 hex digest naming a choice: the scenario's fingerprint, the settings
    (a ``horizon`` or ``gap_backoff`` set changes the candidates), :data:`SHARE`,
    :data:`MIN_GAIN`, :data:`PROBE_STEPS`, the code, the versions of numpy and OSQP and
    :data:`FORMAT_VERSION`."""
    import osqp

    record = {
        "scenario": scenario.fingerprint(),
        "settings": repr(settings),
        "share": SHARE,
        "min_gain": MIN_GAIN,
        "probe_steps": PROBE_STEPS,
        "code": _code_digest(),
        "numpy": np.__version__,
        "osqp": getattr(osqp, "__version__", "?"),
        "format": FORMAT_VERSION,
    }
    text = json.dumps(record, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _runs_digest(rows: list[list]) -> str:
    """The SHA-256 hex digest of the runs ``rows`` as a cache file holds them: a file
    whose numbers were altered no longer matches it."""
    text = json.dumps(rows, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _warn(path: Path, reason: str) -> None:
    warnings.warn(f"horizon choice cache {path}: {reason}", RuntimeWarning, stacklevel=5)


def _load(path: Path, key: str, settings: CECSettings) -> list[list] | None:
    """The runs saved in ``path`` for ``key``, or None (no file, or one that does not
    match, is corrupt, names other horizons or caps than those of ``settings``, has
    errors that are not finite numbers >= 0 or runs that do not match the file's SHA-256
    digest of them: a warning, and the runs are made again)."""
    horizons = _horizons(settings)
    cap = bool(settings.sqp.gap_backoff)
    caps = (cap, True) if settings.sqp.gap_backoff is None else (cap,)
    try:
        record = json.loads(read_regular(path).decode())
    except (FileNotFoundError, NotADirectoryError):
        return None
    except (OSError, ValueError) as exc:
        _warn(path, f"not readable ({type(exc).__name__}: {exc}); running the candidates again")
        return None
    try:
        rows = record["runs"]
        keys = [(row[0], row[1]) for row in rows]
        ok = (
            record["key"] == key
            and len(rows) > 0
            and len(set(keys)) == len(keys)
            and all(len(row) == 6 for row in rows)
            and all(
                isinstance(h, int)
                and not isinstance(h, bool)
                and h in horizons
                and isinstance(capped, bool)
                and capped in caps
                and isinstance(error, (int, float))
                and math.isfinite(error)
                and error >= 0.0
                and isinstance(stalled, int)
                and isinstance(escapes, int)
                and isinstance(collided, bool)
                for h, capped, error, stalled, escapes, collided in rows
            )
            and sum(row[1] is True and not cap for row in rows) <= 1
            and record.get("sha256") == _runs_digest(rows)
        )
    except (TypeError, KeyError, ValueError):
        ok = False
    if not ok:
        _warn(path, "not the choice it is named for (altered or corrupt); running again")
        return None
    mark_used(path)  # the least recently used are pruned
    return rows


def _save(path: Path, text: str) -> Path | None:
    """Save ``text`` as the choice file ``path`` (:func:`sim.cache.store`, at most
    :data:`CACHE_FILES` kept); the file, or None if it cannot be written (a warning)."""
    problem = store(path, text.encode(), "horizon-*.json", CACHE_FILES)
    if problem is not None:
        _warn(path, f"cannot be written ({problem}); kept in memory")
        return None
    return path
