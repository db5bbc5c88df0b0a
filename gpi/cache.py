"""A file cache of solved policies: load the policy for a scenario and settings, or solve it.

The file name carries the scenario's fingerprint and a digest of the grid, the parameters
and the solver options, so a policy solved for other settings is never reused by mistake.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path
from typing import Any

from gpi.exceptions import PolicyFileError
from gpi.grid import Grid
from gpi.mdp import Parameters
from gpi.policy import Policy
from gpi.solver import solve
from sim.scenario import Scenario

__all__ = ["cache_path", "solve_cached"]


def cache_path(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    cache_dir: str | os.PathLike = ".gpi_cache",
    **solve_options: Any,
) -> Path:
    """The cache file of the policy :func:`gpi.solve` returns for these arguments."""
    grid = Grid.default() if grid is None else grid
    params = Parameters() if params is None else params
    options = sorted((k, v) for k, v in solve_options.items() if k not in ("progress",))
    digest = hashlib.sha256(repr((grid, params, options)).encode()).hexdigest()[:8]
    return Path(cache_dir) / f"policy-{scenario.fingerprint()}-{digest}.npz"


def solve_cached(
    scenario: Scenario,
    grid: Grid | None = None,
    params: Parameters | None = None,
    *,
    path: str | os.PathLike | None = None,
    cache_dir: str | os.PathLike = ".gpi_cache",
    **solve_options: Any,
) -> tuple[Policy, Path, bool]:
    """Load the cached policy for these settings, or solve it with :func:`gpi.solve` and save it.

    Parameters
    ----------
    scenario, grid, params, **solve_options
        As for :func:`gpi.solve`.
    path : path-like, optional
        The policy file to use; by default :func:`cache_path` in ``cache_dir``. A file given
        here is checked against the scenario only, not against the settings, and is never
        overwritten: if it exists but cannot be loaded, the error is raised.
    cache_dir : path-like
        Folder of the default cache files.

    Raises
    ------
    PolicyFileError
        If an explicitly given ``path`` exists but is corrupt or for another scenario.

    Returns
    -------
    policy : Policy
    path : Path
        The file it was loaded from or saved to.
    loaded : bool
        True if it came from the file, False if it was solved now.
    """
    given = path is not None
    path = Path(path) if given else cache_path(scenario, grid, params, cache_dir, **solve_options)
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
