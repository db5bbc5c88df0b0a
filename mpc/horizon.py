"""The CEC's horizon chosen per scenario: noise-free closed-loop runs of the candidates.

No fixed horizon tracks every scenario well (``docs/design/horizon-choice.md``): 9 steps
(4.5 s on the course) track the course, the loops and most random scenarios best, and are
the fastest; a plan that sees 7.5-12.5 s ahead goes round a cluster of obstacles the
short one waits in front of, and tracks some scenarios two to four times better — while
on others it cuts across and stalls. Which is which shows in one noise-free run of the
scenario (the controller's own back-offs and guard, the noise left out), so
:func:`choose_horizon` runs the CEC once at each of ``horizon_candidates`` (9, 15, 25 by
default) and keeps the first, unless a longer one's mean position error is below
:data:`SHARE` of the first's and smaller by at least :data:`MIN_GAIN` a step, without
more stalled steps, without more escapes (:attr:`sim.safety.Fallback.ESCAPE`: steps at
which the plan left the robot where the noise could push it into an obstacle) and
without a collision; then the one of least error.

Computed once per scenario and settings when ``mpc.CEC`` is built with ``horizon=None``
(the default; 0.1-1.7 s on the built-ins, 2-core VM), memoised in the process and cached
on disk (:mod:`sim.cache`: ``$SAFE_TRACKING_CACHE_DIR`` or the user cache folder, files
``horizon-*.json``), keyed by the scenario's fingerprint, the settings and the code.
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
from sim.cache import cache_folder, digest_files, mark_used, prune, remember, write_atomic
from sim.safety.fallback import Fallback
from sim.scenario import Scenario
from sim.simulate import Controller, simulate
from sim.validation import check_instance, check_writable_folder

__all__ = ["CACHE_FILES", "FORMAT_VERSION", "MIN_GAIN", "SHARE", "HorizonChoice", "choose_horizon"]

#: A longer horizon is taken only when its noise-free mean position error is below this
#: share of the first candidate's (a clear gain, not the rounding of one run).
SHARE = 0.8
#: ... and smaller by at least this much (m per step): on a scenario tracked to a few
#: millimetres a step the shares are noise.
MIN_GAIN = 0.01
#: The version of the cache files' format (part of their key).
FORMAT_VERSION = 2
#: Choice files kept in the cache folder at most (under 1 kB each).
CACHE_FILES = 256
#: The memo of :func:`choose_horizon`, by cache key.
_MEMO: dict[str, HorizonChoice] = {}
_MEMO_SIZE = 64


@dataclass(frozen=True)
class HorizonChoice:
    """The horizon :func:`choose_horizon` chose, and the runs it chose by.

    Attributes
    ----------
    horizon : int
        The chosen horizon (steps).
    errors : dict of int to float
        Each candidate's noise-free mean position error (m per step); a candidate the
        scenario's reference is too short for is left out.
    stalled : dict of int to int
        Each candidate's stalled steps (:attr:`sim.Result.stalled_steps`) in that run.
    escapes : dict of int to int
        Each candidate's escapes in that run (steps whose ``step_info()["fallback"]`` is
        ``"escape"``).
    collided : dict of int to bool
        Whether that run collided.
    seconds : float
        The time it took to compute, or to load from the cache (s).
    path : Path or None
        The cache file it was loaded from or saved to; None without the cache.
    loaded : bool
        Whether it was loaded from the cache file rather than computed.
    """

    horizon: int
    errors: dict[int, float]
    stalled: dict[int, int]
    escapes: dict[int, int]
    collided: dict[int, bool]
    seconds: float
    path: Path | None = None
    loaded: bool = False

    def describe(self) -> str:
        """One line: the chosen horizon, where it came from, each candidate's error."""

        def note(h: int) -> str:
            n = self.escapes[h]
            parts = [f"{self.stalled[h]} stalled"] * bool(self.stalled[h])
            parts += [f"{n} escape" + "s" * (n > 1)] * bool(n)
            parts += ["collided"] * self.collided[h]
            return f" ({', '.join(parts)})" if parts else ""

        runs = ", ".join(f"{h}: {e:.3f} m{note(h)}" for h, e in self.errors.items())
        if self.loaded:
            how = f"loaded from {self.path}"
        else:
            how = "chosen, " + ("not cached" if self.path is None else f"saved to {self.path}")
        return (
            f"Horizon {self.horizon}: {how}, in {self.seconds:.3f} s (noise-free mean "
            f"position error per step, {runs})"
        )


def _pick(
    errors: dict[int, float],
    stalled: dict[int, int],
    escapes: dict[int, int],
    collided: dict[int, bool],
) -> int:
    """The rule of the module docstring, over candidates in the order given."""
    first = next(iter(errors))
    base = errors[first]
    best, best_error = first, base
    for h, e in errors.items():
        worse = stalled[h] > stalled[first] or escapes[h] > escapes[first]
        if h == first or collided[h] or worse:
            continue
        if e < SHARE * base and base - e >= MIN_GAIN and e < best_error:
            best, best_error = h, e
    return best


def choose_horizon(
    scenario: Scenario,
    settings: CECSettings,
    build: Callable[[CECSettings], Controller],
    *,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
) -> HorizonChoice:
    """The horizon of ``settings.horizon_candidates`` the CEC tracks ``scenario`` best with.

    Each candidate H is run once without noise, ``build(settings.replace(horizon=H))`` in
    :func:`sim.simulate`; the rule is the module docstring's. Memoised in the process and
    cached on disk.

    Parameters
    ----------
    scenario : Scenario
        The scenario the CEC will run.
    settings : CECSettings
        Its settings (their ``horizon`` is ignored; ``horizon_candidates`` are tried).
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
    record = None if path is None else _load(path, key, settings.horizon_candidates)
    loaded = record is not None
    if record is None:
        record = _runs(scenario, settings, build)
        if path is not None:
            text = json.dumps({"key": key, **record}, sort_keys=True)
            path = _save(folder, path, text)
    errors = {int(h): float(e) for h, e in record["errors"]}
    stalled = {int(h): int(s) for h, s in record["stalled"]}
    escapes = {int(h): int(n) for h, n in record["escapes"]}
    collided = {int(h): bool(c) for h, c in record["collided"]}
    choice = HorizonChoice(
        horizon=_pick(errors, stalled, escapes, collided),
        errors=errors,
        stalled=stalled,
        escapes=escapes,
        collided=collided,
        seconds=time.perf_counter() - start,
        path=path,
        loaded=loaded,
    )
    remember(_MEMO, key, choice, _MEMO_SIZE)
    return choice


def _runs(
    scenario: Scenario, settings: CECSettings, build: Callable[[CECSettings], Controller]
) -> dict[str, list]:
    """Each candidate's noise-free run: [[H, error], ...], stalled steps, escapes,
    collisions."""
    errors, stalled, escapes, collided = [], [], [], []
    first_error: ValueError | None = None
    for h in settings.horizon_candidates:
        try:
            controller = build(settings.replace(horizon=int(h)))
        except ValueError as exc:  # e.g. an open reference too short for this horizon
            first_error = first_error or exc
            continue
        result = simulate(controller, scenario, noise=False)
        errors.append([int(h), float(result.error_trans) / max(result.steps, 1)])
        stalled.append([int(h), int(result.stalled_steps)])
        fallbacks = result.info.get("fallback", np.array([], dtype=str))
        escapes.append([int(h), int(np.count_nonzero(fallbacks == Fallback.ESCAPE.value))])
        collided.append([int(h), bool(result.collisions > 0)])
    if not errors:
        raise first_error  # type: ignore[misc]  # (there was at least one candidate)
    return {"errors": errors, "stalled": stalled, "escapes": escapes, "collided": collided}


@functools.cache
def _code_digest() -> str:
    """The digest of the code a choice depends on: ``mpc``'s and ``sim``'s modules."""
    mpc_dir = Path(__file__).resolve().parent
    sim_dir = Path(sim.scenario.__file__).resolve().parent
    files = [*sorted(mpc_dir.rglob("*.py")), *sorted(sim_dir.rglob("*.py"))]
    return digest_files(files)


def _file_key(scenario: Scenario, settings: CECSettings) -> str:
    """The SHA-256 hex digest naming a choice: the scenario's fingerprint, the settings
    (without ``horizon``), :data:`SHARE`, :data:`MIN_GAIN`, the code, the versions of
    numpy and OSQP and :data:`FORMAT_VERSION`."""
    import osqp

    record = {
        "scenario": scenario.fingerprint(),
        "settings": repr(settings.replace(horizon=None)),
        "share": SHARE,
        "min_gain": MIN_GAIN,
        "code": _code_digest(),
        "numpy": np.__version__,
        "osqp": getattr(osqp, "__version__", "?"),
        "format": FORMAT_VERSION,
    }
    text = json.dumps(record, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _warn(path: Path, reason: str) -> None:
    warnings.warn(f"horizon choice cache {path}: {reason}", RuntimeWarning, stacklevel=5)


def _load(path: Path, key: str, candidates: tuple[int, ...]) -> dict[str, list] | None:
    """The runs saved in ``path`` for ``key``, or None (no file, or one that does not
    match, is corrupt or names other horizons than ``candidates`` or errors that are not
    finite numbers >= 0: a warning, and the runs are made again)."""
    try:
        record = json.loads(path.read_text())
    except (FileNotFoundError, NotADirectoryError):
        return None
    except (OSError, ValueError) as exc:
        _warn(path, f"not readable ({type(exc).__name__}: {exc}); running the candidates again")
        return None
    try:
        ok = record["key"] == key and all(
            len(record[name]) > 0 and all(len(row) == 2 for row in record[name])
            for name in ("errors", "stalled", "escapes", "collided")
        )
        ok = ok and all(
            [row[0] for row in record[name]] == [row[0] for row in record["errors"]]
            for name in ("stalled", "escapes", "collided")
        )
        ok = ok and all(
            isinstance(h, int) and h in candidates and math.isfinite(e) and e >= 0.0
            for h, e in record["errors"]
        )
    except (TypeError, KeyError):
        ok = False
    if not ok:
        _warn(path, "not the choice it is named for (altered or corrupt); running again")
        return None
    mark_used(path)  # the least recently used are pruned
    return record


def _save(folder: Path, path: Path, text: str) -> Path | None:
    """Write ``text`` to ``path`` atomically and prune the folder to :data:`CACHE_FILES`
    choice files; the file, or None if it cannot be written (a warning)."""
    try:
        write_atomic(path, text.encode(), prefix=".horizon-")
    except OSError as exc:
        _warn(path, f"cannot be written ({exc.strerror or type(exc).__name__}); kept in memory")
        return None
    prune(folder, "horizon-*.json", CACHE_FILES)
    return path
