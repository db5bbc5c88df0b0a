"""Benchmark: tracking quality of the controllers over the built-ins and random scenarios.

On every scenario of the suite — the 7 built-ins and ``--random N`` procedural scenarios
``random-S`` (:func:`sim.random_scenario`, S = ``--random-start`` ...) — every controller
runs on the same noise seeds 0 ... ``--seeds`` − 1 through :func:`sim.evaluate_many`:

- ``default``: ``mpc.CEC(scenario)``, the defaults, the horizon chosen per scenario
  (:mod:`mpc.horizon`; ``--settings KEY=VALUE,...``: with those fields changed, a
  candidate default measured against the others);
- ``cec-h9``, ``cec-h15``, ``cec-h25``, ``cec-h35``: ``mpc.CEC(scenario, horizon=H,
  gap_backoff=False)``, the CEC at a fixed horizon without the gap cap (one reuses the
  default's runs where the default chose that horizon and no cap, the settings otherwise
  equal: the same controller);
- ``gpi``: the GPI default policy (``gpi.solve_cached``: solved once per scenario and
  cached), on scenarios with a periodic reference only;
- ``fatrop``: the CEC's problem with exact nonlinear obstacle constraints solved by
  CasADi's fatrop (:class:`_fatrop_cec.FatropCEC`), on the first ``--fatrop-seeds`` seeds.

It prints one table, scenario × controller: error_trans mean ± 95 % confidence
half-width (:class:`sim.MetricStats`), runs with a collision, runs with a stalled step
(:attr:`sim.Result.stalled_steps`), ms per control step (median, p99 over all steps);
then, per scenario, the ratio of the default's mean error_trans to the best mean of all
the other controllers, and how many scenarios are within 1.10 ×. ``--json`` writes
everything (with the per-seed values), ``--markdown`` the tables, ``--figure`` a heat map
of each controller's mean error_trans relative to the best on each scenario.

    python benchmarks/bench_quality.py --random 3 --seeds 2 --builtins course,circle
    python benchmarks/bench_quality.py --workers 2 --json benchmarks/results/quality.json \\
        --markdown benchmarks/results/quality.md --figure benchmarks/results/quality.png

``--random-options KEY=VALUE,...`` draws the random scenarios with those options of
:func:`sim.random_scenario` (a family a user could bring; the scenarios are then named
``random-S-custom``, or ``random-S-noise2x`` and the like, and the options are in the JSON):

    python benchmarks/bench_quality.py --builtins none --random 40 --random-start 300 \
        --random-options obstacles=6,noise_scale=2 --controllers default --workers 2

``--reuse FILE`` adds, from an earlier ``--json`` file, the rows of the controllers not
in ``--controllers`` on each scenario with the same fingerprint and noise seeds (marked
"reused"): when only the CEC changed, its rows are re-run and the GPI's and fatrop's kept.

    python benchmarks/bench_quality.py --controllers default,cec-h15,cec-h25,cec-h35 \
        --reuse benchmarks/results/quality.json --json new.json

With ``--workers`` > 1 the runs of one scenario share the cores: times are then those of
a loaded machine (errors and counts do not depend on it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np

import sim
from sim.lab.cli import (
    MAX_SEEDS,
    ArgumentParser,
    add_seeds_option,
    blame,
    distinct_names,
    int_in,
    json_file,
    one_line,
    output_file,
    parse_workers,
    plot_file,
    read_input_file,
    refuse_unused,
    run_main,
)
from sim.lab.evaluation import mean_spread_cell, number_cell, table
from sim.lab.machine import machine_line

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import defaults, write_json
from _fatrop_cec import FatropCEC, fatrop_available

HORIZONS = (9, 15, 25, 35)
CONTROLLERS = ("default", *(f"cec-h{h}" for h in HORIZONS), "gpi", "fatrop")
#: Every registered built-in (:func:`sim.list_scenarios`).
BUILTINS = tuple(sim.list_scenarios())
#: A scenario counts as tracked well by the default within this factor of the best other.
TARGET = 1.10
markdown_file = output_file(("md",), "markdown file")


def parse_builtins(text: str) -> list[str]:
    """``--builtins``: ``all``, ``none`` or a comma-separated list of registered names."""
    if text.strip() == "all":
        return list(BUILTINS)
    if text.strip() == "none":
        return []
    known = sim.list_scenarios()
    return distinct_names(
        text, known, f"'all', 'none' or a comma-separated list of {','.join(known)}"
    )


def parse_controllers(text: str) -> list[str]:
    """``--controllers``: a comma-separated subset of :data:`CONTROLLERS`."""
    expected = f"a comma-separated subset of {','.join(CONTROLLERS)}"
    names = distinct_names(text, CONTROLLERS, expected)
    return [c for c in CONTROLLERS if c in names]


def parse_settings(text: str) -> dict:
    """``--settings``: comma-separated ``KEY=VALUE`` fields of :class:`mpc.CECSettings`
    (each value JSON: ``halfspace_guide=true,guide_reach=0.25``), validated."""
    import mpc

    out = key_values(text)
    try:
        mpc.CECSettings(**out)
    except (TypeError, ValueError) as exc:
        raise argparse.ArgumentTypeError(one_line(exc)) from None
    return out


#: The options of :func:`sim.random_scenario` that ``--random-options`` may set.
RANDOM_OPTIONS = ("closed", "noise_scale", "obstacles", "points", "speed")


def parse_random_options(text: str) -> dict:
    """``--random-options``: comma-separated ``KEY=VALUE`` options of
    :func:`sim.random_scenario` (:data:`RANDOM_OPTIONS`; each value JSON:
    ``obstacles=6,noise_scale=2``), checked when the scenarios are drawn."""
    out = key_values(text)
    unknown = sorted(set(out) - set(RANDOM_OPTIONS))
    if unknown:
        raise argparse.ArgumentTypeError(
            f"{unknown[0]!r} is not an option of sim.random_scenario "
            f"(one of {', '.join(RANDOM_OPTIONS)})"
        )
    return out


def key_values(text: str) -> dict:
    """Comma-separated ``KEY=VALUE`` items, each value JSON, as a dict (no key twice)."""
    out = {}
    for item in (i.strip() for i in text.split(",")):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise argparse.ArgumentTypeError(f"must be KEY=VALUE[,KEY=VALUE...], got {text!r}")
        if key in out:
            raise argparse.ArgumentTypeError(f"{key} is given twice in {text!r}")
        try:
            out[key] = json.loads(value)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"the value of {key} must be JSON (true, 0.25, null), got {value!r}"
            ) from None
    return out


#: Largest ``--reuse`` file read (a run of every scenario, seed and controller is a few MB).
MAX_REUSE_BYTES = 256 << 20


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: object, finite: bool = False) -> bool:
    number = _is_int(value) or isinstance(value, float)
    return number and (not finite or math.isfinite(value))


def row_problem(name: str, rows: dict) -> str | None:
    """What makes the row of controller ``name`` in an earlier run's ``rows`` (one
    scenario's ``controllers``) unusable by :func:`reused_rows` and :func:`tables`, or None."""
    row = rows[name]
    if not isinstance(row, dict):
        return f"must be an object, got {type(row).__name__}"
    if "same_as" in row:
        target = rows.get(row["same_as"]) if isinstance(row["same_as"], str) else None
        if row["same_as"] == name or not isinstance(target, dict) or "same_as" in target:
            return f"same_as must name another row of the scenario, got {row['same_as']!r}"
        return None
    seeds = row.get("seeds")
    if not isinstance(seeds, list) or not all(_is_int(s) for s in seeds):
        return "seeds must be a list of ints"
    missing = [k for k in ("runs", "collision_runs", "stalled_runs") if not _is_int(row.get(k))]
    missing += [k for k in ("median_ms", "p99_ms") if not _is_number(row.get(k))]
    error = row.get("error_trans")
    if not isinstance(error, dict) or not _is_number(error.get("mean"), finite=True):
        missing.append("error_trans.mean")
    half = row.get("error_trans_half_width")
    if half is not None and not _is_number(half):
        missing.append("error_trans_half_width")
    return None if not missing else f"{', '.join(missing)} missing or not numbers"


def reuse_problem(payload: object) -> str | None:
    """Where an earlier run's JSON differs from what ``--json`` writes, or None: an object
    whose ``scenarios`` map names to objects with a ``fingerprint`` and ``controllers``,
    whose rows :func:`row_problem` accepts."""
    scenarios = payload.get("scenarios") if isinstance(payload, dict) else None
    if not isinstance(scenarios, dict):
        return "no 'scenarios' object"
    for scenario, entry in scenarios.items():
        where = f"scenarios.{scenario}"
        if not isinstance(entry, dict) or not isinstance(entry.get("fingerprint"), str):
            return f"{where} is not an object with a 'fingerprint'"
        rows = entry.get("controllers")
        if not isinstance(rows, dict):
            return f"{where}.controllers is not an object"
        for name in rows:
            if problem := row_problem(name, rows):
                return f"{where}.controllers.{name}: {problem}"
    return None


def read_reuse(text: str) -> dict:
    """``--reuse``: an earlier run's JSON (``--json``), its scenarios' rows by name.

    The file must be a regular file (a FIFO or a device is refused unopened) of at most
    :data:`MAX_REUSE_BYTES`, and its rows the shape :func:`reuse_problem` checks.
    """
    try:
        data = read_input_file(text, repr(text), MAX_REUSE_BYTES)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(one_line(exc)) from None
    try:
        payload = json.loads(data)
    except (ValueError, RecursionError):  # not JSON, not UTF-8, nested too deep
        problem = "not JSON"
    else:
        problem = reuse_problem(payload)
    if problem is not None:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a results file of this benchmark (--json): {problem}"
        )
    return {"path": str(Path(text)), "scenarios": payload["scenarios"]}


def reused_rows(
    reuse: dict | None,
    name: str,
    fingerprint: str,
    running: list[str],
    seeds: dict[str, list[int]],
) -> dict:
    """The rows of ``reuse`` for scenario ``name`` of the controllers not run now, when the
    earlier run had the same scenario (fingerprint) and the same noise seeds (``seeds``:
    fatrop's, and everyone else's); each marked with the file."""
    if reuse is None:
        return {}
    entry = reuse["scenarios"].get(name)
    if entry is None or entry.get("fingerprint") != fingerprint:
        return {}
    rows = entry["controllers"]
    out = {}
    for c, row in rows.items():
        if c in running or c not in CONTROLLERS:
            continue
        if "same_as" in row:  # the earlier run's own runs of it, under another name
            row = {k: v for k, v in rows[row["same_as"]].items() if k != "same_as"}
        if row.get("seeds") == seeds["fatrop" if c == "fatrop" else "others"]:
            out[c] = {**row, "reused": reuse["path"]}
    return out


def _same_settings(scenario: sim.Scenario, horizon: int, settings: dict | None = None) -> bool:
    import mpc

    default = mpc.CEC(scenario, **(settings or {})).settings
    fixed = mpc.CEC(scenario, horizon=horizon, gap_backoff=False).settings
    return repr(default) == repr(fixed)


def factories(
    scenario: sim.Scenario,
    controllers: list[str],
    log: Callable[[str], None],
    settings: dict | None = None,
) -> tuple[dict[str, Callable], dict[str, str], dict[str, str]]:
    """The picklable controller factories for ``scenario``, the controllers skipped (with the
    reason) and those that reuse another's runs (label -> label); ``settings`` (flat
    :class:`mpc.CECSettings` fields) configure the ``default`` controller only."""
    import mpc

    out: dict[str, Callable] = {}
    skipped: dict[str, str] = {}
    alias: dict[str, str] = {}
    for name in controllers:
        if name == "default":
            out[name] = partial(mpc.CEC, scenario, **(settings or {}))
        elif name.startswith("cec-h"):
            horizon = int(name[len("cec-h") :])
            if "default" in controllers and _same_settings(scenario, horizon, settings):
                alias[name] = "default"
            else:
                out[name] = partial(mpc.CEC, scenario, horizon=horizon, gap_backoff=False)
        elif name == "gpi":
            if scenario.period is None:
                skipped[name] = "the reference is not periodic"
                continue
            import gpi

            t0 = time.perf_counter()
            _, path, loaded = gpi.solve_cached(scenario, progress=False)
            how = "loaded" if loaded else f"solved in {time.perf_counter() - t0:.1f} s"
            log(f"  gpi policy {how}: {path}")
            out[name] = partial(gpi.Policy.load, path, scenario)
        elif name == "fatrop":
            reason = fatrop_available()
            if reason is not None:
                skipped[name] = reason
                continue
            out[name] = partial(FatropCEC, scenario)
    return out, skipped, alias


def summarise(ev: sim.Evaluation) -> dict:
    """The benchmark's numbers of one Evaluation (with the per-seed values)."""
    err = ev.stats["error_trans"]
    return {
        "runs": ev.n_runs,
        "seeds": list(ev.seeds),
        "error_trans": vars(err),
        "error_trans_half_width": err.half_width,
        "collision_runs": int(np.count_nonzero(ev.values("collisions") > 0)),
        "stalled_runs": ev.stalled_runs,
        "stalled_steps_max": int(ev.values("stalled_steps").max()),
        "min_clearance": float(ev.values("min_clearance").min()),
        "median_ms": ev.timing["median_ms"],
        "p99_ms": ev.timing["p99_ms"],
        "per_seed": {
            m: ev.values(m).tolist()
            for m in ("error_trans", "collisions", "stalled_steps", "min_clearance")
        },
        "diagnostics": ev.diagnostics,
    }


RESULT_COLUMNS = (
    "scenario",
    "controller",
    "runs",
    "error_trans",
    "collision runs",
    "stalled runs",
    "ms/step median",
    "p99",
)
RATIO_COLUMNS = ("scenario", "default", "best other", "by", "ratio")


def tables(results: dict, controllers: list[str]) -> tuple[str, str, dict]:
    """The scenario × controller table, the ratio table and the ratio summary."""
    cells, ratio_cells = [], []
    ratios = {}
    for scenario, entry in results.items():
        rows = entry["controllers"]
        for name in controllers:
            if name in entry["skipped"] or name not in rows:
                continue
            row = rows[name]
            same = f" (= {row['same_as']})" if "same_as" in row else ""
            same += " (reused)" if "reused" in row else ""
            err = row["error_trans"]
            cells.append(
                [
                    scenario,
                    f"{name}{same}",
                    row["runs"],
                    mean_spread_cell(err["mean"], row["error_trans_half_width"]),
                    f"{row['collision_runs']}/{row['runs']}",
                    f"{row['stalled_runs']}/{row['runs']}",
                    number_cell(row["median_ms"], 2),
                    number_cell(row["p99_ms"], 2),
                ]
            )
        if "default" not in rows:
            continue
        others = {
            n: r["error_trans"]["mean"]
            for n, r in rows.items()
            if n != "default" and "same_as" not in r
        }
        aliases = [n for n, r in rows.items() if r.get("same_as") == "default"]
        default = rows["default"]["error_trans"]["mean"]
        if aliases:  # a controller identical to the default is one of the others too
            others.update(dict.fromkeys(aliases, default))
        if not others:
            continue
        best = min(others, key=others.get)
        ratio = default / others[best]
        ratios[scenario] = {"ratio": ratio, "best_other": best, "best_error": others[best]}
        ratio_cells.append(
            [scenario, number_cell(default), number_cell(others[best]), best, f"{ratio:.2f}"]
        )
    values = np.array([r["ratio"] for r in ratios.values()])
    summary = {
        "scenarios": len(values),
        "within_target": int(np.count_nonzero(values <= TARGET)),
        "target": TARGET,
        "max_ratio": float(values.max()) if values.size else math.nan,
        "median_ratio": float(np.median(values)) if values.size else math.nan,
    }
    lines = [table(cells, RESULT_COLUMNS, "llrrrrrr")]
    ratio_lines = [table(ratio_cells, RATIO_COLUMNS, "lrrlr")]
    if values.size:
        ratio_lines.append(
            f"\nDefault within {TARGET:.2f} × the best other controller on "
            f"{summary['within_target']}/{summary['scenarios']} scenarios; ratio median "
            f"{summary['median_ratio']:.2f}, max {summary['max_ratio']:.2f}."
        )
    return (
        "\n".join(lines) + "\n",
        "\n".join(ratio_lines) + "\n",
        {"per_scenario": ratios, **summary},
    )


def figure(results: dict, controllers: list[str], path: Path) -> None:
    """A heat map: each controller's mean error_trans / the best mean on the scenario."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(results)
    data = np.full((len(names), len(controllers)), np.nan)
    for i, scenario in enumerate(names):
        rows = results[scenario]["controllers"]
        means = {c: rows[c]["error_trans"]["mean"] for c in controllers if c in rows}
        best = min(means.values())
        for j, c in enumerate(controllers):
            if c in means:
                data[i, j] = means[c] / best
    fig = Figure(
        figsize=(1.3 * len(controllers) + 2.5, 0.28 * len(names) + 1.6), layout="constrained"
    )
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    shown = np.clip(data, 1.0, 3.0)
    image = ax.imshow(shown, cmap="viridis_r", vmin=1.0, vmax=3.0, aspect="auto")
    for i in range(len(names)):
        for j in range(len(controllers)):
            if math.isfinite(data[i, j]):
                ax.text(j, i, f"{data[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if shown[i, j] > 2.0 else "black")  # fmt: skip
    ax.set_xticks(range(len(controllers)), controllers, rotation=30, ha="right")
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.set_title("mean error_trans / best on the scenario (blank: not run)")
    fig.colorbar(image, ax=ax, label="ratio to the best (clipped at 3)")
    fig.savefig(path, dpi=110)


def check_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse what the run cannot do or would not use (:func:`sim.lab.cli.refuse_unused`),
    then fill in the defaults of the options refused when not used."""
    if not args.builtins and args.random == 0:
        parser.error("argument --random: no scenario to run (--builtins none and --random 0)")
    if args.random == 0:
        refuse_unused(
            parser, args, ("--random-start", "--random-options"), "not used with --random 0"
        )
    if "fatrop" not in args.controllers:
        refuse_unused(parser, args, ("--fatrop-seeds",), "only used when --controllers has fatrop")
    if "default" not in args.controllers:
        why = "it sets the 'default' controller, which --controllers does not run"
        refuse_unused(parser, args, ("--settings",), why)
    if args.reuse is not None and set(args.controllers) == set(CONTROLLERS):
        parser.error(
            "argument --reuse: --controllers runs every controller, so no row can be reused; "
            "give --controllers the ones to run again"
        )
    if args.fatrop_seeds is not None and args.fatrop_seeds > args.seeds:
        parser.error(
            f"argument --fatrop-seeds: must be <= --seeds {args.seeds}, got {args.fatrop_seeds}"
        )
    defaults(args, random_start=0, random_options={}, settings={})


def build_parser() -> argparse.ArgumentParser:
    """The command's options (each value checked while parsing)."""
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--builtins",
        type=parse_builtins,
        default=list(BUILTINS),
        help="'all' (default), 'none' or a comma-separated list of registered scenarios",
    )
    parser.add_argument(
        "--random", type=int_in(0, 10_000), default=30, help="random scenarios (default 30)"
    )
    parser.add_argument(
        "--random-start", type=int_in(0, 2**62), default=None, help="first random seed (default 0)"
    )
    parser.add_argument(
        "--random-options",
        type=parse_random_options,
        default=None,
        help="KEY=VALUE,... options of sim.random_scenario for the --random scenarios "
        f"({', '.join(RANDOM_OPTIONS)}; JSON values), e.g. obstacles=6,noise_scale=2: a "
        "family of scenarios a user could bring (default: none, each drawn)",
    )
    add_seeds_option(parser, 5, "noise seeds 0..N-1 (default 5)")
    parser.add_argument(
        "--fatrop-seeds",
        type=int_in(1, MAX_SEEDS),
        default=None,
        help="fatrop runs on the first N seeds only (default: all of --seeds)",
    )
    parser.add_argument(
        "--controllers",
        type=parse_controllers,
        default=list(CONTROLLERS),
        help=f"comma-separated subset of {','.join(CONTROLLERS)} (default: all)",
    )
    parser.add_argument(
        "--settings",
        type=parse_settings,
        default=None,
        help="KEY=VALUE,... mpc.CECSettings fields (JSON values) of the 'default' "
        "controller: a candidate default measured against the others (default: none)",
    )
    parser.add_argument(
        "--reuse",
        type=read_reuse,
        default=None,
        help="an earlier --json file: its rows of the controllers not in --controllers are "
        "added (same scenario fingerprint; marked 'reused'), e.g. the GPI's and fatrop's "
        "when only the CEC changed (default: none)",
    )
    parser.add_argument(
        "--workers", type=parse_workers, default=None, help="1 (default), an int, or 'ray'"
    )
    parser.add_argument("--json", type=json_file, help="write the results as JSON")
    parser.add_argument("--markdown", type=markdown_file, help="write the tables (.md)")
    parser.add_argument("--figure", type=plot_file, help="write the heat map (.png, .pdf, ...)")
    return parser


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The options, checked (:func:`check_options`), with ``fatrop_seeds`` resolved."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_options(parser, args)
    args.fatrop_seeds = args.seeds if args.fatrop_seeds is None else args.fatrop_seeds
    return args


def draw_scenarios(args: argparse.Namespace) -> dict[str, sim.Scenario]:
    """The built-in and random scenarios, by name, all drawn up front: options that no
    seed of the range can draw fail before any run."""
    with blame("--random-options", ",".join(f"{k}={v}" for k, v in args.random_options.items())):
        return {name: sim.make_scenario(name) for name in args.builtins} | {
            s.name: s
            for s in (
                sim.random_scenario(args.random_start + i, **args.random_options)
                for i in range(args.random)
            )
        }


def _log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def measure(name: str, scenario: sim.Scenario, args: argparse.Namespace) -> dict:
    """The entry of ``scenario`` in the results: every controller's row, the skipped ones
    (fatrop failing to build is a result here) and the wall time."""
    t0 = time.perf_counter()
    made, skipped, alias = factories(scenario, args.controllers, _log, args.settings)
    slow = {n: f for n, f in made.items() if n == "fatrop"}
    fast = {n: f for n, f in made.items() if n not in slow}
    evaluations: dict[str, sim.Evaluation] = {}
    if fast:
        evaluations.update(
            sim.evaluate_many(fast, scenario, range(args.seeds), workers=args.workers)
        )
    if slow:
        try:
            evaluations.update(
                sim.evaluate_many(slow, scenario, range(args.fatrop_seeds), workers=args.workers)
            )
        except Exception as exc:  # fatrop or CasADi failing to build is a result here
            skipped["fatrop"] = f"failed: {one_line(exc)}"
            _log(f"  fatrop failed: {one_line(exc)}")
    rows = {n: summarise(ev) for n, ev in evaluations.items()}
    for n, target in alias.items():
        rows[n] = {**rows[target], "same_as": target}
    fingerprint = scenario.fingerprint()
    same_seeds = {"fatrop": list(range(args.fatrop_seeds)), "others": list(range(args.seeds))}
    rows.update(reused_rows(args.reuse, name, fingerprint, args.controllers, same_seeds))
    return {
        "fingerprint": fingerprint,
        "steps": scenario.steps,
        "period": scenario.period,
        "obstacles": len(scenario.obstacles),
        "controllers": {c: rows[c] for c in CONTROLLERS if c in rows},
        "skipped": skipped,
        "wall_time_s": time.perf_counter() - t0,
    }


def run(args: argparse.Namespace, scenarios: dict[str, sim.Scenario]) -> dict[str, dict]:
    """:func:`measure` of every scenario, in order, with a progress line on stderr each."""
    results: dict[str, dict] = {}
    for index, (name, scenario) in enumerate(scenarios.items()):
        _log(f"[{index + 1}/{len(scenarios)}] {name}: {scenario.steps} steps")
        results[name] = measure(name, scenario, args)
        _log(f"  done in {results[name]['wall_time_s']:.1f} s")
    return results


def report_text(args: argparse.Namespace, argv, results: dict, wall: float) -> tuple[str, dict]:
    """The markdown report of ``results`` and the JSON payload (the tables' ratio summary
    and the machine line with the others)."""
    shown = [c for c in CONTROLLERS if any(c in e["controllers"] for e in results.values())]
    table, ratio_table, ratio_summary = tables(results, shown)
    machine = (
        f"{machine_line()}; "
        f"workers={args.workers or 1}; seeds 0..{args.seeds - 1} "
        f"(fatrop 0..{args.fatrop_seeds - 1}); {len(results)} scenarios; {wall:.0f} s; "
        f"load average {', '.join(f'{x:.1f}' for x in os.getloadavg())} at the end"
    )
    skipped_lines = "".join(
        f"- {name}: skipped {c} ({why})\n"
        for name, entry in results.items()
        for c, why in entry["skipped"].items()
        if not (c == "gpi" and why == "the reference is not periodic")
    )
    given = sys.argv[1:] if argv is None else list(argv)
    command = "python benchmarks/bench_quality.py " + " ".join(given)
    text = (
        f"# Tracking quality: {len(results)} scenarios\n\n`{command.strip()}`\n\n"
        f"{table}\n{ratio_table}\n{machine}\n{skipped_lines}"
    )
    payload = {
        "machine": machine,
        "argv": given,
        "controllers": args.controllers,
        "reused": None if args.reuse is None else args.reuse["path"],
        "seeds": args.seeds,
        "fatrop_seeds": args.fatrop_seeds,
        "settings": args.settings,
        "random_options": args.random_options,
        "target": TARGET,
        "ratio": ratio_summary,
        "scenarios": results,
    }
    return text, payload


def write_outputs(args: argparse.Namespace, text: str, payload: dict) -> None:
    """Print the report and write the files asked for (--markdown, --json, --figure)."""
    print(text, end="")
    if args.markdown:
        args.markdown.write_text(text)
    if args.json:
        write_json(args.json, payload, indent=1)
    if args.figure:
        results = payload["scenarios"]
        shown = [c for c in CONTROLLERS if any(c in e["controllers"] for e in results.values())]
        figure(results, shown, args.figure)
    saved = [str(p) for p in (args.json, args.markdown, args.figure) if p]
    if saved:
        print(f"saved {', '.join(saved)}")


def main(argv: list[str] | None = None) -> int:
    """Parse and check the options, draw the scenarios, run them, print and write."""
    args = parse_args(argv)
    scenarios = draw_scenarios(args)
    t_start = time.perf_counter()
    results = run(args, scenarios)
    text, payload = report_text(args, argv, results, time.perf_counter() - t_start)
    write_outputs(args, text, payload)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
