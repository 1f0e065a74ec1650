"""Kintsugi statistics: pure functions on recoverability tables.

Never imports :mod:`kintsugi_sim`.
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("kintsugi")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"
