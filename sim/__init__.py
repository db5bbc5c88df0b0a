"""The shared simulator: the unicycle model, scenarios, references, closed-loop runs,
metrics and plots, used by every controller in the toolkit."""

from sim import plot
from sim.certify import Certification, certify
from sim.controllers import PController
from sim.evaluate import Evaluation, MetricStats, evaluate, evaluate_many, markdown_table
from sim.model import jacobian_control, jacobian_state, step, wrap_angle
from sim.references import Circle, Lemniscate, Lissajous, PeriodicReference
from sim.scenario import Scenario, course
from sim.simulate import Controller, Result, simulate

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
    "certify",
    "course",
    "evaluate",
    "evaluate_many",
    "jacobian_control",
    "jacobian_state",
    "markdown_table",
    "plot",
    "simulate",
    "step",
    "wrap_angle",
]
