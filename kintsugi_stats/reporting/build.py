"""The build: discover, execute, render, and move the pages into place all at once.

Pages are written to a staging folder next to ``out`` and moved into place only when every notebook
succeeded, so a failing build never leaves a half-updated report behind.  Pages carry no timestamps,
kernels run with ``PYTHONHASHSEED=0``, and notebooks seed their own randomness, so rebuilding from the
same data gives the same pages.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pandas as pd

from kintsugi_stats.reporting.execution import (
    ExecutedNotebook,
    NotebookExecutionError,
    execute_notebooks,
    warm_font_cache,
)
from kintsugi_stats.reporting.notebooks import NotebookSpec, default_analyses_dir, discover_notebooks
from kintsugi_stats.reporting.provenance import DataFile, hash_data_files, package_version
from kintsugi_stats.reporting.rendering import (
    GENERATOR_CONTENT,
    INDEX_PAGE,
    PageContext,
    render_index_page,
    render_notebook_page,
    render_skipped_page,
)


@dataclass(frozen=True)
class PageResult:
    """Outcome of one notebook in a build.

    Attributes
    ----------
    notebook : NotebookSpec
    status : {"built", "skipped"}
        ``"skipped"`` when a required table is absent from the data folder.
    missing : tuple of str
        The required files that were absent (empty when built).
    seconds : float
        Wall-clock execution time of the notebook, in seconds (0 when skipped).  Printed by the CLI,
        never written into a page.
    """

    notebook: NotebookSpec
    status: Literal["built", "skipped"]
    missing: tuple[str, ...] = ()
    seconds: float = 0.0


@dataclass(frozen=True)
class ReportBuild:
    """Summary of a successful :func:`build_reports` call.

    Attributes
    ----------
    out_dir : Path
        Folder holding ``index.html`` and one page per notebook.
    pages : tuple of PageResult
        One entry per notebook, in notebook order.
    data_files : tuple of DataFile
        The data folder's files with their hashes, as shown on every page.
    package_version : str
        Installed ``kintsugi`` version.
    seconds : float
        Wall-clock time of the whole build, in seconds.
    """

    out_dir: Path
    pages: tuple[PageResult, ...]
    data_files: tuple[DataFile, ...]
    package_version: str
    seconds: float

    def to_frame(self):
        """Tidy table, one row per notebook: name, title, status, missing, seconds, page."""
        return pd.DataFrame(
            [
                {
                    "name": p.notebook.name,
                    "title": p.notebook.title,
                    "status": p.status,
                    "missing": ", ".join(p.missing),
                    "seconds": p.seconds,
                    "page": str(self.out_dir / p.notebook.page),
                }
                for p in self.pages
            ]
        )


class ReportBuildError(RuntimeError):
    """One or more notebooks failed; ``failures`` holds a :class:`NotebookExecutionError` for each."""

    def __init__(self, failures: Sequence[NotebookExecutionError]):
        self.failures = tuple(failures)
        names = ", ".join(f.notebook.name for f in self.failures)
        body = "\n\n".join(str(f) for f in self.failures)
        super().__init__(f"{len(self.failures)} notebook(s) failed: {names}\n\n{body}")


def _replace_pages(staging: Path, out_dir: Path, remove_stale: bool) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("*.html") if remove_stale else ():
        try:
            head = old.read_text(encoding="utf-8", errors="replace")[:4096]
        except OSError:
            continue
        if GENERATOR_CONTENT in head:
            old.unlink()
    for new in sorted(staging.iterdir()):
        shutil.move(str(new), str(out_dir / new.name))


class _Progress:
    """One line per finished page (name, status, seconds) and, on a terminal, a tqdm bar with ETA."""

    def __init__(self, total: int, enabled: bool):
        from tqdm.auto import tqdm  # tqdm.auto picks its front end when imported (see tests/test_module_imports.py)

        self._tqdm = tqdm
        # disable=None: the bar only on a terminal; CI logs get the plain lines alone
        self.bar = tqdm(total=total, desc="report build", unit="page", disable=None if enabled else True,
                        leave=False)
        self.enabled = enabled

    def line(self, text: str) -> None:
        if self.enabled:
            self._tqdm.write(text)

    def done(self, text: str) -> None:
        self.line(text)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def build_reports(
    data_dir: str | os.PathLike = "data",
    out_dir: str | os.PathLike = "reports",
    analyses_dir: str | os.PathLike | None = None,
    *,
    only: Sequence[str] | None = None,
    jobs: int | None = None,
    timeout_s: float = 600.0,
    data_label: str | None = None,
    show_code: bool = False,
    progress: bool = False,
) -> ReportBuild:
    """Execute every analysis notebook against ``data_dir`` and write HTML pages plus an index.

    Parameters
    ----------
    data_dir : path-like
        Folder with the tables (parquet).  Its files' sha256 appear at the end of every page.
    out_dir : path-like
        Destination; created if needed.  Pages from an earlier build (files carrying
        :data:`GENERATOR_MARK`) are replaced; other files are left alone.
    analyses_dir : path-like, optional
        Folder of jupytext notebooks; default :func:`default_analyses_dir`.
    only : sequence of str, optional
        Restrict the build to notebooks whose name starts with one of these prefixes (e.g. ``"01"``);
        for development: other pages already in ``out_dir`` are kept, and the index lists only these.
    jobs : int, optional
        Notebooks executed concurrently (one kernel each); default ``min(4, os.cpu_count())``.
    timeout_s : float
        Per-cell time limit, in seconds.
    data_label : str, optional
        How the data folder is named on the pages; default ``str(data_dir)`` as given.
    show_code : bool
        Show the notebooks' code cells on the pages (default: prose, tables and figures only).
    progress : bool
        Show a progress bar and one line per finished page (on stderr, through tqdm).

    Returns
    -------
    ReportBuild

    Raises
    ------
    FileNotFoundError
        ``data_dir`` or ``analyses_dir`` missing, or ``only`` matches no notebook.
    NotebookSpecError
        A notebook lacks its title or ``REQUIRES`` list.
    ReportBuildError
        One or more notebooks failed; each failure names the notebook and the cell.  ``out_dir`` is left
        untouched in that case.
    ValueError
        ``jobs`` < 1 or ``timeout_s`` <= 0.
    """
    start = time.perf_counter()
    if jobs is not None and jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    if not timeout_s > 0:
        raise ValueError(f"timeout_s must be > 0 seconds, got {timeout_s}")
    data_dir = Path(data_dir)
    out_dir = Path(out_dir)
    data_files = tuple(hash_data_files(data_dir))
    specs = discover_notebooks(analyses_dir if analyses_dir is not None else default_analyses_dir())
    if only:
        specs = [s for s in specs if any(s.name.startswith(prefix) for prefix in only)]
        if not specs:
            raise FileNotFoundError(f"no notebook name starts with any of {list(only)}")
    context = PageContext(str(data_dir) if data_label is None else data_label, data_files, package_version())
    jobs = jobs if jobs is not None else min(4, os.cpu_count() or 1)

    skipped = {}
    for spec in specs:
        missing = tuple(r for r in spec.requires if not (data_dir / r).is_file())
        if missing:
            skipped[spec.name] = missing
    runnable = [s for s in specs if s.name not in skipped]

    bar = _Progress(len(specs), progress)
    bar.line(f"running {len(runnable)} notebook(s), {jobs} at a time, against {data_dir}")
    for name, missing in skipped.items():
        bar.done(f"  skipped  {name + '.html':<40} missing {', '.join(missing)}")

    def report(result: ExecutedNotebook | NotebookExecutionError) -> None:
        if isinstance(result, NotebookExecutionError):
            bar.done(f"  FAILED   {result.notebook.stem + '.html':<40} {result.ename}: {result.evalue}")
        else:
            bar.done(f"  built    {result.spec.page:<40} {result.seconds:6.1f} s")

    if runnable:
        warm_font_cache(data_dir)
    try:
        outcomes = execute_notebooks(runnable, data_dir, jobs=jobs, timeout_s=timeout_s, on_done=report)
    finally:
        bar.close()
    failures = [r for r in outcomes if isinstance(r, NotebookExecutionError)]
    if failures:
        raise ReportBuildError(failures)
    executed = {r.spec.name: r for r in outcomes}

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.staging-", dir=out_dir.parent))
    pages: list[PageResult] = []
    try:
        for spec in specs:
            if spec.name in skipped:
                text = render_skipped_page(spec, skipped[spec.name], context)
                pages.append(PageResult(spec, "skipped", skipped[spec.name]))
            else:
                run = executed[spec.name]
                text = render_notebook_page(run.notebook, spec, context, show_code=show_code)
                pages.append(PageResult(spec, "built", (), run.seconds))
            (staging / spec.page).write_text(text, encoding="utf-8")
        (staging / INDEX_PAGE).write_text(render_index_page(pages, context), encoding="utf-8")
        _replace_pages(staging, out_dir, remove_stale=not only)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return ReportBuild(out_dir, tuple(pages), data_files, context.package_version, time.perf_counter() - start)
