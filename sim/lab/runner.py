"""Running a controller over many noise seeds: in this process, in processes, or on Ray.

A :class:`SeedRunner` holds everything one batch of runs needs (the controller factory,
the scenario, noise and extra metrics) and builds its controller once per call of
:meth:`SeedRunner.run`, so no state lives in module globals: in a process pool or on Ray
each task gets its own runner and controller. The metrics of a seed depend only on the seed
and the controller (:func:`sim.simulate` calls ``reset()`` before each run), so the way the
seeds are split over workers does not change the numbers.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from sim.lab.parallel import exit_with_parent, init_ray
from sim.scenario import Scenario
from sim.simulate import Result, simulate

__all__ = [
    "RunRecord",
    "SeedRunner",
    "check_picklable",
    "check_seeds",
    "check_workers",
    "chunk_seeds",
    "run_batches",
]

Factory = Callable[[], Callable]

_PICKLE_HINT = (
    "use a top-level function or a functools.partial of a class or top-level function; "
    "lambdas and functions defined inside other functions cannot be sent to processes"
)


class RunRecord(NamedTuple):
    """One seed's run, as sent back by a worker."""

    seed: int
    summary: dict
    step_ms: NDArray[np.float64]
    info: dict[str, NDArray]


@dataclass(frozen=True)
class SeedRunner:
    """Runs one controller over seeds; picklable when its factory and metrics are.

    Attributes
    ----------
    make_controller : callable
        Returns a fresh controller; called once per :meth:`run`.
    scenario : Scenario
    noise : bool
    metrics : mapping of str to callable
        Extra per-run metrics ``fn(result) -> float``.
    """

    make_controller: Factory
    scenario: Scenario
    noise: bool = True
    metrics: Mapping[str, Callable[[Result], float]] = field(default_factory=dict)

    def run(self, seeds: Sequence[int]) -> list[RunRecord]:
        """Build a controller and run it once per seed (``reset()`` before each run)."""
        controller = self.make_controller()
        out = []
        for seed in seeds:
            result = simulate(controller, self.scenario, seed=seed, noise=self.noise)
            summary = result.summary()
            for name, fn in self.metrics.items():
                summary[name] = float(fn(result))
            out.append(RunRecord(int(seed), summary, result.step_times * 1e3, result.info))
        return out


def _run(runner: SeedRunner, seeds: Sequence[int]) -> list[RunRecord]:
    return runner.run(seeds)


def run_batches(
    batches: Sequence[tuple[SeedRunner, Sequence[int]]], workers: int | str
) -> list[list[RunRecord]]:
    """Run each (runner, seeds) batch; results in the order of ``batches``.

    Parameters
    ----------
    batches : sequence of (SeedRunner, seeds)
    workers : int or "ray"
        1: in this process; an int > 1: a process pool of that size ('spawn' start method,
        safe with threads); "ray": Ray tasks (:func:`sim.parallel.init_ray`).
    """
    if workers == 1:
        return [runner.run(seeds) for runner, seeds in batches]
    if workers == "ray":
        ray = init_ray("workers='ray'")
        remote = ray.remote(num_cpus=1)(_run)
        refs: dict[int, Any] = {}
        futures = []
        for runner, seeds in batches:
            if id(runner) not in refs:
                refs[id(runner)] = ray.put(runner)
            futures.append(remote.remote(refs[id(runner)], tuple(seeds)))
        return ray.get(futures)
    with ProcessPoolExecutor(
        max_workers=workers,
        mp_context=get_context("spawn"),
        initializer=exit_with_parent,
        initargs=(os.getpid(),),
    ) as pool:
        futures = [pool.submit(_run, runner, tuple(seeds)) for runner, seeds in batches]
        return [f.result() for f in futures]


def check_seeds(seeds: Iterable[int]) -> tuple[int, ...]:
    """``seeds`` as a tuple of distinct ints >= 0 (at least one)."""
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


def check_workers(workers: Any) -> int | str:
    """``workers`` as 1 (None or 1), an int > 1, or "ray"."""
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


def check_picklable(what: str, obj: Any, workers: int | str) -> None:
    """Raise TypeError naming ``what`` if ``obj`` cannot be sent to worker processes."""
    try:
        pickle.dumps(obj)
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        raise TypeError(
            f"{what} must be picklable for workers={workers!r} ({_PICKLE_HINT}), got {obj!r}: {exc}"
        ) from None


def chunk_seeds(seeds: Sequence[int], n: int) -> list[tuple[int, ...]]:
    """``seeds`` split into at most ``n`` contiguous, nearly equal chunks."""
    n = max(1, min(n, len(seeds)))
    return [tuple(c.tolist()) for c in np.array_split(np.asarray(seeds), n)]
