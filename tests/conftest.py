"""Settings shared by the whole test run.

Two paths through the suite:

* ``python -m pytest -q`` — the fast default for development: tests marked ``slow`` (long simulations,
  policy training, Monte-Carlo checks, report builds) are deselected, and the header says how many.
* ``python -m pytest -q --full`` — every test; README command 2 and ``.ci/run`` use it.

Either path runs in parallel with pytest-xdist: ``python -m pytest -q -n auto``.

An explicit ``-m`` expression chooses for itself (``-m slow`` runs only the slow tests).

Every test that asks for a built set of report pages (:func:`fixture_reports`) is slow by construction: the
pages are built once per test run, from the seeded fixture tables of :mod:`fixtures_report`, and shared by
every test file that reads them.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ANALYSES = REPO / "analyses"


def _headless_rendering() -> None:
    """Render offscreen as the rendering commands do (:mod:`kintsugi_sim.gl_backend`), so a plain
    ``python -m pytest`` on a headless machine does not abort in GLFW at the first rendered test.

    Runs before any test imports MuJoCo's renderer; a ``MUJOCO_GL`` already set is kept, and a machine
    without a headless library leaves it unset (only its rendering tests then fail, with MuJoCo's error).
    """
    from kintsugi_sim.gl_backend import GlBackendError, choose_gl_backend

    try:
        backend = choose_gl_backend()
    except GlBackendError:
        return
    if backend is not None:
        os.environ.setdefault("MUJOCO_GL", backend)


_headless_rendering()

#: Fixtures that build report pages; a test asking for one of them is marked slow.
REPORT_BUILD_FIXTURES = ("fixture_reports",)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--full", action="store_true", default=False,
                     help="run every test, the ones marked slow included (README command 2 and CI do)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if any(name in getattr(item, "fixturenames", ()) for name in REPORT_BUILD_FIXTURES):
            item.add_marker(pytest.mark.slow)
    if config.getoption("--full") or config.getoption("markexpr"):
        return
    slow = [item for item in items if item.get_closest_marker("slow") is not None]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if item.get_closest_marker("slow") is None]


def pytest_report_header(config: pytest.Config) -> str:
    if config.getoption("--full"):
        return "full run: every test, slow ones included"
    if config.getoption("markexpr"):
        return f"tests chosen by -m {config.getoption('markexpr')!r}"
    return "fast path: tests marked slow are deselected (pass --full to run them too)"


def _build_fixture_reports(root: Path):
    from kintsugi_stats.reporting import build_reports

    from fixtures_report import write_fixture_data

    write_fixture_data(root / "data")
    return build_reports(root / "data", root / "reports", ANALYSES, jobs=2)


@pytest.fixture(scope="session")
def fixture_reports(tmp_path_factory: pytest.TempPathFactory):
    """Every analysis page built once from the fixture tables: ``(root, BuildResult)``.

    ``root / "data"`` holds the tables (:func:`fixtures_report.write_fixture_data`), ``root / "reports"``
    the pages. Tests must not modify either.

    Under pytest-xdist (``-n auto``) the first worker that asks builds the pages into the run's shared
    temporary folder while holding a file lock; the others wait for it and read the same build, so a
    parallel run still builds once.
    """
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        root = tmp_path_factory.mktemp("fixture_reports")
        return root, _build_fixture_reports(root)
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp().parent / "fixture_reports"
    finished = root.with_name("fixture_reports.pickle")
    with FileLock(str(root.with_name("fixture_reports.lock"))):
        if not finished.exists():
            root.mkdir(exist_ok=True)
            finished.write_bytes(pickle.dumps(_build_fixture_reports(root)))
        return root, pickle.loads(finished.read_bytes())
