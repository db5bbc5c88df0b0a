"""Shared pytest configuration: headless plotting, no files in the working directory, the
caches (GPI policies, path fields) in a temporary folder, and skipping optional-dependency
tests.

Tests marked ``@pytest.mark.nlp`` need casadi (extra ``nlp``) and those marked
``@pytest.mark.ray`` need ray (extra ``ray``); they are skipped when it is not installed.
"""

import importlib.util
import os
import shutil
import tempfile

import pytest
from hypothesis import settings

os.environ.setdefault("MPLBACKEND", "Agg")

# hypothesis keeps no example database (it would be written to ./.hypothesis)
settings.register_profile("safe-tracking", database=None)
settings.load_profile("safe-tracking")

_OPTIONAL = {"nlp": "casadi", "ray": "ray"}


_CACHE = tempfile.mkdtemp(prefix="safe-tracking-tests-")
# the suite's caches, and those of the scripts it runs, stay out of the user cache folder
os.environ["SAFE_TRACKING_CACHE_DIR"] = _CACHE


def pytest_unconfigure(config):
    shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture
def nothing_run(monkeypatch):
    """Make the closed-loop entry points fail loudly: a refusal must come before them
    (the script tests' check that an option is refused before anything runs)."""
    import sim

    def refuse(*args, **kwargs):
        raise AssertionError("a run started before the options were checked")

    for name in ("simulate", "evaluate", "evaluate_many", "certify"):
        monkeypatch.setattr(sim, name, refuse)


@pytest.fixture
def nothing_spawned(monkeypatch, nothing_run):
    """:func:`nothing_run`, and no child process either (``subprocess.run``: the benchmark
    scripts that run their measurements in a child)."""
    import subprocess

    def refuse(*args, **kwargs):
        raise AssertionError("a child process started before the options were checked")

    monkeypatch.setattr(subprocess, "run", refuse)


@pytest.fixture
def isolated_cache(tmp_path, monkeypatch):
    """The user cache folder in ``tmp_path / "user-cache"`` (yielded),
    ``$SAFE_TRACKING_CACHE_DIR`` unset, and an empty working directory that must stay
    empty."""
    home = tmp_path / "user-cache"
    monkeypatch.setattr("platformdirs.user_cache_dir", lambda name: str(home / name))
    monkeypatch.delenv("SAFE_TRACKING_CACHE_DIR", raising=False)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    yield home
    assert list(work.iterdir()) == [], "a test wrote to the working directory"


def pytest_configure(config):
    for marker, module in _OPTIONAL.items():
        config.addinivalue_line("markers", f"{marker}: needs the optional module {module}")


def pytest_collection_modifyitems(config, items):
    for marker, module in _OPTIONAL.items():
        if importlib.util.find_spec(module) is None:
            skip = pytest.mark.skip(reason=f"{module} not installed (pip install -e '.[{marker}]')")
            for item in items:
                if marker in item.keywords:
                    item.add_marker(skip)


def _example_fixture(name: str):
    """A module-scoped fixture: ``examples/NAME.py`` loaded as a module (``_scripts``)."""

    @pytest.fixture(scope="module")
    def example():
        from _scripts import load_example

        return load_example(name)

    example.__name__ = name
    return example


#: The example scripts, loaded once a test module (for the tests that call their ``main``).
track = _example_fixture("track")
compare = _example_fixture("compare")
sweep = _example_fixture("sweep")
certify = _example_fixture("certify")
