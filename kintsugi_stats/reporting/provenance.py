"""Provenance shown on every page: the data folder's file hashes and the software versions."""

from __future__ import annotations

import hashlib
import os
import platform
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _dist_version
from pathlib import Path

from kintsugi_stats.cache_dirs import is_cache_dir
from kintsugi_stats.layout import PARQUET

LIBRARIES_SHOWN = ("numpy", "scipy", "pandas", "pyarrow", "statsmodels", "matplotlib", "nbclient")
"""Distributions whose versions the index page lists."""


@dataclass(frozen=True)
class DataFile:
    """A file of the data folder, identified by content.

    Attributes
    ----------
    relative_path : str
        Path relative to the data folder, POSIX separators.
    sha256 : str
        Hex digest of the file's bytes (64 characters).
    size_bytes : int
        File size in bytes.
    rows : int or None
        Row count for parquet files (from the footer metadata), else ``None``.
    unreadable : bool
        A ``.parquet`` file whose footer cannot be read (e.g. still being written); shown as such.
    """

    relative_path: str
    sha256: str
    size_bytes: int
    rows: int | None
    unreadable: bool = False


def hash_data_files(data_dir: str | os.PathLike) -> list[DataFile]:
    """sha256, size and (for parquet) row count of every non-hidden file under ``data_dir``.

    Hidden files and folders and cache folders (a ``CACHEDIR.TAG``, :mod:`kintsugi_stats.cache_dirs`: the
    regenerable scratch space that is not shipped) are left out, with everything under them.

    Parameters
    ----------
    data_dir : path-like

    Returns
    -------
    list of DataFile
        Sorted by relative path.

    Raises
    ------
    FileNotFoundError
        ``data_dir`` is not a folder.
    """
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise FileNotFoundError(f"data folder {data_dir} does not exist")
    paths = []
    for folder, subfolders, names in os.walk(data_dir):
        subfolders[:] = [name for name in subfolders
                         if not name.startswith(".") and not is_cache_dir(Path(folder, name))]
        paths += [Path(folder, name) for name in names if not name.startswith(".")]
    files = []
    for path in sorted(paths):
        rel = path.relative_to(data_dir)
        if not path.is_file():
            continue
        digest = hashlib.sha256()
        with path.open("rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
        rows, unreadable = None, False
        if path.suffix == PARQUET:
            import pyarrow as pa
            import pyarrow.parquet as pq

            try:
                rows = pq.ParquetFile(path).metadata.num_rows
            except (pa.ArrowException, OSError):
                unreadable = True  # the hash still identifies it; notebooks reading it fail on their own
        files.append(DataFile(rel.as_posix(), digest.hexdigest(), path.stat().st_size, rows, unreadable))
    return files


def package_version() -> str:
    """Installed version of the ``kintsugi`` distribution (``"0.0.0+unknown"`` from a bare source tree)."""
    try:
        return _dist_version("kintsugi")
    except PackageNotFoundError:  # pragma: no cover
        return "0.0.0+unknown"


def library_versions() -> dict[str, str]:
    """Python's and :data:`LIBRARIES_SHOWN`'s versions (``"absent"`` for one not installed)."""
    out = {"python": platform.python_version()}
    for lib in LIBRARIES_SHOWN:
        try:
            out[lib] = _dist_version(lib)
        except PackageNotFoundError:
            out[lib] = "absent"
    return out
