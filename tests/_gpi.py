"""Helpers of the GPI tests (imported by test modules; pytest puts this folder on
``sys.path``): a tiny open-path scenario and a Ray actor stand-in."""

from __future__ import annotations

from typing import Any

import numpy as np

import sim


def open_scenario(steps: int = 6) -> sim.Scenario:
    """A tiny open path past one disc (a finite-horizon MDP of ``steps`` + 1 slices)."""
    path = sim.Waypoints(
        [(-1.0, -0.5), (0.0, 0.4), (1.0, -0.2), (1.8, 0.6)], speed=0.4, closed=False
    )
    return sim.Scenario(
        reference=path,
        obstacles=np.array([[0.6, 0.6, 0.25]]),
        x0=np.array([-1.0, -0.6, 0.5]),
        bounds=(-3.0, 3.0, -3.0, 3.0),
        noise_std=(0.1, 0.05, 0.2),
        steps=steps,
        name="open-tiny",
    )


class DirectActor:
    """A ``gpi.distributed.HeadingBlock`` called like a Ray actor handle
    (``actor.greedy.remote(...)``), in this process."""

    def __init__(self, block: Any) -> None:
        self.block = block

    def __getattr__(self, name: str):
        method = getattr(self.block, name)
        return type("_Remote", (), {"remote": staticmethod(method)})()
