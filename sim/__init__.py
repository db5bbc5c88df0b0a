"""The shared simulator: the unicycle model, scenarios, references, closed-loop runs,
metrics, Monte Carlo evaluation and plots, used by every controller in the toolkit.

``import sim`` stays light: :mod:`sim.plot` (matplotlib, Pillow) is imported on first use
of ``sim.plot``, and Ray only by :func:`sim.parallel.init_ray`.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import TYPE_CHECKING

from sim import escape
from sim.certify import Certification, certify
from sim.controllers import PController
from sim.evaluate import (
    Evaluation,
    MetricStats,
    evaluate,
    evaluate_many,
    markdown_table,
    write_csv,
)
from sim.model import jacobian_control, jacobian_state, step, wrap_angle
from sim.random_scenario import random_scenario
from sim.references import Circle, Lemniscate, Lissajous, PeriodicReference, Waypoints
from sim.registry import list_scenarios, make_scenario, register_scenario
from sim.scenario import Scenario, course
from sim.scenario_file import load_scenario
from sim.simulate import Controller, Result, simulate

if TYPE_CHECKING:
    from sim import plot
    from sim.env import TrackingEnv

__all__ = [
    "Certification",
    "Circle",
    "Controller",
    "Evaluation",
    "Lemniscate",
    "Lissajous",
    "MetricStats",
    "PController",
    "PeriodicReference",
    "Result",
    "Scenario",
    "TrackingEnv",
    "Waypoints",
    "certify",
    "course",
    "escape",
    "evaluate",
    "evaluate_many",
    "jacobian_control",
    "jacobian_state",
    "list_scenarios",
    "load_scenario",
    "make_scenario",
    "markdown_table",
    "plot",
    "random_scenario",
    "register_scenario",
    "simulate",
    "step",
    "wrap_angle",
    "write_csv",
]

_LAZY_MODULES = ("plot",)


def __getattr__(name: str) -> ModuleType | type:
    """Import on first use what needs an optional or heavy dependency, so ``import sim`` is
    light: ``sim.plot`` (matplotlib, Pillow) and ``sim.TrackingEnv`` (gymnasium, extra gym)."""
    if name in _LAZY_MODULES:
        return importlib.import_module(f"sim.{name}")
    if name == "TrackingEnv":
        from sim.env import TrackingEnv

        return TrackingEnv
    raise AttributeError(f"module 'sim' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
