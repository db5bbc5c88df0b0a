"""The shared simulator: the unicycle model, scenarios, references, closed-loop runs,
metrics and plots, used by every controller in the toolkit."""

from sim import plot
from sim.controllers import PController
from sim.model import jacobian_control, jacobian_state, step, wrap_angle
from sim.references import Circle, Lemniscate, Lissajous, PeriodicReference
from sim.scenario import Scenario, course
from sim.simulate import Controller, Result, simulate

__all__ = [
    "Circle",
    "Controller",
    "Lemniscate",
    "Lissajous",
    "PController",
    "PeriodicReference",
    "Result",
    "Scenario",
    "course",
    "jacobian_control",
    "jacobian_state",
    "plot",
    "simulate",
    "step",
    "wrap_angle",
]
