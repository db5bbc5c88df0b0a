"""The machine a measurement ran on: what the scripts and benchmarks record with results.

Timings depend on the machine and its load, so every JSON a script writes holds
:func:`machine` and every printed table ends with :func:`machine_line`.
"""

from __future__ import annotations

import contextlib
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["machine", "machine_line"]


def machine() -> dict[str, Any]:
    """The machine, for a result's JSON: node, Python, numpy, platform, the CPU (its model
    name from ``/proc/cpuinfo`` on Linux), the CPU count, the memory (GB) and the load
    average when it was asked (None where the system gives none)."""
    info: dict[str, Any] = {
        "node": platform.node(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
        "cpu": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                info["memory_gb"] = round(int(line.split()[1]) / 1024**2, 1)
                break
    info["load_average"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return info


def machine_line() -> str:
    """The machine in one line, for a printed table or a report: ``node (CPU, N CPUs,
    Python X, numpy Y)``."""
    m = machine()
    return f"{m['node']} ({m['cpu']}, {m['cpus']} CPUs, Python {m['python']}, numpy {m['numpy']})"
