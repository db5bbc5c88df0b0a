"""What the benchmark scripts share: the results folder, the writing of their JSON and the
machine it records, the defaults of options refused when unused, and their child processes.

Not a script. A benchmark imports it as a sibling module, after putting its own folder
first on ``sys.path`` (so that it imports however the script is started, also when a test
loads it from its file path)::

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import RESULTS, publish
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sim.lab.cli import check_output_file
from sim.lab.evaluation import jsonable
from sim.lab.machine import machine

__all__ = ["RESULTS", "child_json", "defaults", "machine", "publish", "results_json", "write_json"]

#: ``benchmarks/results``, where the benchmarks write by default.
RESULTS = Path(__file__).resolve().parent / "results"


def results_json(given: Path | None, name: str, what: str = "") -> Path:
    """The JSON output: ``given`` (an option already checked by its type), else
    ``RESULTS / name``, checked writable now (:func:`sim.lab.cli.check_output_file`;
    ``what`` names it in the error)."""
    return given or check_output_file(RESULTS / name, ["json"], what)


def defaults(args: argparse.Namespace, **values: Any) -> None:
    """Fill in the options of ``args`` still None with ``values`` (option name: default).

    An option that :func:`sim.lab.cli.refuse_unused` may refuse has the default None, so
    that it is refused when given with its default value too; this sets its real default
    once the combinations are checked.
    """
    for name, value in values.items():
        if getattr(args, name) is None:
            setattr(args, name, value)


def child_json(command: list[str], what: str, timeout: float | None = None) -> Any:
    """The JSON value of the last line a child process (``command``) prints.

    Raises
    ------
    ChildProcessError
        (an ``OSError``: :func:`sim.lab.cli.run_main` prints it as one ``error:`` line)
        naming ``what`` when the child fails, prints nothing, or runs past ``timeout``
        seconds; the message ends with the child's last line on stderr.
    """
    try:
        proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise ChildProcessError(f"{what}: stopped after {timeout:g} s") from None
    last = (proc.stderr.strip().splitlines() or ["no message"])[-1]
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise ChildProcessError(f"{what} failed (exit status {proc.returncode}): {last}")
    try:
        return json.loads(lines[-1])
    except ValueError:
        raise ChildProcessError(f"{what} printed no JSON: {lines[-1][:200]!r}") from None


def _numpy_value(obj: Any) -> Any:
    """``json.dumps``' ``default``: a numpy array as nested lists, nan/inf as None."""
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")


def write_json(path: str | os.PathLike, payload: Any, indent: int = 2) -> None:
    """Write ``payload`` to ``path`` as valid JSON (RFC 8259: no ``NaN`` token), indented by
    ``indent``: numpy scalars and arrays as numbers and lists, nan/inf as null
    (:func:`sim.lab.evaluation.jsonable`). Every benchmark writes its JSON with it."""
    text = json.dumps(jsonable(payload), indent=indent, allow_nan=False, default=_numpy_value)
    Path(path).write_text(text + "\n")


def publish(path: str | os.PathLike, text: str, results: Any, machine: Any, **settings: Any) -> int:
    """Print the markdown table ``text``, write the report to ``path`` and say so on stderr.

    The report is the JSON object of the run's ``settings`` (in their order), then
    ``machine``, ``results`` and ``table`` (``text``), written by :func:`write_json`.
    Returns 0, the script's exit status.
    """
    print(text)
    write_json(path, {**settings, "machine": machine, "results": results, "table": text})
    print(f"wrote {path}", file=sys.stderr)
    return 0
