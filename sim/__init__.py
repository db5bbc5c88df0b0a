"""The shared simulator, used by every controller in the toolkit.

The world: the unicycle model (:mod:`sim.model`), the geometry of the free space
(:mod:`sim.geometry`), references (:mod:`sim.references`), the scenario
(:mod:`sim.scenario`), closed-loop runs and their metrics (:mod:`sim.simulate`) and the
Gymnasium environment (:mod:`sim.env`). Around it: the scenario catalogue and files
(:mod:`sim.scenarios`), the safety logic both controllers share (:mod:`sim.safety`), and
the laboratory — many seeds, statistics, evaluation, certification, plots, the controller
catalogue and the scripts' command-line plumbing (:mod:`sim.lab`).

``import sim`` stays light: :mod:`sim.lab.plot` (matplotlib, Pillow) is imported on first use
of ``sim.plot``, and Ray only by :func:`sim.lab.parallel.init_ray`.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import TYPE_CHECKING

from sim import safety
from sim.lab.baseline import PController
from sim.lab.certify import Certification, certify
from sim.lab.evaluate import (
    Evaluation,
    MetricStats,
    evaluate,
    evaluate_many,
    markdown_table,
    write_csv,
)
from sim.model import jacobian_control, jacobian_state, step, wrap_angle
from sim.obstacles import LinearPath, MovingObstacle
from sim.references import Circle, Lemniscate, Lissajous, PeriodicReference, Waypoints
from sim.scenario import Scenario, course
from sim.scenarios.files import load_scenario
from sim.scenarios.random import random_scenario
from sim.scenarios.registry import list_scenarios, make_scenario, register_scenario
from sim.simulate import Controller, Result, simulate

if TYPE_CHECKING:
    from sim.env import TrackingEnv
    from sim.lab import plot

__all__ = [
    "Certification",
    "Circle",
    "Controller",
    "Evaluation",
    "Lemniscate",
    "LinearPath",
    "Lissajous",
    "MetricStats",
    "MovingObstacle",
    "PController",
    "PeriodicReference",
    "Result",
    "Scenario",
    "TrackingEnv",
    "Waypoints",
    "certify",
    "course",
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
    "safety",
    "simulate",
    "step",
    "wrap_angle",
    "write_csv",
]

_LAZY_MODULES = {"plot": "sim.lab.plot"}


def __getattr__(name: str) -> ModuleType | type:
    """Import on first use what needs an optional or heavy dependency, so ``import sim`` is
    light: ``sim.plot`` (matplotlib, Pillow) and ``sim.TrackingEnv`` (gymnasium, extra gym)."""
    if name in _LAZY_MODULES:
        return importlib.import_module(_LAZY_MODULES[name])
    if name == "TrackingEnv":
        from sim.env import TrackingEnv

        return TrackingEnv
    raise AttributeError(f"module 'sim' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
