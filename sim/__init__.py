"""The shared simulator: the unicycle model, scenarios, references, closed-loop runs,
metrics and plots, used by every controller in the toolkit."""

from sim import plot
from sim.controllers import PController
from sim.evaluate import Evaluation, MetricStats, evaluate, evaluate_many, markdown_table
from sim.model import jacobian_control, jacobian_state, step, wrap_angle
from sim.references import Circle, Lemniscate, Lissajous, PeriodicReference, Waypoints
from sim.registry import list_scenarios, make_scenario, register_scenario
from sim.scenario import Scenario, course
from sim.scenario_file import load_scenario
from sim.simulate import Controller, Result, simulate

__all__ = [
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
    "register_scenario",
    "simulate",
    "step",
    "wrap_angle",
]


def __getattr__(name: str):
    # sim.TrackingEnv imports gymnasium (the extra "gym") only when it is asked for
    if name == "TrackingEnv":
        from sim.env import TrackingEnv

        return TrackingEnv
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
