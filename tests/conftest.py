"""Shared pytest configuration: headless plotting, no files in the working directory, and
skipping optional-dependency tests.

Tests marked ``@pytest.mark.nlp`` need casadi (extra ``nlp``) and those marked
``@pytest.mark.ray`` need ray (extra ``ray``); they are skipped when it is not installed.
"""

import importlib.util
import os

import pytest
from hypothesis import settings

os.environ.setdefault("MPLBACKEND", "Agg")

# hypothesis keeps no example database (it would be written to ./.hypothesis)
settings.register_profile("safe-tracking", database=None)
settings.load_profile("safe-tracking")

_OPTIONAL = {"nlp": "casadi", "ray": "ray"}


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
