"""Running a controller over many noise seeds: in this process, in processes, or on Ray.

The one experiment engine of the toolkit, used by :func:`sim.evaluate` and
:func:`sim.certify`. A :class:`SeedRunner` holds everything one task of runs needs (the
controller factory, the scenario, noise, extra metrics, what a run sends back) and builds
its controller once per call of :meth:`SeedRunner.run` (or once per seed when ``fresh``),
so no state lives in module globals: in a process pool or on Ray each task gets its own
runner and controller. An :class:`Executor` runs (runner, seeds) tasks and streams their
results as they finish, staying up between calls (certify appends a batch's rows as soon
as it is complete); :func:`run_batches` is the all-at-once form. The metrics of a seed
depend only on the seed and the controller (:func:`sim.simulate` calls ``reset()`` before
each run), so the way the seeds are split over workers does not change the numbers.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, InvalidStateError, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from sim.lab.parallel import exit_with_parent, init_ray
from sim.scenario import Scenario
from sim.simulate import Result, simulate
from sim.validation import check_number, int_within

__all__ = [
    "MAX_WORKERS",
    "Executor",
    "RunRecord",
    "SeedRunner",
    "check_count",
    "check_picklable",
    "check_seeds",
    "check_workers",
    "chunk_seeds",
    "run_batches",
]

Factory = Callable[[], Callable]

#: The most worker processes of one machine (more is a cluster's job: ``workers="ray"``).
MAX_WORKERS = 1024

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
    """Runs one controller over seeds; picklable when its factory, metrics and record are.

    Attributes
    ----------
    make_controller : callable
        Returns a fresh controller; called once per :meth:`run` (once per seed if ``fresh``).
    scenario : Scenario
    noise : bool
    metrics : mapping of str to callable
        Extra per-run metrics ``fn(result) -> float`` (for the default record): a finite
        number, else a ``ValueError``/``TypeError`` naming the metric, the seed and the value.
    fresh : bool
        Build a fresh controller for every seed instead of one per :meth:`run`.
    record : callable, optional
        What a run sends back, ``record(result, seed)`` (a top-level function for
        processes and Ray); by default a :class:`RunRecord` with the summary and metrics.
    """

    make_controller: Factory
    scenario: Scenario
    noise: bool = True
    metrics: Mapping[str, Callable[[Result], float]] = field(default_factory=dict)
    fresh: bool = False
    record: Callable[[Result, int], Any] | None = None

    def run(self, seeds: Sequence[int], controller: Callable | None = None) -> list[Any]:
        """Run a controller once per seed (``reset()`` before each run).

        Parameters
        ----------
        seeds : sequence of int
        controller : callable, optional
            A controller built by ``make_controller`` to use instead of building one
            (an in-process :class:`Executor` passes the one of the runner's previous task);
            ignored when ``fresh``.
        """
        if controller is None and not self.fresh:
            controller = self.make_controller()
        out = []
        for seed in seeds:
            run_controller = self.make_controller() if self.fresh else controller
            result = simulate(run_controller, self.scenario, seed=seed, noise=self.noise)
            out.append(self._record(result, int(seed)))
        return out

    def _record(self, result: Result, seed: int) -> Any:
        if self.record is not None:
            return self.record(result, seed)
        summary = result.summary()
        for name, fn in self.metrics.items():
            summary[name] = check_number(f"metric {name!r} (of seed {seed})", fn(result))
        return RunRecord(seed, summary, result.step_times * 1e3, result.info)


def _run(runner: SeedRunner, seeds: Sequence[int]) -> list[Any]:
    return runner.run(seeds)


Task = tuple[SeedRunner, Sequence[int]]


class Executor:
    """Runs (runner, seeds) tasks in this process, in a process pool or as Ray tasks.

    The pool (or the Ray connection) is started once and serves every :meth:`stream`
    until :meth:`close`; use it as a context manager.

    Parameters
    ----------
    workers : None, int or "ray"
        1 (or None): in this process; an int > 1: a process pool of that size ('spawn'
        start method, safe with threads; a worker whose parent dies exits,
        :func:`sim.lab.parallel.exit_with_parent`); "ray": Ray tasks
        (:func:`sim.lab.parallel.init_ray`), a task whose worker dies retried up to 3 times.
    keep_controllers : bool
        In this process only: a runner that is not ``fresh`` keeps one controller over all
        its tasks (processes and Ray build one per task). Default False.

    Attributes
    ----------
    workers : int or "ray"
    parallel : int
        How many tasks run at once: 1, the pool size, or the Ray cluster's CPUs.
    """

    def __init__(self, workers: int | str | None, *, keep_controllers: bool = False) -> None:
        self.workers = check_workers(workers)
        self.keep_controllers = bool(keep_controllers)
        self.parallel = 1
        self._pool: ProcessPoolExecutor | None = None
        self._ray: Any = None
        self._kept: dict[int, tuple[SeedRunner, Any]] = {}  # id(runner) -> (runner, object)
        if self.workers == "ray":
            self._ray = init_ray("workers='ray'")
            self._remote = self._ray.remote(num_cpus=1, max_retries=3)(_run)
            self.parallel = max(1, int(self._ray.cluster_resources().get("CPU", 1)))
        elif self.workers > 1:
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=get_context("spawn"),
                initializer=exit_with_parent,
                initargs=(os.getpid(),),
            )
            self.parallel = self.workers

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, exc_type: type | None, *exc: object) -> None:
        self.close(wait=exc_type is None)

    def stream(self, tasks: Sequence[Task]) -> Iterator[tuple[int, list[Any]]]:
        """Run ``tasks``; yield ``(index of the task, its records)`` as each finishes.

        In this process the tasks run one after the other, in order. Tasks not yet
        finished when the caller stops iterating (or a task fails) are cancelled.
        """
        if self._pool is not None:
            yield from self._stream_pool(tasks)
        elif self._ray is not None:
            yield from self._stream_ray(tasks)
        else:
            for index, (runner, seeds) in enumerate(tasks):
                yield index, self._run_here(runner, seeds)

    def _run_here(self, runner: SeedRunner, seeds: Sequence[int]) -> list[Any]:
        if not self.keep_controllers or runner.fresh:
            return runner.run(seeds)
        kept = self._kept.get(id(runner))
        if kept is None:
            kept = self._kept[id(runner)] = (runner, runner.make_controller())
        return runner.run(seeds, kept[1])

    def _stream_pool(self, tasks: Sequence[Task]) -> Iterator[tuple[int, list[Any]]]:
        futures = {
            self._pool.submit(_run, runner, tuple(seeds)): index
            for index, (runner, seeds) in enumerate(tasks)
        }
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(done, key=futures.__getitem__):
                    yield futures[future], future.result()
        finally:
            for future in pending:
                future.cancel()

    def _stream_ray(self, tasks: Sequence[Task]) -> Iterator[tuple[int, list[Any]]]:
        ray, refs = self._ray, []
        for runner, seeds in tasks:
            kept = self._kept.get(id(runner))
            if kept is None:
                kept = self._kept[id(runner)] = (runner, ray.put(runner))
            refs.append(self._remote.remote(kept[1], tuple(seeds)))
        index = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield index[done[0]], ray.get(done[0])
        except GeneratorExit:  # the caller stopped iterating: the rest is cancelled
            raise
        except BaseException:
            # an interrupt or an error inside Ray's wait: the caller shuts Ray down, which
            # stops the tasks; cancelling them now can race with their completion inside
            # Ray (a check failure that ended a SIGTERM'd certification with status 1)
            pending = []
            raise
        finally:
            for ref in pending:
                ray.cancel(ref)

    def close(self, wait: bool = True) -> None:
        """Shut the pool down; queued tasks are cancelled.

        ``wait``: let running tasks finish and wait for them; else (an interrupt, an error)
        the worker processes are terminated, so the program can exit at once.
        """
        if self._pool is not None:
            # the standard library has no public way to stop running tasks before 3.14
            processes = list((getattr(self._pool, "_processes", None) or {}).values())
            manager = getattr(self._pool, "_executor_manager_thread", None)
            self._pool.shutdown(wait=wait, cancel_futures=True)
            if not wait:
                with _cancelled_futures_quiet():
                    for process in processes:
                        process.terminate()
                    if manager is not None:
                        manager.join(timeout=_MANAGER_JOIN_S)
            self._pool = None
        self._kept.clear()


#: How long :meth:`Executor.close` waits (s) for the pool's manager thread to see its
#: terminated workers, so that what it reports of them comes while the hook is in place.
_MANAGER_JOIN_S = 5.0


@contextlib.contextmanager
def _cancelled_futures_quiet() -> Iterator[None]:
    """Drop the ``InvalidStateError: CANCELLED`` that Python 3.11's process pool raises in
    its manager thread when its terminated workers break it (it sets an exception on the
    futures :meth:`Executor.close` cancelled: a traceback after a clean interrupt); any
    other thread exception goes to the hook in force."""
    previous = threading.excepthook

    def hook(args: threading.ExceptHookArgs) -> None:
        if not isinstance(args.exc_value, InvalidStateError):
            previous(args)

    threading.excepthook = hook
    try:
        yield
    finally:
        threading.excepthook = previous


def run_batches(batches: Sequence[Task], workers: int | str) -> list[list[Any]]:
    """Run each (runner, seeds) batch; results in the order of ``batches``.

    Parameters
    ----------
    batches : sequence of (SeedRunner, seeds)
    workers : int or "ray"
        As for :class:`Executor`: 1 in this process, an int > 1 a process pool of that
        size, "ray" Ray tasks.
    """
    out: list[list[Any]] = [[] for _ in batches]
    with Executor(workers) as executor:
        for index, records in executor.stream(batches):
            out[index] = records
    return out


def check_count(name: str, value: Any, minimum: int, maximum: int | None = None) -> int:
    """``value`` as an int in [minimum, maximum]: TypeError for a non-int (bools included),
    ValueError out of range; both name ``name``, the range and the value."""
    bounded = f"in [{minimum}, {maximum}]" if maximum is not None else f">= {minimum}"
    return int_within(value, minimum, maximum, f"{name} must be an int {bounded}", TypeError)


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
    """``workers`` as 1 (None or 1), an int in (1, :data:`MAX_WORKERS`], or "ray"."""
    if workers is None:
        return 1
    text = "workers must be None, an int >= 1 or 'ray'"
    if isinstance(workers, str):
        if workers != "ray":
            raise ValueError(f"{text}, got {workers!r}")
        return workers
    workers = int_within(workers, 1, None, text, TypeError)
    if workers > MAX_WORKERS:
        raise ValueError(
            f"workers must be at most MAX_WORKERS = {MAX_WORKERS} (sim.lab.runner.MAX_WORKERS; "
            f"more is a cluster's job: workers='ray'), got {workers}"
        )
    return workers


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
