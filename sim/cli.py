"""Argument types shared by the command-line scripts in ``examples/`` and ``benchmarks/``.

Each type raises :class:`argparse.ArgumentTypeError` naming the option and the text
received, so that argparse prints that message.
"""

from __future__ import annotations

import argparse
import sys

from sim.scenario import Scenario, course

__all__ = [
    "add_scenario_argument",
    "course_scenario",
    "parse_scenario",
    "parse_steps",
    "parse_workers",
    "periodic_reference_error",
    "print_error",
    "scenario_from_args",
    "scenario_listing",
]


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


def parse_scenario(text: str) -> str:
    """``--scenario``: a registered name or a ``.toml`` scenario file; returned as given.

    The scenario is built once here, so that an unknown name or a bad file is reported by
    argparse (naming the option, the file, the key and the value) before any work starts.
    """
    from sim.registry import make_scenario

    try:
        make_scenario(text)
    except (OSError, TypeError, ValueError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def scenario_listing() -> str:
    """One line per registered scenario: name, period, obstacles and a description."""
    from sim.registry import _REGISTRY, list_scenarios, make_scenario

    lines = []
    for name in list_scenarios():
        scenario = make_scenario(name)
        period = "open" if scenario.period is None else f"period {scenario.period}"
        doc = (_REGISTRY[name].__doc__ or "").strip().splitlines()
        lines.append(
            f"{name:16s} {type(scenario.reference).__name__:10s} {period:11s} "
            f"{len(scenario.obstacles)} obstacles  {doc[0] if doc else ''}"
        )
    return "\n".join(lines)


class _ListScenarios(argparse.Action):
    def __init__(self, option_strings, dest, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(scenario_listing())
        parser.exit(0)


def add_scenario_argument(parser: argparse.ArgumentParser, default: str | None = "course") -> None:
    """Add ``--scenario NAME|FILE.toml`` (default ``default``) and ``--list-scenarios``.

    ``--list-scenarios`` prints the registered scenarios and exits. Use
    :func:`scenario_from_args` to get the scenario. ``default=None`` leaves the choice to
    the script when the option is not given.
    """
    shown = "" if default is None else f" (default: {default})"
    parser.add_argument(
        "--scenario",
        type=parse_scenario,
        default=default,
        metavar="NAME|FILE.toml",
        help=f"a registered scenario (see --list-scenarios) or a scenario file{shown}",
    )
    parser.add_argument(
        "--list-scenarios",
        action=_ListScenarios,
        help="print the registered scenarios and exit",
    )


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario of ``--scenario``, cut to ``--steps`` when the script has that option."""
    from sim.registry import make_scenario

    scenario = make_scenario(args.scenario)
    steps = getattr(args, "steps", None)
    return scenario if steps is None else scenario.replace(steps=steps)


def periodic_reference_error(scenario: Scenario, option: str = "--solver gpi") -> str | None:
    """The message for ``option`` on a scenario whose reference is not periodic, else None.

    GPI solves the error-state MDP over one period of the reference, so it needs one.
    """
    if scenario.period is not None:
        return None
    return (
        f"{option} needs a scenario with a periodic reference; {scenario.name!r} has none "
        "(reference.period is None, e.g. an open sim.Waypoints path); GPI solves over one "
        "period of the reference: use the CEC (mpc.CEC) or a closed path"
    )


def print_error(message: str) -> int:
    """Print ``error: message`` on stderr; returns the scripts' error exit status 2."""
    print(f"error: {message}", file=sys.stderr)
    return 2
