"""Monte Carlo evaluation: many closed-loop runs over noise seeds, aggregated.

:func:`evaluate` runs a controller on a scenario once per noise seed — in this process, in a
pool of processes or as Ray tasks — and returns an :class:`Evaluation`: the per-seed
summaries, the mean, standard deviation and confidence interval of every metric, the
collision rate and percentiles of the time per control step. :func:`evaluate_many` does
the same for several controllers (for example a parameter grid) in one pool, and
:func:`markdown_table` compares Evaluations side by side.

The metrics of a seed depend only on the seed and the controller, so the same seeds give
the same numbers whatever ``workers`` is — provided the controller's ``reset()`` (called by
:func:`sim.simulate` before each run) forgets everything from the previous run, since a
worker reuses one controller for all of its seeds. Timings of course differ.
"""

from __future__ import annotations

import csv
import json
import math
import os
import pickle
import time
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats as _stats

from sim.parallel import init_ray
from sim.scenario import Scenario
from sim.simulate import Result, simulate

__all__ = [
    "METRICS",
    "Evaluation",
    "MetricStats",
    "evaluate",
    "evaluate_many",
    "jsonable",
    "markdown_table",
]

#: The per-run metrics that are aggregated (keys of :meth:`sim.Result.summary`).
METRICS: tuple[str, ...] = (
    "error_trans",
    "error_rot",
    "course_error_trans",
    "course_error_rot",
    "min_clearance",
    "collisions",
    "clipped",
    "mean_ms",
)

_PICKLE_HINT = (
    "use a top-level function or a functools.partial of a class or top-level function; "
    "lambdas and functions defined inside other functions cannot be sent to processes"
)

Factory = Callable[[], Callable]


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class MetricStats:
    """Summary statistics of one metric over the runs.

    Attributes
    ----------
    mean, std : float
        Sample mean and sample standard deviation (``ddof=1``; nan for a single run).
    ci_low, ci_high : float
        The confidence interval of the mean from the t-distribution with n − 1 degrees of
        freedom, ``mean ± t · std / sqrt(n)`` (nan for a single run).
    n : int
        Number of runs.
    min, max : float
        Extremes over the runs.
    """

    mean: float
    std: float
    ci_low: float
    ci_high: float
    n: int
    min: float
    max: float

    @classmethod
    def of(cls, values: Sequence[float], confidence: float = 0.95) -> MetricStats:
        """The statistics of ``values`` with a ``confidence`` interval of the mean."""
        x = np.asarray(values, dtype=float)
        n = len(x)
        mean = float(x.mean())
        if n > 1:
            std = float(x.std(ddof=1))
            half = float(_stats.t.ppf(0.5 + confidence / 2, n - 1)) * std / math.sqrt(n)
            low, high = mean - half, mean + half
        else:
            std = low = high = math.nan
        return cls(mean, std, low, high, n, float(x.min()), float(x.max()))

    @property
    def half_width(self) -> float:
        """Half the width of the confidence interval."""
        return 0.5 * (self.ci_high - self.ci_low)


def _timing(step_ms: NDArray[np.float64]) -> dict[str, float]:
    ms = np.asarray(step_ms, dtype=float).ravel()
    return {
        "mean_ms": float(ms.mean()),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
    }


def jsonable(obj: Any) -> Any:
    """Replace nan/inf by None and numpy scalars by Python ones, recursively."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _from_json_value(obj: Any) -> Any:
    return math.nan if obj is None else obj


@dataclass(frozen=True, eq=False)
class Evaluation:
    """The runs of one controller over many noise seeds, and their aggregates.

    Attributes
    ----------
    name : str
        The controller's label.
    scenario : str
        The scenario's name.
    fingerprint : str
        :meth:`sim.Scenario.fingerprint` of the scenario.
    seeds : tuple of int
        The noise seeds, in the order given.
    runs : tuple of dict
        :meth:`sim.Result.summary` of each seed's run (plus any extra metrics), in seed order.
    timing : dict
        ``mean_ms``, ``median_ms``, ``p95_ms``, ``p99_ms``, ``max_ms`` of the time per
        control step over all steps of all runs.
    noise : bool
        Whether the runs had motion noise.
    workers : str
        How the runs were executed (``"1"``, ``"2"``, ``"ray"``...).
    wall_time_s : float
        Wall-clock seconds of the call that produced it (shared by all Evaluations of one
        :func:`evaluate_many` call).
    confidence : float
        Level of the confidence intervals.
    metric_names : tuple of str
        The aggregated metrics: :data:`METRICS` plus any extra ones.
    step_ms : ndarray, shape (n_seeds, steps), or None
        Milliseconds per control step of every run (None when loaded from JSON without it).
    """

    name: str
    scenario: str
    fingerprint: str
    seeds: tuple[int, ...]
    runs: tuple[dict, ...]
    timing: dict[str, float]
    noise: bool = True
    workers: str = "1"
    wall_time_s: float = math.nan
    confidence: float = 0.95
    metric_names: tuple[str, ...] = METRICS
    step_ms: NDArray[np.float64] | None = field(default=None, repr=False)

    def values(self, metric: str) -> NDArray[np.float64]:
        """The per-seed values of ``metric``, in seed order."""
        if not self.runs or metric not in self.runs[0]:
            raise KeyError(f"unknown metric {metric!r}; available: {sorted(self.runs[0])}")
        return np.array([run[metric] for run in self.runs], dtype=float)

    @property
    def stats(self) -> dict[str, MetricStats]:
        """:class:`MetricStats` of every metric in :attr:`metric_names`."""
        return {m: MetricStats.of(self.values(m), self.confidence) for m in self.metric_names}

    @property
    def n_runs(self) -> int:
        """Number of runs."""
        return len(self.runs)

    @property
    def collision_rate(self) -> float:
        """Fraction of runs with at least one collision."""
        return float(np.mean(self.values("collisions") > 0))

    def to_dict(self, step_times: bool = False) -> dict:
        """Everything as a JSON-serialisable dict (nan becomes None).

        Parameters
        ----------
        step_times : bool
            Also include :attr:`step_ms` (large: one number per step and seed).
        """
        out = {
            "name": self.name,
            "scenario": self.scenario,
            "fingerprint": self.fingerprint,
            "seeds": list(self.seeds),
            "noise": self.noise,
            "workers": self.workers,
            "wall_time_s": self.wall_time_s,
            "confidence": self.confidence,
            "metric_names": list(self.metric_names),
            "collision_rate": self.collision_rate,
            "timing": dict(self.timing),
            "stats": {m: vars(s) for m, s in self.stats.items()},
            "runs": [dict(run) for run in self.runs],
        }
        if step_times and self.step_ms is not None:
            out["step_ms"] = self.step_ms.tolist()
        return jsonable(out)

    @classmethod
    def from_dict(cls, data: Mapping) -> Evaluation:
        """Rebuild an Evaluation from :meth:`to_dict` output (statistics are recomputed)."""
        runs = tuple({k: _from_json_value(v) for k, v in run.items()} for run in data["runs"])
        step_ms = data.get("step_ms")
        return cls(
            name=data["name"],
            scenario=data["scenario"],
            fingerprint=data["fingerprint"],
            seeds=tuple(int(s) for s in data["seeds"]),
            runs=runs,
            timing={k: _from_json_value(v) for k, v in data["timing"].items()},
            noise=bool(data["noise"]),
            workers=str(data["workers"]),
            wall_time_s=_from_json_value(data["wall_time_s"]),
            confidence=float(data["confidence"]),
            metric_names=tuple(data["metric_names"]),
            step_ms=None if step_ms is None else np.asarray(step_ms, dtype=float),
        )

    def to_json(self, path: str | os.PathLike, step_times: bool = False) -> Path:
        """Write :meth:`to_dict` as JSON to ``path``; returns the path."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(step_times), indent=1) + "\n")
        return path

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> Evaluation:
        """Read an Evaluation written by :meth:`to_json`."""
        return cls.from_dict(json.loads(Path(path).read_text()))

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write the per-seed summaries as CSV (one row per seed, a ``controller`` column)."""
        path = Path(path)
        columns = ["controller", *self.runs[0].keys()]
        with path.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=columns)
            writer.writeheader()
            for run in self.runs:
                writer.writerow({"controller": self.name, **run})
        return path

    def to_markdown(self) -> str:
        """A one-row markdown table (see :func:`markdown_table`)."""
        return markdown_table([self])


def _fmt(value: float, digits: int) -> str:
    return "–" if not math.isfinite(value) else f"{value:.{digits}f}"


def _mean_ci(s: MetricStats, digits: int = 1) -> str:
    if not math.isfinite(s.half_width):
        return _fmt(s.mean, digits)
    return f"{_fmt(s.mean, digits)} ± {_fmt(s.half_width, digits)}"


def markdown_table(evaluations: Iterable[Evaluation] | Mapping[str, Evaluation]) -> str:
    """Compare Evaluations in one markdown table, one row each.

    Errors are ``mean ± half-width of the confidence interval``; the clearance column is
    the worst (smallest) clearance over all runs; the collision rate counts runs with any
    collision; times are percentiles of the time per control step over all steps.

    Parameters
    ----------
    evaluations : iterable of Evaluation, or mapping of label to Evaluation
        The rows, in order (a mapping's keys replace the Evaluations' names).

    Returns
    -------
    str
        The table, with a header line and a trailing newline.
    """
    if isinstance(evaluations, Mapping):
        rows = list(evaluations.items())
    else:
        rows = [(getattr(e, "name", None), e) for e in evaluations]
    if not rows:
        raise ValueError("evaluations must contain at least one Evaluation, got none")
    for _, ev in rows:
        if not isinstance(ev, Evaluation):
            raise TypeError(f"evaluations must hold sim.Evaluation objects, got {ev!r}")
    level = {round(ev.confidence * 100) for _, ev in rows}
    ci = "/".join(f"{p}%" for p in sorted(level))
    header = (
        "| controller | runs | error_trans | error_rot | course_error_trans | course_error_rot "
        "| min clearance [m] | collision rate | ms/step median | p95 | p99 |\n"
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    )
    lines = []
    for label, ev in rows:
        s = ev.stats
        hits = int(np.count_nonzero(ev.values("collisions") > 0))
        lines.append(
            f"| {label} | {ev.n_runs} | {_mean_ci(s['error_trans'])} | {_mean_ci(s['error_rot'])} "
            f"| {_mean_ci(s['course_error_trans'])} | {_mean_ci(s['course_error_rot'])} "
            f"| {_fmt(s['min_clearance'].min, 3)} | {hits}/{ev.n_runs} ({ev.collision_rate:.0%}) "
            f"| {_fmt(ev.timing['median_ms'], 2)} | {_fmt(ev.timing['p95_ms'], 2)} "
            f"| {_fmt(ev.timing['p99_ms'], 2)} |"
        )
    note = (
        f"\nErrors: mean ± {ci} confidence half-width over the runs (t-distribution); "
        "min clearance: worst over all runs; times: over all control steps.\n"
    )
    return header + "\n".join(lines) + "\n" + note


# --------------------------------------------------------------------------- execution
# One controller per worker process, keyed by a token unique to (call, controller label).
_WORKER_CONTROLLER: dict[str, Callable] = {}


def _run_seeds(
    controller: Callable,
    scenario: Scenario,
    noise: bool,
    seeds: Sequence[int],
    metrics: Mapping[str, Callable[[Result], float]],
) -> list[tuple[int, dict, NDArray[np.float64]]]:
    out = []
    for seed in seeds:
        result = simulate(controller, scenario, seed=seed, noise=noise)
        summary = result.summary()
        for name, fn in metrics.items():
            summary[name] = float(fn(result))
        out.append((seed, summary, result.step_times * 1e3))
    return out


def _run_chunk(
    token: str,
    make_controller: Factory,
    scenario: Scenario,
    noise: bool,
    seeds: Sequence[int],
    metrics: Mapping[str, Callable[[Result], float]],
) -> tuple[str, list]:
    """Worker entry point: build (once per worker and token) the controller, run ``seeds``."""
    controller = _WORKER_CONTROLLER.get(token)
    if controller is None:
        _WORKER_CONTROLLER.clear()  # keep one controller per worker at a time
        controller = make_controller()
        _WORKER_CONTROLLER[token] = controller
    return token, _run_seeds(controller, scenario, noise, seeds, metrics)


def _check_seeds(seeds: Iterable[int]) -> tuple[int, ...]:
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Iterable):
        raise TypeError(f"seeds must be an iterable of ints, got {seeds!r}")
    out = []
    for s in seeds:
        if isinstance(s, (bool, np.bool_)) or not isinstance(s, (int, np.integer)):
            raise TypeError(f"seeds must be ints, got {s!r} of type {type(s).__name__}")
        if s < 0:
            raise ValueError(f"seeds must be ints >= 0, got {int(s)}")
        out.append(int(s))
    if not out:
        raise ValueError(f"seeds must contain at least one seed, got {seeds!r}")
    if len(set(out)) != len(out):
        dupes = sorted({s for s in out if out.count(s) > 1})
        raise ValueError(f"seeds must be distinct, got duplicates {dupes}")
    return tuple(out)


def _check_workers(workers) -> int | str:
    if workers is None:
        return 1
    if isinstance(workers, str):
        if workers != "ray":
            raise ValueError(f"workers must be None, an int >= 1 or 'ray', got {workers!r}")
        return workers
    if isinstance(workers, (bool, np.bool_)) or not isinstance(workers, (int, np.integer)):
        raise TypeError(f"workers must be None, an int >= 1 or 'ray', got {workers!r}")
    if workers < 1:
        raise ValueError(f"workers must be None, an int >= 1 or 'ray', got {workers!r}")
    return int(workers)


def _check_picklable(what: str, obj: Any, workers: int | str) -> None:
    try:
        pickle.dumps(obj)
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        raise TypeError(
            f"{what} must be picklable for workers={workers!r} ({_PICKLE_HINT}), got {obj!r}: {exc}"
        ) from None


def _chunks(seeds: Sequence[int], n: int) -> list[tuple[int, ...]]:
    n = max(1, min(n, len(seeds)))
    return [tuple(c.tolist()) for c in np.array_split(np.asarray(seeds), n)]


def _default_name(make_controller: Callable) -> str:
    func = getattr(make_controller, "func", make_controller)  # functools.partial
    return str(getattr(func, "__name__", type(func).__name__))


def _execute(
    tasks: list[tuple[str, Factory, tuple[int, ...]]],
    scenario: Scenario,
    noise: bool,
    workers: int | str,
    metrics: Mapping[str, Callable[[Result], float]],
) -> list[tuple[str, list]]:
    if workers == 1:
        out, current, controller = [], None, None
        for token, make_controller, seeds in tasks:
            if token != current:
                current, controller = token, make_controller()
            out.append((token, _run_seeds(controller, scenario, noise, seeds, metrics)))
        return out
    if workers == "ray":
        ray = init_ray("workers='ray'")
        remote = ray.remote(num_cpus=1)(_run_chunk)
        scenario_ref = ray.put(scenario)
        factory_refs: dict[str, Any] = {}
        futures = []
        for token, make_controller, seeds in tasks:
            if token not in factory_refs:
                factory_refs[token] = ray.put(make_controller)
            futures.append(
                remote.remote(token, factory_refs[token], scenario_ref, noise, seeds, metrics)
            )
        return ray.get(futures)
    # A process pool. 'spawn' because fork is unsafe once threads exist (BLAS, CasADi, Ray).
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = [
            pool.submit(_run_chunk, token, make, scenario, noise, seeds, metrics)
            for token, make, seeds in tasks
        ]
        return [f.result() for f in futures]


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
        if not isinstance(label, str):
            raise TypeError(f"controllers keys must be str labels, got {label!r}")
        if not callable(make):
            raise TypeError(f"make_controller must be callable, got {make!r} for {label!r}")
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a sim.Scenario, got {type(scenario).__name__}")
    seeds = _check_seeds(seeds)
    workers = _check_workers(workers)
    if not isinstance(noise, (bool, np.bool_)):
        raise TypeError(f"noise must be a bool, got {noise!r}")
    if not (isinstance(confidence, (int, float)) and 0 < confidence < 1):
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
    metrics = dict(metrics or {})
    for name, fn in metrics.items():
        if not isinstance(name, str) or not callable(fn):
            raise TypeError(
                f"metrics must map names to callables of a Result, got {name!r}: {fn!r}"
            )
    if workers != 1:
        for label, make in controllers.items():
            _check_picklable(f"make_controller ({label!r})", make, workers)
        _check_picklable("scenario", scenario, workers)
        _check_picklable("metrics", metrics, workers)

    call = uuid.uuid4().hex
    if workers == 1:
        n_chunks = 1
    elif workers == "ray":
        n_chunks = 2 * max(1, int(init_ray("workers='ray'").cluster_resources().get("CPU", 1)))
    else:
        n_chunks = 2 * workers
    tasks = [
        (f"{call}:{label}", make, chunk)
        for label, make in controllers.items()
        for chunk in _chunks(seeds, n_chunks)
    ]
    t0 = time.perf_counter()
    done = _execute(tasks, scenario, bool(noise), workers, metrics)
    wall = time.perf_counter() - t0

    by_token: dict[str, dict[int, tuple[dict, NDArray]]] = {}
    for token, rows in done:
        bucket = by_token.setdefault(token, {})
        for seed, summary, ms in rows:
            bucket[seed] = (summary, ms)
    fingerprint = scenario.fingerprint()
    out = {}
    for label in controllers:
        bucket = by_token[f"{call}:{label}"]
        runs = tuple(bucket[s][0] for s in seeds)
        step_ms = np.stack([bucket[s][1] for s in seeds])
        out[label] = Evaluation(
            name=label,
            scenario=scenario.name,
            fingerprint=fingerprint,
            seeds=seeds,
            runs=runs,
            timing=_timing(step_ms),
            noise=bool(noise),
            workers=str(workers),
            wall_time_s=wall,
            confidence=float(confidence),
            metric_names=METRICS + tuple(metrics),
            step_ms=step_ms,
        )
    return out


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
        ``"ray"``: Ray tasks, on the cluster at ``RAY_ADDRESS`` when it is set, else on a
        local Ray started here and left running (an already initialised Ray session is used
        as is). Needs ``pip install safe-tracking[ray]``; the factory and metric functions
        must be importable on the Ray workers (this package installed there; functions of
        a script's ``__main__`` are shipped by value, those of other modules by name).
    noise : bool
        Run with motion noise (the default) or noise-free.
    name : str, optional
        Label of the controller; the factory's name by default.
    metrics : mapping of str to callable, optional
        Extra per-run metrics ``fn(result) -> float``, computed in the workers and
        aggregated like the built-in ones (picklable for processes and Ray).
    confidence : float
        Level of the confidence intervals, 0.95 by default.

    Returns
    -------
    Evaluation

    Raises
    ------
    TypeError
        If ``make_controller`` is not callable (or not picklable with workers), ``scenario``
        is not a :class:`sim.Scenario`, ``seeds`` holds non-ints or ``workers`` has a wrong
        type.
    ValueError
        If ``seeds`` is empty, negative or has duplicates, or ``workers`` is an int < 1 or
        a string other than "ray".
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
    label = _default_name(make_controller) if name is None else str(name)
    return evaluate_many(
        {label: make_controller},
        scenario,
        seeds,
        workers,
        noise,
        metrics=metrics,
        confidence=confidence,
    )[label]
