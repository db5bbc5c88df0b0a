"""A file cache of solved policies: load the policy for a scenario and settings, or solve it.

The cache lives in the user cache directory, ``platformdirs.user_cache_dir("safe-tracking")``
/ ``gpi``, or in the folder named by the environment variable ``SAFE_TRACKING_CACHE_DIR``,
or in ``cache_dir=``; never in the working directory. The folder is checked before anything
is solved (:func:`check_cache_dir`): a file, a folder that cannot be written or a path under
a file is a ``ValueError`` naming where the folder came from and the path.

A file's name is a SHA-256 of everything the policy depends on: the scenario's MDP
fingerprint (:func:`gpi.mdp_fingerprint`), the grid, the parameters, the solver options,
the code that computes it (:func:`source_hash`, a SHA-256 of the ``gpi`` package's source
files) and the policy file format version, so a policy solved for other settings or by
other code is never reused. The package version is not part of the key: it does not change
with the code.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import os
import warnings
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

from gpi.exceptions import PolicyFileError
from gpi.fingerprint import mdp_fingerprint
from gpi.grid import Grid
from gpi.mdp import Parameters
from gpi.policy import FORMAT_VERSION, Policy, policy_path
from gpi.solver import solve
from sim.cache import (
    CACHE_DIR_ENV,
    DISTRIBUTION,
    cache_folder,
    cache_origin,
    digest_files,
    mark_used,
    prune,
)
from sim.scenario import Scenario
from sim.validation import check_instance, check_writable_folder

__all__ = [
    "CACHE_DIR_ENV",
    "CACHE_FILES",
    "cache_dir",
    "cache_key",
    "cache_path",
    "cached_policy",
    "check_cache_dir",
    "policy_factory",
    "policy_path",
    "solve_cached",
    "source_files",
    "source_hash",
]

#: Policy files kept in the cache folder at most (about 4 MB each on the default grid, more
#: on finer ones); the least recently used beyond are deleted when one is saved there
#: (a policy file given as ``path`` is never counted or deleted).
CACHE_FILES = 32

#: Solver options that change how a policy is computed, not what it is.
_NOT_IN_KEY = ("progress", "workers", "backend")
#: The folder of the ``gpi`` package, whose sources :func:`source_hash` covers.
PACKAGE_DIR = Path(__file__).resolve().parent


def package_version() -> str:
    """The installed version of ``safe-tracking``, else the one in the source tree's pyproject.

    For information only: the cache key uses :func:`source_hash`, not this.
    """
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        pass
    pyproject = PACKAGE_DIR.parent / "pyproject.toml"
    try:
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib
        with open(pyproject, "rb") as f:
            return str(tomllib.load(f)["project"]["version"])
    except (OSError, KeyError, ValueError, ModuleNotFoundError):
        return "unknown"


def source_files() -> list[Path]:
    """The ``gpi`` package's source files (``*.py``), sorted by name."""
    return sorted(PACKAGE_DIR.glob("*.py"), key=lambda p: p.name)


def source_hash(files: list[Path] | None = None) -> str:
    """A SHA-256 hex digest of the code that determines a policy.

    Over the names and bytes of ``files`` (by default :func:`source_files`), read now: any
    change to the ``gpi`` sources gives another digest, and so another cache key. About
    0.2 MB read per call.
    """
    return digest_files(source_files() if files is None else files)


def cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """The folder of the cached policies.

    ``cache_dir`` if given, else ``$SAFE_TRACKING_CACHE_DIR`` if set and not empty, else
    ``platformdirs.user_cache_dir("safe-tracking") / "gpi"``, made absolute
    (:func:`sim.cache.cache_folder`). Nothing is checked or created here (see
    :func:`check_cache_dir`).
    """
    return cache_folder("gpi", cache_dir)


def check_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """The cache folder (:func:`cache_dir`), checked to be usable; nothing is created.

    Raises
    ------
    ValueError
        If the folder is a file, cannot be written, or cannot be created (a path under a
        file, an unwritable parent); the message names ``cache_dir``,
        ``SAFE_TRACKING_CACHE_DIR`` or the user cache folder, and the path.
    """
    folder = _cache_dir(cache_dir)
    check_writable_folder(folder, cache_origin(cache_dir), create=True)
    return folder


def cache_key(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    **solve_options: Any,
) -> str:
    """The SHA-256 hex digest naming the cached policy of these arguments.

    Over the canonical JSON of the MDP fingerprint, ``grid.to_dict()``,
    ``params.to_dict()``, the solver options (without ``progress``, ``workers`` and
    ``backend``, which change how the policy is computed, not what it is),
    :func:`source_hash` (the ``gpi`` sources) and :data:`gpi.policy.FORMAT_VERSION`.
    """
    grid = Grid.default() if grid is None else grid
    check_instance("grid", grid, Grid, "a gpi.Grid")
    if params is None:
        params = Parameters()
    check_instance("params", params, Parameters, "a gpi.Parameters")
    options = {k: v for k, v in solve_options.items() if k not in _NOT_IN_KEY}
    try:
        options_json = json.loads(json.dumps(options, sort_keys=True))
    except TypeError:
        raise TypeError(f"solve options must be JSON numbers or strings, got {options!r}") from None
    record = {
        "mdp": mdp_fingerprint(scenario),
        "grid": grid.to_dict(),
        "params": params.to_dict(),
        "solve": options_json,
        "code": source_hash(),
        "format": FORMAT_VERSION,
    }
    text = json.dumps(record, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def cache_path(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    cache_dir: str | os.PathLike | None = None,
    **solve_options: Any,
) -> Path:
    """The cache file of the policy :func:`gpi.solve` returns for these arguments.

    In :func:`gpi.cache.cache_dir` (``cache_dir``, ``$SAFE_TRACKING_CACHE_DIR`` or the user
    cache folder), named by :func:`cache_key`.
    """
    folder = _cache_dir(cache_dir)
    return folder / f"policy-{cache_key(scenario, grid, params, **solve_options)[:32]}.npz"


_cache_dir = cache_dir


def solve_cached(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    *,
    path: str | os.PathLike | None = None,
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
    **solve_options: Any,
) -> tuple[Policy, Path | None, bool]:
    """Load the cached policy for these settings, or solve it with :func:`gpi.solve` and save it.

    Parameters
    ----------
    scenario, grid, params, **solve_options
        As for :func:`gpi.solve`.
    path : path-like, optional
        The policy file to use; by default :func:`cache_path` in the cache folder. ``.npz``
        is appended to a name that does not end in it (:func:`policy_path`, the rule of
        :meth:`gpi.Policy.save` and :meth:`gpi.Policy.load`), and that file is the one
        read, written and returned, so a second call with the same ``path`` loads it
        (``a.NPZ`` is ``a.NPZ.npz``). A file given here is checked against
        the scenario only, not against the settings, and is never overwritten: if it
        exists but cannot be loaded, the error is raised.
    cache_dir : path-like, optional
        Folder of the default cache files (see :func:`gpi.cache.cache_dir`).
    use_cache : bool
        False solves without reading or writing any file and returns ``path=None``;
        ``cache_dir`` is then ignored, and giving ``path`` too is an error.

    Raises
    ------
    ValueError
        Before solving, if the cache folder (or the folder of ``path``) is a file, cannot
        be written or cannot be created (:func:`check_cache_dir`; the message names
        ``SAFE_TRACKING_CACHE_DIR``, ``cache_dir`` or ``path`` and the path), or if
        ``path`` is given with ``use_cache=False``.
    PolicyFileError
        If an explicitly given ``path`` exists but is corrupt, altered or for another
        scenario.

    Returns
    -------
    policy : Policy
    path : Path or None
        The file it was loaded from or saved to (None without the cache, or when the
        cache file could not be written: a warning says why).
    loaded : bool
        True if it came from the file, False if it was solved now.
    """
    if not isinstance(use_cache, bool):
        raise TypeError(f"use_cache must be a bool, got {use_cache!r}")
    if not use_cache:
        if path is not None:
            raise ValueError(
                f"path={os.fspath(path)!r} and use_cache=False exclude each other: a policy "
                "file is read or written only with the cache"
            )
        return solve(scenario, grid, params, **solve_options), None, False
    given = path is not None
    if given:
        path = policy_path(path)
        if not path.exists():
            check_writable_folder(path.parent, f"path {str(path)!r}", create=True)
        elif path.is_dir():
            raise ValueError(f"path {str(path)!r} is a folder, not a policy file")
    else:
        check_cache_dir(cache_dir)
        path = cache_path(scenario, grid, params, cache_dir, **solve_options)
    policy = _load(path, scenario, given) if path.exists() else None
    if policy is not None:
        return policy, path, True
    policy = solve(scenario, grid, params, **solve_options)
    return policy, _save(policy, path, given), False


def _load(path: Path, scenario: Scenario, given: bool) -> Policy | None:
    """The policy in the existing file ``path``, marked used when it is a cache file (the
    eviction keeps what is used); None, with a warning, for a cache file that is not
    usable (it is solved again). A ``path`` the caller gave that is not usable raises the
    :class:`~gpi.exceptions.PolicyFileError`."""
    try:
        policy = Policy.load(path, scenario)
    except PolicyFileError as exc:
        if given:
            raise
        warnings.warn(f"cached policy {path} is not usable ({exc}); solving again", stacklevel=3)
        return None
    if not given:
        mark_used(path)
    return policy


def _save(policy: Policy, path: Path, given: bool) -> Path | None:
    """Save the policy solved for the cache file ``path`` (a cache file: the folder then
    pruned to :data:`CACHE_FILES` policies); None, with a warning, when the
    cache file cannot be written (a folder in its place, a full disk, a folder changed
    since it was checked), so the solve is not lost. A ``path`` the caller gave that
    cannot be written raises the OSError."""
    try:
        saved = policy.save(path)
    except OSError as exc:
        if given:
            raise
        reason = exc.strerror or str(exc)
        message = f"cached policy {path} cannot be written ({reason}); not cached"
        warnings.warn(message, stacklevel=3)
        return None
    if not given:
        prune(saved.parent, "policy-*.npz", CACHE_FILES, spare=saved)
    return saved


def _note(policy: Policy, path: Path | None, loaded: bool) -> str:
    """One line saying where the policy came from."""
    if loaded:
        return f"GPI policy loaded from {path}"
    res = policy.result
    return (
        f"GPI policy solved in {res.build_time + res.solve_time:.1f} s "
        f"({res.nit} iterations, converged={res.success}); "
        + ("not cached" if path is None else f"saved to {path}")
    )


def cached_policy(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    *,
    report: Callable[[str], Any] | None = None,
    **options: Any,
) -> Policy:
    """The policy of :func:`solve_cached` (the controller ``sim.lab.controllers`` calls "gpi").

    ``report``, if given, is called with one line saying whether the policy was loaded
    (and from where) or solved (in how long, and where it was saved). The other keywords
    are :func:`solve_cached`'s.
    """
    policy, path, loaded = solve_cached(scenario, grid, params, **options)
    if report is not None:
        report(_note(policy, path, loaded))
    return policy


def policy_factory(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    *,
    report: Callable[[str], Any] | None = None,
    **options: Any,
) -> Callable[[], Policy]:
    """Solve or load the policy now; a picklable factory of it for worker processes.

    The factory loads the policy file (:meth:`gpi.Policy.load`, by its absolute path, so
    a worker started in another working directory loads the same file) when there is one, else
    (``use_cache=False``) returns a copy of the policy solved here. Keywords as for
    :func:`cached_policy`.
    """
    policy, path, loaded = solve_cached(scenario, grid, params, **options)
    if report is not None:
        report(_note(policy, path, loaded))
    if path is None:
        return functools.partial(copy.deepcopy, policy)
    return functools.partial(Policy.load, path.absolute(), scenario)  # whatever the cwd
