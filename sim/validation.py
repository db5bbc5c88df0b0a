"""Checks of user-supplied parameters, shared by every package of the toolkit.

Each check returns the value converted (``int``, ``float`` or an array) or raises a
``ValueError`` whose message names the parameter, what it must be, and the value received.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["check_int", "check_number", "check_weight_matrix"]


def check_int(name: str, value: Any, minimum: int) -> int:
    """``value`` as an int >= ``minimum`` (bools and floats are refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def _range_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low is None and high is None:
        return ""
    if high is None:
        return f" {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f" {'<' if high_open else '<='} {high:g}"
    return f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def check_number(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """``value`` as a finite float within the optional bounds.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : Any
        What was received.
    low, high : float, optional
        Bounds; ``low_open`` / ``high_open`` exclude them.
    """
    text = f"{name} must be a finite number{_range_text(low, high, low_open, high_open)}"
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{text}, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{text}, got {value!r}") from None
    ok = math.isfinite(out)
    if ok and low is not None:
        ok = out > low if low_open else out >= low
    if ok and high is not None:
        ok = out < high if high_open else out <= high
    if not ok:
        raise ValueError(f"{text}, got {value!r}")
    return out


def check_weight_matrix(name: str, value: Any, definite: bool = True) -> NDArray[np.float64]:
    """A symmetric 2 x 2 weight matrix, from (2, 2) or a (2,) diagonal.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : array_like
        A (2, 2) matrix or the (2,) diagonal of one.
    definite : bool
        Require positive definite (True) or only positive semi-definite (False).
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a (2, 2) matrix or (2,) diagonal, got {value!r}"
        ) from None
    if arr.shape == (2,):
        arr = np.diag(arr)
    if arr.shape != (2, 2):
        raise ValueError(
            f"{name} must be a (2, 2) matrix or (2,) diagonal, got shape {arr.shape}: "
            f"{np.asarray(value).tolist()}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12):
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()}")
    smallest = np.linalg.eigvalsh(arr).min()
    if definite and smallest <= 0:
        raise ValueError(f"{name} must be positive definite, got {arr.tolist()}")
    if not definite and smallest < -1e-12:
        raise ValueError(f"{name} must be positive semi-definite, got {arr.tolist()}")
    return arr
