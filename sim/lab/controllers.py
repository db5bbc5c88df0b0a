"""The controller catalogue: one registry of named controllers, used by every script.

Like Gymnasium's environment registry: a name maps to an *entry point*, a string
``"module:attribute"`` resolved with :mod:`importlib` when a controller is made (or a
callable), called as ``entry_point(scenario, **options)``. ``sim`` imports neither ``mpc``
nor ``gpi``: their controllers are strings here until one is made.

>>> import sim.lab.controllers as catalogue
>>> controller = catalogue.make_controller("p", sim.course())          # doctest: +SKIP
>>> cec = catalogue.make_controller("daqp", sim.course())   # mpc.CEC(solver="daqp") +SKIP

Built-in names (:func:`list_controllers`):

- ``p``: :class:`sim.PController`, the course starter's proportional controller;
- ``sqp`` (and its alias ``cec``): :class:`mpc.CEC`, sequential QPs on the OSQP fast path;
- ``cvxpy`` and every qpsolvers backend name (:data:`QP_BACKENDS`: ``daqp``, ``proxqp``,
  ``piqp``, ``clarabel``, ``highs``, ``scs``, ...): :class:`mpc.CEC` with that
  ``solver``; one that is not installed raises :class:`mpc.SolverNotFound` when made;
- ``nlp``: :class:`mpc.NLP`, the full nonlinear MPC on IPOPT (CasADi);
- ``gpi``: :func:`gpi.cache.cached_policy`, the GPI policy loaded from the cache or solved
  (options ``path``, ``use_cache``, ``cache_dir``, ``report``); any scenario (a reference
  that is not periodic is solved by finite-horizon backward induction).

A registry lives in one process: a worker process started with ``spawn`` sees the
built-in names only. :func:`controller_factory` returns a picklable factory for
:func:`sim.evaluate` and :func:`sim.certify` that does not need the registry.
"""

from __future__ import annotations

import functools
import importlib
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from sim.scenario import Scenario
from sim.validation import check_instance

__all__ = [
    "QP_BACKENDS",
    "ControllerSpec",
    "controller_factory",
    "controller_spec",
    "list_controllers",
    "make_controller",
    "register_controller",
]

#: The qpsolvers backends registered as CEC controllers of the same name (``osqp`` is the
#: CEC's hand-built OSQP fast path, like ``sqp``).
QP_BACKENDS: tuple[str, ...] = (
    "clarabel",
    "cvxopt",
    "daqp",
    "ecos",
    "gurobi",
    "highs",
    "hpipm",
    "kvxopt",
    "mosek",
    "osqp",
    "piqp",
    "proxqp",
    "qpalm",
    "qpoases",
    "qpswift",
    "quadprog",
    "scs",
)

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*\Z")
_ENTRY = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*\Z")


@dataclass(frozen=True)
class ControllerSpec:
    """A registered controller.

    Attributes
    ----------
    name : str
        The name scripts accept (``--solver``, ``--controllers``, ``--controller``).
    entry_point : str or callable
        ``"module:attribute"`` (resolved when made) or a callable; called as
        ``entry_point(scenario, **kwargs, **options)``.
    description : str
        One line for ``--help`` and listings.
    kwargs : mapping
        Default keyword options (e.g. ``{"solver": "daqp"}``); options given when making
        the controller override them.
    factory_entry_point : str or callable or None
        For a controller that is expensive to build (a GPI policy is solved):
        ``factory_entry_point(scenario, **kwargs, **options)`` does the work once and
        returns a picklable zero-argument factory. None: the factory is
        ``functools.partial(entry_point, scenario, **kwargs, **options)``.
    """

    name: str
    entry_point: str | Callable[..., Any]
    description: str = ""
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    factory_entry_point: str | Callable[..., Any] | None = None

    def load(self) -> Callable[..., Any]:
        """The entry point, imported if it is a string."""
        return _resolve(self.entry_point, f"controller {self.name!r}")

    def options(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """The keyword options of a controller made with ``options``: defaults overridden."""
        return {**self.kwargs, **options}

    def make(self, scenario: Scenario, **options: Any) -> Any:
        """A new controller for ``scenario`` (see :func:`make_controller`)."""
        _check_scenario(scenario)
        return self.load()(scenario, **self.options(options))

    def factory(self, scenario: Scenario, **options: Any) -> Callable[[], Any]:
        """A picklable zero-argument factory of the controller (see :func:`controller_factory`)."""
        _check_scenario(scenario)
        merged = self.options(options)
        if self.factory_entry_point is not None:
            build = _resolve(self.factory_entry_point, f"controller {self.name!r} factory")
            return build(scenario, **merged)
        return functools.partial(self.load(), scenario, **merged)


_REGISTRY: dict[str, ControllerSpec] = {}


def _resolve(entry_point: str | Callable[..., Any], what: str) -> Callable[..., Any]:
    if callable(entry_point):
        return entry_point
    module_name, _, attribute = entry_point.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ImportError(
            f"{what}: entry point {entry_point!r}: module {exc.name!r} cannot be imported"
        ) from exc
    for part in attribute.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ImportError(
                f"{what}: entry point {entry_point!r}: {module_name} has no {attribute!r}"
            ) from None
    if not callable(obj):
        raise TypeError(f"{what}: entry point {entry_point!r} is not callable, got {obj!r}")
    return obj


def _check_entry_point(value: Any, parameter: str) -> None:
    if callable(value):
        return
    if not isinstance(value, str):
        raise TypeError(
            f"{parameter} must be a 'module:attribute' string or a callable, got {value!r}"
        )
    if not _ENTRY.match(value):
        raise ValueError(f"{parameter} must look like 'module:attribute', got {value!r}")


def _check_scenario(scenario: Any) -> None:
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")


def register_controller(
    name: str,
    entry_point: str | Callable[..., Any],
    description: str = "",
    *,
    kwargs: Mapping[str, Any] | None = None,
    factory_entry_point: str | Callable[..., Any] | None = None,
    overwrite: bool = False,
) -> ControllerSpec:
    """Register a controller under ``name`` (see :class:`ControllerSpec` for the fields).

    Raises
    ------
    TypeError
        If a field has the wrong type.
    ValueError
        If ``name`` is not letters, digits, ``_``, ``.`` or ``-`` (it must fit in a
        comma-separated list), an entry point string is not ``"module:attribute"``, or the
        name is taken and ``overwrite`` is False.
    """
    if not isinstance(name, str):
        raise TypeError(f"name must be a str, got {name!r}")
    if not _NAME.match(name):
        raise ValueError(f"name must be letters, digits, '_', '.' or '-' (not first), got {name!r}")
    _check_entry_point(entry_point, "entry_point")
    if factory_entry_point is not None:
        _check_entry_point(factory_entry_point, "factory_entry_point")
    if not isinstance(description, str):
        raise TypeError(f"description must be a str, got {description!r}")
    if kwargs is None:
        kwargs = {}
    if not isinstance(kwargs, Mapping) or not all(isinstance(k, str) for k in kwargs):
        raise TypeError(f"kwargs must be a mapping with str keys, got {kwargs!r}")
    if not isinstance(overwrite, bool):
        raise TypeError(f"overwrite must be a bool, got {overwrite!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"controller {name!r} is already registered (pass overwrite=True)")
    spec = ControllerSpec(
        name,
        entry_point,
        description,
        MappingProxyType(dict(kwargs)),
        factory_entry_point,
    )
    _REGISTRY[name] = spec
    return spec


def controller_spec(name: str) -> ControllerSpec:
    """The :class:`ControllerSpec` registered as ``name``.

    Raises
    ------
    TypeError
        If ``name`` is not a str.
    ValueError
        If no controller is registered as ``name`` (the message lists the names).
    """
    if not isinstance(name, str):
        raise TypeError(f"controller name must be a str, got {name!r}")
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}; registered: {', '.join(list_controllers())}"
        ) from None


def list_controllers() -> list[str]:
    """The registered controller names, sorted."""
    return sorted(_REGISTRY)


def make_controller(name: str, scenario: Scenario, **options: Any) -> Any:
    """A new controller ``name`` for ``scenario``: ``entry_point(scenario, **options)``.

    ``options`` override the registered defaults (:attr:`ControllerSpec.kwargs`) and are
    the controller's own keywords (e.g. ``horizon=5`` for ``sqp``, ``path=...`` for
    ``gpi``).

    Raises
    ------
    ValueError
        For an unknown name, or what the controller raises for a bad option.
    TypeError
        If ``scenario`` is not a :class:`sim.Scenario`, or what the controller raises.
    ImportError
        If the controller's package or optional dependency is not installed.
    """
    return controller_spec(name).make(scenario, **options)


def controller_factory(name: str, scenario: Scenario, **options: Any) -> Callable[[], Any]:
    """A picklable zero-argument factory of controller ``name``, for worker processes.

    ``functools.partial(entry_point, scenario, **options)``, or for a controller with a
    :attr:`ControllerSpec.factory_entry_point` (``gpi``) what that returns after doing the
    expensive part once (the policy is solved or loaded here, each worker loads the file).
    Nothing is built for the other controllers: call the factory once to find a bad
    option or a missing dependency early.
    """
    return controller_spec(name).factory(scenario, **options)


def _register_builtins() -> None:
    register_controller(
        "p", "sim.lab.baseline:PController", "the course starter's proportional controller"
    )
    sqp = "the CEC as sequential QPs on the OSQP fast path (mpc.CEC)"
    register_controller("sqp", "mpc:CEC", sqp)
    register_controller("cec", "mpc:CEC", "the same as sqp")
    register_controller(
        "cvxpy", "mpc:CEC", "mpc.CEC with its QPs on cvxpy (the slow reference)",
        kwargs={"solver": "cvxpy"},
    )  # fmt: skip
    for backend in QP_BACKENDS:
        what = "its OSQP fast path, as sqp" if backend == "osqp" else f"qpsolvers' {backend}"
        register_controller(
            backend, "mpc:CEC", f"mpc.CEC with its QPs on {what}", kwargs={"solver": backend}
        )
    register_controller("nlp", "mpc:NLP", "the full nonlinear MPC on IPOPT (mpc.NLP, CasADi)")
    register_controller(
        "gpi",
        "gpi.cache:cached_policy",
        "the GPI policy of the error-state MDP, cached (gpi.solve_cached)",
        factory_entry_point="gpi.cache:policy_factory",
    )


_register_builtins()
