"""The files a design names: its repository paths (``data/...``) resolved under a given data folder.

The design file names its start sets by repository path (``"data/recovery/protocol_a_frozen.parquet"``).
Whoever reads the design is given the data folder those paths stand for, which need not be called
``data`` nor lie in the working directory: ``data/<rest>`` is ``<data folder>/<rest>``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path, PurePosixPath

from kintsugi_stats.design.registration import DesignValidationError

__all__ = ["DATA_PREFIX", "resolve_design_path"]

#: First part of every path a design names: the repository's data folder.
DATA_PREFIX = "data"


def resolve_design_path(design: Mapping, field: str, data_dir: str | Path) -> Path:
    """The existing file that a design's path field names, under the data folder ``data_dir``.

    Parameters
    ----------
    design : mapping
        The design (:func:`~kintsugi_stats.design.registration.load_design`).
    field : str
        Dotted name of the path field, e.g. ``"start_sets.test.A.frozen_set"``; its value is a relative
        repository path ``data/<rest>`` (POSIX separators).
    data_dir : path-like
        The data folder that ``data/`` stands for.

    Returns
    -------
    Path
        ``data_dir / <rest>``.

    Raises
    ------
    DesignValidationError
        The field is missing, not a string, or not a path ``data/<rest>`` inside the data folder.
    FileNotFoundError
        No file at ``data_dir / <rest>``; the message names the field, its value and the path tried.
    """
    node = design
    for part in field.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise DesignValidationError(f"design: field {field!r} is missing")
        node = node[part]
    if not isinstance(node, str):
        raise DesignValidationError(f"design: field {field!r} must be a path {DATA_PREFIX}/..., got {node!r}")
    parts = PurePosixPath(node).parts
    if len(parts) < 2 or parts[0] != DATA_PREFIX or ".." in parts:
        raise DesignValidationError(f"design: field {field!r} = {node!r} is not a repository path "
                                    f"{DATA_PREFIX}/<file> inside the data folder")
    resolved = Path(data_dir).joinpath(*parts[1:])
    if not resolved.is_file():
        raise FileNotFoundError(f"design field {field!r} = {node!r}: no file at {resolved} (the path under the "
                                f"data folder {data_dir})")
    return resolved
