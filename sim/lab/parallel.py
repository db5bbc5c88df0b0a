"""Ray, started once and the same way for every package: on the cluster at ``RAY_ADDRESS``
when that is set, else a local one.

:func:`exit_with_parent` is the initializer of the process pools of :mod:`sim.lab.runner`
(the executor of evaluation and certification): a pool worker whose parent is gone (killed,
not shut down) exits instead of running on as an orphan.

Ray is an optional extra (``pip install -e ".[ray]"``); :func:`init_ray` imports it only
when called, so importing :mod:`sim` never imports Ray.
"""

from __future__ import annotations

import os
import threading
import time
from types import ModuleType

__all__ = ["PARENT_POLL_S", "RAY_INSTALL_HINT", "exit_with_parent", "init_ray"]

#: Seconds between a pool worker's checks that its parent process is still alive.
PARENT_POLL_S = 1.0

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


def exit_with_parent(parent_pid: int) -> None:
    """Start a daemon thread that ends this process when ``parent_pid`` is no longer its parent.

    A process pool's workers are not told when the parent is killed (SIGTERM, SIGKILL);
    they would run on, orphaned, using the CPU. Pass as ``initializer=exit_with_parent,
    initargs=(os.getpid(),)``.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
