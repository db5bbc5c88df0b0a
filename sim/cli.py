"""Argument types shared by the command-line scripts in ``examples/`` and ``benchmarks/``.

Each type raises :class:`argparse.ArgumentTypeError` naming the option and the text
received, so that argparse prints that message.
"""

from __future__ import annotations

import argparse

from sim.scenario import Scenario, course

__all__ = ["course_scenario", "parse_steps", "parse_workers"]


def parse_workers(text: str) -> int | str | None:
    """``--workers``: an int >= 1 or ``"ray"``; returns None for 1 (in-process)."""
    if text == "ray":
        return "ray"
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"--workers must be an int >= 1 or 'ray', got {text!r}")
    return None if value == 1 else value


def parse_steps(text: str) -> int:
    """``--steps``: an int >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"--steps must be an int >= 1, got {text!r}")
    return value


def course_scenario(steps: int | None = None) -> Scenario:
    """:func:`sim.course`, cut to ``steps`` control steps when given."""
    scenario = course()
    return scenario if steps is None else scenario.replace(steps=steps)
