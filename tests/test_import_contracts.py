"""The import contracts of pyproject's ``[tool.importlinter]`` hold, and they would catch a violation."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("importlinter", reason="import-linter comes with the test extra: pip install -e '.[test]'")

REPO = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
N_CONTRACTS = 5  # the [[tool.importlinter.contracts]] tables of pyproject.toml


def _lint(cwd: Path, pythonpath: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)  # ahead of the editable install's path entry
    return subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=120)


def test_the_repository_keeps_every_contract():
    proc = _lint(REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"{N_CONTRACTS} kept, 0 broken" in proc.stdout
    assert (REPO / "pyproject.toml").read_text().count("[[tool.importlinter.contracts]]") == N_CONTRACTS


def test_forbidden_imports_of_a_statistics_module_and_sibling_import_cycles_break_the_contracts(
        tmp_path):
    for package in ("kintsugi_stats", "kintsugi_sim"):
        shutil.copytree(REPO / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    (tmp_path / "kintsugi_stats" / "_probe.py").write_text(
        "import jupytext\nfrom kintsugi_stats.reporting import build_reports\nimport kintsugi_sim.seeds\n"
        "from kintsugi_stats.display import table\nimport kintsugi_stats._probe_back\n"
    )
    # A sibling import cycle in each package: between children of kintsugi_stats, and one level deeper,
    # between children of kintsugi_sim.task.
    (tmp_path / "kintsugi_stats" / "_probe_back.py").write_text("import kintsugi_stats._probe\n")
    (tmp_path / "kintsugi_sim" / "task" / "_probe.py").write_text("from kintsugi_sim.task import _probe_back\n")
    (tmp_path / "kintsugi_sim" / "task" / "_probe_back.py").write_text("from kintsugi_sim.task import _probe\n")
    proc = _lint(tmp_path, pythonpath=tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert f"0 kept, {N_CONTRACTS} broken" in proc.stdout
    for edge in ("kintsugi_stats._probe -> kintsugi_sim", "kintsugi_stats._probe -> jupytext",
                 "kintsugi_stats._probe -> kintsugi_stats.reporting", "kintsugi_stats._probe -> kintsugi_stats.display"):
        assert edge in proc.stdout, edge
    for package in ("kintsugi_stats", "kintsugi_sim.task"):
        assert f"No cycles are allowed in {package}." in proc.stdout, package
