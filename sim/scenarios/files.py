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

Omitted scenario keys take the :class:`~sim.Scenario` defaults and omitted reference keys
the class's. Floats are written with ``repr`` precision, so a saved scenario loads back
exactly. Every problem with a file (TOML syntax, an unknown key, a wrong type, a bad
value) is a ``ValueError`` naming the file, the key and the value.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sim.references import Circle, Lemniscate, Lissajous, Waypoints
from sim.scenario import Scenario
from sim.scenarios.toml_writer import write_toml

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["load_scenario", "save_scenario"]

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
        Lissajous,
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
        Circle,
        {
            "radius": "float",
            "period": "int",
            "center": ("floats", 2),
            "clockwise": "bool",
        },
    ),
    "lemniscate": (
        Lemniscate,
        {"A": "float", "period": "int", "center": ("floats", 2)},
    ),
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
        raise ValueError(f"{path}: {key} must be {_kind_text(kind)}, got {value!r}")
    return out


def _check_keys(path: Path, table: dict, allowed, where: str) -> None:
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise ValueError(
            f"{path}: unknown key {where}{unknown[0]!r} = {table[unknown[0]]!r}; "
            f"known keys: {', '.join(allowed)}"
        )


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read a scenario file (TOML, the format of this module's docstring).

    Parameters
    ----------
    path : str or path-like
        The ``.toml`` file.

    Returns
    -------
    Scenario
        Validated; named by its ``name`` key, else by the file's name without ``.toml``.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    ValueError
        For a file that is not TOML, an unknown key, a value of the wrong type or a bad
        value; the message names the file, the key and the value.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"scenario file {str(path)!r} does not exist") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 text file ({exc.reason})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None

    _check_keys(path, data, [*_TOP, "reference"], "")
    if "reference" not in data:
        raise ValueError(f"{path}: missing the [reference] table (with at least type = ...)")
    table = data["reference"]
    if not isinstance(table, dict):
        raise ValueError(f"{path}: reference must be a table [reference], got {table!r}")
    if "type" not in table:
        raise ValueError(
            f"{path}: [reference] needs a type, one of {', '.join(map(repr, _REFERENCES))}"
        )
    ref_type = table["type"]
    if ref_type not in _REFERENCES:
        raise ValueError(
            f"{path}: reference.type must be one of {', '.join(map(repr, _REFERENCES))}, "
            f"got {ref_type!r}"
        )
    cls, schema = _REFERENCES[ref_type]
    ref_keys = {k: v for k, v in table.items() if k != "type"}
    _check_keys(path, ref_keys, ["type", *schema], "reference.")

    fields = {k: _convert(path, k, v, _TOP[k]) for k, v in data.items() if k != "reference"}
    kwargs = {k: _convert(path, f"reference.{k}", v, schema[k]) for k, v in ref_keys.items()}
    dt = fields.get("dt", Scenario.dt)
    if "dt" in schema:  # a waypoint path is timed by the scenario's dt
        kwargs.setdefault("dt", dt)
    if "center" in kwargs:
        kwargs["center"] = tuple(kwargs["center"])
    try:
        reference = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: [reference] (type {ref_type!r}): {exc}") from None
    fields.setdefault("name", path.name[: -len(".toml")] if path.suffix == ".toml" else path.name)
    fields.setdefault("obstacles", np.zeros((0, 3)))
    if "x0" not in fields:
        fields["x0"] = np.asarray(reference(0), dtype=float)
    try:
        return Scenario(reference=reference, **fields)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None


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
        If the reference is of a kind the format cannot express (nothing is written).
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
    return write_toml(scenario, path)
