"""Writing a scenario as TOML, for `Scenario.save` and `sim.scenario_file.save_scenario`.

Kept apart from :mod:`sim.scenarios.files` (the reader, which builds ``Scenario`` objects) so
that :mod:`sim.scenario` can use it without an import cycle: this module needs only the
scenario's fields and the reference classes. The format is described in
:mod:`sim.scenarios.files`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.references import Circle, Lemniscate, Lissajous, Waypoints

if TYPE_CHECKING:
    from sim.scenario import Scenario

__all__ = ["write_toml"]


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
    kind = {Lissajous: "lissajous", Circle: "circle", Lemniscate: "lemniscate"}.get(type(ref))
    if type(ref) is Waypoints:
        params: dict[str, Any] = {
            "points": ref.points,
            "speed": ref.speed,
            "closed": ref.closed,
            "dt": ref.dt,
        }
        kind = "waypoints"
    elif kind is not None:
        params = ref._params()
        params["center"] = list(params["center"])
    else:
        raise ValueError(
            f"a scenario file cannot express the reference {ref!r} (type "
            f"{type(ref).__name__}); the format holds sim.Lissajous, sim.Circle, "
            "sim.Lemniscate and sim.Waypoints references"
        )
    if "dt" in params and float(params["dt"]) == scenario.dt:
        del params["dt"]  # the scenario's, the default
    return {"type": kind, **params}


def write_toml(scenario: Scenario, path: str | os.PathLike) -> Path:
    """Write ``scenario`` as a TOML scenario file that :func:`sim.load_scenario` reads back exactly.

    Raises
    ------
    ValueError
        If the reference is of a kind the format cannot express (nothing is written).
    """
    path = Path(path)
    reference = _reference_table(scenario)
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
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
