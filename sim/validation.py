"""Checks of user-supplied parameters, shared by every package of the toolkit.

Each check returns the value converted (``int``, ``float``, ``bool`` or an array) or raises
a ``ValueError`` (a ``TypeError`` for :func:`check_bool` and :func:`check_seed` given the
wrong type) whose message names the parameter, what it must be, and the value received.
Strings are never taken for numbers: ``"2.5"`` is refused like ``"abc"``. The parts they
share serve other checks too: :func:`int_within` (an int in a range, with the caller's
message), :func:`within` (whether a float is finite and in bounds) and
:func:`check_instance` (a ``TypeError`` for an object of the wrong class).
"""

from __future__ import annotations

import errno
import math
import os
import stat
import tempfile
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "COORDINATE_LIMIT",
    "MAGNITUDE_LIMIT",
    "FileReadError",
    "WrongTypeError",
    "check_array",
    "check_bool",
    "check_instance",
    "check_int",
    "check_label",
    "check_number",
    "check_path",
    "check_seed",
    "check_weight_matrix",
    "check_writable_folder",
    "file_kind",
    "float_array",
    "int_within",
    "read_regular_file",
    "regular_file_stat",
    "within",
]

_T = TypeVar("_T")


#: Largest absolute coordinate (or radius), in metres, of a scenario: the box, the obstacles,
#: the reference's positions and a :class:`~sim.Waypoints` path's points. 10^9 m keeps every
#: distance and its square far from overflow (so that a point inside an obstacle is never
#: taken for one outside because ``hypot`` overflowed) and a position at sub-micrometre
#: resolution.
COORDINATE_LIMIT = 1e9

#: Largest magnitude of any other number a scenario or a controller's settings take (a
#: time step, a noise deviation, a control limit, a weight, a back-off; 10^9 in its own
#: unit): their products and squares stay far from overflow and within what the QP
#: solvers accept (OSQP takes 10^30 for infinity).
MAGNITUDE_LIMIT = 1e9


class WrongTypeError(TypeError, ValueError):
    """A value of the wrong type (a string, an object, a bool where numbers are expected).

    A :class:`TypeError`, and a :class:`ValueError` too, so that code which caught the
    ``ValueError`` these checks raised before keeps working.
    """


def _holds_bool(value: Any) -> bool:
    """Whether the (nested) list or tuple ``value`` holds a bool, which ``np.asarray``
    would silently turn into 0 or 1 beside numbers."""
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_holds_bool(v) for v in value)
    return False


def float_array(value: Any, copy: bool = True) -> NDArray[np.float64] | None:
    """``value`` as a float array, or None when it is not numbers (ints or floats).

    Strings, objects, booleans and ragged sequences give None, so that the caller raises
    an error that names its parameter; nothing is silently converted. Ints too large for
    int64 are numbers too, converted like ``float()`` does (±inf beyond the float range,
    which the callers' finiteness checks refuse). ``copy=False``
    returns a float array given as it is (the model's hot path).
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError, RecursionError, OverflowError):
        return None
    if _holds_bool(value):
        return None
    if raw.dtype.kind == "O":
        return _real_objects(raw)
    if raw.dtype.kind not in "iuf":
        return None
    return raw.astype(float, copy=copy)


def _real_objects(raw: NDArray[Any]) -> NDArray[np.float64] | None:
    """An object array of real numbers (ints too large for int64, such as ``2**70``, make
    numpy hold them as objects) as floats, as ``float()`` converts each: an int beyond the
    float range (``2**1100``) gives ±inf, which the callers refuse as not finite. None if
    an entry is not a real number."""
    flat = raw.ravel()
    kinds = (int, float, np.integer, np.floating)
    if not all(isinstance(v, kinds) and not isinstance(v, (bool, np.bool_)) for v in flat):
        return None
    out = np.empty(flat.shape, dtype=float)
    for i, v in enumerate(flat):
        try:
            out[i] = float(v)
        except OverflowError:
            out[i] = math.inf if v > 0 else -math.inf
    return out.reshape(raw.shape)


def int_within(
    value: Any,
    minimum: int,
    maximum: int | None,
    text: str,
    wrong_type: type[Exception] = WrongTypeError,
) -> int:
    """``value`` as an int in [minimum, maximum] (None: unbounded above), Python or numpy.

    Bools and floats are refused. Raises ``wrong_type`` for a value that is not an int and
    ``ValueError`` for one out of range, both with the message ``f"{text}, got {value!r}"``
    (``text`` says what the value must be and names it).
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise wrong_type(f"{text}, got {value!r}")
    if value < minimum or (maximum is not None and value > maximum):
        raise ValueError(f"{text}, got {value!r}")
    return int(value)


def check_int(name: str, value: Any, minimum: int, maximum: int | None = None) -> int:
    """``value`` as an int >= ``minimum`` (and <= ``maximum``); bools and floats are refused."""
    bounded = f" in [{minimum}, {maximum}]" if maximum is not None else f" >= {minimum}"
    return int_within(value, minimum, maximum, f"{name} must be an int{bounded}")


def check_bool(name: str, value: Any) -> bool:
    """``value`` as a bool; only ``True``/``False`` (Python or numpy) are accepted."""
    if not isinstance(value, (bool, np.bool_)):
        raise WrongTypeError(f"{name} must be a bool, got {value!r}")
    return bool(value)


def check_path(path: Any, name: str = "path") -> Path:
    """``path`` (a str or a path-like object) as a :class:`~pathlib.Path`: the check of the
    toolkit's readers and writers of files (:func:`sim.load_scenario`,
    :meth:`sim.Scenario.save`, :func:`sim.plot.save_gif`), so that a wrong type is a
    ``TypeError`` naming ``name`` and the value, before anything is computed or written."""
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{name} must be a str or a path-like object, got {_short(path)}")
    return Path(path)


def check_label(name: str, value: Any, optional: bool = False) -> str | None:
    """``value`` itself if it is a str with a visible character: a label shown as a row or
    a key of a table (a controller's name); an empty or blank one would label nothing.
    ``optional``: None is accepted too (and returned).

    Raises
    ------
    TypeError
        If ``value`` is not a str (nor None, when ``optional``).
    ValueError
        If it is empty or only whitespace.
    """
    if optional and value is None:
        return None
    if not isinstance(value, str):
        raise TypeError(
            f"{name} must be a str{' or None' if optional else ''}, got {_short(value)}"
        )
    if not value.strip():
        raise ValueError(f"{name} must be a non-empty label (not only whitespace), got {value!r}")
    return value


def check_seed(name: str, value: Any) -> int | None:
    """A random seed: None or an int >= 0 (what ``np.random.default_rng`` takes)."""
    if value is None:
        return None
    return int_within(value, 0, None, f"{name} must be None or an int >= 0", TypeError)


def check_instance(name: str, value: _T, cls: type | tuple[type, ...], what: str) -> _T:
    """``value`` itself if it is an instance of ``cls``; else a ``TypeError`` naming ``name``,
    ``what`` it must be (``"a sim.Scenario"``) and the type received."""
    if not isinstance(value, cls):
        raise TypeError(f"{name} must be {what}, got {type(value).__name__}")
    return value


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
    limit: float | None = None,
) -> float:
    """``value`` as a finite float within the optional bounds.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : Any
        What was received: an int or float (Python or numpy); bools and strings are refused.
    low, high : float, optional
        Bounds; ``low_open`` / ``high_open`` exclude them.
    limit : float, optional
        The largest magnitude accepted (e.g. :data:`MAGNITUDE_LIMIT`), checked after the
        bounds, with a message of its own.
    """
    text = f"{name} must be a finite number{_range_text(low, high, low_open, high_open)}"
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise WrongTypeError(f"{text}, got {value!r}")
    try:
        out = float(value)
    except TypeError:
        raise WrongTypeError(f"{text}, got {value!r}") from None
    except (ValueError, OverflowError):
        raise ValueError(f"{text}, got {value!r}") from None
    if not within(out, low, high, low_open, high_open):
        raise ValueError(f"{text}, got {value!r}")
    if limit is not None and abs(out) > limit:
        name_of = "MAGNITUDE_LIMIT" if limit == MAGNITUDE_LIMIT else "the limit"
        raise ValueError(
            f"{name} must be at most {name_of} = {limit:g} in magnitude"
            f"{' (sim.validation.MAGNITUDE_LIMIT)' if limit == MAGNITUDE_LIMIT else ''}, "
            f"got {value!r}"
        )
    return out


def within(
    number: float, low: float | None, high: float | None, low_open: bool, high_open: bool
) -> bool:
    """Whether the float ``number`` is finite and within the bounds (None: unbounded on that
    side; ``low_open`` / ``high_open`` exclude them)."""
    ok = math.isfinite(number)
    if ok and low is not None:
        ok = number > low if low_open else number >= low
    if ok and high is not None:
        ok = number < high if high_open else number <= high
    return ok


def check_array(
    name: str, value: Any, shape: tuple[int | None, ...], *, what: str = ""
) -> NDArray[np.float64]:
    """``value`` as a finite float array of ``shape`` (``None`` matches any length).

    Only numbers are accepted (ints and floats, Python or numpy): strings, bools, objects
    and ragged sequences are refused. ``what`` describes the entries for the message (for
    example ``"(x, y, radius)"``).
    """
    shape_text = "(" + ", ".join("n" if s is None else str(s) for s in shape)
    shape_text += ",)" if len(shape) == 1 else ")"
    text = f"{name} must be an array of shape {shape_text}{' ' + what if what else ''}"
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raise ValueError(f"{text}, got {value!r}") from None
    arr = _real_objects(raw) if raw.dtype.kind == "O" and raw.size else None
    if (arr is None and raw.dtype.kind not in "iuf" and raw.size) or _holds_bool(value):
        raise WrongTypeError(f"{text} of numbers, got {_short(value)}")
    arr = raw.astype(float) if arr is None else arr
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        raise ValueError(f"{text}, got shape {arr.shape}: {_short(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {_short(value)}")
    return arr


def _short(value: Any) -> str:
    text = repr(np.asarray(value).tolist()) if isinstance(value, np.ndarray) else repr(value)
    return text if len(text) <= 200 else text[:200] + "..."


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
    arr = float_array(value)
    if arr is None:
        raise WrongTypeError(f"{name} must be a (2, 2) matrix or (2,) diagonal, got {value!r}")
    if arr.shape == (2,):
        arr = np.diag(arr)
    if arr.shape != (2, 2):
        raise ValueError(
            f"{name} must be a (2, 2) matrix or (2,) diagonal, got shape {arr.shape}: "
            f"{np.asarray(value).tolist()}"
        )
    if not np.all(np.isfinite(arr)) or np.abs(arr).max() > MAGNITUDE_LIMIT:
        raise ValueError(
            f"{name} must be finite, its entries within +-MAGNITUDE_LIMIT = "
            f"{MAGNITUDE_LIMIT:g} (sim.validation.MAGNITUDE_LIMIT), got {arr.tolist()}"
        )
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12):
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()}")
    smallest = np.linalg.eigvalsh(arr).min()
    if definite and smallest <= 0:
        raise ValueError(f"{name} must be positive definite, got {arr.tolist()}")
    if not definite and smallest < -1e-12:
        raise ValueError(f"{name} must be positive semi-definite, got {arr.tolist()}")
    return arr


#: The errors of creating a file that say why it cannot be written (an ``ENOENT`` from a
#: folder such as /proc says nothing useful).
_WRITE_ERRORS = frozenset({errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT})


def _dangling_link(path: str | os.PathLike) -> str | None:
    """Why ``path`` cannot be reached when it, or one of its parents, is a symbolic link
    to nothing (``"'a' is a link to 'b', which does not exist"``); else None."""
    path = Path(path)
    for link in (path, *path.parents):
        if link.is_symlink() and not link.exists():
            where = "" if link == path else f"{str(path)!r}: "
            return f"{where}{str(link)!r} is a link to {os.readlink(link)!r}, which does not exist"
    return None


def check_writable_folder(folder: Path, what: str, create: bool = False) -> None:
    """Raise ValueError unless ``folder`` is a writable folder (or, with ``create``, can be
    created as one: its nearest existing ancestor is a writable folder).

    The check creates and deletes a temporary file there (``os.access`` says yes to root
    even on a read-only file system); nothing else is created. The message names
    ``what`` (the parameter, or an option's value already quoted) once, then the folder.
    A link to nothing (the folder or one of its parents) is refused, naming its target.
    """
    shown = repr(str(folder))
    dangling = _dangling_link(folder)
    if dangling is not None:
        raise ValueError(f"{what}: {dangling}")
    if folder.exists():
        if not folder.is_dir():
            raise ValueError(f"{what}: {shown} is not a folder")
        probe = folder
    elif not create:
        raise ValueError(f"{what}: the folder {shown} does not exist")
    else:
        probe = folder.parent
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        if not probe.is_dir():
            raise ValueError(
                f"{what}: {str(probe)!r} is a file, the folder {shown} cannot be created"
            )
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as exc:
        reason = f" ({exc.strerror})" if exc.errno in _WRITE_ERRORS and exc.strerror else ""
        where = f"the folder {str(probe)!r}{reason}"
        if probe != folder:  # the folder asked for does not exist yet: name it too
            where = f"the folder {shown} cannot be created: cannot create a file in {where}"
        else:
            where = f"cannot create a file in {where}"
        raise ValueError(f"{what}: {where}") from None


def file_kind(mode: int) -> str:
    """What a file of ``os.stat`` mode ``mode`` is, for a message: "a folder", "a FIFO",
    "a device", "a socket" or "not a regular file"."""
    kinds = [(stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a device")]
    kinds += [(stat.S_ISBLK, "a device"), (stat.S_ISSOCK, "a socket")]
    return next((kind for test, kind in kinds if test(mode)), "not a regular file")


class FileReadError(ValueError):
    """Why :func:`read_regular_file` could not read a file: ``reason`` is ``"missing"``,
    ``"not regular"`` (``detail`` is :func:`file_kind`'s), ``"too large"`` (``detail``:
    its size, or "more") or ``"unreadable"`` (``detail``: the system's reason)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def regular_file_stat(path: str | os.PathLike) -> os.stat_result:
    """``os.stat(path)`` of a regular file; a :class:`FileReadError` (``"missing"``,
    ``"unreadable"``, ``"not regular"``) otherwise. Nothing is opened, so a FIFO or a
    device is refused without blocking."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise FileReadError("missing", "does not exist") from None
    except (OSError, ValueError) as exc:  # a path under a file, a loop, a NUL byte, ...
        raise FileReadError("unreadable", getattr(exc, "strerror", None) or str(exc)) from None
    if not stat.S_ISREG(info.st_mode):
        raise FileReadError("not regular", file_kind(info.st_mode))
    return info


def read_regular_file(path: str | os.PathLike, max_bytes: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them.

    The path is checked with ``stat`` before it is opened (a FIFO or a device is refused
    without opening it, so nothing blocks or reads without end), opened non-blocking,
    checked again on the open descriptor (in case it was replaced in between), and read
    up to ``max_bytes + 1`` bytes. Every failure is a :class:`FileReadError`, which its
    callers word for their file.
    """
    info = regular_file_stat(path)
    if info.st_size > max_bytes:
        raise FileReadError("too large", f"{info.st_size} bytes")
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    flags |= getattr(os, "O_BINARY", 0)
    try:
        with os.fdopen(os.open(path, flags), "rb") as file:
            mode = os.fstat(file.fileno()).st_mode
            if not stat.S_ISREG(mode):
                raise FileReadError("not regular", file_kind(mode))
            data = file.read(max_bytes + 1)
    except FileNotFoundError:
        raise FileReadError("missing", "does not exist") from None
    except OSError as exc:  # unreadable (permissions), an I/O error
        raise FileReadError("unreadable", exc.strerror or str(exc)) from None
    if len(data) > max_bytes:
        raise FileReadError("too large", "more")
    return data
