"""Monte Carlo evaluation: many closed-loop runs over noise seeds, aggregated.

:func:`evaluate` runs a controller on a scenario once per noise seed — in this process, in a
pool of processes or as Ray tasks (:mod:`sim.lab.runner`) — and returns an
:class:`~sim.lab.evaluation.Evaluation`: the per-seed summaries, the mean, standard deviation and
confidence interval of every metric (:mod:`sim.lab.statistics`), the collision rate,
percentiles of the time per control step and the controller's pooled diagnostics.
:func:`evaluate_many` does the same for several controllers (for example a parameter grid)
in one batch, and :func:`markdown_table` compares Evaluations side by side.

The metrics of a seed depend only on the seed and the controller, so the same seeds give
the same numbers whatever ``workers`` is — provided the controller's ``reset()`` (called by
:func:`sim.simulate` before each run) forgets everything from the previous run, since a
controller is reused for the seeds of one batch. Timings of course differ.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from sim.lab.evaluation import Evaluation, diagnostics_text, jsonable, markdown_table, write_csv
from sim.lab.parallel import init_ray
from sim.lab.runner import (
    RunRecord,
    SeedRunner,
    check_picklable,
    check_seeds,
    check_workers,
    chunk_seeds,
    run_batches,
)
from sim.lab.statistics import METRICS, MetricStats, timing_stats
from sim.scenario import Scenario
from sim.simulate import Result, info_summary
from sim.validation import check_bool, check_instance, check_label

__all__ = [
    "METRICS",
    "Evaluation",
    "MetricStats",
    "diagnostics_text",
    "evaluate",
    "evaluate_many",
    "jsonable",
    "markdown_table",
    "write_csv",
]

Factory = Callable[[], Callable]


def _check_factory(make: Any, label: str) -> None:
    """``make`` must be callable without arguments (a factory of fresh controllers): a
    controller passed by mistake (``controller(k, x)``) is told so, naming ``label``."""
    if not callable(make):
        raise TypeError(f"make_controller must be callable, got {make!r} for {label!r}")
    try:
        inspect.signature(make).bind()
    except TypeError:
        raise TypeError(
            f"make_controller must be a factory called without arguments that returns a "
            f"fresh controller, got {type(make).__name__} {make!r} for {label!r}, which "
            "needs arguments (a controller itself? pass e.g. `lambda: controller`, or the "
            "class)"
        ) from None
    except ValueError:  # no signature to inspect (some builtins): left to the call
        pass


def _default_name(make_controller: Callable) -> str:
    func = getattr(make_controller, "func", make_controller)  # functools.partial
    return str(getattr(func, "__name__", type(func).__name__))


def _checked_metrics(metrics: Any, confidence: Any) -> dict[str, Callable[[Result], float]]:
    """The extra metrics as a dict, checked, and ``confidence`` checked."""
    if isinstance(confidence, (bool, np.bool_)) or not (
        isinstance(confidence, (int, float, np.floating)) and 0 < confidence < 1
    ):
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
    if metrics is not None and not isinstance(metrics, Mapping):
        raise TypeError(f"metrics must be a mapping of name to callable, got {metrics!r}")
    metrics = dict(metrics or {})
    for name, fn in metrics.items():
        if not isinstance(name, str) or not callable(fn):
            raise TypeError(
                f"metrics must map names to callables of a Result, got {name!r}: {fn!r}"
            )
        if name in METRICS:
            raise ValueError(f"metrics must not redefine the built-in metric {name!r}")
    return metrics


def _evaluation(
    label: str,
    scenario: Scenario,
    seeds: tuple,
    records: list[RunRecord],
    workers: int | str,
    noise: bool,
    wall: float,
    confidence: float,
    metrics: Mapping[str, Callable[[Result], float]],
) -> Evaluation:
    """The :class:`Evaluation` of one controller's run records (in the order of ``seeds``)."""
    step_ms = np.stack([r.step_ms for r in records])
    keys = records[0].info.keys()
    pooled = {key: np.concatenate([r.info[key] for r in records]) for key in keys}
    return Evaluation(
        name=label,
        scenario=scenario.name,
        fingerprint=scenario.fingerprint(),
        seeds=seeds,
        runs=tuple(r.summary for r in records),
        timing=timing_stats(step_ms),
        noise=bool(noise),
        workers=str(workers),
        wall_time_s=wall,
        confidence=float(confidence),
        metric_names=METRICS + tuple(metrics),
        step_ms=step_ms,
        diagnostics=info_summary(pooled),
    )


def evaluate_many(
    controllers: Mapping[str, Factory],
    scenario: Scenario,
    seeds: Iterable[int] = range(100),
    workers: int | str | None = None,
    noise: bool = True,
    *,
    metrics: Mapping[str, Callable[[Result], float]] | None = None,
    confidence: float = 0.95,
) -> dict[str, Evaluation]:
    """Evaluate several controllers on the same seeds, all runs fanned out together.

    Every (controller, chunk of seeds) pair is one task, so with ``workers="ray"`` a whole
    parameter grid runs as one batch of Ray tasks. Parameters are as for :func:`evaluate`;
    ``controllers`` maps a label to a controller factory.

    Returns
    -------
    dict of str to Evaluation
        In the order of ``controllers``.
    """
    if not isinstance(controllers, Mapping) or not controllers:
        raise TypeError(
            f"controllers must be a non-empty mapping of label to factory, got {controllers!r}"
        )
    for label, make in controllers.items():
        check_label("controllers keys", label)
        _check_factory(make, label)
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    seeds = check_seeds(seeds)
    workers = check_workers(workers)
    noise = check_bool("noise", noise)
    metrics = _checked_metrics(metrics, confidence)
    if workers != 1:
        for label, make in controllers.items():
            check_picklable(f"make_controller ({label!r})", make, workers)
        check_picklable("scenario", scenario, workers)
        check_picklable("metrics", metrics, workers)

    runners = {
        label: SeedRunner(make, scenario, noise, metrics) for label, make in controllers.items()
    }
    if workers == 1:
        n_chunks = 1
    elif workers == "ray":
        n_chunks = 2 * max(1, int(init_ray("workers='ray'").cluster_resources().get("CPU", 1)))
    else:
        n_chunks = 2 * workers
    batches = [(label, chunk) for label in controllers for chunk in chunk_seeds(seeds, n_chunks)]
    t0 = time.perf_counter()
    done = run_batches([(runners[label], chunk) for label, chunk in batches], workers)
    wall = time.perf_counter() - t0

    by_label: dict[str, dict[int, RunRecord]] = {label: {} for label in controllers}
    for (label, _), records in zip(batches, done):
        for record in records:
            by_label[label][record.seed] = record
    return {
        label: _evaluation(
            label,
            scenario,
            seeds,
            [by_label[label][s] for s in seeds],
            workers,
            noise,
            wall,
            confidence,
            metrics,
        )
        for label in controllers
    }


def evaluate(
    make_controller: Factory,
    scenario: Scenario,
    seeds: Iterable[int] = range(100),
    workers: int | str | None = None,
    noise: bool = True,
    *,
    name: str | None = None,
    metrics: Mapping[str, Callable[[Result], float]] | None = None,
    confidence: float = 0.95,
) -> Evaluation:
    """Run a controller in closed loop once per noise seed and aggregate the results.

    Parameters
    ----------
    make_controller : callable
        ``make_controller()`` returns a fresh controller (``controller(k, x) -> (2,)``,
        optionally with ``reset()``). It is called once per worker, and the controller is
        reused for that worker's seeds, :func:`sim.simulate` calling ``reset()`` before
        each run. For processes and Ray it is pickled: use a top-level function or a
        ``functools.partial`` (e.g. ``partial(sim.PController, scenario, k_v=0.5)``);
        lambdas and nested functions work only with ``workers=None``.
    scenario : Scenario
        What to run.
    seeds : iterable of int
        Distinct noise seeds >= 0 (one run each), ``range(100)`` by default.
    workers : None, int or "ray"
        ``None`` or 1: in this process. An int > 1: a pool of that many processes (started
        with 'spawn'; a script calling this needs an ``if __name__ == "__main__":`` guard).
        ``"ray"``: Ray tasks, on the cluster at ``RAY_ADDRESS`` when set, else on a local
        Ray started here and left running (needs ``pip install safe-tracking[ray]``; the
        factory and metrics must be importable on the workers, see the README).
    noise : bool
        Run with motion noise (the default) or noise-free.
    name : str, optional
        Label of the controller, not empty or blank; the factory's name by default.
    metrics : mapping of str to callable, optional
        Extra per-run metrics ``fn(result) -> float``, computed in the workers and
        aggregated like the built-in ones (picklable for processes and Ray). A value
        that is not a finite number (nan, inf, a bool, a str) is a ``ValueError`` (or
        ``TypeError``) naming the metric, the seed and the value.
    confidence : float
        Level of the confidence intervals, 0.95 by default.

    Returns
    -------
    Evaluation
        With :attr:`Evaluation.diagnostics` when the controller has ``step_info()``.

    Raises
    ------
    TypeError
        If ``make_controller`` is not callable (or not picklable with workers), ``scenario``
        is not a :class:`sim.Scenario`, ``seeds`` holds non-ints or ``workers`` has a wrong
        type.
    ValueError
        If ``seeds`` is empty, negative or has duplicates, ``workers`` is an int < 1 or
        a string other than "ray", or ``name`` is empty or only whitespace.
    ImportError
        For ``workers="ray"`` without Ray installed.

    Examples
    --------
    >>> from functools import partial
    >>> import sim
    >>> ev = sim.evaluate(partial(sim.PController, sim.course()), sim.course(), seeds=range(4))
    >>> ev.n_runs, ev.collision_rate  # the starter's P controller drives into the obstacles
    (4, 1.0)
    >>> print(ev.to_markdown())  # doctest: +ELLIPSIS
    | controller | runs | error_trans | ...
    """
    name = check_label("name", name, optional=True)
    label = _default_name(make_controller) if name is None else name
    runs = {label: make_controller}
    return evaluate_many(
        runs, scenario, seeds, workers, noise, metrics=metrics, confidence=confidence
    )[label]
