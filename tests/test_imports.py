"""Light imports and honest exports.

``import sim``, ``import mpc`` and ``import gpi`` must not import plotting, progress bars or
optional solvers (issue 10.2): each is checked in a fresh interpreter. Each package's
``__all__`` must list exactly its public names (issue 10.8).
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = (
    "matplotlib",
    "PIL",
    "tqdm",
    "cvxpy",
    "casadi",
    "ray",
    "gymnasium",
    "scipy.stats",
    # qpsolvers imports every QP solver it finds (the `qp` extra's among them): mpc imports
    # it on first use
    "qpsolvers",
    "daqp",
    "clarabel",
    "piqp",
    "proxsuite",
    "scs",
    "highspy",
)


def _modules_after_import(package: str) -> list[str]:
    code = (
        "import json, sys\n"
        f"import {package}\n"
        f"print(json.dumps(sorted(m for m in {list(HEAVY)!r} if m in sys.modules)))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def test_import_sim_is_light():
    assert _modules_after_import("sim") == []


@pytest.mark.parametrize(
    "package",
    [
        "mpc",
        "gpi",
    ],
)
def test_import_mpc_and_gpi_are_light(package):
    assert _modules_after_import(package) == []


def test_sim_plot_loads_on_first_use():
    code = (
        "import sys, sim\n"
        "assert 'matplotlib' not in sys.modules\n"
        "assert callable(sim.plot.plot_trajectory)\n"
        "assert 'matplotlib' in sys.modules and 'sim.lab.plot' in sys.modules\n"
        "try:\n    sim.nope\nexcept AttributeError as e:\n    print(e)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "module 'sim' has no attribute 'nope'" in out.stdout


def _public_names(module: types.ModuleType) -> set[str]:
    """Names a user would take as the package's API: public classes, functions and
    constants defined in the package (not re-exported third-party modules)."""
    names = set()
    for name, value in vars(module).items():
        if name.startswith("_") or name == "annotations":
            continue
        if isinstance(value, (types.ModuleType, bool)):
            continue  # submodules are reached as attributes; TYPE_CHECKING and the like
        owner = getattr(value, "__module__", module.__name__) or ""
        if owner.split(".")[0] != module.__name__ and not isinstance(
            value, (int, float, str, tuple, dict)
        ):
            continue
        names.add(name)
    return names


def _exists(module, name: str) -> bool:
    """Whether ``module.name`` exists; a name that needs a missing optional extra (for
    example ``sim.TrackingEnv`` without gymnasium) exists but raises ImportError."""
    try:
        return hasattr(module, name)
    except ImportError:
        return True


@pytest.mark.parametrize("package", ["sim", "mpc", "gpi"])
def test_all_lists_exactly_the_public_names(package):
    # the order of __all__ is ruff's (RUF022), checked by `ruff check`
    module = importlib.import_module(package)
    listed = list(module.__all__)
    assert len(set(listed)) == len(listed), "duplicates in __all__"
    missing = [name for name in listed if not _exists(module, name)]
    assert missing == [], f"{package}.__all__ names that do not exist: {missing}"
    lazy = set(getattr(module, "_LAZY_MODULES", ()))
    unlisted = sorted(_public_names(module) - set(listed) - lazy)
    assert unlisted == [], f"public names of {package} missing from __all__: {unlisted}"


def _project_imports(path: Path, modules: set[str]) -> set[str]:
    """The project modules ``path`` imports, at module level or in functions, except
    under ``if TYPE_CHECKING:`` (those are for the type checker only)."""
    import ast

    found: set[str] = set()

    class Visitor(ast.NodeVisitor):
        def visit_If(self, node: ast.If) -> None:
            test = node.test
            name = getattr(test, "id", getattr(test, "attr", None))
            if name == "TYPE_CHECKING":
                for child in node.orelse:
                    self.visit(child)
                return
            self.generic_visit(node)

        def visit_Import(self, node: ast.Import) -> None:
            found.update(a.name for a in node.names if a.name in modules)

        def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
            if node.module is None or node.level:
                return
            if node.module in modules:
                found.add(node.module)
            found.update(
                f"{node.module}.{a.name}"
                for a in node.names
                if f"{node.module}.{a.name}" in modules
            )

    Visitor().visit(ast.parse(path.read_text(encoding="utf-8")))
    return found


def test_no_import_cycle_between_modules():
    """The module graph of sim, mpc and gpi (packages' __init__ re-exports left out) has
    no cycle, counting imports inside functions too; and sim imports neither mpc nor gpi."""
    files = {
        f"{pkg}.{f.stem}": f
        for pkg in ("sim", "mpc", "gpi")
        for f in (ROOT / pkg).glob("*.py")
        if f.stem != "__init__"
    }
    packages = {"sim", "mpc", "gpi"}
    graph = {m: _project_imports(f, set(files) | packages) - {m} for m, f in files.items()}
    for module, deps in graph.items():
        if module.startswith("sim."):
            assert not {d.split(".")[0] for d in deps} & {"mpc", "gpi"}, (module, deps)
    state: dict[str, int] = {}

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for dep in sorted(d for d in graph.get(module, ()) if d in files):
            if state.get(dep) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*path, dep]))
            if dep not in state:
                visit(dep, [*path, dep])
        state[module] = 2

    for module in sorted(files):
        if module not in state:
            visit(module, [module])


#: Longest function (from its ``def`` to its last line, docstring included) in sim, mpc, gpi.
MAX_FUNCTION_LINES = 80


def test_no_function_is_longer_than_80_lines():
    """Every function and method in sim, mpc and gpi fits in 80 lines, docstring included."""
    import ast

    long = []
    for package in ("sim", "mpc", "gpi"):
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines})")
    assert not long, long


def test_the_world_does_not_import_the_lab():
    """sim's world (model, geometry, scenario, simulate, env, scenarios, safety) imports
    nothing of sim.lab, but for the drawing that TrackingEnv.render loads on first use."""
    import ast

    world = [p for p in (ROOT / "sim").glob("*.py") if p.name != "__init__.py"]
    world += [*(ROOT / "sim" / "scenarios").glob("*.py"), *(ROOT / "sim" / "safety").glob("*.py")]
    found = []
    for path in world:
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                if name.startswith("sim.lab") and name != "sim.lab.plot":
                    found.append(f"{path.relative_to(ROOT)}: {name}")
    assert not found, found
