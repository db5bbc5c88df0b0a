"""The statistics of many runs: one definition for every script and table of the toolkit.

Sample standard deviations use ``ddof=1``; percentiles are numpy's linear interpolation
(one p99); confidence intervals of the mean come from the t-distribution.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["METRICS", "TIMING_KEYS", "MetricStats", "timing_stats"]

#: The per-run metrics that are aggregated (keys of :meth:`sim.Result.summary`).
METRICS: tuple[str, ...] = (
    "error_trans",
    "error_rot",
    "course_error_trans",
    "course_error_rot",
    "min_clearance",
    "collisions",
    "clipped",
    "stalled_steps",
    "mean_ms",
)

#: The keys of :func:`timing_stats`.
TIMING_KEYS: tuple[str, ...] = ("mean_ms", "median_ms", "p95_ms", "p99_ms", "max_ms")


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
        """The statistics of ``values`` with a ``confidence`` interval of the mean.

        Raises
        ------
        ValueError
            If ``values`` is empty or not 1-D numbers, or ``confidence`` is not in (0, 1).
        """
        from scipy import stats  # scipy.stats takes 0.3 s to import: only when needed

        if isinstance(confidence, (bool, np.bool_)) or not (
            isinstance(confidence, (int, float, np.floating)) and 0 < confidence < 1
        ):
            raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
        try:
            x = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"values must be a sequence of numbers, got {values!r}") from None
        if x.ndim != 1 or x.size == 0:
            raise ValueError(f"values must be a non-empty 1-D sequence, got shape {x.shape}")
        n = len(x)
        mean = float(x.mean())
        if n > 1:
            std = float(x.std(ddof=1))
            half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * std / math.sqrt(n)
            low, high = mean - half, mean + half
        else:
            std = low = high = math.nan
        return cls(mean, std, low, high, n, float(x.min()), float(x.max()))

    @property
    def half_width(self) -> float:
        """Half the width of the confidence interval."""
        return 0.5 * (self.ci_high - self.ci_low)


def timing_stats(step_ms: ArrayLike) -> dict[str, float]:
    """Mean, median, p95, p99 and max of milliseconds per step (all steps pooled)."""
    ms = np.asarray(step_ms, dtype=float).ravel()
    if ms.size == 0:
        return dict.fromkeys(TIMING_KEYS, math.nan)
    return {
        "mean_ms": float(ms.mean()),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
    }
