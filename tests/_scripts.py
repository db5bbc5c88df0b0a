"""Helpers of the tests that run the example scripts in-process (imported by test modules;
pytest puts this folder on ``sys.path``)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import pytest

from sim.lab.cli import run_main

#: The repository's root.
ROOT = Path(__file__).resolve().parents[1]


def load_example(name: str) -> ModuleType:
    """``examples/NAME`` (``.py`` added when missing) loaded as a module."""
    file = name if name.endswith(".py") else f"{name}.py"
    spec = importlib.util.spec_from_file_location(
        f"example_{Path(file).stem}", ROOT / "examples" / file
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_script(module: ModuleType, args: list[str], capsys) -> tuple[int, str, str]:
    """``module.main(args)`` as the command line runs it (``run_main``; argparse's exit
    caught): the exit code, stdout and stderr."""
    try:
        code = run_main(module.main, args)
    except SystemExit as exc:  # argparse
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def one_error(code: int, out: str, err: str, *names: str) -> str:
    """The one error line of a refused call (exit 2, nothing on stdout), naming ``names``."""
    lines = err.splitlines()
    assert code == 2 and out == "", (code, out, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


def strict_json(text: str):
    """``json.loads`` that fails on the NaN and Infinity tokens (not JSON, RFC 8259)."""
    return json.loads(text, parse_constant=lambda token: pytest.fail(f"{token} in the JSON"))
