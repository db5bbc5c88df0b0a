"""Golden runs: record, or compare bit for bit, the closed loops of every built-in scenario.

For every built-in scenario (``sim.list_scenarios()``) and seeds 0, 1, 2, the default
``mpc.CEC`` and, where the reference is periodic and no obstacle moves, the default GPI
policy (``gpi.solve_cached``; the moving built-ins get the CEC only): the states, the
controls and every per-step diagnostic of ``Result.info``. ``--out FILE.npz`` saves
them; ``--compare BEFORE.npz`` then says whether each array is identical (timings
excluded: keys ending in ``_time``), and lists what is not.
Used to show that a restructuring changed no behaviour::

    python benchmarks/golden.py --out /tmp/before.npz              # on the old commit
    python benchmarks/golden.py --out /tmp/after.npz --compare /tmp/before.npz

Exit status 1 when a comparison finds a difference.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import zipfile
from pathlib import Path

import numpy as np

from sim.lab.cli import (
    ArgumentParser,
    UsageError,
    int_in,
    one_line,
    output_file,
    read_input_file,
    refuse_repeated,
    run_main,
    scenario_name,
)

SEEDS = (0, 1, 2)
#: Largest ``--compare`` file read (the runs of every built-in are a few MB).
MAX_COMPARE_BYTES = 1 << 30


def _existing_npz(text: str) -> Path:
    path = Path(text)
    if path.suffix != ".npz" or not path.is_file():
        raise argparse.ArgumentTypeError(f"must be an existing .npz file, got {text!r}")
    return path


def read_golden(path: Path) -> dict[str, np.ndarray]:
    """Every array of the ``--compare`` file, read (and so checked) before anything runs.

    Raises
    ------
    UsageError
        Naming ``--compare`` and the file: not a regular file, larger than
        :data:`MAX_COMPARE_BYTES`, truncated, empty or not an ``.npz`` of arrays.
    """
    what = f"--compare {str(path)!r}"
    try:
        data = read_input_file(path, what, MAX_COMPARE_BYTES)
        if not zipfile.is_zipfile(io.BytesIO(data)):  # np.load would try it as a pickle
            raise ValueError("not an .npz archive")
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        message = one_line(exc)
        if not message.startswith(what):
            message = f"{what}: not a readable .npz of golden runs ({message})"
        raise UsageError(message) from None
    if not arrays:
        raise UsageError(f"{what}: no arrays in it, not a file of golden runs")
    return arrays


def same_file(a: Path, b: Path) -> bool:
    """Whether the paths ``a`` and ``b`` name one file (also through a link)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one does not exist
        return False


def record(seeds: tuple[int, ...], only: list[str] | None) -> dict[str, np.ndarray]:
    """The arrays of every golden run, keyed ``scenario/controller/seed/what``."""
    import gpi
    import mpc
    import sim

    arrays: dict[str, np.ndarray] = {}
    builtins = [n for n in sim.list_scenarios() if not n.startswith("random")]
    for name in only or builtins:
        scenario = sim.make_scenario(name)
        makers = [("cec", lambda sc=scenario: mpc.CEC(sc))]
        if scenario.period is not None and not scenario.moving_obstacles:
            policy, _, _ = gpi.solve_cached(scenario, progress=False)
            makers.append(("gpi", lambda p=policy: p))
        for label, make in makers:
            for seed in seeds:
                result = sim.simulate(make(), scenario, seed=seed)
                key = f"{name}/{label}/{seed}"
                arrays[f"{key}/states"] = result.states
                arrays[f"{key}/controls"] = result.controls
                for info_key, values in result.info.items():
                    arrays[f"{key}/info/{info_key}"] = np.asarray(values)
                print(f"{key}: error_trans {result.error_trans:.4f}", file=sys.stderr)
    return arrays


def compare(before: dict[str, np.ndarray], after: dict[str, np.ndarray]) -> list[str]:
    """The keys whose arrays differ (or exist on one side only); timings are skipped."""
    bad = []
    for key in sorted(set(before) | set(after)):
        if key.endswith("_time"):
            continue
        if key not in before or key not in after:
            bad.append(f"{key}: only {'after' if key in after else 'before'}")
            continue
        a, b = before[key], after[key]
        equal = a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        if not equal:
            bad.append(f"{key}: differs")
    return bad


def main(argv=None) -> int:
    parser = ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=output_file(["npz"]), help="save the runs (.npz)")
    parser.add_argument("--compare", type=_existing_npz, help="a .npz saved before")
    parser.add_argument(
        "--seeds",
        type=int_in(1, 100),
        default=len(SEEDS),
        help=f"seeds 0..N-1 (default {len(SEEDS)})",
    )
    parser.add_argument(
        "--scenario",
        type=scenario_name,
        action="append",
        help="only this built-in (repeatable; default: every built-in)",
    )
    args = parser.parse_args(argv)
    refuse_repeated(parser, args, ["--scenario"])
    if args.out is None and args.compare is None:
        parser.error("give --out, --compare or both")
    if args.out is not None and args.compare is not None and same_file(args.out, args.compare):
        parser.error(
            f"argument --out: the same file as --compare {str(args.compare)!r}: saving would "
            "replace the runs it is compared with; give another path"
        )
    before = None if args.compare is None else read_golden(args.compare)
    arrays = record(tuple(range(args.seeds)), args.scenario)
    if args.out is not None:
        np.savez_compressed(args.out, **arrays)
        print(f"saved {len(arrays)} arrays to {args.out}")
    if before is not None:
        bad = compare(before, arrays)
        print(
            f"golden compare: {'IDENTICAL' if not bad else f'{len(bad)} differences'} "
            f"({len(before)} arrays before, {len(arrays)} now)"
        )
        for line in bad[:50]:
            print("  " + line)
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
