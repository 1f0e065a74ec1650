"""The report builder builds matplotlib's font cache before any kernel starts.

A kernel that builds the cache itself may print "Matplotlib is building the font cache" into a page
(matplotlib warns when the build takes more than a few seconds, i.e. on a loaded machine), which made two
builds of the same data differ on a fresh home.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from kintsugi_stats.reporting import build as build_module
from kintsugi_stats.reporting.execution import warm_font_cache


def _font_lists(folder: Path) -> list[Path]:
    return sorted(folder.glob("fontlist-*.json"))


def test_warm_font_cache_writes_the_cache_the_kernels_will_read(tmp_path, monkeypatch):
    cache = tmp_path / "mplconfig"
    monkeypatch.setenv("MPLCONFIGDIR", str(cache))
    assert _font_lists(cache) == []
    warm_font_cache(tmp_path)
    assert len(_font_lists(cache)) == 1


def test_build_warms_the_cache_before_executing_notebooks(tmp_path, monkeypatch):
    analyses = tmp_path / "analyses"
    analyses.mkdir()
    (analyses / "01_page.py").write_text(
        '# %% [markdown]\n# # A page\n#\n# Question: does it build?\n\n# %%\nREQUIRES = ["t.parquet"]\n')
    data = tmp_path / "data"
    data.mkdir()
    (data / "t.parquet").write_bytes(b"")
    cache = tmp_path / "mplconfig"
    monkeypatch.setenv("MPLCONFIGDIR", str(cache))
    seen = []

    def fake_execute(specs, data_dir, **kwargs):
        seen.append(_font_lists(cache))
        raise RuntimeError("stop after the check")

    monkeypatch.setattr(build_module, "execute_notebooks", fake_execute)
    with pytest.raises(RuntimeError, match="stop after the check"):
        build_module.build_reports(data, tmp_path / "out", analyses, jobs=1)
    assert len(seen) == 1 and len(seen[0]) == 1
