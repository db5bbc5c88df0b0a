"""What every command-line script of the toolkit shares: argument types, output checks, errors.

A script builds its parser with :class:`ArgumentParser`, uses the types below for its
options, and ends with ``sys.exit(run_main(main))``. Then every user error ends the same
way: one line ``error: ...`` on stderr naming the option and the value, exit status 2
(argparse's convention), no traceback:

- a malformed option (``--seed -1``, ``--steps 10**12``, ``--plot x.xyz``, ``--tol -1``,
  ``--solver nope``) is refused by its type while the arguments are parsed, before
  anything is computed (:func:`int_in`, :func:`float_in`, :func:`controller_name`, ...);
- output paths (``--plot``, ``--gif``, ``--json FILE``, ``--out``, ``--policy-file``) are
  checked at the same time: the folder exists and is writable, the path is not a folder,
  and the extension is a format the writer (matplotlib, Pillow, numpy) can produce;
- an option the call would not use (``--seed`` with ``--no-noise``, ``--policy-file``
  without gpi) is refused right after parsing by :func:`refuse_unused`, given with its
  default value or not (such an option has the default None, filled in after the check);
- an error the library raises later (``ValueError``, ``TypeError``, ``OSError``, a missing
  optional dependency's ``ImportError``) is printed by :func:`run_main` as one line; wrap
  the call in :func:`blame` to prefix the option it came from.

Set ``SAFE_TRACKING_TRACEBACK=1`` to get the traceback instead (for debugging).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import shutil
import stat
import sys
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from sim.scenario import MAX_STEPS, Scenario, course
from sim.validation import (
    FileReadError,
    check_writable_folder,
    file_kind,
    read_regular_file,
    regular_file_stat,
)

__all__ = [
    "EXIT_USAGE",
    "MAX_SEEDS",
    "ArgumentParser",
    "UsageError",
    "add_policy_options",
    "add_run_options",
    "add_scenario_argument",
    "add_seeds_option",
    "add_steps_option",
    "blame",
    "blame_policy_file",
    "check_folder",
    "check_output_dir",
    "check_output_file",
    "controller_name",
    "controller_names",
    "course_scenario",
    "description",
    "distinct_names",
    "float_in",
    "gif_file",
    "int_in",
    "json_file",
    "max_workers",
    "one_line",
    "output_dir",
    "output_dir_for",
    "output_file",
    "parse_float",
    "parse_int",
    "parse_processes",
    "parse_scenario",
    "parse_seed",
    "parse_steps",
    "parse_workers",
    "plot_file",
    "policy_file",
    "print_error",
    "read_input_file",
    "refuse_repeated",
    "refuse_unused",
    "run_main",
    "scenario_from_args",
    "scenario_listing",
    "scenario_name",
]

#: Exit status of a usage error (argparse's).
EXIT_USAGE = 2

#: Environment variable that makes :func:`run_main` re-raise with the traceback.
TRACEBACK_ENV = "SAFE_TRACKING_TRACEBACK"

#: Largest ``--seeds`` count accepted by :func:`int_in` users in the scripts.
MAX_SEEDS = 1_000_000


class UsageError(Exception):
    """A user error found by a script after parsing; :func:`run_main` prints it as is."""


class ArgumentParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose errors are one ``error: ...`` line, exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"error: {one_line(message)}\n")


def description(doc: str) -> str:
    """A script's ``--help`` description: the first paragraph of its module docstring
    ``doc`` on one line (argparse wraps it), not its first line, which may end mid-sentence."""
    return " ".join(doc.strip().split("\n\n")[0].split())


def refuse_unused(
    parser: argparse.ArgumentParser, args: argparse.Namespace, options: Iterable[str], why: str
) -> None:
    """Refuse the first of ``options`` given on the command line, which the call would not
    use: ``parser.error("argument OPTION: WHY")`` (one ``error:`` line, exit 2).

    ``options`` are spelt as on the command line (``"--policy-file"``); one counts as given
    when its value is not None and not False, so a refusable option has the default None
    (the script fills in its default after this check: given with its default value, it is
    refused too) or is a flag (``store_true``).
    """
    for option in options:
        value = getattr(args, option.lstrip("-").replace("-", "_"))
        if value is not None and value is not False:
            parser.error(f"argument {option}: {why}")


def refuse_repeated(
    parser: argparse.ArgumentParser, args: argparse.Namespace, options: Iterable[str]
) -> None:
    """Refuse the first of ``options`` (spelt as on the command line; a list of values, from
    ``nargs`` or ``action="append"``) that names a value twice, which would be run twice or
    overwrite its own row: ``parser.error`` (one ``error:`` line, exit 2)."""
    for option in options:
        seen: list[Any] = []
        for value in getattr(args, option.lstrip("-").replace("-", "_")) or ():
            if value in seen:
                parser.error(
                    f"argument {option}: values must be distinct, {value!r} is given twice"
                )
            seen.append(value)


def one_line(exc: BaseException | str) -> str:
    """The text of an exception (or a message) on one line."""
    text = str(exc).strip()
    if isinstance(exc, BaseException) and not text:
        text = type(exc).__name__
    if isinstance(exc, KeyError) and text.startswith(("'", '"')):
        text = text[1:-1]  # KeyError's str() quotes its message
    return " ".join(text.split())


def run_main(main: Callable[[Sequence[str] | None], int | None], argv=None) -> int:
    """Call ``main(argv)``; user errors become one ``error: ...`` line and exit status 2.

    Catches :class:`UsageError`, ``ValueError``, ``TypeError``, ``KeyError``, ``OSError``
    (unwritable or missing files), ``ImportError`` (an optional dependency missing: the
    library's message names the install command) and ``MemoryError``; everything else
    propagates with its traceback. ``KeyboardInterrupt`` exits with 130.
    """
    try:
        return int(main(argv) or 0)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except (UsageError, ValueError, TypeError, KeyError, OSError, ImportError, MemoryError) as exc:
        if os.environ.get(TRACEBACK_ENV):
            raise
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE


@contextlib.contextmanager
def blame(option: str, value: Any = None) -> Iterator[None]:
    """Re-raise a library ``ValueError``/``TypeError`` as a :class:`UsageError` naming the option.

    >>> with blame("--solver", "nope"):   # doctest: +SKIP
    ...     mpc.CEC(scenario, solver="nope")
    error: --solver 'nope': solver must be one of ...
    """
    try:
        yield
    except (ValueError, TypeError) as exc:
        shown = f" {value!r}" if value is not None else ""
        raise UsageError(f"{option}{shown}: {one_line(exc)}") from exc


# ------------------------------------------------------------------------ numbers
#: What :func:`parse_int` takes: ASCII decimal digits, an optional sign.
_INT_TEXT = re.compile(r"[+-]?[0-9]+")


def parse_int(text: str) -> int | None:
    """``text`` as an int, or None unless it is ASCII decimal digits with an optional sign.

    Surrounding whitespace is ignored. ``int()`` alone also takes ``1_000``, non-ASCII
    digits (``"٣"`` is 3) and more digits than Python converts (4300): all refused here.
    """
    stripped = text.strip()
    if not _INT_TEXT.fullmatch(stripped):
        return None
    try:
        return int(stripped, 10)
    except ValueError:  # beyond sys.get_int_max_str_digits()
        return None


def parse_float(text: str) -> float | None:
    """``text`` as a float (``nan`` and ``inf`` too), or None unless it is ASCII without
    ``_`` (``float()`` alone also takes ``"1_0"`` and ``"٣"``)."""
    stripped = text.strip()
    if not stripped.isascii() or "_" in stripped:
        return None
    try:
        return float(stripped)
    except ValueError:
        return None


def int_in(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse type: an int in [minimum, maximum] (ASCII decimal digits only,
    :func:`parse_int`)."""
    bounded = f"in [{minimum}, {maximum}]" if maximum is not None else f">= {minimum}"

    def parse(text: str) -> int:
        value = parse_int(text)
        if value is None or value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"must be an int {bounded}, got {text!r}")
        return value

    parse.__name__ = f"int {bounded}"
    return parse


def float_in(
    minimum: float | None = None,
    maximum: float | None = None,
    *,
    open_min: bool = False,
    open_max: bool = False,
) -> Callable[[str], float]:
    """An argparse type: a finite float in [minimum, maximum] (``open_*``: bound excluded).

    ``nan``, ``inf`` and text that is not a number (non-ASCII digits and ``_`` included)
    are refused, as are values outside the bounds (None: unbounded on that side).
    """
    parts = []
    if minimum is not None:
        parts.append(f"{'>' if open_min else '>='} {minimum:g}")
    if maximum is not None:
        parts.append(f"{'<' if open_max else '<='} {maximum:g}")
    bounded = "a finite number" + (" " + " and ".join(parts) if parts else "")

    def parse(text: str) -> float:
        value = parse_float(text)
        if value is None:
            raise argparse.ArgumentTypeError(f"must be {bounded}, got {text!r}")
        low_ok = minimum is None or (value > minimum if open_min else value >= minimum)
        high_ok = maximum is None or (value < maximum if open_max else value <= maximum)
        if not (math.isfinite(value) and low_ok and high_ok):
            raise argparse.ArgumentTypeError(f"must be {bounded}, got {text!r}")
        return value

    parse.__name__ = bounded
    return parse


parse_seed = int_in(0, 2**63 - 1)
parse_seed.__doc__ = "``--seed``: an int >= 0 (numpy's seeds are non-negative)."

parse_steps = int_in(1, MAX_STEPS)
parse_steps.__doc__ = f"``--steps``: an int in [1, {MAX_STEPS}] (:data:`sim.scenario.MAX_STEPS`)."


def max_workers() -> int:
    """The most processes ``--workers`` takes: 4 x ``os.cpu_count()`` (at least 4).

    More only queue on the cores and cost a process start each.
    """
    return 4 * max(os.cpu_count() or 1, 1)


def _workers_range() -> str:
    return f"in [1, {max_workers()}] (4 x the {max(os.cpu_count() or 1, 1)} CPUs)"


def parse_processes(text: str) -> int:
    """``--workers`` of a script without Ray: an int in [1, :func:`max_workers`]."""
    value = parse_int(text)
    if value is None or not 1 <= value <= max_workers():
        raise argparse.ArgumentTypeError(f"must be an int {_workers_range()}, got {text!r}")
    return value


def parse_workers(text: str) -> int | str | None:
    """``--workers``: an int in [1, :func:`max_workers`] or ``"ray"``; returns None for 1
    (in-process)."""
    if text.strip() == "ray":
        return "ray"
    value = parse_int(text)
    if value is None or not 1 <= value <= max_workers():
        raise argparse.ArgumentTypeError(
            f"must be an int {_workers_range()} or 'ray', got {text!r}"
        )
    return None if value == 1 else value


# ------------------------------------------------------------------------ output paths
def check_output_file(path: str | os.PathLike, formats: Iterable[str], what: str = "") -> Path:
    """Check that a file of one of ``formats`` (extensions without the dot) can be written.

    Raises
    ------
    ValueError
        If the path is empty or a folder, its extension is missing or not in ``formats``,
        its folder does not exist or is not writable (a dangling link's target's folder
        too), or the file exists read-only or is not a regular file (a FIFO, a device).
    """
    text = os.fspath(path)
    what = what or repr(text)
    formats = sorted({f.lower().lstrip(".") for f in formats})
    if not text.strip():
        raise ValueError(f"{what}: an empty path")
    path = Path(text)
    if path.is_dir() or text.endswith(("/", os.sep)):
        example = f"{text.rstrip('/')}/out.{'png' if 'png' in formats else formats[0]}"
        raise ValueError(f"{what} is a folder; give a file name such as {example!r}")
    suffix = path.suffix.lower().lstrip(".")
    choices = ", ".join(f".{f}" for f in formats)
    if not suffix:
        raise ValueError(f"{what} has no extension; use one of {choices}")
    if suffix not in formats:
        raise ValueError(
            f"{what}: .{suffix} is not a format that can be written; use one of {choices}"
        )
    check_folder(path.parent, what)
    _check_link_target(path, what)
    _check_existing_output(path, what, "file")
    return path


def _check_existing_output(path: Path, what: str, name: str) -> None:
    """Raise ValueError if ``path`` exists and is not a writable regular file (writing a
    FIFO blocks, a device or a folder is not a result); ``name`` says it in the message."""
    if path.exists():
        mode = path.stat().st_mode
        if not stat.S_ISREG(mode):
            raise ValueError(f"{what}: {name} exists and is {file_kind(mode)}, not a regular file")
        if not os.access(path, os.W_OK):
            raise ValueError(f"{what}: {name} exists and is not writable")


def _check_link_target(path: Path, what: str) -> None:
    """For a dangling link ``path`` (writing it creates its target), the check of
    :func:`check_folder` on the target's folder."""
    if path.is_symlink() and not path.exists():
        target = Path(os.path.realpath(path))
        check_folder(target.parent, f"{what} (a link to {str(target)!r})")


def check_folder(folder: Path, what: str) -> None:
    """Raise ValueError unless ``folder`` exists, is a folder, and a file can be created in
    it (:func:`sim.validation.check_writable_folder`); ``what`` is the option's value,
    already quoted."""
    check_writable_folder(folder, what)


def check_output_dir(path: str | os.PathLike, what: str = "", files: Iterable[str] = ()) -> Path:
    """Check that ``path`` is a writable folder or can be created (its parents included),
    and that each of the ``files`` it already holds (names the script will write there) is
    a writable regular file: not a folder, a FIFO (writing it would block) or a device."""
    text = os.fspath(path)
    what = what or repr(text)
    if not text.strip():
        raise ValueError(f"{what}: an empty path")
    path = Path(text)
    if path.exists():
        if not path.is_dir():
            raise ValueError(f"{what} exists and is not a folder")
        check_folder(path, what)
        for name in files:
            target = path / name
            _check_existing_output(target, what, repr(str(target)))
        return path
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    check_folder(ancestor, what)
    return path


def _as_type(check: Callable[[str], Path], name: str) -> Callable[[str], Path]:
    def parse(text: str) -> Path:
        try:
            return check(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(one_line(exc)) from None

    parse.__name__ = name
    return parse


def output_file(formats: Iterable[str] | Callable[[], Iterable[str]], name: str = "file"):
    """An argparse type for an output file of the given formats, checked while parsing.

    ``formats`` may be a callable (evaluated on first use, e.g. to ask matplotlib only when
    the option is given).
    """

    def check(text: str) -> Path:
        allowed = formats() if callable(formats) else formats
        return check_output_file(text, allowed, repr(text))

    return _as_type(check, name)


def _pgf_tex() -> str | None:
    """The TeX system matplotlib's .pgf writer runs (``rcParams["pgf.texsystem"]``,
    xelatex by default) when it is not installed, else None."""
    import matplotlib

    tex = matplotlib.rcParams["pgf.texsystem"]
    return None if shutil.which(tex) else tex


def _figure_formats() -> list[str]:
    """The extensions matplotlib writes here: Agg's, but .avif (no codec) and .pgf when its
    TeX system is not installed (:func:`_pgf_tex`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    skip = {"avif"} | ({"pgf"} if _pgf_tex() else set())
    return [f for f in FigureCanvasAgg.get_supported_filetypes() if f not in skip]


def _check_plot_file(text: str) -> Path:
    """A figure file :func:`_figure_formats` writes; a .pgf without its TeX system says so."""
    formats = _figure_formats()
    tex = _pgf_tex() if text.strip().lower().endswith(".pgf") else None
    if tex is not None:
        choices = ", ".join(f".{f}" for f in sorted(formats))
        raise ValueError(
            f"{text!r}: .pgf needs {tex} (matplotlib's pgf backend), which is not installed; "
            f"use one of {choices}"
        )
    return check_output_file(text, formats, repr(text))


#: ``--plot FILE``: any format matplotlib writes here (.png, .pdf, .svg, ...; .pgf only
#: with its TeX system installed).
plot_file = _as_type(_check_plot_file, "figure file")
#: ``--gif FILE.gif``: :func:`sim.plot.save_gif` writes GIF (Pillow).
gif_file = output_file(("gif",), "GIF file")
#: ``--json FILE.json``.
json_file = output_file(("json",), "JSON file")
#: ``--out FOLDER``: a writable folder, or one that can be created.
output_dir = _as_type(lambda text: check_output_dir(text, repr(text)), "folder")


def output_dir_for(files: Iterable[str]) -> Callable[[str], Path]:
    """``--out FOLDER`` of a script that writes ``files`` there: :data:`output_dir`, and
    each of them that exists must be a writable regular file (:func:`check_output_dir`)."""
    files = tuple(files)
    return _as_type(lambda text: check_output_dir(text, repr(text), files), "folder")


def _check_policy_file(text: str) -> Path:
    """The policy file ``--policy-file text`` reads or writes: ``text`` if it ends in
    ``.npz``, else with ``.npz`` appended to a name without an extension
    (:func:`gpi.cache.policy_path`, the rule of :meth:`gpi.Policy.save`); another
    extension is refused, as are a folder, a missing or unwritable folder, and an existing
    file that is not a readable ``.npz`` archive."""
    if not text.strip():
        raise ValueError(f"{text!r}: an empty path")
    given = Path(text)
    if given.is_dir() or text.endswith(("/", os.sep)):
        raise ValueError(f"{text!r} is a folder, not a policy file (.npz)")
    if given.suffix not in ("", ".npz"):
        raise ValueError(
            f"{text!r}: a policy file ends in .npz, not {given.suffix} (.npz is appended "
            "only to a name without an extension)"
        )
    from gpi.cache import policy_path

    path = policy_path(given)
    what = repr(text) if path == given else f"{str(path)!r} (.npz appended to {text!r})"
    if path.is_dir():
        raise ValueError(f"{what} is a folder, not a policy file (.npz)")
    if not path.exists():
        check_folder(path.parent, what)  # it will be solved and saved there
        _check_link_target(path, what)
        return path
    _check_regular(path, what)
    if not os.access(path, os.R_OK):
        raise ValueError(f"{what} is not readable")
    try:
        archive = zipfile.is_zipfile(path)
    except OSError as exc:
        raise ValueError(f"{what}: cannot read it ({exc.strerror or exc})") from None
    if not archive:
        raise ValueError(f"{what} is not a policy file (not an .npz archive)")
    return path


#: ``--policy-file FILE[.npz]``: an existing readable policy, or a new file in a writable
#: folder (``.npz`` appended to a name without an extension, as :meth:`gpi.Policy.save` does).
policy_file = _as_type(_check_policy_file, "policy file")


@contextlib.contextmanager
def blame_policy_file(option: str = "--policy-file") -> Iterator[None]:
    """Re-raise a :class:`gpi.PolicyFileError` (a policy file that cannot be used: corrupt,
    of another scenario) as a :class:`UsageError` naming ``option``; the library's message
    names the file."""
    from gpi.exceptions import PolicyFileError

    try:
        yield
    except PolicyFileError as exc:
        raise UsageError(f"{option}: {one_line(exc)}") from exc


def add_policy_options(parser: argparse.ArgumentParser, metavar: str | None = None) -> None:
    """Add where a GPI policy comes from, two exclusive options: ``--policy-file`` (loaded
    if it exists, else solved and saved there; ``metavar`` shown in the help) and
    ``--no-cache`` (solved, no file read or written); neither: the policy cache."""
    policy = parser.add_mutually_exclusive_group()
    policy.add_argument(
        "--policy-file",
        type=policy_file,
        metavar=metavar,
        help="the GPI policy file: loaded if it exists, else solved and saved there (.npz "
        "is appended to a name without an extension)",
    )
    policy.add_argument(
        "--no-cache",
        action="store_true",
        help="solve the GPI policy without reading or writing any file (not with --policy-file)",
    )


# ------------------------------------------------------------------------ input files
def _input_error(exc: FileReadError, what: str, max_bytes: int | None = None) -> ValueError:
    """The ValueError of an input file that :mod:`sim.validation` could not read, naming
    ``what`` (the option and the file)."""
    if exc.reason == "missing":
        return ValueError(f"{what} does not exist")
    if exc.reason == "not regular":
        return ValueError(f"{what} must be a regular file, got {exc.detail}")
    if exc.reason == "too large":
        return ValueError(
            f"{what} is larger than {max_bytes:,} bytes: not a file this option reads"
        )
    return ValueError(f"{what}: cannot read it ({exc.detail})")


def _check_regular(path: Path, what: str) -> os.stat_result:
    """``os.stat(path)`` of a regular file (:func:`sim.validation.regular_file_stat`: a FIFO
    or a device is refused before it is opened); ValueError naming ``what`` otherwise."""
    try:
        return regular_file_stat(path)
    except FileReadError as exc:
        raise _input_error(exc, what) from None


def read_input_file(path: str | os.PathLike, what: str, max_bytes: int) -> bytes:
    """The bytes of the regular file ``path``, of at most ``max_bytes`` bytes
    (:func:`sim.validation.read_regular_file`, as a scenario file is read).

    Raises
    ------
    ValueError
        Naming ``what`` (the option and the file): missing, not a regular file,
        unreadable, or larger than ``max_bytes``.
    """
    try:
        return read_regular_file(path, max_bytes)
    except FileReadError as exc:
        raise _input_error(exc, what, max_bytes) from None


# ------------------------------------------------------------------------ scenarios
def course_scenario(steps: int | None = None) -> Scenario:
    """:func:`sim.course`, cut to ``steps`` control steps when given."""
    scenario = course()
    return scenario if steps is None else scenario.replace(steps=steps)


def parse_scenario(text: str) -> str:
    """``--scenario``: a registered name or a ``.toml`` scenario file; returned as given.

    The scenario is built once here, so that an unknown name or a bad file is reported by
    argparse (naming the option, the file, the key and the value) before any work starts.
    """
    from sim.scenarios.registry import make_scenario

    try:
        make_scenario(text)
    except (OSError, TypeError, ValueError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def scenario_name(text: str) -> str:
    """A registered scenario name (not a file), for scripts that name outputs after it."""
    from sim.scenarios.registry import list_scenarios

    names = list_scenarios()
    if text not in names:
        raise argparse.ArgumentTypeError(
            f"must be a registered scenario ({', '.join(names)}), got {text!r}"
        )
    return text


def scenario_listing() -> str:
    """One line per registered scenario: name, period, obstacles and a description."""
    from sim.scenarios.registry import describe_scenario, list_scenarios, make_scenario

    lines = []
    for name in list_scenarios():
        scenario = make_scenario(name)
        period = "open" if scenario.period is None else f"period {scenario.period}"
        lines.append(
            f"{name:16s} {type(scenario.reference).__name__:10s} {period:11s} "
            f"{len(scenario.obstacles)} obstacles  {describe_scenario(name)}"
        )
    return "\n".join(lines)


class _ListScenarios(argparse.Action):
    def __init__(self, option_strings, dest, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(scenario_listing())
        parser.exit(0)


def add_scenario_argument(parser: argparse.ArgumentParser, default: str | None = "course") -> None:
    """Add ``--scenario NAME|FILE.toml`` (default ``default``) and ``--list-scenarios``.

    ``--list-scenarios`` prints the registered scenarios and exits. Use
    :func:`scenario_from_args` to get the scenario. ``default=None`` leaves the choice to
    the script when the option is not given.
    """
    shown = "" if default is None else f" (default: {default})"
    parser.add_argument(
        "--scenario",
        type=parse_scenario,
        default=default,
        metavar="NAME|FILE.toml",
        help=f"a registered scenario (see --list-scenarios) or a scenario file{shown}",
    )
    parser.add_argument(
        "--list-scenarios",
        action=_ListScenarios,
        help="print the registered scenarios and exit",
    )


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario of ``--scenario``, cut to ``--steps`` when the script has that option."""
    from sim.scenarios.registry import make_scenario

    scenario = make_scenario(args.scenario)
    steps = getattr(args, "steps", None)
    return scenario if steps is None else scenario.replace(steps=steps)


# ------------------------------------------------------------------------ controllers
def controller_name(exclude: Iterable[str] = (), why: str = "") -> Callable[[str], str]:
    """An argparse type: a name of :func:`sim.lab.controllers.list_controllers` not in ``exclude``.

    ``why`` says in the error why an excluded name is refused.
    """
    excluded = frozenset(exclude)

    def parse(text: str) -> str:
        from sim.lab.controllers import list_controllers

        name = text.strip()
        allowed = [n for n in list_controllers() if n not in excluded]
        if name in excluded:
            raise argparse.ArgumentTypeError(f"{name!r} cannot be used here{why and ': '}{why}")
        if name not in allowed:
            raise argparse.ArgumentTypeError(
                f"must be one of {', '.join(allowed)} (sim.lab.controllers), got {text!r}"
            )
        return name

    parse.__name__ = "controller"
    return parse


def controller_names(text: str) -> list[str]:
    """An argparse type: distinct comma-separated names from :mod:`sim.lab.controllers`."""
    from sim.lab.controllers import list_controllers

    known = list_controllers()
    expected = f"comma-separated names of {','.join(known)} (sim.lab.controllers)"
    return distinct_names(text, known, expected)


def distinct_names(text: str, known: Sequence[str], expected: str) -> list[str]:
    """The comma-separated names of ``text`` (an option's value), in the order given.

    Raises
    ------
    argparse.ArgumentTypeError
        ``must be {expected}, got {text!r}`` when there is no name or one not in
        ``known``; ``names must be distinct, got {text!r}`` when a name is repeated.
    """
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"must be {expected}, got {text!r}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"names must be distinct, got {text!r}")
    return names


def add_seeds_option(
    parser: argparse.ArgumentParser, default: int | None, help_text: str, minimum: int = 1
) -> None:
    """Add ``--seeds N``, the noise seeds 0 .. N-1: an int in [minimum, :data:`MAX_SEEDS`]
    (``default`` None: the script tells whether it was given)."""
    parser.add_argument("--seeds", type=int_in(minimum, MAX_SEEDS), default=default, help=help_text)


def add_steps_option(
    parser: argparse.ArgumentParser,
    help_text: str = "control steps (default: the scenario's, 240 for the course)",
) -> None:
    """Add ``--steps N``, control steps per run (:func:`parse_steps`; default None: the
    scenario's)."""
    parser.add_argument("--steps", type=parse_steps, default=None, help=help_text)


def add_run_options(
    parser: argparse.ArgumentParser,
    seeds: int,
    steps: bool = True,
    workers: bool = True,
    steps_help: str | None = None,
) -> None:
    """Add the options of a script that runs seeds: ``--seeds`` (noise seeds 0..N-1,
    default ``seeds``), and ``--steps`` (control steps; ``steps_help`` its help when the
    default is not the scenario's) and ``--workers`` (1, an int or 'ray') unless told not to, with
    their checks."""
    add_seeds_option(parser, seeds, f"noise seeds 0..N-1 (default {seeds})")
    if steps:
        add_steps_option(parser, *([] if steps_help is None else [steps_help]))
    if workers:
        parser.add_argument(
            "--workers", type=parse_workers, default=None, help="1 (default), an int, or 'ray'"
        )


def print_error(message: str) -> int:
    """Print ``error: message`` on stderr; returns the scripts' error exit status 2."""
    print(f"error: {message}", file=sys.stderr)
    return 2
