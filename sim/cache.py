"""Where the toolkit's caches live, and the digest of the code a cached file depends on.

One folder rule for every cache (the GPI's policies, the CEC's path fields): ``cache_dir=``
if given, else the folder named by ``$SAFE_TRACKING_CACHE_DIR``, else
``platformdirs.user_cache_dir("safe-tracking") / KIND``; never the working directory.
Each cache names its files with its own prefix (``policy-``, ``field-``), so one folder
named by the environment variable can hold them all.
"""

from __future__ import annotations

import errno
import hashlib
import io
import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from sim.validation import check_writable_folder, file_kind

__all__ = [
    "CACHE_DIR_ENV",
    "DISTRIBUTION",
    "cache_folder",
    "cache_origin",
    "digest_files",
    "mark_used",
    "open_archive",
    "prune",
    "read_regular",
    "remember",
    "store",
    "write_atomic",
]

#: The environment variable that overrides the default cache folder.
CACHE_DIR_ENV = "SAFE_TRACKING_CACHE_DIR"
#: The distribution name, for the platform cache folder.
DISTRIBUTION = "safe-tracking"


def cache_folder(kind: str, cache_dir: str | os.PathLike | None = None) -> Path:
    """The folder of the cache ``kind`` (``"gpi"``, ``"field"``).

    ``cache_dir`` if given, else ``$SAFE_TRACKING_CACHE_DIR`` if set and not empty, else
    ``platformdirs.user_cache_dir("safe-tracking") / kind``; a relative one made absolute
    against the working directory now, so a later ``os.chdir`` (or a worker process
    started elsewhere) still names the same folder. Nothing is checked or created here
    (see :func:`sim.validation.check_writable_folder`).

    Raises
    ------
    TypeError
        If ``cache_dir`` is given but is not a non-empty path.
    """
    if cache_dir is not None:
        if not isinstance(cache_dir, (str, os.PathLike)) or os.fspath(cache_dir) == "":
            raise TypeError(f"cache_dir must be a non-empty path, got {cache_dir!r}")
        return Path(cache_dir).absolute()
    env = os.environ.get(CACHE_DIR_ENV, "")
    if env:
        return Path(env).absolute()
    import platformdirs

    return Path(platformdirs.user_cache_dir(DISTRIBUTION)).absolute() / kind


def cache_origin(cache_dir: str | os.PathLike | None) -> str:
    """Where the folder of :func:`cache_folder` comes from, for error messages."""
    if cache_dir is not None:
        return "cache_dir"
    if os.environ.get(CACHE_DIR_ENV, ""):
        return CACHE_DIR_ENV
    return f"the user cache folder (platformdirs; set {CACHE_DIR_ENV} to choose another)"


def digest_files(files: Iterable[str | os.PathLike]) -> str:
    """A SHA-256 hex digest over the names and bytes of ``files``, read now, in the order
    given: any change to one of them gives another digest, and so another cache key."""
    digest = hashlib.sha256()
    for path in files:
        data = Path(path).read_bytes()
        digest.update(f"{Path(path).name}\0{len(data)}\0".encode())
        digest.update(data)
    return digest.hexdigest()


#: The first bytes of a zip archive (an ``.npz`` file) with members, or of an empty one.
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")


def read_regular(path: str | os.PathLike) -> bytes:
    """The bytes of the regular file ``path``, opened without blocking: a FIFO, a device,
    a socket or a folder in its place raises OSError (``IsADirectoryError`` for a folder)
    naming what it is, instead of waiting forever for a writer; other OSErrors
    (FileNotFoundError, PermissionError, ...) as ``open`` raises them."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as f:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            message = f"it is {file_kind(mode)}, not a regular file"
            if stat.S_ISDIR(mode):
                raise IsADirectoryError(errno.EISDIR, message, os.fspath(path))
            raise OSError(message)
        return f.read()


def open_archive(path: str | os.PathLike) -> Any:
    """``np.load`` (``allow_pickle=False``) of a cache's ``.npz`` file, read by
    :func:`read_regular` (never blocking on a FIFO), after checking it is a zip archive at
    all: a file that is not one (text, a truncated header) raises
    ``ValueError("... is not an .npz archive ...")`` instead of numpy's advice to load it
    as a pickle. OSError (FileNotFoundError, IsADirectoryError, ...) as
    :func:`read_regular` raises it."""
    data = read_regular(path)
    head = data[:4]
    if head not in _ZIP_MAGIC:
        raise ValueError(f"{os.fspath(path)} is not an .npz archive (it starts with {head!r})")
    return np.load(io.BytesIO(data), allow_pickle=False)


def _umask() -> int:
    """The process's umask: from ``/proc/self/status`` where Linux gives it, else read by
    setting it (and setting it back) once, at import."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: The process's umask, read once at import.
_UMASK = _umask()


def write_atomic(path: str | os.PathLike, data: bytes, prefix: str = ".cache-") -> None:
    """Write ``data`` to ``path`` atomically: a temporary file (named ``prefix``...) in the
    same folder, created if missing, renamed over ``path``, so a reader in another process
    sees the old file or the new one, never half of one; its mode is the one ``open`` gives
    (0666 less the umask), not the temporary file's 0600. OSError if it cannot be written
    (the temporary file removed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")
    try:
        if hasattr(os, "fchmod"):  # mkstemp's 0600 -> what open() would give
            os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def store(path: str | os.PathLike, data: bytes, pattern: str, keep: int) -> str | None:
    """Save a cache file: ``data`` written to ``path`` atomically (:func:`write_atomic`,
    the temporary file named after ``pattern``'s stem), then ``path``'s folder pruned to
    the ``keep`` newest files of ``pattern`` (:func:`prune`; the file saved is kept). None
    when saved, else why it could not be written, naming what is wrong with the folder
    (for the caller's warning; the cache is then kept in memory)."""
    try:
        write_atomic(path, data, prefix="." + pattern.split("*", 1)[0])
    except OSError as exc:
        return _why_not_written(Path(path).parent, exc)
    prune(Path(path).parent, pattern, keep, spare=path)
    return None


def _why_not_written(folder: Path, exc: OSError) -> str:
    """Why a file could not be written in ``folder``: what
    :func:`sim.validation.check_writable_folder` finds wrong with it (a file, a link to
    nothing, a read-only folder), else ``exc``'s reason."""
    try:
        check_writable_folder(folder, "the cache folder", create=True)
    except ValueError as problem:
        return str(problem)
    return exc.strerror or type(exc).__name__


def remember(memo: dict, key: object, value: object, size: int) -> None:
    """Put ``value`` in the in-process ``memo`` under ``key``, first dropping the oldest
    entry when it already holds ``size``."""
    if len(memo) >= size:
        memo.pop(next(iter(memo)))
    memo[key] = value


def mark_used(path: str | os.PathLike) -> None:
    """Touch a cache file that was read, so :func:`prune` keeps the most recently used;
    a file that cannot be touched is left as it is."""
    try:
        os.utime(path)
    except OSError:
        pass


def prune(
    folder: str | os.PathLike, pattern: str, keep: int, spare: str | os.PathLike | None = None
) -> None:
    """Delete the least recently modified files of ``folder`` matching ``pattern`` beyond
    the ``keep`` newest (a reader marks a file used with ``os.utime``); files another
    process deletes meanwhile are skipped. ``spare`` (the file just written) counts as the
    newest whatever its time says, so files dated in the future (copied from a machine
    whose clock is ahead) never make a cache delete what it has just saved."""
    spare = None if spare is None else Path(spare).name
    dated = []
    for file in Path(folder).glob(pattern):
        try:
            dated.append((file.name == spare, file.stat().st_mtime, file))
        except OSError:
            pass
    dated.sort()
    for _, _, file in dated[: max(0, len(dated) - keep)]:
        try:
            file.unlink()
        except OSError:
            pass
