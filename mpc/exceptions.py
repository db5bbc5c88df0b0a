"""Exceptions raised by the ``mpc`` package."""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["SolverNotFound"]


class SolverNotFound(ValueError):
    """The requested QP backend is unknown or not installed.

    Parameters
    ----------
    name : str
        The name that was asked for.
    available : iterable of str
        The backends that are installed, listed in the message.
    parameter : str
        The parameter that asked for it (``"solver"`` or ``"rescue_solver"``), named in
        the message.
    """

    def __init__(self, name: object, available: Iterable[str], parameter: str = "solver") -> None:
        self.name = name
        self.parameter = parameter
        self.available = sorted(available)
        hint = (
            "install a qpsolvers backend with e.g. `pip install qpsolvers[clarabel]` "
            "(or `pip install qpsolvers[open_source_solvers]`), cvxpy with `pip install cvxpy`"
        )
        super().__init__(
            f"{parameter} {name!r} is not available; available solvers: "
            f"{', '.join(self.available)}; {hint}"
        )
