"""Compatibility: the names :mod:`mpc.problem` had, now in one module per concept.

:mod:`mpc.linearize` (the model's linearisation, half-spaces, heading unwrapping),
:mod:`sim.safety.backoff` (σ_t, κ₁, m_t), :mod:`mpc.layout` (the QP's blocks) and :mod:`mpc.qp`
(:class:`TrackingQP`). Import from those; this module re-exports them.
"""

from __future__ import annotations

from mpc.layout import Block, QPLayout, RowLayout, VariableLayout
from mpc.linearize import halfspaces, linearize, unwrap_headings
from mpc.qp import TrackingQP
from sim.safety.backoff import first_backoff, noise_margins, position_std

__all__ = [
    "Block",
    "QPLayout",
    "RowLayout",
    "TrackingQP",
    "VariableLayout",
    "first_backoff",
    "halfspaces",
    "linearize",
    "noise_margins",
    "position_std",
    "unwrap_headings",
]
