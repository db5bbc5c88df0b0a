"""The geometry of the free space: signed clearance of positions, the one implementation.

The free space is a box ``(xmin, xmax, ymin, ymax)`` minus discs ``(cx, cy, r)``. The
clearance of a position is its signed distance to the free space's edge: positive inside,
negative inside a disc or outside the box. Every clearance in the toolkit — the simulator's
collisions and metrics (:meth:`sim.Scenario.clearance`), the escape check, the CEC's safety
checks, the GPI's unsafe nodes — is computed here, for points or batches
(:func:`clearance`), for one point at a time in a controller's step
(:func:`point_distances`, the distances to each wall and disc, about three times faster
than :func:`clearance` on one point; :func:`distances` for batches) or for the product
grids of the GPI (:func:`grid_clearance`, equal bit for bit to :func:`clearance` of the
stacked grid).

Moving obstacles (:mod:`sim.obstacles`) enter as time-indexed discs: :func:`clearance`
takes discs of shape (..., n, 3) broadcast against the positions' leading axes (the discs
at each position's step, :meth:`sim.Scenario.obstacles_at`), and :func:`point_distances` and
:func:`grid_clearance` take the discs of the one step they look at.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["clearance", "distances", "grid_clearance", "point_distances"]


def clearance(
    p: NDArray[np.float64], bounds: tuple[float, float, float, float], obstacles: NDArray
) -> NDArray[np.float64]:
    """Signed distance of positions ``p`` (..., 2) to the edge of the free space, (...,).

    Parameters
    ----------
    p : ndarray, shape (..., 2)
        Positions in metres (validated by the caller).
    bounds : (xmin, xmax, ymin, ymax)
    obstacles : ndarray, shape (n, 3) or (..., n, 3)
        Discs ``(cx, cy, r)``; may be empty. With leading axes (time-indexed discs, e.g.
        the discs at each position's step) they broadcast against ``p``'s leading axes:
        position ``p[i]`` is measured against the discs ``obstacles[i]``.
    """
    xmin, xmax, ymin, ymax = bounds
    px, py = p[..., 0], p[..., 1]
    box = np.minimum(np.minimum(px - xmin, xmax - px), np.minimum(py - ymin, ymax - py))
    if np.size(obstacles) == 0:
        return box
    # sqrt(dx² + dy²): the arithmetic of np.linalg.norm over the last axis, without its
    # overhead (this runs at every step of a controller near a moving disc)
    dx = px[..., None] - obstacles[..., 0]
    dy = py[..., None] - obstacles[..., 1]
    dist = np.sqrt(dx * dx + dy * dy) - obstacles[..., 2]
    return np.minimum(box, dist.min(axis=-1))


def distances(
    p: NDArray[np.float64], bounds: tuple[float, float, float, float], obstacles: NDArray
) -> NDArray[np.float64]:
    """Signed distances of positions ``p`` (N, 2) to the four walls (x_min, x_max, y_min,
    y_max), then to each disc of ``obstacles`` (n, 3): shape (N, 4 + n), in metres.

    :func:`point_distances` for a batch; the least entry of a row is the position's
    :func:`clearance` (up to the last bit).
    """
    xmin, xmax, ymin, ymax = bounds
    px, py = p[:, 0:1], p[:, 1:2]
    dx = px - obstacles[:, 0]
    dy = py - obstacles[:, 1]
    discs = np.sqrt(dx * dx + dy * dy) - obstacles[:, 2]
    return np.hstack([px - xmin, xmax - px, py - ymin, ymax - py, discs])


def grid_clearance(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    bounds: tuple[float, float, float, float],
    obstacles: NDArray,
) -> NDArray[np.float64]:
    """:func:`clearance` of the product grids of ``x`` (..., n_x) and ``y`` (..., n_y).

    Returns shape (..., n_x, n_y), equal bit for bit to :func:`clearance` of the stacked
    positions ``(x[..., i], y[..., j])`` (the same float operations: box edges, then
    ``sqrt(dx^2 + dy^2) - r`` per obstacle), but computed per axis where it separates, so
    many times faster on large grids.
    """
    xmin, xmax, ymin, ymax = bounds
    box_x = np.minimum(x - xmin, xmax - x)[..., :, None]
    box_y = np.minimum(y - ymin, ymax - y)[..., None, :]
    out = np.minimum(box_x, box_y)
    for cx, cy, r in obstacles:
        dx = x - cx
        dy = y - cy
        dist = np.sqrt((dx * dx)[..., :, None] + (dy * dy)[..., None, :])
        dist -= r
        np.minimum(out, dist, out=out)
    return out


def point_distances(
    px: float,
    py: float,
    bounds: tuple[float, float, float, float],
    obstacles: NDArray[np.float64],
    out: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Signed distances of the point (px, py) to the four walls, then to each disc.

    Its least entry is the point's clearance; it may differ from :func:`clearance` in the
    last bit (``np.hypot`` against ``np.linalg.norm``, up to 4e-16 m).

    Parameters
    ----------
    px, py : float
        The position in metres.
    bounds : (xmin, xmax, ymin, ymax)
    obstacles : ndarray, shape (3, n)
        The discs as rows of centre x, centre y and radius (the transpose of a scenario's
        ``obstacles``, contiguous, so that a step reads each column without a copy).
    out : ndarray, shape (4 + n,), optional
        Written in place and returned (no allocation in a controller's step).
    """
    xmin, xmax, ymin, ymax = bounds
    d = np.empty(4 + obstacles.shape[1]) if out is None else out
    d[0], d[1], d[2], d[3] = px - xmin, xmax - px, py - ymin, ymax - py
    if len(d) > 4:
        np.subtract(np.hypot(px - obstacles[0], py - obstacles[1]), obstacles[2], out=d[4:])
    return d
