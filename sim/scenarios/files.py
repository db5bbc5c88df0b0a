"""Scenario files in TOML: :func:`load_scenario` and :func:`save_scenario` (``Scenario.save``).

The format (every key but ``[reference].type`` may be omitted)::

    name = "my-lab"                 # default: the file's name without .toml
    dt = 0.5
    steps = 240
    x0 = [1.5, 0.0, 1.5707963267948966]   # default: the reference's start and heading
    noise_std = [0.04, 0.04, 0.004]
    v_range = [0.0, 1.0]
    w_range = [-1.0, 1.0]
    bounds = [-3.0, 3.0, -3.0, 3.0]  # xmin, xmax, ymin, ymax
    obstacles = [[-2.0, -2.0, 0.5], [1.0, 2.0, 0.5]]   # x, y, radius; default none

    [reference]
    type = "lissajous"              # or "circle", "lemniscate", "waypoints"
    # then the keyword arguments of that class (sim.Lissajous, sim.Circle,
    # sim.Lemniscate, sim.Waypoints), each optional; dt is the scenario's

    [[moving_obstacles]]            # optional, repeatable: a disc on a known path
    radius = 0.3
    [moving_obstacles.path]
    type = "linear"                 # centre at step k: start + k * dt * velocity (m/s)
    start = [-2.5, 0.0]
    velocity = [0.2, 0.0]
    bounce = false                  # true: reflect where the disc meets the box

    [[moving_obstacles]]
    radius = 0.25
    [moving_obstacles.path]
    type = "waypoints"              # centre at step k: sim.Waypoints(points, speed, dt,
    points = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0]]   # closed)(k)[:2]
    speed = 0.3
    closed = true

Omitted scenario keys take the :class:`~sim.Scenario` defaults and omitted reference keys
the class's. Floats are written with ``repr`` precision, so a saved scenario loads back
exactly. Every problem with a file (TOML syntax, an unknown key, a wrong type, a bad
value) is a ``ValueError`` naming the file, the key and the value: so is a path that is
not a regular file (a directory, a FIFO, a device: refused before it is opened, so that
nothing blocks), a path under a file, an unreadable file, a file larger than
:data:`MAX_FILE_BYTES` (1 MiB), a file that is not UTF-8 (a UTF-8 byte-order mark is
allowed) and TOML nested too deeply to parse. A missing file is a ``FileNotFoundError``
that is also a ``ValueError``. The suffix ``.toml`` is matched in any case: ``LAB.TOML``
is the scenario ``LAB``, as for :func:`sim.make_scenario`.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sim.obstacles import MAX_MOVING_OBSTACLES, LinearPath, MovingObstacle
from sim.references import REFERENCE_TYPES, Waypoints
from sim.scenario import Scenario
from sim.scenarios.toml_writer import MAX_FILE_BYTES, write_toml
from sim.validation import FileReadError, check_instance, check_path, read_regular_file

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["MAX_FILE_BYTES", "load_scenario", "save_scenario"]


class _MissingScenarioFile(FileNotFoundError, ValueError):
    """A scenario file that does not exist: a FileNotFoundError and a ValueError."""


# key -> kind; kinds: "float", "int", "bool", "str", ("floats", n), ("rows", n)
_TOP: dict[str, Any] = {
    "name": "str",
    "dt": "float",
    "steps": "int",
    "x0": ("floats", 3),
    "noise_std": ("floats", 3),
    "v_range": ("floats", 2),
    "w_range": ("floats", 2),
    "bounds": ("floats", 4),
    "obstacles": ("rows", 3),
}
_REFERENCES: dict[str, tuple[type, dict[str, Any]]] = {
    "lissajous": (
        REFERENCE_TYPES["lissajous"],
        {
            "A": "float",
            "B": "float",
            "period": "int",
            "ratio": "int",
            "delta": "float",
            "center": ("floats", 2),
        },
    ),
    "circle": (
        REFERENCE_TYPES["circle"],
        {
            "radius": "float",
            "period": "int",
            "center": ("floats", 2),
            "clockwise": "bool",
        },
    ),
    "lemniscate": (
        REFERENCE_TYPES["lemniscate"],
        {"A": "float", "period": "int", "center": ("floats", 2)},
    ),
    "waypoints": (
        REFERENCE_TYPES["waypoints"],
        {"points": ("rows", 2), "speed": "float", "closed": "bool", "dt": "float"},
    ),
}


#: The path types of ``[moving_obstacles.path]`` and their keys (``type`` aside).
_PATHS: dict[str, tuple[type, dict[str, Any]]] = {
    "linear": (LinearPath, {"start": ("floats", 2), "velocity": ("floats", 2), "bounce": "bool"}),
    "waypoints": (
        Waypoints,
        {"points": ("rows", 2), "speed": "float", "closed": "bool", "dt": "float"},
    ),
}


def _kind_text(kind) -> str:
    if isinstance(kind, tuple):
        what, n = kind
        return f"a list of {n} numbers" if what == "floats" else f"a list of [{n} numbers] rows"
    return {"float": "a number", "int": "an integer", "bool": "true or false", "str": "a string"}[
        kind
    ]


def _short(value) -> str:
    """``repr(value)``, cut to 200 characters (a value of a file can be huge or deep)."""
    try:
        text = repr(value)
    except (RecursionError, ValueError):
        text = f"<a {type(value).__name__} nested too deeply to show>"
    return text if len(text) <= 200 else text[:200] + "..."


def _is_number(value) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        float(value)
    except OverflowError:  # an integer beyond the float range
        return False
    return True


def _convert(path: Path, key: str, value, kind):
    """``value`` of the file as ``kind``, or a ValueError naming the file and the key."""
    ok = False
    if kind == "float":
        ok = _is_number(value)
        out = float(value) if ok else None
    elif kind == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
        out = value
    elif kind == "bool":
        ok = isinstance(value, bool)
        out = value
    elif kind == "str":
        ok = isinstance(value, str)
        out = value
    else:
        what, n = kind
        if what == "floats":
            ok = isinstance(value, list) and len(value) == n and all(map(_is_number, value))
            out = [float(v) for v in value] if ok else None
        else:
            ok = isinstance(value, list) and all(
                isinstance(row, list) and len(row) == n and all(map(_is_number, row))
                for row in value
            )
            out = np.array(value, dtype=float).reshape(-1, n) if ok else None
    if not ok:
        raise ValueError(f"{path}: {key} must be {_kind_text(kind)}, got {_short(value)}")
    return out


def _check_keys(path: Path, table: dict, allowed, where: str) -> None:
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise ValueError(
            f"{path}: unknown key {where}{unknown[0]!r} = {_short(table[unknown[0]])}; "
            f"known keys: {', '.join(allowed)}"
        )


def _read_text(path: Path) -> str:
    """The text of the scenario file ``path`` (:func:`sim.validation.read_regular_file`, at
    most :data:`MAX_FILE_BYTES`, UTF-8); every failure names the file."""
    try:
        data = read_regular_file(path, MAX_FILE_BYTES)
    except FileReadError as exc:
        if exc.reason == "missing":
            raise _MissingScenarioFile(f"scenario file {str(path)!r} does not exist") from None
        if exc.reason == "not regular":
            message = f"a scenario file must be a regular file, got {exc.detail}"
        elif exc.reason == "too large":
            message = (
                f"a scenario file must be at most MAX_FILE_BYTES = {MAX_FILE_BYTES} bytes, "
                f"got {exc.detail}"
            )
        else:
            message = f"cannot read the scenario file: {exc.detail}"
        raise ValueError(f"{path}: {message}") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 text file ({exc.reason})") from None


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read a scenario file (TOML, the format of this module's docstring).

    Parameters
    ----------
    path : str or path-like
        The ``.toml`` file (the suffix in any case), a regular file of at most
        :data:`MAX_FILE_BYTES` bytes of UTF-8.

    Returns
    -------
    Scenario
        Validated; named by its ``name`` key, else by the file's name without its
        ``.toml`` suffix (matched in any case: ``LAB.TOML`` gives ``LAB``).

    Raises
    ------
    FileNotFoundError
        If there is no such file (the exception is also a ``ValueError``).
    ValueError
        For a path that is not a readable regular file (a directory, a FIFO, a device, a
        path under a file, no read permission), a file larger than :data:`MAX_FILE_BYTES`,
        a file that is not UTF-8 TOML or is nested too deeply, an unknown key, a value of
        the wrong type or a bad value; the message names the file (and the key and the
        value).
    TypeError
        If ``path`` is not a str or a path-like object.
    """
    path = check_path(path)
    text = _read_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ValueError(f"{path}: not a usable TOML file: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    try:
        return _scenario_of(path, data)
    except RecursionError:
        raise ValueError(f"{path}: not a usable scenario file: nested too deeply") from None


def _typed_table(
    path: Path, table: Any, types: dict[str, tuple[type, dict[str, Any]]], where: str, name: str
) -> tuple[str, type, dict[str, Any], dict[str, Any]]:
    """A table with a ``type`` key naming one of ``types``: (type, class, schema, the other
    keys converted by the schema); every error names ``path`` and the key (``where``)."""
    if not isinstance(table, dict):
        raise ValueError(f"{path}: {where} must be a table [{name}], got {_short(table)}")
    if "type" not in table:
        raise ValueError(f"{path}: [{name}] needs a type, one of {', '.join(map(repr, types))}")
    kind = table["type"]
    if not isinstance(kind, str) or kind not in types:
        raise ValueError(
            f"{path}: {where}.type must be one of {', '.join(map(repr, types))}, got {_short(kind)}"
        )
    cls, schema = types[kind]
    keys = {k: v for k, v in table.items() if k != "type"}
    _check_keys(path, keys, ["type", *schema], f"{where}.")
    kwargs = {k: _convert(path, f"{where}.{k}", v, schema[k]) for k, v in keys.items()}
    return kind, cls, schema, kwargs


def _scenario_of(path: Path, data: dict) -> Scenario:
    """The scenario of the parsed file ``data`` (every error names ``path``)."""
    _check_keys(path, data, [*_TOP, "reference", "moving_obstacles"], "")
    if "reference" not in data:
        raise ValueError(f"{path}: missing the [reference] table (with at least type = ...)")
    ref_type, cls, schema, kwargs = _typed_table(
        path, data["reference"], _REFERENCES, "reference", "reference"
    )

    fields = {
        k: _convert(path, k, v, _TOP[k])
        for k, v in data.items()
        if k not in ("reference", "moving_obstacles")
    }
    dt = fields.get("dt", Scenario.dt)
    if "dt" in schema:  # a waypoint path is timed by the scenario's dt
        kwargs.setdefault("dt", dt)
    if "center" in kwargs:
        kwargs["center"] = tuple(kwargs["center"])
    try:
        reference = cls(**kwargs)
    except (TypeError, ValueError, ArithmeticError) as exc:
        raise ValueError(f"{path}: [reference] (type {ref_type!r}): {exc}") from None
    fields.setdefault("name", path.stem if path.suffix.lower() == ".toml" else path.name)
    fields.setdefault("obstacles", np.zeros((0, 3)))
    if "moving_obstacles" in data:
        fields["moving_obstacles"] = _moving_obstacles(path, data["moving_obstacles"], dt)
    try:
        if "x0" not in fields:
            fields["x0"] = np.asarray(reference(0), dtype=float)
        return Scenario(reference=reference, **fields)
    except (TypeError, ValueError, ArithmeticError) as exc:
        raise ValueError(f"{path}: {exc}") from None


def _moving_obstacles(path: Path, tables, dt: float) -> list[MovingObstacle]:
    """The ``[[moving_obstacles]]`` of the file (every error names ``path`` and the key)."""
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise ValueError(
            f"{path}: moving_obstacles must be an array of tables [[moving_obstacles]], got "
            f"{_short(tables)}"
        )
    if len(tables) > MAX_MOVING_OBSTACLES:
        raise ValueError(
            f"{path}: moving_obstacles must hold at most MAX_MOVING_OBSTACLES = "
            f"{MAX_MOVING_OBSTACLES} tables, got {len(tables)}"
        )
    out = []
    for i, table in enumerate(tables):
        where = f"moving_obstacles[{i}]"
        _check_keys(path, table, ["radius", "path"], f"{where}.")
        for key in ("radius", "path"):
            if key not in table:
                raise ValueError(f"{path}: {where} needs a {key} ({where}.{key} is missing)")
        radius = _convert(path, f"{where}.radius", table["radius"], "float")
        kind, cls, _, kwargs = _typed_table(
            path, table["path"], _PATHS, f"{where}.path", "moving_obstacles.path"
        )
        if kind == "linear":
            for key in ("start", "velocity"):
                if key not in kwargs:
                    raise ValueError(f"{path}: {where}.path (type 'linear') needs {key}")
        else:
            if "points" not in kwargs:
                raise ValueError(f"{path}: {where}.path (type 'waypoints') needs points")
            kwargs.setdefault("dt", dt)
        try:
            out.append(MovingObstacle(radius, cls(**kwargs)))
        except (TypeError, ValueError, ArithmeticError) as exc:
            raise ValueError(f"{path}: {where} (path type {kind!r}): {exc}") from None
    return out


def save_scenario(scenario: Scenario, path: str | os.PathLike) -> Path:
    """Write ``scenario`` as a TOML scenario file that :func:`load_scenario` reads back exactly.

    Parameters
    ----------
    scenario : Scenario
        What to write; its reference must be a sim.Lissajous, sim.Circle, sim.Lemniscate
        or sim.Waypoints.
    path : str or path-like
        The file to write (overwritten); its directory must exist.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ValueError
        If the reference is of a kind the format cannot express, if the file would exceed
        :data:`MAX_FILE_BYTES`, or if ``path`` is not a regular file (a directory, a FIFO:
        refused without blocking) or cannot be written (nothing is written; the message
        names the file).
    """
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    return write_toml(scenario, path)
