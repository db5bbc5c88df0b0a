"""Safety certification: tens of thousands of closed-loop runs, resumable, with exact bounds.

:func:`certify` runs a controller once per noise seed ``seed_start, seed_start + 1, ...`` in
batches — in this process, in a pool of processes or as Ray tasks, through the executor
:func:`sim.evaluate` uses (:class:`sim.lab.runner.Executor`) — and appends one row per seed
to a CSV file (flushed and fsynced after every batch). A rerun with the same arguments
reads the file and runs only the seeds it lacks, so an interrupted certification (Ctrl-C,
SIGTERM, a killed worker) loses at most the batch in flight and never repeats or loses a
seed. A sidecar ``<name>.meta.json`` records what the rows are of (the scenario's
fingerprint, the controller's name and settings, the seed range); a file of other
arguments is refused. One call at a time holds a results file (``<name>.lock``), and
every call that ran seeds is logged in ``<name>.sessions.jsonl``.

The code is in three parts: the store (:class:`_Store`: lock, metadata, rows, sessions),
the run (:func:`_run`, :func:`_run_batches`) and the report (:class:`Certification`).

The :class:`Certification` it returns reports the collision count with the exact
Clopper–Pearson upper bound on the per-run collision probability (and the same per step),
quantiles of the minimum clearance, the mean tracking error, the runs per second, the
worst runs (to replay with :meth:`Certification.replay` or ``examples/track.py --seed``),
a histogram (:meth:`Certification.plot_histogram`) and a markdown table.

The rows of a seed depend only on the seed, the scenario and the controller, so the same
seeds give the same rows whatever ``workers`` or the batches are — except the timing
columns :data:`TIMING_COLUMNS` — provided the controller's ``reset()`` forgets everything
from the previous run (with ``fresh=False`` a task reuses one controller for its seeds).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import math
import os
import signal
import stat
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.lab.evaluation import mean_spread_cell, table
from sim.lab.parallel import init_ray, is_ray_signal_handler
from sim.lab.runner import (
    Executor,
    SeedRunner,
    check_count,
    check_picklable,
    check_workers,
    chunk_seeds,
)
from sim.lab.statistics import MetricStats
from sim.scenario import Scenario
from sim.simulate import Result, simulate
from sim.validation import (
    FileReadError,
    check_bool,
    check_instance,
    check_label,
    file_kind,
    regular_file_stat,
)

try:
    import fcntl
except ImportError:  # not POSIX: certify takes no lock
    fcntl = None

__all__ = [
    "COLUMNS",
    "FORMAT",
    "MAX_RUNS",
    "MAX_SEED",
    "QUANTILES",
    "TIMING_COLUMNS",
    "Certification",
    "CertificationFileError",
    "CertificationLockedError",
    "Terminated",
    "certify",
    "clopper_pearson",
    "controller_settings",
    "lock_path",
    "metadata_path",
    "sessions_path",
]

#: Identifies the file layout in the metadata sidecar.
FORMAT = "safe-tracking certify rows v1"

#: The CSV columns, one row per seed. ``min_clearance_step`` is the step k in 1..N at
#: which the run came closest; ``first_collision_step`` is the first step in collision
#: (-1 for none); ``collisions`` counts the steps in collision; ``stalled_steps`` is
#: :attr:`sim.Result.stalled_steps` (steps without progress along the reference).
COLUMNS: tuple[str, ...] = (
    "seed",
    "error_trans",
    "error_rot",
    "course_error_trans",
    "course_error_rot",
    "min_clearance",
    "min_clearance_step",
    "collisions",
    "first_collision_step",
    "clipped",
    "stalled_steps",
    "mean_ms",
    "max_ms",
)
_INT_COLUMNS = frozenset(
    {"seed", "min_clearance_step", "collisions", "first_collision_step", "clipped", "stalled_steps"}
)

#: The columns that depend on the machine rather than the seed.
TIMING_COLUMNS: tuple[str, ...] = ("mean_ms", "max_ms")

#: The quantiles of the minimum clearance that are reported.
QUANTILES: tuple[float, ...] = (0.001, 0.01, 0.5)

#: Largest ``runs`` of one :func:`certify` call (and ``examples/certify.py --runs``): the
#: rows are kept in memory, about 0.5 kB each, and a million runs of the course take days.
MAX_RUNS = 1_000_000

#: Largest seed of a certification, ``seed_start + runs − 1``: the seeds the CSV and
#: ``examples/track.py --seed`` (the replay commands) take are 63-bit ints.
MAX_SEED = 2**63 - 1

Factory = Callable[[], Callable]


class CertificationFileError(ValueError):
    """The results file cannot be resumed: other arguments, or not a certify file."""


class CertificationLockedError(CertificationFileError):
    """Another :func:`certify` call holds the results file (its message names its pid)."""


# --------------------------------------------------------------------------- statistics
def clopper_pearson(
    successes: int, trials: int, confidence: float = 0.95
) -> tuple[float, float, float]:
    """Exact (Clopper–Pearson) bounds on a binomial probability.

    Parameters
    ----------
    successes, trials : int
        ``0 <= successes <= trials``, ``trials >= 1``.
    confidence : float
        Level in (0, 1).

    Returns
    -------
    upper : float
        The one-sided upper bound: the probability p such that seeing ``successes`` or
        fewer has probability ``1 − confidence`` (``beta.ppf(confidence, k + 1, n − k)``);
        for 0 in n it is ``1 − (1 − confidence)^(1/n)``, 3.0e-2 for n = 100, 1.5e-4 for
        n = 20,000 at 95 %.
    low, high : float
        The two-sided interval at the same level (each tail ``(1 − confidence) / 2``).
    """
    k, n = int(successes), int(trials)
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1, got {k} in {n}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    from scipy import stats  # 20 MB and 0.3 s to import: only when a bound is computed

    alpha = 1.0 - confidence
    upper = 1.0 if k == n else float(stats.beta.ppf(confidence, k + 1, n - k))
    low = 0.0 if k == 0 else float(stats.beta.ppf(alpha / 2, k, n - k + 1))
    high = 1.0 if k == n else float(stats.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return upper, low, high


# --------------------------------------------------------------------------- identity
def _plain(value: Any, depth: int = 0) -> Any:
    """``value`` as JSON-ready numbers and strings, or ``...`` (Ellipsis) to leave it out."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else repr(v)
    if isinstance(value, np.ndarray):
        if value.size > 256 or value.dtype.kind not in "biuf":
            return ...
        return _plain(value.tolist(), depth)
    if isinstance(value, (tuple, list)) and depth < 3 and len(value) <= 256:
        out = [_plain(v, depth + 1) for v in value]
        return ... if any(v is ... for v in out) else out
    if isinstance(value, dict) and depth < 3:
        out = {str(k): _plain(v, depth + 1) for k, v in value.items()}
        return ... if any(v is ... for v in out.values()) else out
    return ...


def controller_settings(controller: Any) -> dict[str, Any]:
    """What identifies a controller: its class and its public numeric and string settings.

    A controller with an ``identity()`` method (:meth:`mpc.CEC.identity`) is identified by
    what it returns; any other by its public attributes. Values that are numbers, strings,
    None, or small arrays, tuples and dicts of them are kept (so a changed default changes
    the settings); objects (solvers, plans, the scenario) and large arrays are left out.

    Parameters
    ----------
    controller : object
        A freshly built controller.

    Returns
    -------
    dict
        ``{"class": "module.Qualname", "attributes": {...}}``, JSON-serialisable.
    """
    cls = type(controller)
    attributes = {}
    identity = getattr(controller, "identity", None)
    items = identity() if callable(identity) else getattr(controller, "__dict__", {})
    for key, value in sorted(items.items()):
        if key.startswith("_") or isinstance(value, Scenario):
            continue
        plain = _plain(value)
        if plain is not ...:
            attributes[key] = plain
    return {"class": f"{cls.__module__}.{cls.__qualname__}", "attributes": attributes}


def _digest(obj: Any) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _default_name(make_controller: Callable) -> str:
    func = getattr(make_controller, "func", make_controller)  # functools.partial
    return str(getattr(func, "__qualname__", getattr(func, "__name__", type(func).__name__)))


def metadata_path(path: str | os.PathLike) -> Path:
    """The metadata sidecar of the results file ``path``: ``runs.csv`` → ``runs.meta.json``."""
    path = Path(path)
    return path.with_name(path.stem + ".meta.json")


def sessions_path(path: str | os.PathLike) -> Path:
    """The log of calls that ran seeds into ``path``: ``runs.csv`` → ``runs.sessions.jsonl``."""
    path = Path(path)
    return path.with_name(path.stem + ".sessions.jsonl")


def _read_sessions(path: Path) -> list[dict[str, Any]]:
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue  # a torn last line
    return out


# --------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class Certification:
    """The rows of a certification and what they show.

    Attributes
    ----------
    name : str
        The controller's label.
    settings : dict
        :func:`controller_settings` of the controller (or the ones given to :func:`certify`).
    scenario : Scenario
        What was run.
    seed_start : int
        The first seed; the seeds are ``seed_start ... seed_start + n_runs − 1``.
    rows : dict of str to ndarray
        One array per column of :data:`COLUMNS`, in seed order.
    noise : bool
        Whether the runs had motion noise.
    fresh : bool
        Whether each run had a freshly built controller.
    workers : str
        How this call ran its seeds (``"1"``, ``"2"``, ``"ray"``).
    batch_size : int
        Seeds per batch in this call.
    wall_time_s : float
        Wall-clock seconds this call spent running seeds.
    new_runs : int
        Seeds run by this call (the others were read from the file).
    path : Path or None
        The results file.
    confidence : float
        Level of the bounds, 0.95 by default.
    sessions : tuple of dict
        Every call that ran seeds into the file (:func:`sessions_path`), this one included:
        ``started`` (UTC), ``new_runs``, ``wall_time_s``, ``workers``, ``batch_size``,
        ``interrupted``, ``status`` ("complete", "interrupted" by Ctrl-C or SIGTERM, or
        "failed"), ``reason`` (when not complete: "SIGTERM", "KeyboardInterrupt" or the
        error), ``runs_done`` (rows in the file when it ended) and ``runs``. The log also
        keeps the calls interrupted before their first batch (``new_runs`` 0), left out here.
    """

    name: str
    settings: dict[str, Any]
    scenario: Scenario
    seed_start: int
    rows: dict[str, NDArray]
    noise: bool = True
    fresh: bool = True
    workers: str = "1"
    batch_size: int = 1
    wall_time_s: float = math.nan
    new_runs: int = 0
    path: Path | None = None
    confidence: float = 0.95
    sessions: tuple[dict[str, Any], ...] = ()

    # ---------------------------------------------------------------- counts
    @property
    def n_runs(self) -> int:
        """Number of runs (rows)."""
        return len(self.rows["seed"])

    @property
    def seeds(self) -> NDArray[np.int64]:
        """The seeds, in order."""
        return self.rows["seed"]

    @property
    def steps(self) -> int:
        """Control steps per run."""
        return self.scenario.steps

    @property
    def collision_runs(self) -> int:
        """Runs with at least one step in collision."""
        return int(np.count_nonzero(self.rows["collisions"] > 0))

    @property
    def collision_steps(self) -> int:
        """Steps in collision, over all runs."""
        return int(self.rows["collisions"].sum())

    @property
    def stalled_runs(self) -> int:
        """Runs with at least one stalled step (:attr:`sim.Result.stalled_steps`)."""
        return int(np.count_nonzero(self.rows["stalled_steps"] > 0))

    @property
    def run_bound(self) -> float:
        """One-sided Clopper–Pearson upper bound on the per-run collision probability."""
        return clopper_pearson(self.collision_runs, self.n_runs, self.confidence)[0]

    @property
    def step_bound(self) -> float:
        """The same on the probability that a step is in collision (steps of a run are
        not independent, so this is indicative; :attr:`run_bound` is the defensible one)."""
        return clopper_pearson(self.collision_steps, self.n_runs * self.steps, self.confidence)[0]

    @property
    def clearance_quantiles(self) -> dict[float, float]:
        """Quantiles :data:`QUANTILES` of the per-run minimum clearance (linear interpolation)."""
        values = np.quantile(self.rows["min_clearance"], QUANTILES)
        return {q: float(v) for q, v in zip(QUANTILES, values)}

    @property
    def error_trans(self) -> tuple[float, float]:
        """(mean, half-width of the t interval) of ``error_trans``, by :class:`MetricStats`."""
        stats = MetricStats.of(self.rows["error_trans"], self.confidence)
        return stats.mean, stats.half_width

    @property
    def runs_per_second(self) -> float:
        """Runs per wall-clock second of this call (nan when it ran none)."""
        if self.new_runs == 0 or not self.wall_time_s > 0:
            return math.nan
        return self.new_runs / self.wall_time_s

    @property
    def overall_runs_per_second(self) -> float:
        """Runs per wall-clock second over all :attr:`sessions` (nan when none ran seeds)."""
        runs = sum(int(x.get("new_runs", 0)) for x in self.sessions)
        wall = sum(float(x.get("wall_time_s", 0.0)) for x in self.sessions)
        return runs / wall if runs and wall > 0 else math.nan

    def worst(self, k: int = 5) -> list[dict[str, Any]]:
        """The ``k`` rows of smallest minimum clearance, closest first (ties by seed)."""
        order = np.lexsort((self.rows["seed"], self.rows["min_clearance"]))[: max(0, int(k))]
        return [self.row(i) for i in order]

    def row(self, index: int) -> dict[str, Any]:
        """Row ``index`` (in seed order) as a dict."""
        return {c: self.rows[c][index].item() for c in COLUMNS}

    # ---------------------------------------------------------------- use
    def replay(self, make_controller: Factory, seed: int) -> Result:
        """Run ``seed`` again with a fresh controller: the full :class:`sim.Result` of a row."""
        return simulate(make_controller(), self.scenario, seed=int(seed), noise=self.noise)

    def summary(self) -> dict[str, Any]:
        """The figures as a JSON-serialisable dict."""
        upper, low, high = clopper_pearson(self.collision_runs, self.n_runs, self.confidence)
        s_upper, s_low, s_high = clopper_pearson(
            self.collision_steps, self.n_runs * self.steps, self.confidence
        )
        mean, half = self.error_trans
        nan_none = lambda v: v if math.isfinite(v) else None  # noqa: E731
        return {
            "controller": self.name,
            "settings": self.settings,
            "scenario": self.scenario.name,
            "fingerprint": self.scenario.fingerprint(),
            "noise": self.noise,
            "fresh_controller_per_run": self.fresh,
            "seeds": [self.seed_start, self.seed_start + self.n_runs - 1],
            "runs": self.n_runs,
            "steps_per_run": self.steps,
            "confidence": self.confidence,
            "collision_runs": self.collision_runs,
            "run_collision_upper": upper,
            "run_collision_interval": [low, high],
            "collision_steps": self.collision_steps,
            "step_collision_upper": s_upper,
            "step_collision_interval": [s_low, s_high],
            "stalled_runs": self.stalled_runs,
            "stalled_steps_max": int(self.rows["stalled_steps"].max()),
            "min_clearance": float(self.rows["min_clearance"].min()),
            "min_clearance_quantiles": {str(q): v for q, v in self.clearance_quantiles.items()},
            "error_trans_mean": mean,
            "error_trans_half_width": nan_none(half),
            "error_rot_mean": float(self.rows["error_rot"].mean()),
            "mean_ms": float(self.rows["mean_ms"].mean()),
            "worst": self.worst(5),
            "workers": self.workers,
            "batch_size": self.batch_size,
            "new_runs": self.new_runs,
            "wall_time_s": nan_none(self.wall_time_s),
            "runs_per_second": nan_none(self.runs_per_second),
            "overall_runs_per_second": nan_none(self.overall_runs_per_second),
            "sessions": list(self.sessions),
            "path": None if self.path is None else str(self.path),
        }

    def to_json(self, path: str | os.PathLike) -> Path:
        """Write :meth:`summary` as JSON; returns the path."""
        path = Path(path)
        path.write_text(json.dumps(self.summary(), indent=1) + "\n")
        return path

    def to_markdown(self) -> str:
        """The figures as a one-row markdown table, with a line saying how they are defined."""
        q = self.clearance_quantiles
        mean, half = self.error_trans
        err = mean_spread_cell(mean, half, 2)
        rate = self.overall_runs_per_second
        level = f"{self.confidence:.0%}"
        columns = [
            "scenario",
            "controller",
            "runs",
            "runs with collision",
            f"P(collision) per run, {level} upper",
            "steps in collision",
            f"per step, {level} upper",
            "min clearance q0.1 % [m]",
            "q1 %",
            "q50 %",
            "worst [m]",
            "error_trans",
            "stalled runs",
            "runs/s",
        ]
        row = [
            self.scenario.name,
            self.name,
            f"{self.n_runs:,}",
            self.collision_runs,
            f"{self.run_bound:.2e}",
            self.collision_steps,
            f"{self.step_bound:.2e}",
            f"{q[0.001]:.4f}",
            f"{q[0.01]:.4f}",
            f"{q[0.5]:.4f}",
            f"{self.rows['min_clearance'].min():.4f}",
            err,
            self.stalled_runs,
            "–" if not math.isfinite(rate) else f"{rate:.1f}",
        ]
        text = table([row], columns, "ll" + "r" * 12) + "\n"
        note = (
            f"\nSeeds {self.seed_start}–{self.seed_start + self.n_runs - 1}, "
            f"{self.steps} steps a run. Upper bounds: exact one-sided Clopper–Pearson at "
            f"{level}; the per-step one treats steps as independent (indicative only). "
            "error_trans: mean ± t half-width. Stalled runs: runs with a step without "
            "progress along the reference (`sim.Result.stalled_steps`). runs/s: runs over "
            "wall time, summed over the "
            f"{len(self.sessions)} call(s) that ran them (this one: workers={self.workers}).\n"
        )
        return text + note

    def plot_histogram(self, worst: int = 5, bins: int = 80):
        """Histogram of the per-run minimum clearance with the ``worst`` runs marked.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        clearance = self.rows["min_clearance"]
        fig = Figure(figsize=(8.0, 4.2), layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        ax.hist(clearance, bins=bins, color="tab:blue", alpha=0.75, log=True)
        ax.axvline(0.0, color="tab:red", lw=1.5, label="collision (clearance 0)")
        styles = {0.001: ":", 0.01: "--", 0.5: "-."}
        for q, v in self.clearance_quantiles.items():
            ax.axvline(v, color="0.3", ls=styles.get(q, ":"), lw=1.0, label=f"q{q:.1%} = {v:.4f} m")
        rows = self.worst(worst)
        ax.plot(
            [r["min_clearance"] for r in rows],
            [0.7] * len(rows),
            "v",
            color="tab:red",
            ms=8,
            label=f"{len(rows)} worst runs",
        )
        if rows:
            listing = "\n".join(f"seed {r['seed']}: {r['min_clearance']:.4f} m" for r in rows)
            ax.text(
                0.99,
                0.62,
                f"closest runs\n{listing}",
                transform=ax.transAxes,
                va="top",
                ha="right",
                fontsize=7,
                family="monospace",
                bbox={"fc": "white", "ec": "0.7", "alpha": 0.9},
            )
        ax.set_xlabel("minimum clearance over the run [m]")
        ax.set_ylabel("runs")
        ax.set_title(
            f"{self.name} on {self.scenario.name}: {self.collision_runs} of {self.n_runs:,} runs "
            f"with a collision (per-run {self.confidence:.0%} upper bound {self.run_bound:.1e})",
            fontsize=10,
        )
        ax.legend(loc="upper right", fontsize=8)
        return fig


# --------------------------------------------------------------------------- rows
def _row(result: Result, seed: int) -> tuple:
    """The CSV row of ``seed``'s run (the :class:`~sim.lab.runner.SeedRunner` record)."""
    hits = np.flatnonzero(result.collision_mask[1:])
    ms = result.step_times * 1e3
    return (
        int(seed),
        result.error_trans,
        result.error_rot,
        result.course_error_trans,
        result.course_error_rot,
        result.min_clearance,
        result.min_clearance_step,
        len(hits),
        int(hits[0]) + 1 if len(hits) else -1,
        int(result.clipped),
        result.stalled_steps,
        float(ms.mean()),
        float(ms.max()),
    )


# --------------------------------------------------------------------------- file
def _parse_rows(path: Path, seeds: range, steps: int) -> dict[int, tuple]:
    """The complete rows in ``path`` (a torn last line, from a kill mid-write, is cut off
    once the rest is known to be good: a refused file is left as it was); ``steps`` bounds
    the step columns (:func:`_row_problem`)."""
    data = path.read_bytes()
    complete = data.rfind(b"\n") + 1
    try:
        out = _rows_of(path, data[:complete], seeds, steps)
    except csv.Error as exc:  # a NUL byte, a huge field
        raise CertificationFileError(f"{path} is corrupt ({exc})") from None
    if complete < len(data):
        with path.open("r+b") as fh:
            fh.truncate(complete)
    return out


def _row_problem(row: tuple, steps: int) -> str | None:
    """What is wrong with a parsed row of a run of ``steps`` steps, or None.

    The rows :func:`_row` writes are finite (:func:`sim.simulate` refuses a non-finite
    control), the errors and times are >= 0, the step columns count steps of the run
    (``min_clearance_step`` in 1..steps, the counts in 0..steps) and
    ``first_collision_step`` is -1 exactly when ``collisions`` is 0; anything else was
    edited or corrupted, and would make the report's figures nan or wrong.
    """
    values = dict(zip(COLUMNS, row))
    for column in (c for c in COLUMNS if c not in _INT_COLUMNS):
        value = values[column]
        if not math.isfinite(value):
            return f"{column} must be a finite number, got {value!r}"
        if column != "min_clearance" and value < 0:
            return f"{column} must be >= 0, got {value!r}"
    for column, low in (("min_clearance_step", 1), ("collisions", 0), ("clipped", 0)):
        if not low <= values[column] <= steps:
            return f"{column} must be an int in [{low}, {steps}], got {values[column]}"
    if not 0 <= values["stalled_steps"] <= steps:
        return f"stalled_steps must be an int in [0, {steps}], got {values['stalled_steps']}"
    first, hits = values["first_collision_step"], values["collisions"]
    if (first == -1) != (hits == 0) or not (first == -1 or 1 <= first <= steps):
        return (
            f"first_collision_step must be -1 for a run without collision, else in "
            f"[1, {steps}], got {first} with {hits} collisions"
        )
    return None


def _rows_of(path: Path, data: bytes, seeds: range, steps: int) -> dict[int, tuple]:
    try:
        lines = data.decode().splitlines()
    except UnicodeDecodeError as exc:
        raise CertificationFileError(f"{path} is not a text file ({exc})") from None
    if not lines:
        return {}
    reader = csv.reader(lines)
    header = tuple(next(reader))
    if header != COLUMNS:
        raise CertificationFileError(
            f"{path} has columns {list(header)}, expected {list(COLUMNS)}: not a certify file "
            "of this version; use another path"
        )
    out: dict[int, tuple] = {}
    for lineno, fields in enumerate(reader, start=2):
        try:
            if len(fields) != len(COLUMNS):
                raise ValueError(f"{len(fields)} fields")
            row = tuple(int(v) if c in _INT_COLUMNS else float(v) for c, v in zip(COLUMNS, fields))
        except ValueError as exc:
            raise CertificationFileError(f"{path}, line {lineno} is corrupt ({exc})") from None
        problem = _row_problem(row, steps)
        if problem is not None:
            raise CertificationFileError(f"{path}, line {lineno}: {problem}")
        seed = row[0]
        if seed not in seeds:
            raise CertificationFileError(
                f"{path}, line {lineno}: seed {seed} outside the seed range "
                f"{seeds.start}..{seeds.stop - 1}"
            )
        if seed in out:
            raise CertificationFileError(f"{path}, line {lineno}: seed {seed} appears twice")
        out[seed] = row
    return out


def _check_metadata(meta_file: Path, expected: dict[str, Any], csv_file: Path) -> None:
    try:
        found = json.loads(meta_file.read_text())
    except (OSError, ValueError) as exc:
        raise CertificationFileError(f"cannot read {meta_file}: {exc}") from None
    if not isinstance(found, dict) or found.get("format") != FORMAT:
        raise CertificationFileError(f"{meta_file} is not a certify metadata file ({FORMAT})")
    labels = {
        "columns": "columns",
        "scenario_fingerprint": "scenario fingerprint",
        "scenario": "scenario name",
        "controller": "controller name",
        "settings_digest": "controller settings",
        "seed_start": "seed_start",
        "runs": "runs",
        "noise": "noise",
        "fresh": "fresh",
    }
    diffs = []
    for key, label in labels.items():
        if found.get(key) != expected[key]:
            here, there = expected[key], found.get(key)
            if key == "settings_digest":
                changed = _changed_settings(expected["settings"], found.get("settings") or {})
                here, there = f"{here} ({changed})", there
            diffs.append(f"{label} {here!r} here, {there!r} in the file")
    if diffs:
        raise CertificationFileError(
            f"{csv_file} holds runs of other arguments: {'; '.join(diffs)}. Use another path "
            f"(or delete {csv_file} and {meta_file} to start over)"
        )


def _changed_settings(here: dict, there: dict) -> str:
    a, b = here.get("attributes", {}), there.get("attributes", {})
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if here.get("class") != there.get("class"):
        keys.insert(0, "class")
    return "differs in " + (", ".join(keys[:6]) or "?")


def _append(fh, rows: list[tuple]) -> None:
    writer = csv.writer(fh, lineterminator="\n")
    writer.writerows(rows)  # floats as repr: they read back exactly
    fh.flush()
    os.fsync(fh.fileno())


# --------------------------------------------------------------------------- lock
def lock_path(path: str | os.PathLike) -> Path:
    """The lock file of the results file ``path``: ``runs.csv`` → ``runs.lock``.

    :func:`certify` holds an exclusive ``flock`` on it for the whole call and removes it
    when it ends; a lock file left by a killed process does not block (the kernel
    released its lock with the process).
    """
    path = Path(path)
    return path.with_name(path.stem + ".lock")


def _acquire_lock(path: Path) -> int | None:
    """An fd holding the exclusive lock of ``path``'s folder entry; raise if another has it."""
    if fcntl is None:  # not POSIX: no lock
        return None
    lock = lock_path(path)
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise CertificationFileError(
                f"cannot lock {path}: cannot open the lock file {lock} ({exc.strerror})"
            ) from None
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):  # a FIFO opens read-write without blocking, then fails
            os.close(fd)
            raise CertificationFileError(
                f"cannot lock {path}: the lock file {lock} is {file_kind(mode)}, not a file"
            )
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
            os.close(fd)
            who = f"pid {holder}" if holder.isdigit() else "pid unknown"
            raise CertificationLockedError(
                f"{path.parent} is in use: another certification ({who}) is writing {path.name} "
                f"and holds {lock.name}; wait until it ends, or use another path"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed the file as we opened it: lock the new one
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def _release_lock(path: Path, fd: int | None) -> None:
    if fd is None:
        return
    try:
        os.unlink(lock_path(path))  # while still holding it: no one locks a removed file
    except FileNotFoundError:
        pass
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- signals
class Terminated(KeyboardInterrupt):
    """Raised by :func:`certify` when the process receives SIGTERM during the call.

    A :class:`KeyboardInterrupt`, so ``except KeyboardInterrupt`` handles both; the
    finished batches are saved, the call is logged as ``"interrupted"`` and the lock is
    released before it propagates.
    """


class _Interrupts:
    """SIGTERM (and Ctrl-C) as exceptions in the main thread, held back while rows are written.

    Installed only in the main thread and only over the default handlers and Ray's (with
    ``workers="ray"``, ``ray.init`` has made SIGTERM ``sys.exit(15)``, which would end the
    call as "failed"), so a program's own handlers (or an ignored SIGINT) are left alone.
    The previous handlers are put back when the block ends (Ray's own shutdown, at exit,
    is unchanged: a script that exits on :class:`Terminated` still shuts Ray down).
    """

    def __init__(self) -> None:
        self.holding = False
        self.pending: int | None = None
        self.previous: dict[int, Any] = {}

    def __enter__(self) -> _Interrupts:
        if threading.current_thread() is threading.main_thread():
            defaults = {signal.SIGTERM: signal.SIG_DFL, signal.SIGINT: signal.default_int_handler}
            for sig, default in defaults.items():
                handler = signal.getsignal(sig)
                if handler is default or is_ray_signal_handler(handler):
                    self.previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, frame: Any) -> None:
        if self.holding:
            self.pending = signum
        else:
            self._raise(signum)

    @staticmethod
    def _raise(signum: int) -> None:
        if signum == signal.SIGTERM:
            raise Terminated("SIGTERM")
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def held(self) -> Iterator[None]:
        """Signals arriving in the block are raised when it ends."""
        self.holding = True
        try:
            yield
        finally:
            self.holding = False
            if self.pending is not None:
                signum, self.pending = self.pending, None
                self._raise(signum)


# --------------------------------------------------------------------------- store
def _check_regular(*paths: Path) -> None:
    """Refuse a results file, metadata or log that exists and is not a regular file.

    A FIFO would block the call as it reads it, a device (a link to /dev/zero) never end;
    both are refused before they are opened, naming the file.
    """
    for path in paths:
        try:
            regular_file_stat(path)
        except FileReadError as exc:
            if exc.reason == "missing":
                continue
            if exc.reason == "unreadable":
                raise CertificationFileError(f"cannot read {path}: {exc.detail}") from None
            raise CertificationFileError(
                f"{path} is {exc.detail}, not a regular file: not a certify file; use another path"
            ) from None


def _has_rows(path: Path) -> bool:
    """Whether ``path`` holds a complete line after its header (a row, maybe corrupt)."""
    if not path.exists():
        return False
    with path.open("rb") as fh:
        return fh.read(1 << 16).count(b"\n") >= 2


class _Store:
    """The results file of one call: its rows, metadata, sessions log and lock.

    With ``path`` None nothing is read or written. :meth:`open` takes the lock, then checks
    the metadata (or writes it for a file without rows) and reads the rows; any error
    there releases the lock and leaves the files as they were.
    """

    def __init__(self, path: Path | None, meta: dict[str, Any]) -> None:
        self.path, self.meta = path, meta
        self._fh = None
        self._lock: int | None = None

    def open(self, seeds: range) -> dict[int, tuple]:
        """Lock the file and return the rows already in it (by seed)."""
        if self.path is None:
            return {}
        self._lock = _acquire_lock(self.path)
        try:
            done = self._read(seeds)
            self._fh = self.path.open("a", newline="")
            if self._fh.tell() == 0:
                csv.writer(self._fh, lineterminator="\n").writerow(COLUMNS)
                self._fh.flush()
                os.fsync(self._fh.fileno())
        except BaseException:
            self.close()
            raise
        return done

    @contextlib.contextmanager
    def opened(self, seeds: range) -> Iterator[dict[int, tuple]]:
        """:meth:`open`, then :meth:`close` when the block ends."""
        done = self.open(seeds)
        try:
            yield done
        finally:
            self.close()

    def _read(self, seeds: range) -> dict[int, tuple]:
        path, meta_file = self.path, metadata_path(self.path)
        _check_regular(path, meta_file, sessions_path(path))
        if not meta_file.exists() and path.exists() and path.stat().st_size > 0:
            raise CertificationFileError(
                f"{path} exists without its metadata file {meta_file}: cannot tell what its "
                "rows are of; use another path"
            )
        if _has_rows(path):
            _check_metadata(meta_file, self.meta, path)
            return _parse_rows(path, seeds, self.meta["steps"])
        # no complete row to keep: (re)start the file for these arguments
        tmp = meta_file.with_name(meta_file.name + ".tmp")
        tmp.unlink(missing_ok=True)  # ours, left by a kill; never written through (a FIFO)
        tmp.write_text(json.dumps(self.meta, indent=1) + "\n")
        os.replace(tmp, meta_file)
        if path.exists():
            os.truncate(path, 0)
        return {}

    def append(self, rows: list[tuple]) -> None:
        """Append ``rows``, flushed and fsynced."""
        if self._fh is not None:
            _append(self._fh, rows)

    def log(self, session: dict[str, Any]) -> list[dict[str, Any]]:
        """Append ``session`` to the sessions log; returns every session logged."""
        if self.path is None:
            return [session]
        log = sessions_path(self.path)
        with log.open("a") as fh:
            fh.write(json.dumps(session) + "\n")
        return _read_sessions(log)

    def close(self) -> None:
        """Close the file and release the lock."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self.path is not None:
            _release_lock(self.path, self._lock)
        self._lock = None

    def sessions(self) -> list[dict[str, Any]]:
        """The sessions logged so far."""
        return [] if self.path is None else _read_sessions(sessions_path(self.path))


# --------------------------------------------------------------------------- certify
@dataclass(frozen=True)
class _Call:
    """The checked arguments of one :func:`certify` call."""

    make_controller: Factory
    scenario: Scenario
    seeds: range
    workers: int | str
    batch_size: int | None
    path: Path | None
    label: str
    settings: dict[str, Any]
    noise: bool
    fresh: bool
    confidence: float
    progress: bool

    def metadata(self) -> dict[str, Any]:
        """What the rows are of, as written to :func:`metadata_path`."""
        return {
            "format": FORMAT,
            "columns": list(COLUMNS),
            "scenario": self.scenario.name,
            "scenario_fingerprint": self.scenario.fingerprint(),
            "controller": self.label,
            "settings_digest": _digest(self.settings),
            "settings": self.settings,
            "seed_start": self.seeds.start,
            "runs": len(self.seeds),
            "noise": self.noise,
            "fresh": self.fresh,
            "steps": self.scenario.steps,
        }


def _checked_path(path: Any) -> Path | None:
    if path is None:
        return None
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a path or None, got {path!r}")
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"path must be a file (the CSV of rows), got the folder {path}")
    if not path.parent.is_dir():
        raise ValueError(f"path's folder does not exist: {path.parent}")
    return path


def _checked_call(
    make_controller: Any,
    scenario: Any,
    runs: Any,
    workers: Any,
    seed_start: Any,
    batch_size: Any,
    path: Any,
    name: Any,
    settings: Any,
    noise: Any,
    fresh: Any,
    confidence: Any,
    progress: bool,
) -> _Call:
    """The arguments of :func:`certify`, checked before anything is built or written."""
    if not callable(make_controller):
        raise TypeError(f"make_controller must be callable, got {make_controller!r}")
    check_instance("scenario", scenario, Scenario, "a sim.Scenario")
    runs = check_count("runs", runs, 1, MAX_RUNS)
    seed_start = check_count("seed_start", seed_start, 0, MAX_SEED - runs + 1)
    workers = check_workers(workers)
    if batch_size is not None:
        batch_size = check_count("batch_size", batch_size, 1, MAX_RUNS)
    noise, fresh = check_bool("noise", noise), check_bool("fresh", fresh)
    if isinstance(confidence, (bool, np.bool_)) or not (
        isinstance(confidence, (int, float)) and 0 < confidence < 1
    ):
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
    if settings is not None and not isinstance(settings, dict):
        raise TypeError(f"settings must be a dict or None, got {settings!r}")
    path = _checked_path(path)
    if workers != 1:
        check_picklable("make_controller", make_controller, workers)
        check_picklable("scenario", scenario, workers)
    if workers == "ray":
        init_ray("workers='ray'")  # Ray missing: an ImportError before anything is written

    probe = make_controller()
    if not callable(probe):
        raise TypeError(f"make_controller() must return a callable controller, got {probe!r}")
    if settings is None:
        settings = controller_settings(probe)
    try:
        _digest(settings)
    except TypeError as exc:
        raise TypeError(f"settings must be JSON-serialisable, got {settings!r}: {exc}") from None
    name = check_label("name", name, optional=True)
    label = _default_name(make_controller) if name is None else name
    seeds = range(seed_start, seed_start + runs)
    return _Call(
        make_controller, scenario, seeds, workers, batch_size, path, label, settings,
        noise, fresh, float(confidence), bool(progress),
    )  # fmt: skip


def certify(
    make_controller: Factory, scenario: Scenario, runs: int = 1000,
    workers: int | str | None = None, *, seed_start: int = 0, batch_size: int | None = None,
    path: str | os.PathLike | None = None, name: str | None = None,
    settings: dict[str, Any] | None = None, noise: bool = True, fresh: bool = True,
    confidence: float = 0.95, progress: bool = True,
) -> Certification:  # fmt: skip
    """Run seeds ``seed_start ... seed_start + runs − 1`` in batches, resumably, and report.

    Parameters
    ----------
    make_controller : callable
        Returns a fresh controller; called once here (its :func:`controller_settings`
        identify the rows), then once per run (per task if not ``fresh``). Pickled for
        processes and Ray: a top-level function or ``partial(mpc.CEC, scenario)``.
    scenario : Scenario
    runs : int
        Number of seeds, in [1, :data:`MAX_RUNS`]. Default 1000.
    workers : None, int or "ray"
        1 (None): in this process; an int > 1: that many processes (a script needs an
        ``if __name__ == "__main__":`` guard); "ray": Ray tasks (:class:`sim.lab.runner.Executor`).
    seed_start : int
        The first seed, >= 0, with ``seed_start + runs − 1 <=`` :data:`MAX_SEED`.
    batch_size : int, optional
        Seeds per batch, in [1, :data:`MAX_RUNS`]; rows are saved after each batch, so an
        interruption loses at most one batch. Default 25 per parallel worker.
    path : path-like, optional
        The CSV the rows are appended to (its folder must exist), with
        :func:`metadata_path`, :func:`sessions_path` and, during the call, the exclusive
        :func:`lock_path`. Rows already there are kept (only missing seeds run) if they
        are of the same scenario, controller (name, settings), seeds, noise and fresh.
        None: nothing is written or resumed.
    name : str, optional
        The controller's label, not empty or blank; the factory's name by default.
    settings : dict, optional
        What identifies the controller (JSON-serialisable); :func:`controller_settings`.
    noise : bool
        Run with motion noise (default) or noise-free.
    fresh : bool
        A fresh controller per run (default): a row is exactly ``simulate(make_controller(),
        scenario, seed)``. False: reused, for controllers that keep no state between runs.
    confidence : float
        Level of the bounds, in (0, 1).
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    Certification
        All ``runs`` rows, from the file and from this call.

    Raises
    ------
    TypeError, ValueError
        Bad arguments; :class:`CertificationFileError` (:class:`CertificationLockedError`)
        for a file of other arguments, corrupt (held by another call): nothing is written.
    ImportError, ConnectionError
        ``workers="ray"`` without Ray, or no cluster at ``RAY_ADDRESS``
        (:func:`sim.lab.parallel.init_ray`): nothing is written.
    RuntimeError, KeyboardInterrupt
        A worker process died; Ctrl-C (:class:`Terminated`: SIGTERM). The finished batches
        are saved and the call is logged in :func:`sessions_path`.

    Examples
    --------
    >>> from functools import partial
    >>> import sim
    >>> scenario = sim.course().replace(steps=20)
    >>> cert = sim.certify(partial(sim.PController, scenario), scenario, runs=4, progress=False)
    >>> cert.n_runs, cert.collision_runs  # the starter's P controller cuts through C1
    (4, 4)
    """
    call = _checked_call(
        make_controller, scenario, runs, workers, seed_start, batch_size, path, name,
        settings, noise, fresh, confidence, progress,
    )  # fmt: skip
    store = _Store(call.path, call.metadata())
    with _Interrupts() as interrupts, store.opened(call.seeds) as done:
        session, sessions = _run(call, store, done, interrupts)
    return _certification(call, done, session, sessions)


def _run(
    call: _Call, store: _Store, done: dict[int, tuple], interrupts: _Interrupts
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Run the seeds missing from ``done`` into it; returns this call's session and all."""
    todo = [s for s in call.seeds if s not in done]
    session: dict[str, Any] = {
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "new_runs": 0,
        "wall_time_s": 0.0,
        "workers": str(call.workers),
        "batch_size": call.batch_size or 1,
        "interrupted": False,
        "status": "complete",
    }
    if not todo:
        return session, store.sessions()
    n_before, executor, t0 = len(done), None, time.perf_counter()
    try:
        executor = _executor(call)
        session["batch_size"] = call.batch_size or 25 * executor.parallel
        t0 = time.perf_counter()
        _run_batches(call, executor, todo, session["batch_size"], store, done, interrupts)
    except BaseException as exc:
        stopped = isinstance(exc, KeyboardInterrupt)
        session["interrupted"] = True
        session["status"] = "interrupted" if stopped else "failed"
        session["reason"] = (
            ("SIGTERM" if isinstance(exc, Terminated) else "KeyboardInterrupt")
            if stopped
            else f"{type(exc).__name__}: {exc}"
        )
        raise
    finally:
        if executor is not None:
            executor.close(wait=not session["interrupted"])
        session["new_runs"] = len(done) - n_before
        session["wall_time_s"] = time.perf_counter() - t0
        session["runs_done"], session["runs"] = len(done), len(call.seeds)
        sessions = store.log(session)
    return session, sessions


def _executor(call: _Call) -> Executor:
    """The executor of :mod:`sim.lab.runner`; in this process a controller that is not fresh
    is kept over all the seeds, as in a worker."""
    return Executor(call.workers, keep_controllers=True)


def _run_batches(
    call: _Call,
    executor: Executor,
    todo: list[int],
    size: int,
    store: _Store,
    done: dict[int, tuple],
    interrupts: _Interrupts,
) -> None:
    """Run ``todo`` in batches of ``size``, appending each batch's rows when it is complete.

    A batch is split into tasks: one per seed in this process (the progress bar moves per
    run), else four per worker, or one per worker for a controller that is not fresh (one
    controller built per task).
    """
    runner = SeedRunner(
        call.make_controller, call.scenario, call.noise, fresh=call.fresh, record=_row
    )
    parts = None if executor.workers == 1 else (4 if call.fresh else 1) * executor.parallel
    bar = _progress_bar(call.progress, len(call.seeds), len(done), call.label)
    hits = sum(1 for r in done.values() if r[7] > 0)
    try:
        for start in range(0, len(todo), size):
            batch = todo[start : start + size]
            tasks = [(runner, chunk) for chunk in chunk_seeds(batch, parts or len(batch))]
            batch_rows: list[tuple] = []
            try:
                for _, rows in executor.stream(tasks):
                    batch_rows.extend(rows)
                    hits += sum(1 for r in rows if r[7] > 0)
                    if bar is not None:
                        bar.set_postfix(collisions=hits, refresh=False)
                        bar.update(len(rows))
            except BrokenProcessPool as exc:
                saved = f"saved in {call.path}" if call.path else "done (no path: not saved)"
                raise RuntimeError(
                    f"a worker process died ({exc}); {len(done)} of {len(call.seeds)} runs are "
                    f"{saved}; run again with the same arguments to continue"
                ) from exc
            batch_rows.sort()
            with interrupts.held():  # a signal waits until the batch is written and counted
                store.append(batch_rows)
                done.update((r[0], r) for r in batch_rows)
    finally:
        if bar is not None:
            bar.close()


def _certification(
    call: _Call, done: dict[int, tuple], session: dict[str, Any], sessions: list[dict[str, Any]]
) -> Certification:
    table = [done[s] for s in call.seeds]
    columns = {
        c: np.array([r[i] for r in table], dtype=np.int64 if c in _INT_COLUMNS else float)
        for i, c in enumerate(COLUMNS)
    }
    return Certification(
        name=call.label,
        settings=call.settings,
        scenario=call.scenario,
        seed_start=call.seeds.start,
        rows=columns,
        noise=call.noise,
        fresh=call.fresh,
        workers=str(call.workers),
        batch_size=session["batch_size"],
        wall_time_s=session["wall_time_s"],
        new_runs=session["new_runs"],
        path=call.path,
        confidence=call.confidence,
        sessions=tuple(x for x in sessions if x.get("new_runs")),
    )


def _progress_bar(enabled: bool, total: int, initial: int, label: str):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="run", desc=f"certify {label}", smoothing=0.1)
