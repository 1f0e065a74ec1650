"""Write a benchmark's printed figures to ``benchmarks/results/<name>.json`` as well.

Every ``bench_*.py`` script prints its measurements; it also calls :func:`write_results` once at the end
with the same numbers, so a run leaves a machine-readable record next to the scripts::

    from _results import write_results      # benchmarks/ is on sys.path when a script runs
    write_results("bench_stats", {"state_bootstrap_speedup_vs_scipy": 2.6}, settings=vars(args))

The file holds the figures, the script's settings, and the machine they were measured on (Python,
platform, CPU count, library versions); it is replaced atomically, so an interrupted run never leaves a
half-written record.
"""

from __future__ import annotations

import json
import math
import os
import platform
import tempfile
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"
"""Default folder of the result files (``benchmarks/results``)."""

_LIBRARIES = ("kintsugi", "numpy", "scipy", "pandas", "mujoco", "torch", "ray")


def _library_versions() -> dict[str, str]:
    out = {}
    for name in _LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def _plain(value: Any) -> Any:
    """A JSON-ready copy of ``value``: numpy scalars become Python numbers, NaN/inf become ``None``."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def write_results(
    name: str,
    figures: Mapping[str, Any],
    *,
    settings: Mapping[str, Any] | None = None,
    results_dir: str | os.PathLike | None = None,
) -> Path:
    """Write one benchmark run's figures to ``<results_dir>/<name>.json`` (atomically) and say where.

    Parameters
    ----------
    name : str
        Benchmark name, used as the file stem (e.g. ``"bench_stats"``); letters, digits, ``_`` and ``-``.
    figures : mapping of str to number, str or nested mapping
        The measured values the script printed, under self-explaining keys that carry the unit
        (``"trials_per_s_1_worker"``, ``"restore_us_per_call"``, ``"speedup_loop_over_kintsugi"``).
    settings : mapping, optional
        The run's settings (e.g. ``vars(args)``), recorded beside the figures.
    results_dir : path-like, optional
        Destination folder; default :data:`RESULTS_DIR`.  Created if needed.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    ValueError
        ``name`` is empty or holds other characters, or ``figures`` is empty.
    """
    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise ValueError(f"benchmark name {name!r} must be non-empty letters, digits, '_' or '-'")
    if not figures:
        raise ValueError(f"benchmark {name!r}: no figures to write")
    folder = Path(results_dir) if results_dir is not None else RESULTS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    record = {
        "benchmark": name,
        "recorded_at_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "figures": _plain(dict(figures)),
        "settings": _plain(dict(settings or {})),
        "machine": {
            "python": platform.python_version(),
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "libraries": _library_versions(),
        },
    }
    path = folder / f"{name}.json"
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".json.tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(record, fh, indent=2, sort_keys=False)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    print(f"figures written to {path}")
    return path
