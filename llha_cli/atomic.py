"""Atomic file writes: a temporary file in the target's folder, then ``os.replace``.

An interrupted run leaves either the previous file or the new one, never half of one.
Every writer in the package goes through :func:`atomic_path`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO


@functools.lru_cache(maxsize=1)
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; when the block ends without an error, the
    file written there replaces ``path`` (with the usual file mode); otherwise it is
    removed. ``suffix`` is for writers that insist on an extension (``np.savez``)."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    except OSError as e:
        raise _naming(e, path) from None
    os.close(fd)
    try:
        try:
            yield Path(tmp)
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
            os.replace(tmp, path)
        except OSError as e:  # a full disk, a quota: the message names the file, not the temp file
            raise _naming(e, path) from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


class NamedOSError(OSError):
    """An OSError whose ``str()`` is its one-line message naming the file, while ``errno``
    and ``strerror`` keep the original error's (OSError's own ``str()`` would print
    ``[Errno 28] No space left on device`` once they are set, and lose the file)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else super().__str__()


def _naming(e: OSError, path: Path) -> OSError:
    """``e`` as an OSError whose message names ``path`` (``strerror`` alone does not)."""
    if str(path) in str(e):
        return e
    named = NamedOSError(f"{path}: cannot write ({e.strerror or e})")
    named.errno, named.strerror = e.errno, e.strerror
    return named


_HELD: set[str] = set()  # the locks this process holds (resolved paths)
_HELD_GUARD = threading.Lock()


@contextlib.contextmanager
def exclusive_lock(path: str | Path, what: str) -> Iterator[None]:
    """Hold an exclusive advisory lock on ``path`` (created if needed) for the block; a
    second holder fails at once with ``BlockingIOError`` naming ``what``. The operating
    system releases the lock when the process dies, so a killed run never leaves it stuck.
    Re-entrant in one process: a block inside another on the same path holds it already
    (the command line takes a batch folder's lock before its first write, the batch again)."""
    import fcntl

    path = Path(path)
    key = os.path.realpath(path)
    with _HELD_GUARD:
        nested = key in _HELD
    if nested:  # the outer block holds it and lets it go
        yield
        return
    f = open(path, "a+")
    try:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise BlockingIOError(
                f"{what} is in use by {holder} (lock {path}); wait for it to finish or choose another folder"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"llha (pid {os.getpid()})")
        f.flush()
        with _HELD_GUARD:
            _HELD.add(key)
        try:
            yield
        finally:
            with _HELD_GUARD:
                _HELD.discard(key)
    finally:
        f.close()


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write(file)`` on a temporary binary file, flush it to disk, rename it to ``path``."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))
