"""The import graph is visible at the top of each module.

Package modules import the project's own modules at module level. A function-local import of a project
module is allowed only at the CLI boundary (``kintsugi_sim/commands/``, ``kintsugi_sim/cli.py``: ``--help``
and the input checks run before heavy imports) or where a module-level import would make the importing
module load a package it does not load now and that is an optional extra (MuJoCo, torch, lerobot, Ray, ...)
or a slow-to-import core dependency (:data:`LAZY_CORE`). The rule is checked statically: each module's
module-level imports (not under ``if TYPE_CHECKING``) are followed through the package, so the test needs
none of the extras installed.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("kintsugi_stats", "kintsugi_sim")
#: Core dependencies (pyproject ``dependencies``, by import name, with the packages they bring).
CORE = {"numpy", "scipy", "pandas", "pyarrow", "statsmodels", "pandera", "typer", "tqdm", "matplotlib", "jupytext",
        "nbclient", "nbconvert", "nbformat", "ipykernel", "jinja2", "latex2mathml", "IPython", "jupyter_client",
        "markupsafe", "click", "rich"}
#: Modules with import-time side effects, imported where used: ``tqdm.auto`` picks its front end when imported
#: and, inside a notebook kernel without ipywidgets, prints a warning into the page of every notebook that imports
#: the module (the statistics package is imported by every page).
DEFERRED_MODULES = {"tqdm.auto"}
#: Core dependencies that take a large share of a second or more to import: a module may defer them.
LAZY_CORE = {"statsmodels", "matplotlib", "nbconvert", "nbclient", "jupytext", "nbformat", "ipykernel",
             "jupyter_client", "IPython", "latex2mathml", "jinja2", "pandera"}


def _module_files() -> dict[str, Path]:
    files = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            if "plugins" in path.parts:  # separately installed distributions with their own entry points
                continue
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            files[".".join(parts)] = path
    return files


FILES = _module_files()


def _targets(module: str, node: ast.Import | ast.ImportFrom) -> list[str]:
    """Modules an import statement loads (a project submodule where ``from pkg import sub`` names one)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:
        package = module.split(".") if FILES[module].name == "__init__.py" else module.split(".")[:-1]
        package = package[:len(package) - (node.level - 1)]
        base = ".".join(package + ([node.module] if node.module else []))
    return [f"{base}.{alias.name}" if f"{base}.{alias.name}" in FILES else base for alias in node.names]


def _top_level_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    found, stack = [], list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        elif isinstance(node, ast.If) and "TYPE_CHECKING" not in ast.unparse(node.test):
            stack.extend(node.body + node.orelse)
        elif isinstance(node, ast.Try):
            stack.extend(node.body + node.orelse + [s for handler in node.handlers for s in handler.body])
    return found


@cache
def _tree(module: str) -> ast.Module:
    return ast.parse(FILES[module].read_text(encoding="utf-8"))


@cache
def _direct(module: str) -> frozenset[str]:
    return frozenset(t for node in _top_level_imports(_tree(module)) for t in _targets(module, node))


def _loads(module: str) -> frozenset[str]:
    """Third-party top-level packages that importing ``module`` loads (through project modules too)."""
    seen, todo, external = set(), [module], set()
    while todo:
        current = todo.pop()
        parts = current.split(".")
        for i in range(1, len(parts) + 1):  # importing a.b.c runs a/__init__ and a/b/__init__ first
            name = ".".join(parts[:i])
            if name in FILES and name not in seen:
                seen.add(name)
                for target in _direct(name):
                    if target in FILES or target.split(".")[0] in PACKAGES:
                        todo.append(target)
                    elif target.split(".")[0] not in sys.stdlib_module_names:
                        external.add(target.split(".")[0])
    return frozenset(external)


def _deferrable(package: str) -> bool:
    return package not in CORE or package in LAZY_CORE


def _local_project_imports():
    for module in sorted(FILES):
        if module.startswith("kintsugi_sim.commands") or module == "kintsugi_sim.cli":
            continue
        for node in ast.walk(_tree(module)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for inner in ast.walk(node):
                    if isinstance(inner, (ast.Import, ast.ImportFrom)):
                        targets = [t for t in _targets(module, inner) if t.split(".")[0] in PACKAGES]
                        if targets or getattr(inner, "level", 0):
                            yield module, inner, targets


def test_the_static_import_closure_sees_the_extras():
    # guards the rule below against passing vacuously: these modules load their extras at module level
    assert "mujoco" in _loads("kintsugi_sim.task.env")
    assert "torch" in _loads("kintsugi_sim.policy.modeling")
    assert "mujoco" not in _loads("kintsugi_stats") and "torch" not in _loads("kintsugi_stats")


def test_project_modules_are_imported_at_module_level():
    unjustified = []
    for module, node, targets in _local_project_imports():
        new = set().union(*(_loads(t) for t in targets)) - _loads(module) if targets else set()
        if not any(_deferrable(package) for package in new):
            unjustified.append(f"{FILES[module].relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
    assert not unjustified, ("function-local imports of project modules that a module-level import would not "
                             "widen (move them to the top):\n" + "\n".join(unjustified))


def test_core_dependencies_are_imported_at_module_level():
    unjustified = []
    for module in sorted(FILES):
        if module.startswith("kintsugi_sim.commands") or module == "kintsugi_sim.cli":
            continue
        for node in ast.walk(_tree(module)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for inner in node.body:  # unconditional imports; one under if/try defers on purpose
                if isinstance(inner, (ast.Import, ast.ImportFrom)) and not getattr(inner, "level", 0):
                    if any(t in DEFERRED_MODULES for t in _targets(module, inner)):
                        continue
                    packages = {t.split(".")[0] for t in _targets(module, inner)}
                    if packages <= (CORE - LAZY_CORE) | set(sys.stdlib_module_names):
                        unjustified.append(f"{FILES[module].relative_to(ROOT)}:{inner.lineno}: {ast.unparse(inner)}")
    assert not unjustified, ("function-local imports of the standard library or of fast core dependencies "
                             "(move them to the top):\n" + "\n".join(unjustified))


@pytest.mark.parametrize("package", PACKAGES)
def test_no_module_getattr_shims_in_the_statistics_package(package):
    # module __getattr__ is allowed only where it defers an optional extra (kintsugi_sim.wrappers: rsl-rl)
    allowed = {"kintsugi_sim.wrappers"}
    shims = [m for m in FILES if m.startswith(package) and m not in allowed
             and any(isinstance(n, ast.FunctionDef) and n.name == "__getattr__" for n in _tree(m).body)]
    assert not shims


def test_importing_the_statistics_package_leaves_the_deferred_modules_unloaded():
    # every report page imports kintsugi_stats; a deferred module loaded here would print into the pages
    code = f"import sys, kintsugi_stats; print(sorted(m for m in sys.modules if m in {sorted(DEFERRED_MODULES)!r}))"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == "[]"
