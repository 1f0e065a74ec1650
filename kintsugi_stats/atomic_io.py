"""Crash-safe file replacement: write a temporary file beside the target, fsync it, rename, fsync the folder.

A reader (or a rerun after a crash or kill at any instant) sees either the old file, or no file, or the
complete new one — never a truncated table.  ``os.replace`` is atomic on POSIX within one file system,
which is why the temporary file lives in the target's own folder.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_replace", "atomic_write_bytes", "fsync_dir"]


def fsync_dir(directory: str | os.PathLike) -> None:
    """fsync a folder so that a rename inside it is durable (no-op where folders cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_replace(path: str | os.PathLike, tmp_prefix: str = ".tmp-") -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path`` durably, on error it is removed.

    Examples
    --------
    >>> with atomic_replace("table.parquet") as tmp:  # doctest: +SKIP
    ...     frame.to_parquet(tmp)
    """
    path = Path(path)
    tmp = path.with_name(f"{tmp_prefix}{path.name}.{os.getpid()}")
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: str | os.PathLike, payload: bytes, tmp_prefix: str = ".tmp-") -> Path:
    """Write ``payload`` to ``path`` with :func:`atomic_replace`; returns the path."""
    with atomic_replace(path, tmp_prefix) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(payload)
    return Path(path)
