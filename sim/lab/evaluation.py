"""Evaluations: the runs of a controller over many seeds, and their output formats.

An :class:`Evaluation` holds the per-seed summaries and their statistics
(:mod:`sim.lab.statistics`); it writes and reads JSON, writes CSV (:func:`write_csv` for several
at once) and markdown (:func:`markdown_table` compares several side by side). :func:`table`
is the one markdown table writer of the toolkit: every script's table goes through it.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.lab.statistics import METRICS, MetricStats
from sim.validation import WrongTypeError, check_label, check_path

__all__ = [
    "Evaluation",
    "diagnostics_text",
    "jsonable",
    "markdown_table",
    "mean_spread_cell",
    "number_cell",
    "table",
    "write_csv",
]

_ALIGN = {"l": "---", "r": "---:", "c": ":---:"}


def _cell(value: Any) -> str:
    text = value if isinstance(value, str) else str(value)
    return " ".join(text.replace("|", "\\|").split())


def table(
    rows: Iterable[Sequence[Any]],
    columns: Sequence[str],
    align: str | Sequence[str] | None = None,
) -> str:
    """A markdown table: the header ``columns``, the separator, one line per row.

    Cells are written as given (``str()`` of anything that is not a str; format numbers
    before): ``|`` is escaped and line breaks become spaces, so a cell cannot break the
    table. A row shorter than ``columns`` is padded with empty cells (e.g. an error row).

    Parameters
    ----------
    rows : iterable of sequences
        The cells of each row.
    columns : sequence of str
        The header cells.
    align : str or sequence of str, optional
        Per column ``"l"`` (``---``), ``"r"`` (``---:``) or ``"c"`` (``:---:``), as a
        string (``"lrr"``) or a sequence; one letter applies to every column. Default: left.

    Returns
    -------
    str
        The lines joined by newlines, without a trailing newline.

    Raises
    ------
    TypeError
        If ``columns`` or a row is not a sequence (a str is not one).
    ValueError
        If there are no columns, ``align`` has another length or letter, or a row has
        more cells than ``columns``.
    """
    if isinstance(columns, (str, bytes)) or not isinstance(columns, Sequence):
        raise TypeError(f"columns must be a sequence of str, got {columns!r}")
    n = len(columns)
    if n == 0:
        raise ValueError("columns must name at least one column, got none")
    if align is None:
        align = "l"
    letters = list(align)
    if len(letters) == 1:
        letters *= n
    if len(letters) != n or any(a not in _ALIGN for a in letters):
        raise ValueError(f"align must be one of l, r, c per column ({n} columns), got {align!r}")
    lines = [
        "| " + " | ".join(_cell(c) for c in columns) + " |",
        "| " + " | ".join(_ALIGN[a] for a in letters) + " |",
    ]
    for i, row in enumerate(rows):
        if isinstance(row, (str, bytes)) or not isinstance(row, Sequence):
            raise TypeError(f"rows must be sequences of cells, got {row!r} as row {i}")
        if len(row) > n:
            raise ValueError(f"row {i} has {len(row)} cells for {n} columns: {list(row)!r}")
        cells = [_cell(c) for c in row] + [""] * (n - len(row))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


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


#: The keys :meth:`Evaluation.from_dict` needs (``step_ms`` and ``diagnostics`` are optional).
_REQUIRED_KEYS = (
    "name", "scenario", "fingerprint", "seeds", "runs", "timing", "noise", "workers",
    "wall_time_s", "confidence", "metric_names",
)  # fmt: skip


@dataclass(frozen=True, eq=False)
class Evaluation:
    """The runs of one controller over many noise seeds, and their aggregates.

    Attributes
    ----------
    name : str
        The controller's label (not empty or blank: a ``ValueError``).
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
    diagnostics : dict
        The controller's per-step diagnostics (:attr:`sim.Result.info`) pooled over all
        steps of all runs by :func:`sim.simulate.info_summary`: for example ``rescued``,
        the share of steps whose QP was rescued, or ``fallback``, the share of each
        fallback mode. Empty for controllers without ``step_info()``.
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
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_label("name", self.name)  # the row label of every table

    def values(self, metric: str) -> NDArray[np.float64]:
        """The per-seed values of ``metric``, in seed order.

        Raises
        ------
        KeyError
            Naming ``metric`` and the available ones, if no run has it (also with no runs).
        """
        available = sorted(self.runs[0]) if self.runs else []
        if metric not in available:
            raise KeyError(f"unknown metric {metric!r}; available: {available}")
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

    @property
    def stalled_runs(self) -> int:
        """Number of runs with at least one stalled step (:attr:`sim.Result.stalled_steps`).

        Raises
        ------
        KeyError
            If the runs have no ``stalled_steps`` (an Evaluation read from an older JSON).
        """
        return int(np.count_nonzero(self.values("stalled_steps") > 0))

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
            "diagnostics": dict(self.diagnostics),
        }
        if step_times and self.step_ms is not None:
            out["step_ms"] = self.step_ms.tolist()
        return jsonable(out)

    @classmethod
    def from_dict(cls, data: Mapping) -> Evaluation:
        """Rebuild an Evaluation from :meth:`to_dict` output (statistics are recomputed).

        Raises
        ------
        ValueError
            If ``data`` is not a mapping (a :class:`~sim.validation.WrongTypeError`, also a
            ``TypeError``) with every key :meth:`to_dict` writes but the optional
            ``step_ms`` and ``diagnostics`` (the message names the missing ones).
        """
        if not isinstance(data, Mapping):
            raise WrongTypeError(
                f"data must be a dict written by Evaluation.to_dict, got {type(data).__name__}"
            )
        missing = [key for key in _REQUIRED_KEYS if key not in data]
        if missing:
            raise ValueError(
                f"data is not an Evaluation.to_dict output: it has no {', '.join(missing)} "
                f"(its keys: {', '.join(map(str, list(data)[:20]))})"
            )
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
            diagnostics=dict(data.get("diagnostics", {})),
        )

    def to_json(self, path: str | os.PathLike, step_times: bool = False) -> Path:
        """Write :meth:`to_dict` as JSON to ``path``; returns the path."""
        path = check_path(path)
        path.write_text(json.dumps(self.to_dict(step_times), indent=1) + "\n")
        return path

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> Evaluation:
        """Read an Evaluation written by :meth:`to_json`.

        Raises
        ------
        ValueError
            Naming the file, if it is not JSON or not an Evaluation (:meth:`from_dict`).
        """
        path = check_path(path)
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except ValueError as exc:
            raise ValueError(f"{str(path)!r}: {exc}") from None

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write the per-seed summaries as CSV (one row per seed, a ``controller`` column)."""
        return write_csv([self], path)

    def to_markdown(self) -> str:
        """A one-row markdown table (see :func:`markdown_table`)."""
        return markdown_table([self])


def number_cell(value: float | None, digits: int = 1) -> str:
    """A table cell of ``value`` with ``digits`` decimals; "–" for a value that is not a
    finite number (nan, inf, or None: a JSON null)."""
    if value is None or not math.isfinite(value):
        return "–"
    return f"{value:.{digits}f}"


def mean_spread_cell(mean: float | None, spread: float | None, digits: int = 1) -> str:
    """A table cell ``"mean ± spread"`` (a half-width or a standard deviation), each part
    as :func:`number_cell` writes it: one run has no spread, shown ``"1.23 ± –"``."""
    return f"{number_cell(mean, digits)} ± {number_cell(spread, digits)}"


def _mean_ci(s: MetricStats, digits: int = 1) -> str:
    return mean_spread_cell(s.mean, s.half_width, digits)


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
    elif isinstance(evaluations, Iterable) and not isinstance(evaluations, (str, bytes)):
        rows = [(getattr(e, "name", None), e) for e in evaluations]
    else:
        raise TypeError(
            f"evaluations must be an iterable or mapping of sim.Evaluation, got {evaluations!r}"
        )
    if not rows:
        raise ValueError("evaluations must contain at least one Evaluation, got none")
    for _, ev in rows:
        if not isinstance(ev, Evaluation):
            raise TypeError(f"evaluations must hold sim.Evaluation objects, got {ev!r}")
    level = {round(ev.confidence * 100) for _, ev in rows}
    ci = "/".join(f"{p}%" for p in sorted(level))
    columns = (
        "controller", "runs", "error_trans", "error_rot", "course_error_trans",
        "course_error_rot", "min clearance [m]", "collision rate", "ms/step median", "p95",
        "p99",
    )  # fmt: skip
    cells = []
    for label, ev in rows:
        if not ev.runs:
            raise ValueError(f"evaluations must have runs, got none in {label!r}")
        s = ev.stats
        hits = int(np.count_nonzero(ev.values("collisions") > 0))
        cells.append(
            [
                label,
                ev.n_runs,
                _mean_ci(s["error_trans"]),
                _mean_ci(s["error_rot"]),
                _mean_ci(s["course_error_trans"]),
                _mean_ci(s["course_error_rot"]),
                number_cell(s["min_clearance"].min, 3),
                f"{hits}/{ev.n_runs} ({ev.collision_rate:.0%})",
                number_cell(ev.timing["median_ms"], 2),
                number_cell(ev.timing["p95_ms"], 2),
                number_cell(ev.timing["p99_ms"], 2),
            ]
        )
    note = (
        f"\nErrors: mean ± {ci} confidence half-width over the runs (t-distribution); "
        "min clearance: worst over all runs; times: over all control steps.\n"
    )
    diagnostics = [
        f"- {label}: {diagnostics_text(ev.diagnostics)}" for label, ev in rows if ev.diagnostics
    ]
    if diagnostics:
        note += "\nController diagnostics (share or mean over all steps):\n"
        note += "\n".join(diagnostics) + "\n"
    return table(cells, columns, "l" + "r" * (len(columns) - 1)) + "\n" + note


def diagnostics_text(diagnostics: Mapping[str, Any]) -> str:
    """One line for :attr:`Evaluation.diagnostics`: shares in %, means, value shares."""
    parts = []
    for key, value in diagnostics.items():
        if isinstance(value, Mapping):
            shares = ", ".join(
                f"{v or '(none)'} {share:.1%}"
                for v, share in sorted(value.items(), key=lambda item: -item[1])
            )
            parts.append(f"{key}: {shares}")
        elif isinstance(value, float):
            parts.append(f"{key} {value:.4g}")
    return "; ".join(parts)


def write_csv(evaluations: Iterable[Evaluation], path: str | os.PathLike) -> Path:
    """The per-seed summaries of several Evaluations in one CSV, a ``controller`` column first.

    The columns are the union of the runs' keys in first-seen order (empty where a run
    lacks one).

    Raises
    ------
    TypeError
        If ``evaluations`` is not an iterable of Evaluations or ``path`` not a path.
    ValueError
        If ``evaluations`` is empty (nothing is written).
    """
    if isinstance(evaluations, Mapping):
        evaluations = list(evaluations.values())
    elif isinstance(evaluations, Iterable) and not isinstance(evaluations, (str, bytes)):
        evaluations = list(evaluations)
    else:
        raise TypeError(f"evaluations must be an iterable of sim.Evaluation, got {evaluations!r}")
    for ev in evaluations:
        if not isinstance(ev, Evaluation):
            raise TypeError(f"evaluations must hold sim.Evaluation objects, got {ev!r}")
    if not evaluations:  # as markdown_table: a CSV of no runs is a header alone
        raise ValueError("evaluations must contain at least one Evaluation, got none")
    path = check_path(path)
    rows = [{"controller": ev.name, **run} for ev in evaluations for run in ev.runs]
    columns = list(dict.fromkeys(["controller", *(key for row in rows for key in row)]))
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    return path
