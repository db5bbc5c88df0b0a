"""A file cache of solved policies: load the policy for a scenario and settings, or solve it.

The cache lives in the user cache directory, ``platformdirs.user_cache_dir("safe-tracking")``
/ ``gpi``, or in the folder named by the environment variable ``SAFE_TRACKING_CACHE_DIR``,
or in ``cache_dir=``; never in the working directory. A file's name is a SHA-256 of
everything the policy depends on: the scenario's MDP fingerprint
(:func:`gpi.mdp_fingerprint`), the grid, the parameters, the solver options, the package
version and the policy file format version, so a policy solved for other settings or by
another version of the code is never reused.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from importlib import metadata
from pathlib import Path
from typing import Any

from gpi.exceptions import PolicyFileError
from gpi.fingerprint import mdp_fingerprint
from gpi.grid import Grid
from gpi.mdp import Parameters
from gpi.policy import FORMAT_VERSION, Policy
from gpi.solver import solve
from sim.scenario import Scenario

__all__ = ["CACHE_DIR_ENV", "cache_dir", "cache_key", "cache_path", "solve_cached"]

#: The environment variable that overrides the default cache folder.
CACHE_DIR_ENV = "SAFE_TRACKING_CACHE_DIR"
#: The distribution name, for the version and the platform cache folder.
DISTRIBUTION = "safe-tracking"
#: Solver options that change how a policy is computed, not what it is.
_NOT_IN_KEY = ("progress", "workers", "backend")


def package_version() -> str:
    """The installed version of ``safe-tracking``, else the one in the source tree's pyproject."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        pass
    pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
    try:
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib
        with open(pyproject, "rb") as f:
            return str(tomllib.load(f)["project"]["version"])
    except (OSError, KeyError, ValueError, ModuleNotFoundError):
        return "unknown"


def cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """The folder of the cached policies.

    ``cache_dir`` if given, else ``$SAFE_TRACKING_CACHE_DIR`` if set and not empty, else
    ``platformdirs.user_cache_dir("safe-tracking") / "gpi"``.
    """
    if cache_dir is not None:
        if not isinstance(cache_dir, (str, os.PathLike)) or str(cache_dir) == "":
            raise TypeError(f"cache_dir must be a non-empty path, got {cache_dir!r}")
        return Path(cache_dir)
    env = os.environ.get(CACHE_DIR_ENV, "")
    if env:
        return Path(env)
    import platformdirs

    return Path(platformdirs.user_cache_dir(DISTRIBUTION)) / "gpi"


def cache_key(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    **solve_options: Any,
) -> str:
    """The SHA-256 hex digest naming the cached policy of these arguments.

    Over the canonical JSON of the MDP fingerprint, ``grid.to_dict()``,
    ``params.to_dict()``, the solver options (without ``progress``, ``workers`` and
    ``backend``, which change how the policy is computed, not what it is), the package
    version and :data:`gpi.policy.FORMAT_VERSION`.
    """
    grid = Grid.default() if grid is None else grid
    if not isinstance(grid, Grid):
        raise TypeError(f"grid must be a gpi.Grid, got {type(grid).__name__}")
    if params is None:
        params = Parameters()
    if not isinstance(params, Parameters):
        raise TypeError(f"params must be a gpi.Parameters, got {type(params).__name__}")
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
        "package": package_version(),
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
        The policy file to use; by default :func:`cache_path` in the cache folder. A file
        given here is checked against the scenario only, not against the settings, and is
        never overwritten: if it exists but cannot be loaded, the error is raised.
    cache_dir : path-like, optional
        Folder of the default cache files (see :func:`gpi.cache.cache_dir`).
    use_cache : bool
        False solves without reading or writing any file (``path`` and ``cache_dir`` are
        then ignored) and returns ``path=None``.

    Raises
    ------
    PolicyFileError
        If an explicitly given ``path`` exists but is corrupt, altered or for another
        scenario.

    Returns
    -------
    policy : Policy
    path : Path or None
        The file it was loaded from or saved to (None without the cache).
    loaded : bool
        True if it came from the file, False if it was solved now.
    """
    if not isinstance(use_cache, (bool,)):
        raise TypeError(f"use_cache must be a bool, got {use_cache!r}")
    if not use_cache:
        return solve(scenario, grid, params, **solve_options), None, False
    given = path is not None
    if given:
        path = Path(path)
    else:
        path = cache_path(scenario, grid, params, cache_dir, **solve_options)
    if path.exists():
        try:
            return Policy.load(path, scenario), path, True
        except PolicyFileError as exc:
            if given:
                raise
            warnings.warn(
                f"cached policy {path} is not usable ({exc}); solving again", stacklevel=2
            )
    policy = solve(scenario, grid, params, **solve_options)
    path.parent.mkdir(parents=True, exist_ok=True)
    policy.save(path)
    return policy, path, False
