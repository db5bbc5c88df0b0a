"""Ray, started once and the same way for every package: on the cluster at ``RAY_ADDRESS``
when that is set, else a local one.

Ray is an optional extra (``pip install -e ".[ray]"``); :func:`init_ray` imports it only
when called, so importing :mod:`sim` never imports Ray.
"""

from __future__ import annotations

import os
from types import ModuleType

__all__ = ["RAY_INSTALL_HINT", "init_ray"]

#: What to install when Ray is missing.
RAY_INSTALL_HINT = 'pip install -e ".[ray]" (or pip install "ray>=2.9")'


def init_ray(purpose: str = "this") -> ModuleType:
    """The ``ray`` module, initialised: connected to ``RAY_ADDRESS`` or a local instance.

    Parameters
    ----------
    purpose : str
        What needs Ray, for the error message (e.g. ``"workers='ray'"``).

    Raises
    ------
    ImportError
        If Ray is not installed, with the install hint.
    """
    try:
        import ray
    except ImportError as exc:
        message = f"{purpose} needs Ray, which is not installed: {RAY_INSTALL_HINT}"
        raise ImportError(message) from exc
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS") or None
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    return ray
