"""Errors raised by the gpi package."""

from __future__ import annotations

__all__ = ["PolicyFileError", "ScenarioMismatchError"]


class PolicyFileError(ValueError):
    """A saved policy file cannot be read: missing, corrupt, or not a gpi policy."""


class ScenarioMismatchError(PolicyFileError):
    """A saved policy was solved for a different scenario (its fingerprint differs)."""
