"""The discretisation of the error state and of the controls.

The error state of the MDP is ``(t, eth, ex, ey)``, in this axis order everywhere in
:mod:`gpi` (a value array has shape ``(n_t, n_theta, n_x, n_y)``): the time slice ``t`` in
``0 .. n_t - 1`` (the reference's period), the heading error ``eth = wrap(theta - alpha_t)``
on a periodic grid over ``[-pi, pi)`` and the position error ``(ex, ey) = p - r_t`` on a
grid over ``[-extent, extent]^2``. The axes may be non-uniform: with ``concentration``
c > 0 the nodes are ``extent * sinh(c s) / sinh(c)`` for ``s`` uniform in ``[-1, 1]``, finer
near zero error (the spacing grows smoothly by about ``cosh(c)`` from the centre to the
ends). The controls are the product of ``n_v`` speeds and ``n_w`` turn rates spread
uniformly over the scenario's limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim.validation import MAGNITUDE_LIMIT, check_int, check_number

__all__ = ["ACTION_DTYPE", "MAX_CONTROLS", "Grid", "axis_nodes", "periodic_axis_nodes"]

#: The dtype of the greedy control indices of a solved policy.
ACTION_DTYPE = np.int16
#: The most controls ``n_v * n_w`` a :class:`Grid` may have (indices fit ACTION_DTYPE).
MAX_CONTROLS = int(np.iinfo(ACTION_DTYPE).max)


def _concentration(name: str, value) -> float:
    return check_number(name, value, 0.0, 20.0)


def _stretch(s: NDArray[np.float64], c: float) -> NDArray[np.float64]:
    return s if c == 0 else np.sinh(c * s) / math.sinh(c)


def axis_nodes(n: int, extent: float, concentration: float = 0.0) -> NDArray[np.float64]:
    """Nodes of a symmetric axis over ``[-extent, extent]``, finer near zero.

    Parameters
    ----------
    n : int
        Number of nodes, >= 2 (odd counts put a node at zero).
    extent : float
        Half-width of the axis, > 0.
    concentration : float
        Strength c in [0, 20] of ``extent * sinh(c s) / sinh(c)`` with ``s`` uniform in
        [-1, 1]; 0 gives a uniform axis.

    Returns
    -------
    ndarray, shape (n,)
        Strictly increasing nodes, the first ``-extent`` and the last ``extent``.
    """
    n = check_int("n", n, 2)
    extent = check_number("extent", extent, 0.0, low_open=True, limit=MAGNITUDE_LIMIT)
    p = _concentration("concentration", concentration)
    s = np.linspace(-1.0, 1.0, n)
    nodes = extent * _stretch(s, p)
    nodes[0], nodes[-1] = -extent, extent
    if n % 2:
        nodes[n // 2] = 0.0
    return nodes


def periodic_axis_nodes(n: int, concentration: float = 0.0) -> NDArray[np.float64]:
    """Nodes of the periodic heading axis over [-pi, pi), finer near zero.

    Parameters
    ----------
    n : int
        Number of nodes, >= 3. Even counts put nodes at -pi and 0.
    concentration : float
        Strength c in [0, 20] of ``pi * sinh(c s) / sinh(c)`` for ``s = -1 + 2 k / n``; 0 is
        uniform.

    Returns
    -------
    ndarray, shape (n,)
        Strictly increasing nodes in [-pi, pi), the first one -pi.
    """
    n = check_int("n", n, 3)
    p = _concentration("concentration", concentration)
    s = -1.0 + 2.0 * np.arange(n) / n
    nodes = np.pi * _stretch(s, p)
    nodes[0] = -np.pi
    return nodes


@dataclass(frozen=True)
class Grid:
    """Sizes and shapes of the discretised error state and controls.

    Parameters
    ----------
    n_x, n_y : int
        Nodes of the position-error axes, >= 2 (odd puts a node at zero error).
    n_theta : int
        Nodes of the periodic heading-error axis, >= 3.
    n_v, n_w : int
        Number of speeds and turn rates; the controls are their product. ``n_v >= 1``,
        ``n_w >= 1`` (a single value is the middle of the range).
    extent : float
        Half-width in metres of the position-error axes.
    concentration : float
        Non-uniformity c >= 0 of the position axes (see :func:`axis_nodes`); the default
        3 gives 0.09 m cells at zero error and 0.78 m at the ends of [-3, 3] (21 nodes).
        On the course 3 tracked better than 2.5 (100 seeds: mean error_trans 26.7 against
        27.7).
    theta_concentration : float
        Non-uniformity c >= 0 of the heading axis (see :func:`periodic_axis_nodes`).

    The state count of one time slice is ``n_theta * n_x * n_y``; a state of a slice is
    indexed in C order over ``(theta, x, y)``. At most :data:`MAX_CONTROLS` (32767)
    controls ``n_v * n_w``, so that control indices fit in int16.
    """

    n_x: int = 21
    n_y: int = 21
    n_theta: int = 24
    n_v: int = 6
    n_w: int = 11
    extent: float = 3.0
    concentration: float = 3.0
    theta_concentration: float = 1.5

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "n_x", check_int("n_x", self.n_x, 2))
        set_(self, "n_y", check_int("n_y", self.n_y, 2))
        set_(self, "n_theta", check_int("n_theta", self.n_theta, 3))
        set_(self, "n_v", check_int("n_v", self.n_v, 1))
        set_(self, "n_w", check_int("n_w", self.n_w, 1))
        if self.n_v * self.n_w > MAX_CONTROLS:
            raise ValueError(
                f"n_v * n_w must be <= {MAX_CONTROLS} (int16 control indices), got "
                f"{self.n_v} * {self.n_w} = {self.n_v * self.n_w}"
            )
        set_(
            self,
            "extent",
            check_number("extent", self.extent, 0.0, low_open=True, limit=MAGNITUDE_LIMIT),
        )
        set_(self, "concentration", _concentration("concentration", self.concentration))
        set_(
            self,
            "theta_concentration",
            _concentration("theta_concentration", self.theta_concentration),
        )

    @classmethod
    def small(cls) -> Grid:
        """A coarse grid for tests: 11 x 11 x 12 errors, 3 x 5 controls."""
        return cls(n_x=11, n_y=11, n_theta=12, n_v=3, n_w=5)

    @classmethod
    def default(cls) -> Grid:
        """The target grid: 21 x 21 x 24 errors (x 100 slices on the course), 6 x 11 controls."""
        return cls()

    @property
    def x_nodes(self) -> NDArray[np.float64]:
        """Nodes of the x position-error axis."""
        return axis_nodes(self.n_x, self.extent, self.concentration)

    @property
    def y_nodes(self) -> NDArray[np.float64]:
        """Nodes of the y position-error axis."""
        return axis_nodes(self.n_y, self.extent, self.concentration)

    @property
    def theta_nodes(self) -> NDArray[np.float64]:
        """Nodes of the periodic heading-error axis, in [-pi, pi)."""
        return periodic_axis_nodes(self.n_theta, self.theta_concentration)

    @property
    def slice_shape(self) -> tuple[int, int, int]:
        """``(n_theta, n_x, n_y)``, the shape of one time slice of the value function."""
        return (self.n_theta, self.n_x, self.n_y)

    @property
    def states_per_slice(self) -> int:
        """Number of error states in one time slice."""
        return self.n_theta * self.n_x * self.n_y

    @property
    def n_controls(self) -> int:
        """Number of controls ``n_v * n_w``."""
        return self.n_v * self.n_w

    def control_values(
        self, v_range: tuple[float, float], w_range: tuple[float, float]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The speeds and turn rates of the control grid for the given limits.

        Returns
        -------
        v_values : ndarray, shape (n_v,)
        w_values : ndarray, shape (n_w,)
        """

        def spread(n: int, lo: float, hi: float) -> NDArray[np.float64]:
            return np.array([(lo + hi) / 2]) if n == 1 else np.linspace(lo, hi, n)

        return spread(self.n_v, *v_range), spread(self.n_w, *w_range)

    def to_dict(self) -> dict:
        """The fields as a plain dict (for saving)."""
        return {
            "n_x": self.n_x,
            "n_y": self.n_y,
            "n_theta": self.n_theta,
            "n_v": self.n_v,
            "n_w": self.n_w,
            "extent": self.extent,
            "concentration": self.concentration,
            "theta_concentration": self.theta_concentration,
        }
