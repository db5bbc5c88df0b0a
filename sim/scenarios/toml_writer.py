"""Writing a scenario as TOML, for `Scenario.save` and `sim.scenarios.files.save_scenario`.

Kept apart from :mod:`sim.scenarios.files` (the reader, which builds ``Scenario`` objects) so
that :mod:`sim.scenario` can use it without an import cycle: this module needs only the
scenario's fields and the reference classes. The format is described in
:mod:`sim.scenarios.files`.
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.obstacles import LinearPath
from sim.references import REFERENCE_TYPES, Waypoints
from sim.validation import check_path

if TYPE_CHECKING:
    from sim.scenario import Scenario

__all__ = ["MAX_FILE_BYTES", "write_toml"]

#: Largest scenario file read or written, in bytes (1 MiB: a path of
#: :data:`~sim.references.MAX_WAYPOINTS` points takes about 0.5 MB), checked before the
#: file is read, or before it is written.
MAX_FILE_BYTES = 1 << 20


def _toml_string(text: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped."""
    out = []
    for char in text:
        code = ord(char)
        if 0xD800 <= code <= 0xDFFF:
            raise ValueError(f"cannot write the text {text!r}: it holds a lone surrogate")
        if char in ('"', "\\"):
            out.append("\\" + char)
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04x}")
        else:
            out.append(char)
    return '"' + "".join(out) + '"'


def _toml_value(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"cannot write the non-finite number {value!r}")
        return repr(value)  # shortest text that reads back as the same double
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to a scenario file")


def _toml_line(key: str, value) -> str:
    """``key = value``; a table of rows (obstacles, points) one row per line."""
    if isinstance(value, np.ndarray) and value.ndim == 2 and len(value) > 1:
        rows = "".join(f"    {_toml_value(row)},\n" for row in value)
        return f"{key} = [\n{rows}]"
    return f"{key} = {_toml_value(value)}"


def _reference_table(scenario: Scenario) -> dict[str, Any]:
    ref = scenario.reference
    if type(ref) not in REFERENCE_TYPES.values():
        raise ValueError(
            f"a scenario file cannot express the reference {ref!r} (type "
            f"{type(ref).__name__}); the format holds sim.Lissajous, sim.Circle, "
            "sim.Lemniscate and sim.Waypoints references"
        )
    params = ref.to_dict()
    kind = params.pop("type")
    if kind == "waypoints":
        params["points"] = ref.points  # an array: written one row per line
    if "dt" in params and float(params["dt"]) == scenario.dt:
        del params["dt"]  # the scenario's, the default
    return {"type": kind, **params}


def _moving_tables(scenario: Scenario) -> list[str]:
    """The ``[[moving_obstacles]]`` tables, in the reader's form (a callable path refused)."""
    lines: list[str] = []
    for i, obstacle in enumerate(scenario.moving_obstacles):
        path = obstacle.path
        if type(path) is LinearPath:
            params: dict[str, Any] = {
                "type": "linear",
                "start": list(path.start),
                "velocity": list(path.velocity),
                "bounce": path.bounce,
            }
        elif type(path) is Waypoints:
            params = path.to_dict()
            params["points"] = path.points  # an array: written one row per line
            if float(path.dt) == scenario.dt:
                del params["dt"]  # the scenario's, the default
        else:
            raise ValueError(
                f"a scenario file cannot express moving_obstacles[{i}].path {path!r} (type "
                f"{type(path).__name__}); the format holds sim.LinearPath and sim.Waypoints "
                "paths, not callables"
            )
        lines += ["", "[[moving_obstacles]]", _toml_line("radius", obstacle.radius)]
        lines += ["[moving_obstacles.path]"]
        lines += [_toml_line(key, value) for key, value in params.items()]
    return lines


def write_toml(scenario: Scenario, path: str | os.PathLike) -> Path:
    """Write ``scenario`` as a TOML scenario file that :func:`sim.load_scenario` reads back exactly.

    Raises
    ------
    ValueError
        If the reference or a moving obstacle's path (a callable) is of a kind the format
        cannot express, if the text would exceed
        :data:`MAX_FILE_BYTES` (a name of a million characters), or if ``path`` is not a
        regular file (a directory, a FIFO: refused without blocking), lies under a file,
        in a missing directory or cannot be written; nothing is written then, and the
        message names the file.
    """
    path = check_path(path)
    reference = _reference_table(scenario)
    moving = _moving_tables(scenario)
    top = {
        "name": scenario.name,
        "dt": scenario.dt,
        "steps": scenario.steps,
        "x0": scenario.x0,
        "noise_std": scenario.noise_std,
        "v_range": scenario.v_range,
        "w_range": scenario.w_range,
        "bounds": scenario.bounds,
        "obstacles": scenario.obstacles,
    }
    lines = [f"# safe-tracking scenario {scenario.name!r} (sim.load_scenario reads it)"]
    lines += [_toml_line(key, value) for key, value in top.items()]
    lines += ["", "[reference]"]
    lines += [_toml_line(key, value) for key, value in reference.items()]
    lines += moving
    data = ("\n".join(lines) + "\n").encode("utf-8")
    if len(data) > MAX_FILE_BYTES:
        raise ValueError(
            f"{path}: a scenario file must be at most MAX_FILE_BYTES = {MAX_FILE_BYTES} "
            f"bytes, this one would take {len(data)} (the name is {len(scenario.name)} "
            "characters long)"
        )
    _write_bytes(path, data)
    return path


def _write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to the regular file ``path`` without blocking; errors name the file."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        mode = None
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ValueError(f"{path}: cannot write the scenario file: {reason}") from None
    if mode is not None and not stat.S_ISREG(mode):
        raise ValueError(f"{path}: cannot write the scenario file: not a regular file")
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_NONBLOCK", 0)
    flags |= getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags, 0o666)
        with os.fdopen(fd, "wb") as file:
            if not stat.S_ISREG(os.fstat(file.fileno()).st_mode):
                raise ValueError(f"{path}: cannot write the scenario file: not a regular file")
            file.write(data)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise ValueError(f"{path}: cannot write the scenario file: {reason}") from None
