"""Shortest-path distances to the reference through the free space: where to go round.

The tracking cost of :class:`mpc.TrackingQP` pulls each predicted position p_t straight at
its reference r_t. Behind a wall of obstacles whose back-offs close every gap, that pull
points into the wall, and a plan that sees 4.5 s ahead waits in front of it (random-8,
random-22: ``docs/design/tracking-quality.md``). :class:`PathField` holds, for each
reference point r_j of a scenario, the length D_j(p) of the shortest path from p to r_j
that keeps the first-step back-off m_1 from every obstacle and wall (Dijkstra,
:func:`scipy.sparse.csgraph.dijkstra`, on an 8-connected grid); :meth:`PathField.targets`
replaces r_t, where the straight way is longer than that path by more than ``detour``,
with the point at r_t's distance from p̄_t along the path's direction −∇D(p̄_t): the
plan is pulled round the obstacles by the way that is open, as far as before.

Computed once per scenario and clearance (:func:`path_field`; 0.04-0.12 s on the
built-ins, 2-core VM), memoised in the process and cached on disk like the GPI's policies
(:mod:`sim.cache`: ``$SAFE_TRACKING_CACHE_DIR`` or the user cache folder, files
``field-*.npz``, loaded in about a millisecond). Static discs only.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import math
import os
import time
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import dijkstra

import sim.scenario
from sim.cache import cache_folder, digest_files, mark_used, open_archive, remember, store
from sim.scenario import Scenario
from sim.validation import check_instance, check_number, check_writable_folder

__all__ = [
    "BLOCKED_COST",
    "CACHE_FILES",
    "FORMAT_VERSION",
    "MAX_FIELD_VALUES",
    "PathField",
    "field_resolution",
    "path_field",
]

#: Cost per metre of a grid edge that touches a cell within the clearance of an obstacle
#: or wall, as a multiple of its length: finite, so a reference inside a back-off (and a
#: robot pushed inside one) still has a distance, but a path crosses such cells only
#: where it must.
BLOCKED_COST = 50.0

#: The memo of :func:`path_field`: (scenario fingerprint, clearance, resolution, points).
_MEMO: dict[tuple[str, float, float, int], PathField] = {}
#: Fields kept in the memo at most (the oldest is dropped).
_MEMO_SIZE = 8
#: The version of the field files' format (part of their key).
FORMAT_VERSION = 1
#: Distances a field holds at most (reference points × grid cells; 40 MB as float32, a
#: few seconds of Dijkstra): the built-ins hold 0.4-0.6 M.
MAX_FIELD_VALUES = 10_000_000
#: Field files kept in the cache folder at most (1-2 MB each on the built-ins); the least
#: recently used beyond are deleted when one is written.
CACHE_FILES = 64


@dataclass(frozen=True, eq=False)
class PathField:
    """Shortest-path distances from each reference point, on a grid of the scenario's box.

    Attributes
    ----------
    origin : (float, float)
        The centre of the grid's first cell (m).
    spacing : (float, float)
        The cell sizes along x and y (m).
    distances : ndarray, shape (n, nx, ny), float32
        D_j at the cell centres (m): the length of the shortest grid path to reference
        point j, a metre within the clearance counting :data:`BLOCKED_COST` times.
    references : ndarray, shape (n, 2)
        The reference points r_0 ... r_{n-1}.
    free : ndarray, shape (n,), bool
        Whether r_j keeps the clearance: the targets of the other steps stay r_j (a
        reference inside a back-off is the guide's to go round, ``halfspace_guide``).
    period : int or None
        The reference's period (j = k mod period), else None (j clipped to n − 1).
    clearance : float
        The clearance the paths keep (m; the CEC's m_1 + ``path_corridor`` (m_2 − m_1)
        at an unspent budget).
    seconds : float
        The time it took to compute, or to load from the cache (s).
    path : Path or None
        The cache file it was loaded from or saved to; None without the cache.
    loaded : bool
        Whether it was loaded from the cache file rather than computed.
    """

    origin: tuple[float, float]
    spacing: tuple[float, float]
    distances: NDArray[np.float32]
    references: NDArray[np.float64]
    free: NDArray[np.bool_]
    period: int | None
    clearance: float
    seconds: float
    path: Path | None = None
    loaded: bool = False
    _shape: tuple[int, int] = field(init=False, repr=False)

    _flat: NDArray[np.float32] = field(init=False, repr=False)
    _steps: NDArray[np.intp] = field(init=False, repr=False)
    _origin: NDArray[np.float64] = field(init=False, repr=False)
    _spacing: NDArray[np.float64] = field(init=False, repr=False)
    _last: NDArray[np.float64] = field(init=False, repr=False)
    _strides: NDArray[np.intp] = field(init=False, repr=False)
    _cells: int = field(init=False, repr=False)
    _ahead: dict[int, NDArray[np.intp]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        nx, ny = self.distances.shape[1:]
        object.__setattr__(self, "_shape", (nx, ny))
        # flat (a view): one gather a lookup, a step's hot path
        object.__setattr__(self, "_flat", self.distances.reshape(-1))
        object.__setattr__(self, "_steps", np.array([0, ny, 1, ny + 1], dtype=np.intp))
        object.__setattr__(self, "_origin", np.array(self.origin))
        object.__setattr__(self, "_spacing", np.array(self.spacing))
        object.__setattr__(self, "_last", np.array([nx - 1.0, ny - 1.0]))
        object.__setattr__(self, "_strides", np.array([ny, 1], dtype=np.intp))
        object.__setattr__(self, "_cells", nx * ny)
        object.__setattr__(self, "_ahead", {})

    def _corners(
        self, j: NDArray[np.intp], p: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The distances at the four cell centres round each point (M, 4: (i, k),
        (i + 1, k), (i, k + 1), (i + 1, k + 1)) and the point's offsets in the cell."""
        nx, ny = self._shape
        hx, hy = self.spacing
        fx = np.clip((p[:, 0] - self.origin[0]) / hx, 0.0, nx - 1.0)
        fy = np.clip((p[:, 1] - self.origin[1]) / hy, 0.0, ny - 1.0)
        i = np.minimum(fx.astype(np.intp), nx - 2)
        k = np.minimum(fy.astype(np.intp), ny - 2)
        base = j * (nx * ny) + i * ny + k
        d = self._flat[base[:, None] + self._steps].astype(np.float64)
        return d, fx - i, fy - k

    def lookup(
        self, j: NDArray[np.intp], p: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """D_j(p) and its gradient (bilinear in the cells), for index and point rows.

        ``j`` (M,) reference indices in 0 ... n − 1, ``p`` (M, 2) points (clamped to the
        grid). Returns the distances (M,) and gradients (M, 2).
        """
        d, tx, ty = self._corners(j, p)
        return _bilinear(d, tx, ty), _gradient(d, tx, ty, self.spacing)

    def indices(self, k: int, steps: int) -> NDArray[np.intp]:
        """The reference indices of steps k + 1 ... k + ``steps``."""
        ahead = self._ahead.get(steps)
        if ahead is None:
            ahead = self._ahead[steps] = np.arange(1, steps + 1)
        j = ahead + k
        if self.period is not None:
            return j % self.period
        return np.minimum(j, len(self.references) - 1)

    def targets(
        self,
        k: int,
        nominal: NDArray[np.float64],
        references: NDArray[np.float64],
        detour: float,
    ) -> NDArray[np.float64]:
        """The positions the tracking cost of steps k + 1 ... k + N pulls at.

        ``nominal`` (N, 2) the nominal positions p̄_t, ``references`` (N, 2) r_t. Where
        D(p̄_t) exceeds ‖p̄_t − r_t‖ by more than ``detour`` (m) and r_t keeps the
        clearance, p̄_t − ‖p̄_t − r_t‖ ∇D / ‖∇D‖; else r_t itself (``references``, the
        same object, when no step is replaced).
        """
        j = self.indices(k, len(nominal))
        # the test at the nearest cell centre (within half a cell's diagonal of the
        # bilinear value in the free space): a few array operations at a step that
        # replaces nothing, the usual one. Clamped before rounding, by fmax/fmin, which
        # take a NaN (a step the fallback handles; its straight distance is NaN, so
        # nothing is replaced) to cell 0 rather than cast it to an index
        cell = (nominal - self._origin) / self._spacing
        np.fmax(cell, 0.0, out=cell)
        np.fmin(cell, self._last, out=cell)
        cell = np.rint(cell, out=cell).astype(np.intp)
        near = self._flat[j * self._cells + cell @ self._strides].astype(np.float64)
        gap = nominal - references
        straight = np.sqrt(np.einsum("ij,ij->i", gap, gap))
        use = (near > straight + detour) & self.free[j]
        if not use.any():
            return references
        d, tx, ty = self._corners(j[use], nominal[use])
        grad = _gradient(d, tx, ty, self.spacing)
        norm = np.hypot(grad[:, 0], grad[:, 1])
        moved = norm > 0.0
        if not moved.any():
            return references
        rows = np.flatnonzero(use)[moved]
        out = np.array(references, dtype=float)
        out[rows] = nominal[rows] - (straight[rows] / norm[moved])[:, None] * grad[moved]
        return out


def _bilinear(
    d: NDArray[np.float64], tx: NDArray[np.float64], ty: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Bilinear values from the corners ``d`` (M, 4) of :meth:`PathField._corners`."""
    low = d[:, 0] + tx * (d[:, 1] - d[:, 0])
    high = d[:, 2] + tx * (d[:, 3] - d[:, 2])
    return low + ty * (high - low)


def _gradient(
    d: NDArray[np.float64],
    tx: NDArray[np.float64],
    ty: NDArray[np.float64],
    spacing: tuple[float, float],
) -> NDArray[np.float64]:
    """The gradient (M, 2) of :func:`_bilinear` in x and y."""
    gx = ((d[:, 1] - d[:, 0]) * (1 - ty) + (d[:, 3] - d[:, 2]) * ty) / spacing[0]
    gy = ((d[:, 2] - d[:, 0]) * (1 - tx) + (d[:, 3] - d[:, 1]) * tx) / spacing[1]
    return np.stack([gx, gy], axis=1)


def _grid_graph(blocked: NDArray[np.bool_], hx: float, hy: float) -> sp.csr_matrix:
    """The 8-connected grid graph of cells (nx, ny), an edge's weight its length, times
    :data:`BLOCKED_COST` where it touches a blocked cell."""
    nx, ny = blocked.shape
    index = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, weights = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        ys = slice(max(0, -dy), ny - max(0, dy))
        ys_to = slice(max(0, dy), ny - max(0, -dy))
        a = index[: nx - dx, ys].ravel()
        b = index[dx:, ys_to].ravel()
        length = math.hypot(dx * hx, dy * hy)
        w = length * np.where(blocked.ravel()[a] | blocked.ravel()[b], BLOCKED_COST, 1.0)
        rows += [a, b]
        cols += [b, a]
        weights += [w, w]
    n = nx * ny
    return sp.csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    )


def path_field(
    scenario: Scenario,
    clearance: float,
    resolution: float = 0.1,
    points: int | None = None,
    *,
    cache: bool = True,
    cache_dir: str | os.PathLike | None = None,
) -> PathField:
    """The :class:`PathField` of ``scenario`` keeping ``clearance`` (m), memoised and cached.

    Parameters
    ----------
    scenario : Scenario
        Its box, static discs and reference.
    clearance : float
        The clearance the paths keep from obstacles and walls (m, >= 0).
    resolution : float
        The grid's cell size (m, > 0; default 0.1): the paths are within about 8 % of
        the shortest (the 8-connected grid's metric).
    points : int, optional
        How many reference points r_0 ... r_{n-1}: the period when the reference is
        periodic (the default), else ``scenario.steps + 1`` by default (more for a
        horizon past the end).
    cache : bool
        Read the field from, and save it to, the cache folder (default True; the file
        named by :func:`_file_key`; a corrupt one is computed again, a folder that cannot
        be written gives a ``RuntimeWarning`` and the field kept in memory).
    cache_dir : path-like, optional
        The cache folder (default: :func:`sim.cache.cache_folder`'s ``field``).

    Raises
    ------
    TypeError, ValueError
        For a bad argument, naming it; ``cache_dir`` given but not a writable folder.
    """
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    clearance = check_number("clearance", clearance, 0.0)
    resolution = check_number("resolution", resolution, 0.0, low_open=True)
    if not isinstance(cache, bool):
        raise TypeError(f"cache must be a bool, got {cache!r}")
    folder = cache_folder("field", cache_dir) if cache else None
    if folder is not None and cache_dir is not None:
        check_writable_folder(folder, "cache_dir", create=True)
    period = scenario.period
    if points is None:
        points = period if period is not None else scenario.steps + 1
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 1:
        raise ValueError(f"points must be an int >= 1, got {points!r}")
    n = int(points) if period is None else int(period)
    nx, ny = _checked_grid(scenario, n, resolution)
    key = (scenario.fingerprint(), float(clearance), float(resolution), n)
    memo = _MEMO.get(key)
    if memo is not None:
        return memo
    start = time.perf_counter()
    xmin, xmax, ymin, ymax = scenario.bounds
    hx, hy = (xmax - xmin) / nx, (ymax - ymin) / ny
    origin = (xmin + 0.5 * hx, ymin + 0.5 * hy)
    refs = scenario.references(np.arange(n))[:, :2]
    distances, path, loaded = _cached_distances(
        folder, key, scenario, origin, (hx, hy), (nx, ny), refs
    )
    result = PathField(
        origin=origin,
        spacing=(hx, hy),
        distances=distances,
        references=refs,
        free=scenario.clearance(refs) >= clearance,
        period=period,
        clearance=float(clearance),
        seconds=time.perf_counter() - start,
        path=path,
        loaded=loaded,
    )
    remember(_MEMO, key, result, _MEMO_SIZE)
    return result


def _checked_grid(scenario: Scenario, n: int, resolution: float) -> tuple[int, int]:
    """The grid's cells (nx, ny); a ValueError when the field of ``n`` points on it
    would hold more than :data:`MAX_FIELD_VALUES` distances."""
    nx, ny = _grid_shape(scenario.bounds, resolution)
    if n * nx * ny > MAX_FIELD_VALUES:
        coarsest = field_resolution(scenario, n, resolution)
        hint = "" if coarsest is None else f"; a resolution of {coarsest:.4g} m or more fits"
        raise ValueError(
            f"resolution {resolution} m gives a field of {n} reference points on {nx} x "
            f"{ny} cells, {n * nx * ny:,} distances, more than MAX_FIELD_VALUES = "
            f"{MAX_FIELD_VALUES:,} (mpc.field.MAX_FIELD_VALUES){hint}"
        )
    return nx, ny


def _grid_shape(bounds: tuple[float, ...], resolution: float) -> tuple[int, int]:
    """The cells (nx, ny) of the grid of cell size about ``resolution`` over ``bounds``."""
    xmin, xmax, ymin, ymax = bounds
    return max(2, math.ceil((xmax - xmin) / resolution)), max(
        2, math.ceil((ymax - ymin) / resolution)
    )


def field_resolution(scenario: Scenario, points: int, resolution: float) -> float | None:
    """The finest cell size >= ``resolution`` (m) at which the field of ``points``
    reference points of ``scenario`` holds at most :data:`MAX_FIELD_VALUES` distances;
    None when even the coarsest grid (2 x 2 cells) holds more."""
    if points * 4 > MAX_FIELD_VALUES:
        return None
    xmin, xmax, ymin, ymax = scenario.bounds
    res = max(
        float(resolution), math.sqrt((xmax - xmin) * (ymax - ymin) * points / MAX_FIELD_VALUES)
    )
    while True:  # the cells' ceilings: a few steps of 1 %
        nx, ny = _grid_shape(scenario.bounds, res)
        if points * nx * ny <= MAX_FIELD_VALUES:
            return res
        res *= 1.01


def _cached_distances(
    folder: Path | None,
    key: tuple[str, float, float, int],
    scenario: Scenario,
    origin: tuple[float, float],
    spacing: tuple[float, float],
    shape: tuple[int, int],
    refs: NDArray[np.float64],
) -> tuple[NDArray[np.float32], Path | None, bool]:
    """The distances of :func:`_distances`, loaded from the cache file of ``key`` in
    ``folder`` or computed (and saved there); the file (None without one) and whether
    they were loaded."""
    if folder is None:
        return _distances(scenario, key[1], origin, spacing, shape, refs), None, False
    file_key = _file_key(key)
    path = folder / f"field-{file_key[:32]}.npz"
    distances = _load(path, file_key, (len(refs), *shape))
    if distances is not None:
        return distances, path, True
    distances = _distances(scenario, key[1], origin, spacing, shape, refs)
    return distances, _save(path, file_key, distances), False


def _distances(
    scenario: Scenario,
    clearance: float,
    origin: tuple[float, float],
    spacing: tuple[float, float],
    shape: tuple[int, int],
    refs: NDArray[np.float64],
) -> NDArray[np.float32]:
    """D_j at the cell centres of the grid (n, nx, ny): Dijkstra from each reference's
    nearest cell on the 8-connected grid graph, cells within ``clearance`` blocked."""
    (hx, hy), (nx, ny) = spacing, shape
    xs = origin[0] + hx * np.arange(nx)
    ys = origin[1] + hy * np.arange(ny)
    cells = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    blocked = (scenario.clearance(cells) < clearance).reshape(nx, ny)
    graph = _grid_graph(blocked, hx, hy)
    ci = np.clip(np.rint((refs[:, 0] - origin[0]) / hx).astype(np.intp), 0, nx - 1)
    cj = np.clip(np.rint((refs[:, 1] - origin[1]) / hy).astype(np.intp), 0, ny - 1)
    sources, which = np.unique(ci * ny + cj, return_inverse=True)
    dist = dijkstra(graph, directed=False, indices=sources)
    return dist[which].reshape(len(refs), nx, ny).astype(np.float32)


@functools.cache
def _code_digest() -> str:
    """The digest of the code a field depends on: this module and ``sim``'s modules."""
    sim_dir = Path(sim.scenario.__file__).resolve().parent
    return digest_files([Path(__file__).resolve(), *sorted(sim_dir.glob("*.py"))])


def _file_key(key: tuple[str, float, float, int]) -> str:
    """The SHA-256 hex digest naming the cache file of the memo key ``key``: over the
    scenario's fingerprint, the clearance, the resolution, the number of points,
    :data:`BLOCKED_COST`, the code (this module, ``sim``'s modules) and
    :data:`FORMAT_VERSION`."""
    fingerprint, clearance, resolution, n = key
    record = {
        "scenario": fingerprint,
        "clearance": clearance,
        "resolution": resolution,
        "points": n,
        "blocked_cost": BLOCKED_COST,
        "code": _code_digest(),
        "format": FORMAT_VERSION,
    }
    text = json.dumps(record, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _warn(path: Path, reason: str) -> None:
    warnings.warn(f"path field cache {path}: {reason}", RuntimeWarning, stacklevel=5)


def _load(path: Path, key: str, shape: tuple[int, int, int]) -> NDArray[np.float32] | None:
    """The distances saved in ``path`` for ``key``, or None (no file, or one that does not
    match or is corrupt: a warning, and the field is computed again)."""
    try:
        with open_archive(path) as data:
            meta = json.loads(str(data["meta"]))
            distances = data["distances"]
    except (FileNotFoundError, NotADirectoryError):  # none yet, or no folder (_save says)
        return None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        _warn(path, f"not readable ({type(exc).__name__}: {exc}); computing it again")
        return None
    if (
        not isinstance(meta, dict)
        or meta.get("key") != key
        or distances.shape != shape
        or distances.dtype != np.float32
        or meta.get("sha256") != hashlib.sha256(distances.tobytes()).hexdigest()
    ):
        _warn(path, "not the field it is named for (altered or corrupt); computing it again")
        return None
    mark_used(path)  # the least recently used are pruned
    return distances


def _save(path: Path, key: str, distances: NDArray[np.float32]) -> Path | None:
    """Save ``distances`` as the field file ``path`` (:func:`sim.cache.store`, at most
    :data:`CACHE_FILES` kept); the file, or None if it cannot be written (a warning)."""
    meta = {"key": key, "sha256": hashlib.sha256(distances.tobytes()).hexdigest()}
    buffer = io.BytesIO()
    np.savez(buffer, distances=distances, meta=np.array(json.dumps(meta)))
    problem = store(path, buffer.getvalue(), "field-*.npz", CACHE_FILES)
    if problem is not None:
        _warn(path, f"cannot be written ({problem}); kept in memory")
        return None
    return path
