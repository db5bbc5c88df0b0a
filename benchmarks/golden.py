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
import sys
from pathlib import Path

import numpy as np

from sim.lab.cli import ArgumentParser, int_in, output_file, run_main, scenario_name

SEEDS = (0, 1, 2)


def _existing_npz(text: str) -> Path:
    path = Path(text)
    if path.suffix != ".npz" or not path.is_file():
        raise argparse.ArgumentTypeError(f"must be an existing .npz file, got {text!r}")
    return path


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
    parser.add_argument("--seeds", type=int_in(1, 100), default=len(SEEDS), help="seeds 0..N-1")
    parser.add_argument(
        "--scenario", type=scenario_name, action="append", help="only this built-in (repeatable)"
    )
    args = parser.parse_args(argv)
    if args.out is None and args.compare is None:
        parser.error("give --out, --compare or both")
    arrays = record(tuple(range(args.seeds)), args.scenario)
    if args.out is not None:
        np.savez_compressed(args.out, **arrays)
        print(f"saved {len(arrays)} arrays to {args.out}")
    if args.compare is not None:
        with np.load(args.compare) as data:
            before = {key: data[key] for key in data.files}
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
