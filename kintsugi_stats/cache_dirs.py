"""Regenerable scratch folders inside ``data/``, marked by the Cache Directory Tagging Specification.

A folder that holds a ``CACHEDIR.TAG`` file starting with the specification's signature
(https://bford.info/cachedir/) is scratch space: large and regenerable (e.g. the downstream campaign's
LeRobot datasets), never shipped.  Backup and archive tools skip such folders, and so does the report
provenance (:func:`kintsugi_stats.reporting.provenance.hash_data_files`), so that a page lists the data it is
built from, not whatever one machine's scratch space holds.
"""

from __future__ import annotations

import os
from pathlib import Path

from kintsugi_stats.atomic_io import atomic_write_bytes

__all__ = ["CACHE_DIR_TAG", "CACHE_DIR_SIGNATURE", "is_cache_dir", "mark_cache_dir"]

CACHE_DIR_TAG = "CACHEDIR.TAG"
CACHE_DIR_SIGNATURE = b"Signature: 8a477f597d28d172789f06886806bc55"
"""The 43 bytes a tag file must begin with (the specification's fixed signature)."""


def is_cache_dir(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds a ``CACHEDIR.TAG`` that begins with the specification's signature."""
    tag = Path(folder) / CACHE_DIR_TAG
    try:
        with tag.open("rb") as fh:
            return fh.read(len(CACHE_DIR_SIGNATURE)) == CACHE_DIR_SIGNATURE
    except OSError:
        return False


def mark_cache_dir(folder: str | os.PathLike, purpose: str) -> Path:
    """Create ``folder`` if needed and tag it as a cache folder (once; an existing valid tag is kept).

    Parameters
    ----------
    folder : path-like
    purpose : str
        One line saying what the folder holds, written after the signature as the specification suggests.

    Returns
    -------
    pathlib.Path
        The tag file.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tag = folder / CACHE_DIR_TAG
    if not is_cache_dir(folder):
        text = (CACHE_DIR_SIGNATURE + b"\n# This file is a cache directory tag created by kintsugi: "
                + purpose.encode("utf-8") + b"\n# For information see https://bford.info/cachedir/\n")
        atomic_write_bytes(tag, text)
    return tag
