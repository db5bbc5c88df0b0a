"""Where everything sits in the tracking QP: the variable blocks and the row blocks.

``z = [u_0 ... u_{N-1}, x_1 ... x_N, σ_1 ... σ_N]`` (:class:`VariableLayout`) and the rows
dynamics, inputs, slacks, obstacles, box (:class:`RowLayout`), each a :class:`Block`
indexed by the prediction step, defined once by :class:`QPLayout`; see :mod:`mpc.qp`.
"""

from __future__ import annotations

import builtins
from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

__all__ = ["Block", "QPLayout", "RowLayout", "VariableLayout"]


@dataclass(frozen=True)
class Block:
    """A stretch of a stacked vector holding one equal-width piece per prediction step.

    Entries ``start + t * width + k``, t = 0 ... steps − 1, k = 0 ... width − 1, are
    component k of step t.

    Attributes
    ----------
    name : str
        What the block holds ("controls", "dynamics", ...).
    start : int
        Position of the block's first entry in the stacked vector.
    steps : int
        Number of prediction steps (the horizon N).
    width : int
        Entries per step (0 for an empty block, e.g. no obstacles).
    """

    name: str
    start: int
    steps: int
    width: int

    @cached_property
    def size(self) -> int:
        """Number of entries, ``steps * width``."""
        return self.steps * self.width

    @cached_property
    def stop(self) -> int:
        """One past the block's last entry."""
        return self.start + self.size

    @cached_property
    def slice(self) -> builtins.slice:
        """The block's entries, ``slice(start, stop)``."""
        return slice(self.start, self.stop)

    def indices(self) -> NDArray[np.intp]:
        """Positions of the block's entries, shape (steps, width): row t is step t."""
        t = np.arange(self.steps)
        return self.start + self.width * t[:, None] + np.arange(self.width)

    def view(self, vector: NDArray[np.float64]) -> NDArray[np.float64]:
        """The block of a stacked ``vector`` as a (steps, width) view (writes go through)."""
        return vector[self.slice].reshape(self.steps, self.width)

    def shift_indices(self, shift: int) -> NDArray[np.intp]:
        """Positions, flat, that move the block ``shift`` steps forward in time.

        Step t of ``vector[result]`` is step min(t + shift, steps − 1) of the block:
        the block's later steps moved forward, its last step repeated.
        """
        src = np.minimum(np.arange(self.steps) + shift, self.steps - 1)
        return (self.start + src[:, None] * self.width + np.arange(self.width)[None, :]).ravel()


@dataclass(frozen=True)
class _Stack:
    """Blocks laid end to end, in field order, from position 0 (base of the two layouts)."""

    def __post_init__(self) -> None:
        stop = 0
        for block in self.blocks:
            if block.start != stop:  # pragma: no cover - a construction bug
                raise ValueError(f"block {block.name!r} starts at {block.start}, not {stop}")
            stop = block.stop

    @cached_property
    def blocks(self) -> tuple[Block, ...]:
        """The blocks in the order they are stacked."""
        return tuple(getattr(self, f.name) for f in fields(self))

    @cached_property
    def size(self) -> int:
        """Length of the stacked vector."""
        return self.blocks[-1].stop

    def shift_indices(self, shift: int) -> NDArray[np.intp]:
        """Positions that move a stacked vector ``shift`` steps forward in time.

        ``vector[result]`` has, in every block, step t taken from step t + shift of the
        same block, and the last step repeated where t + shift is past the horizon.
        """
        return np.concatenate([block.shift_indices(shift) for block in self.blocks])

    @classmethod
    def _stacked(cls, steps: int, widths: dict[str, int]):
        start = 0
        blocks = {}
        for name, width in widths.items():
            blocks[name] = Block(name, start, steps, width)
            start += steps * width
        return cls(**blocks)


@dataclass(frozen=True)
class VariableLayout(_Stack):
    """The QP variable ``z = [u_0 ... u_{N-1}, x_1 ... x_N, σ_1 ... σ_N]``, by block.

    Attributes
    ----------
    controls : Block
        u_t = (v_t, ω_t), width 2.
    states : Block
        x_{t+1} = (px, py, θ), width 3.
    slacks : Block
        σ_{t+1} = ρ_t s_{t+1}, the scaled slack, width 1.
    """

    controls: Block
    states: Block
    slacks: Block


@dataclass(frozen=True)
class RowLayout(_Stack):
    """The rows of the constraint matrix A (and of the dual), by block.

    Attributes
    ----------
    dynamics : Block
        ``x_{t+1} − A_t x_t − B_t u_t = c_t``, width 3 (equalities).
    inputs : Block
        ``v_t`` and ``ω_t`` in their ranges, width 2, in the order of the controls.
    slacks : Block
        ``σ_{t+1} >= 0``, width 1.
    obstacles : Block
        One tangent half-space per obstacle, width n_obs.
    box : Block
        ``px + s >= xmin + m``, ``px − s <= xmax − m``, the same for y: width 4.
    """

    dynamics: Block
    inputs: Block
    slacks: Block
    obstacles: Block
    box: Block


@dataclass(frozen=True)
class QPLayout:
    """Where everything sits in the QP: variable blocks and row blocks, defined once.

    Build it with :meth:`for_horizon`. Each block is indexed by the prediction step, so
    one generic shift (:meth:`shift_indices`) moves a primal or a dual solution forward
    in time for the next step's warm start.

    Attributes
    ----------
    horizon : int
        N, the number of predicted steps.
    n_obstacles : int
        Number of obstacles (the width of the obstacle rows).
    variables : VariableLayout
        The blocks of the primal vector z (length :attr:`n_variables`).
    rows : RowLayout
        The blocks of the rows of A, of the bound vectors and of the dual vector
        (length :attr:`n_rows`).
    """

    horizon: int
    n_obstacles: int
    variables: VariableLayout
    rows: RowLayout

    @classmethod
    def for_horizon(cls, horizon: int, n_obstacles: int) -> QPLayout:
        """The layout of :class:`TrackingQP` for ``horizon`` steps and ``n_obstacles``."""
        N, n_o = int(horizon), int(n_obstacles)
        variables = VariableLayout._stacked(N, {"controls": 2, "states": 3, "slacks": 1})
        rows = RowLayout._stacked(
            N, {"dynamics": 3, "inputs": 2, "slacks": 1, "obstacles": n_o, "box": 4}
        )
        return cls(N, n_o, variables, rows)

    @cached_property
    def n_variables(self) -> int:
        """Length of the primal vector z (6 N)."""
        return self.variables.size

    @cached_property
    def n_rows(self) -> int:
        """Number of constraint rows, the length of the dual vector ((10 + n_obs) N)."""
        return self.rows.size

    def shift_indices(self, shift: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Index arrays moving a primal z and a dual y ``shift`` steps forward in time.

        ``z[primal]`` and ``y[dual]`` have in every block step t taken from step
        t + shift of the same block, the last step repeated.
        """
        return self.variables.shift_indices(shift), self.rows.shift_indices(shift)
