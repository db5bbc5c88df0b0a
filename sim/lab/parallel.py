"""Ray, started once and the same way for every package: on the cluster at ``RAY_ADDRESS``
when that is set, else a local one.

An address ``host:port`` (or ``ray://host:port``) that accepts no connection within
:data:`RAY_CONNECT_TIMEOUT_S` is refused at once (``ray.init`` would retry for minutes);
``ray.init`` installs a SIGTERM handler in the driver (``sys.exit(15)``), which
:func:`is_ray_signal_handler` recognises so that a caller may take SIGTERM over.

:func:`exit_with_parent` is the initializer of the process pools of :mod:`sim.lab.runner`
(the executor of evaluation and certification): a pool worker whose parent is gone (killed,
not shut down) exits instead of running on as an orphan.

Ray is an optional extra (``pip install -e ".[ray]"``); :func:`init_ray` imports it only
when called, so importing :mod:`sim` never imports Ray.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from types import ModuleType

__all__ = [
    "PARENT_POLL_S",
    "RAY_CONNECT_TIMEOUT_S",
    "RAY_INSTALL_HINT",
    "check_ray_address",
    "exit_with_parent",
    "init_ray",
    "is_ray_signal_handler",
]

#: Seconds between a pool worker's checks that its parent process is still alive.
PARENT_POLL_S = 1.0

#: What to install when Ray is missing.
RAY_INSTALL_HINT = 'pip install -e ".[ray]" (or pip install "ray>=2.9")'

#: Seconds :func:`init_ray` waits for the cluster at ``RAY_ADDRESS`` to accept a connection.
RAY_CONNECT_TIMEOUT_S = 5.0


def init_ray(purpose: str = "this") -> ModuleType:
    """The ``ray`` module, initialised: connected to ``RAY_ADDRESS`` or a local instance.

    Ray's own log lines below WARNING ("Started a local Ray instance") are not shown.

    Parameters
    ----------
    purpose : str
        What needs Ray, for the error message (e.g. ``"workers='ray'"``).

    Raises
    ------
    ImportError
        If Ray is not installed, with the install hint.
    ConnectionError
        If ``RAY_ADDRESS`` is a ``host:port`` that accepts no connection
        (:func:`check_ray_address`), or Ray finds no cluster (``RAY_ADDRESS=auto``).
    """
    try:
        import ray
    except ImportError as exc:
        message = f"{purpose} needs Ray, which is not installed: {RAY_INSTALL_HINT}"
        raise ImportError(message) from exc
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS") or None
        if address is not None:
            check_ray_address(address)
        ray.init(
            address=address,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
    return ray


def _endpoint(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``host:port`` or ``ray://host:port`` (``[v6]:port`` too); None
    for the other forms (``auto``, ``local``, no port), which are left to ``ray.init``."""
    text = address.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        rest = text
    elif scheme != "ray":
        return None
    host, sep, port = rest.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not port.isascii() or not port.isdigit():
        return None
    return host, int(port)


def check_ray_address(address: str, timeout: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Raise ConnectionError, naming ``RAY_ADDRESS``, unless the ``host:port`` of ``address``
    accepts a TCP connection within ``timeout`` seconds.

    ``ray.init`` retries an address where nothing listens for minutes (20 attempts to reach
    its GCS, each of 5 s or more); a refused connection fails here at once, an unreachable
    host after ``timeout``. Other forms (``auto``, ``local``) pass unchecked.
    """
    endpoint = _endpoint(address)
    if endpoint is None:
        return
    host, port = endpoint
    where = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    try:
        if port > 65535:
            raise ConnectionError(f"the port {port} is not in 0-65535")
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        if isinstance(exc, TimeoutError):
            reason = f"no answer within {timeout:g} s"
        else:
            reason = exc.strerror or str(exc)
        raise ConnectionError(
            f"RAY_ADDRESS={address!r}: no Ray cluster at {where} ({reason}); start one "
            "(ray start --head), fix RAY_ADDRESS, or unset it for a local Ray"
        ) from None


def is_ray_signal_handler(handler: object) -> bool:
    """Whether the signal handler ``handler`` is one Ray installed.

    ``ray.init`` sets the driver's SIGTERM handler to a function of Ray's that calls
    ``sys.exit(15)`` (so that Ray is shut down at exit); a caller that turns SIGTERM into
    its own exception may replace it for a while and put it back.
    """
    module = getattr(handler, "__module__", None) or ""
    return module == "ray" or module.startswith("ray.")


def exit_with_parent(parent_pid: int) -> None:
    """Start a daemon thread that ends this process when ``parent_pid`` is no longer its parent,
    and ignore SIGINT here.

    A process pool's workers are not told when the parent is killed (SIGTERM, SIGKILL);
    they would run on, orphaned, using the CPU. Pass as ``initializer=exit_with_parent,
    initargs=(os.getpid(),)``. Ctrl-C reaches every process of the terminal's group: the
    parent stops the pool (:meth:`sim.lab.runner.Executor.close` terminates its workers),
    so a worker ignores it rather than print its own traceback on the way out.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
