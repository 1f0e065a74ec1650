"""Build the HTML reports in ``reports/`` from the jupytext notebooks in ``analyses/``.

The pipeline per notebook is jupytext (percent-format ``.py`` → notebook) → nbclient (execute in a
fresh kernel of *this* interpreter) → nbconvert (HTML, figures embedded as PNG data URIs).

Contract with the notebooks
---------------------------
* The first code cell of every notebook assigns ``REQUIRES = [...]``: the file names (relative to the
  data folder) of the tables it reads.  ``REQUIRES = []`` declares a notebook that needs no table.  A
  notebook whose required table is absent is not executed; its page says so and the index marks it
  *skipped*.
* The data folder reaches the kernel through the environment variable ``KINTSUGI_DATA_DIR``
  (:data:`DATA_DIR_ENV`, an absolute path).  Notebooks read it with
  ``Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))`` so that they also run by hand from
  ``analyses/``.
* The first markdown cell starts with a ``# Title`` line; the next paragraph states the question.

The builder injects, below the title of every page, the package version and the sha256 of every file in
the data folder.  Pages carry no timestamps, kernels run with ``PYTHONHASHSEED=0``, and notebooks seed
their own randomness, so rebuilding from the same data gives the same pages.

Pages are written to a staging folder next to ``out`` and moved into place only when every notebook
succeeded, so a failing build never leaves a half-updated report behind.
"""

from __future__ import annotations

import ast
import asyncio
import hashlib
import html
import os
import platform
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version as _dist_version
from pathlib import Path
from typing import Iterable, Literal, Sequence

DATA_DIR_ENV = "KINTSUGI_DATA_DIR"
"""Environment variable through which the kernel learns the (absolute) data folder."""

REQUIRES_VARIABLE = "REQUIRES"
"""Name of the list, assigned in a notebook's first code cell, of the tables it needs."""

GENERATOR_MARK = '<meta name="generator" content="kintsugi report build">'
"""Marker in every page the builder writes; only files carrying it are replaced on a rebuild."""

INDEX_PAGE = "index.html"

_LIBRARIES_SHOWN = ("numpy", "scipy", "pandas", "pyarrow", "statsmodels", "matplotlib", "nbclient")


# ----------------------------------------------------------------------------------------------------
# Result objects and errors
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NotebookSpec:
    """One analysis notebook as the builder sees it before running it.

    Attributes
    ----------
    source : Path
        The jupytext percent-format ``.py`` file.
    name : str
        File stem, e.g. ``"01_recoverability_curves"``; the page is ``<name>.html``.
    title : str
        Text of the first ``# `` heading of the first markdown cell.
    question : str
        The first paragraph after the title (plain text, for the index).
    requires : tuple of str
        Data-folder-relative file names the notebook reads (its ``REQUIRES`` list).
    """

    source: Path
    name: str
    title: str
    question: str
    requires: tuple[str, ...]

    @property
    def page(self) -> str:
        """File name of the HTML page this notebook renders to."""
        return f"{self.name}.html"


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
    """

    relative_path: str
    sha256: str
    size_bytes: int
    rows: int | None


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
    """Summary of a successful ``build_reports`` call.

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
        import pandas as pd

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


class NotebookSpecError(ValueError):
    """A notebook does not follow the builder's contract (title, ``REQUIRES`` list)."""


@dataclass
class NotebookExecutionError(RuntimeError):
    """A notebook cell raised, timed out, or the kernel died.

    Attributes
    ----------
    notebook : Path
        The ``.py`` source of the notebook.
    cell_index : int or None
        Zero-based index of the failing cell among all cells (``None`` when the kernel died before a cell
        could be blamed).
    code_cell_number : int or None
        One-based number of the failing cell among code cells.
    source_line : int or None
        One-based line of the cell's ``# %%`` marker in the ``.py`` file, when it can be located.
    cell_source : str
        Source of the failing cell.
    ename, evalue : str
        Exception name and message raised in the kernel.
    traceback : str
        Kernel traceback text (ANSI colour codes stripped).
    """

    notebook: Path
    cell_index: int | None
    code_cell_number: int | None
    source_line: int | None
    cell_source: str
    ename: str
    evalue: str
    traceback: str = field(repr=False, default="")

    def __post_init__(self) -> None:
        super().__init__(str(self))

    def __str__(self) -> str:
        if self.cell_index is None:
            where = "kernel start"
        else:
            where = f"code cell {self.code_cell_number} (cell index {self.cell_index}"
            where += f", line {self.source_line})" if self.source_line else ")"
        src = "\n".join("    " + line for line in self.cell_source.strip().splitlines()[:12])
        return (
            f"notebook {self.notebook} failed at {where}: {self.ename}: {self.evalue}\n"
            f"  cell source:\n{src}\n"
            f"  traceback:\n{self.traceback}"
        )


class ReportBuildError(RuntimeError):
    """One or more notebooks failed; ``failures`` holds a :class:`NotebookExecutionError` for each."""

    def __init__(self, failures: Sequence[NotebookExecutionError]):
        self.failures = tuple(failures)
        names = ", ".join(f.notebook.name for f in self.failures)
        body = "\n\n".join(str(f) for f in self.failures)
        super().__init__(f"{len(self.failures)} notebook(s) failed: {names}\n\n{body}")


# ----------------------------------------------------------------------------------------------------
# Discovery and provenance
# ----------------------------------------------------------------------------------------------------


def default_analyses_dir() -> Path:
    """``./analyses`` when it exists, else the ``analyses/`` folder beside the installed package.

    Returns
    -------
    Path
    """
    here = Path.cwd() / "analyses"
    if here.is_dir():
        return here
    return Path(__file__).resolve().parent.parent / "analyses"


def _read_jupytext(path: Path):
    import jupytext

    nb = jupytext.read(path, fmt="py:percent")
    for index, cell in enumerate(nb.cells):
        cell.id = f"cell-{index}"  # jupytext draws random ids; fixed ids keep rebuilt pages identical
    return nb


def _first_heading_and_question(markdown: str) -> tuple[str | None, str]:
    lines = markdown.strip().splitlines()
    title = None
    rest: list[str] = []
    for i, line in enumerate(lines):
        if line.startswith("# "):
            title = line[2:].strip()
            rest = lines[i + 1 :]
            break
    paragraph: list[str] = []
    for line in rest:
        if not line.strip():
            if paragraph:
                break
            continue
        paragraph.append(line.strip())
    return title, " ".join(paragraph)


def _requires_from_code(source: str, path: Path) -> tuple[str, ...]:
    try:
        module = ast.parse(source)
    except SyntaxError as err:
        raise NotebookSpecError(f"{path}: first code cell is not valid Python: {err}") from err
    for node in module.body:
        if (
            isinstance(node, ast.Assign)
            and len(node.targets) == 1
            and isinstance(node.targets[0], ast.Name)
            and node.targets[0].id == REQUIRES_VARIABLE
        ):
            try:
                value = ast.literal_eval(node.value)
            except ValueError as err:
                raise NotebookSpecError(
                    f"{path}: {REQUIRES_VARIABLE} must be a literal list of file names"
                ) from err
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                raise NotebookSpecError(f"{path}: {REQUIRES_VARIABLE} must be a list of strings, got {value!r}")
            for name in value:
                if Path(name).is_absolute() or ".." in Path(name).parts:
                    raise NotebookSpecError(
                        f"{path}: {REQUIRES_VARIABLE} entry {name!r} must be relative to the data folder"
                    )
            return tuple(value)
    raise NotebookSpecError(
        f"{path}: the first code cell must assign {REQUIRES_VARIABLE} = [...] "
        "(the data tables the notebook reads; [] for none)"
    )


def load_notebook_spec(path: str | os.PathLike) -> NotebookSpec:
    """Read a jupytext notebook's title, question and ``REQUIRES`` list without running it.

    Parameters
    ----------
    path : path-like
        A percent-format ``.py`` notebook.

    Returns
    -------
    NotebookSpec

    Raises
    ------
    NotebookSpecError
        No ``# Title`` in the first markdown cell, or no literal ``REQUIRES`` list in the first code cell.
    """
    path = Path(path)
    nb = _read_jupytext(path)
    markdown = next((c.source for c in nb.cells if c.cell_type == "markdown"), None)
    code = next((c.source for c in nb.cells if c.cell_type == "code"), None)
    if markdown is None:
        raise NotebookSpecError(f"{path}: no markdown cell; the first one must start with '# Title'")
    title, question = _first_heading_and_question(markdown)
    if title is None:
        raise NotebookSpecError(f"{path}: the first markdown cell has no '# Title' line")
    if code is None:
        raise NotebookSpecError(f"{path}: no code cell; the first one must assign {REQUIRES_VARIABLE}")
    return NotebookSpec(
        source=path,
        name=path.stem,
        title=title,
        question=question,
        requires=_requires_from_code(code, path),
    )


def discover_notebooks(analyses_dir: str | os.PathLike) -> list[NotebookSpec]:
    """All ``*.py`` notebooks of ``analyses_dir`` (not starting with ``_``), sorted by file name.

    Parameters
    ----------
    analyses_dir : path-like

    Returns
    -------
    list of NotebookSpec

    Raises
    ------
    FileNotFoundError
        The folder does not exist or holds no notebook.
    """
    analyses_dir = Path(analyses_dir)
    if not analyses_dir.is_dir():
        raise FileNotFoundError(f"analyses folder {analyses_dir} does not exist")
    paths = sorted(p for p in analyses_dir.glob("*.py") if not p.name.startswith("_"))
    if not paths:
        raise FileNotFoundError(f"analyses folder {analyses_dir} holds no *.py notebook")
    return [load_notebook_spec(p) for p in paths]


def hash_data_files(data_dir: str | os.PathLike) -> list[DataFile]:
    """sha256, size and (for parquet) row count of every non-hidden file under ``data_dir``.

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
    files = []
    for path in sorted(data_dir.rglob("*")):
        rel = path.relative_to(data_dir)
        if not path.is_file() or any(part.startswith(".") for part in rel.parts):
            continue
        digest = hashlib.sha256()
        with path.open("rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
        rows = None
        if path.suffix == ".parquet":
            import pyarrow.parquet as pq

            rows = pq.ParquetFile(path).metadata.num_rows
        files.append(DataFile(rel.as_posix(), digest.hexdigest(), path.stat().st_size, rows))
    return files


def package_version() -> str:
    """Installed version of the ``kintsugi`` distribution (``"0.0.0+unknown"`` from a bare source tree)."""
    try:
        return _dist_version("kintsugi")
    except PackageNotFoundError:  # pragma: no cover
        return "0.0.0+unknown"


def _library_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for lib in _LIBRARIES_SHOWN:
        try:
            out[lib] = _dist_version(lib)
        except PackageNotFoundError:
            out[lib] = "absent"
    return out


def _provenance_markdown(
    spec: NotebookSpec, data_label: str, data_files: Sequence[DataFile], version: str
) -> str:
    lines = [
        f"[← all reports]({INDEX_PAGE}) · built by **kintsugi {version}** from data folder "
        f"`{data_label}` · source `analyses/{spec.source.name}`",
        "",
        "| data file | rows | bytes | sha256 | read here |",
        "|:--|--:|--:|:--|:--:|",
    ]
    for f in data_files:
        used = "yes" if f.relative_path in spec.requires else ""
        rows = "" if f.rows is None else str(f.rows)
        lines.append(f"| `{f.relative_path}` | {rows} | {f.size_bytes} | `{f.sha256}` | {used} |")
    if not data_files:
        lines.append("| *(data folder empty)* | | | | |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------
# Execution and rendering
# ----------------------------------------------------------------------------------------------------


def _kernel_manager_class():
    """An nbclient kernel manager whose kernel is ``sys.executable -m ipykernel_launcher``.

    The ``python3`` kernelspec that the ipykernel wheel installs runs whatever ``python`` is first on
    PATH; pinning the current interpreter makes ``.venv/bin/kintsugi report build`` work without an
    activated venv and without a separate ``ipykernel install`` step.
    """
    from jupyter_client.kernelspec import KernelSpec
    from jupyter_client.manager import AsyncKernelManager

    class ThisInterpreterKernelManager(AsyncKernelManager):
        @property
        def kernel_spec(self):  # noqa: D401 - property
            if self._kernel_spec is None:
                self._kernel_spec = KernelSpec(
                    argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                    display_name=f"Python {platform.python_version()} ({sys.executable})",
                    language="python",
                    resource_dir="",
                )
            return self._kernel_spec

    return ThisInterpreterKernelManager


def _kernel_env(data_dir: Path) -> dict[str, str]:
    env = os.environ.copy()
    env[DATA_DIR_ENV] = str(data_dir.resolve())
    env["PYTHONHASHSEED"] = "0"
    # The inline backend embeds figures; an inherited MPLBACKEND=Agg (pytest, CI) would swallow them.
    env["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    return env


def _strip_ansi(text: str) -> str:
    import re

    return re.sub(r"\x1b\[[0-9;]*m", "", text)


def _cell_line(source: Path, cell_index: int | None, n_cells: int) -> int | None:
    if cell_index is None:
        return None
    lines = source.read_text(encoding="utf-8").splitlines()
    markers = [i + 1 for i, line in enumerate(lines) if line.startswith("# %%")]
    return markers[cell_index] if len(markers) == n_cells else None


def _failure_from_notebook(nb, source: Path, err: BaseException) -> NotebookExecutionError:
    code_number = 0
    for index, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        code_number += 1
        for output in cell.get("outputs", []):
            if output.get("output_type") == "error":
                return NotebookExecutionError(
                    notebook=source,
                    cell_index=index,
                    code_cell_number=code_number,
                    source_line=_cell_line(source, index, len(nb.cells)),
                    cell_source=cell.source,
                    ename=output.get("ename", type(err).__name__),
                    evalue=output.get("evalue", str(err)),
                    traceback=_strip_ansi("\n".join(output.get("traceback", []))),
                )
    # Timeouts and dead kernels leave no error output; blame the last cell that started running.
    started = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" and "execution" in c.metadata]
    index = started[-1] if started else None
    return NotebookExecutionError(
        notebook=source,
        cell_index=index,
        code_cell_number=(
            None if index is None else sum(c.cell_type == "code" for c in nb.cells[: index + 1])
        ),
        source_line=_cell_line(source, index, len(nb.cells)),
        cell_source="" if index is None else nb.cells[index].source,
        ename=type(err).__name__,
        evalue=_strip_ansi(str(err)).strip().splitlines()[-1] if str(err).strip() else "",
        traceback=_strip_ansi(str(err)),
    )


async def _execute_async(spec: NotebookSpec, data_dir: Path, timeout_s: float):
    import nbformat
    from nbclient import NotebookClient

    nb = _read_jupytext(spec.source)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    client = NotebookClient(
        nb,
        timeout=timeout_s,
        kernel_name="python3",
        kernel_manager_class=_kernel_manager_class(),
        allow_errors=False,
        record_timing=False,
        resources={"metadata": {"path": str(spec.source.parent.resolve())}},
    )
    try:
        await client.async_execute(env=_kernel_env(data_dir), cwd=str(spec.source.parent.resolve()))
    except Exception as err:  # CellExecutionError, CellTimeoutError, DeadKernelError, ...
        raise _failure_from_notebook(nb, spec.source, err) from err
    nbformat.validate(nb)
    return nb


def execute_notebook(spec: NotebookSpec, data_dir: str | os.PathLike, timeout_s: float = 600.0):
    """Run one notebook in a fresh kernel against ``data_dir``.

    Parameters
    ----------
    spec : NotebookSpec
    data_dir : path-like
        Exported to the kernel as ``KINTSUGI_DATA_DIR`` (absolute).
    timeout_s : float
        Per-cell time limit, in seconds.

    Returns
    -------
    nbformat.NotebookNode
        The executed notebook with outputs.

    Raises
    ------
    NotebookExecutionError
        Naming the notebook and the cell that broke.
    """
    return asyncio.run(_execute_async(spec, Path(data_dir), timeout_s))


def render_html(nb, title: str, show_code: bool = False) -> str:
    """Render an executed notebook to a standalone HTML page (figures embedded as PNG data URIs).

    Parameters
    ----------
    nb : nbformat.NotebookNode
    title : str
        The page's ``<title>``.
    show_code : bool
        Include code cells' sources; by default pages show prose and outputs only (each page links
        its ``analyses/`` source).

    Returns
    -------
    str
        HTML text carrying :data:`GENERATOR_MARK`.
    """
    from nbconvert import HTMLExporter

    exporter = HTMLExporter(template_name="lab")
    exporter.exclude_input = not show_code
    exporter.exclude_input_prompt = True
    exporter.exclude_output_prompt = True
    body, _ = exporter.from_notebook_node(nb, resources={"metadata": {"name": title}})
    body = body.replace("<head>", "<head>\n" + GENERATOR_MARK + "\n" + _PAGE_CSS, 1)
    return body


# Wider content column, readable tables, scalable figures.
_PAGE_CSS = """<style>
  .jp-Notebook { max-width: 1100px; margin: 0 auto; }
  .jp-RenderedHTMLCommon table { font-size: 0.85em; }
  .jp-RenderedHTMLCommon td, .jp-RenderedHTMLCommon th { padding: 2px 8px; }
  .jp-RenderedHTMLCommon code { font-size: 0.8em; word-break: break-all; }
  .jp-RenderedImage img { max-width: 100%; height: auto; }
</style>"""


_SIMPLE_CSS = """<style>
  body { font-family: -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif; max-width: 1100px;
         margin: 2em auto; padding: 0 1em; color: #222; line-height: 1.45; }
  table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
  th, td { border-bottom: 1px solid #ddd; padding: 4px 10px; text-align: left; vertical-align: top; }
  th { background: #f3f3f3; }
  code { font-size: 0.85em; }
  td code { white-space: nowrap; }
  .skipped { color: #a15c00; font-weight: 600; }
  .built { color: #1b7a1b; font-weight: 600; }
  .note { background: #fff6e5; border-left: 4px solid #e0a030; padding: 0.6em 1em; }
</style>"""


def _inline_code(text: str) -> str:
    """Escape ``text`` for HTML, turning markdown `code` spans into <code> elements."""
    import re

    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


def _page_shell(title: str, body: str) -> str:
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n"
        f"{GENERATOR_MARK}\n<meta charset=\"utf-8\">\n<title>{html.escape(title)}</title>\n{_SIMPLE_CSS}\n"
        f"</head>\n<body>\n{body}\n</body>\n</html>\n"
    )


def _data_table_html(data_files: Sequence[DataFile], used: Iterable[str] = ()) -> str:
    used = set(used)
    rows = []
    for f in data_files:
        rows.append(
            f"<tr><td><code>{html.escape(f.relative_path)}</code></td>"
            f"<td>{'' if f.rows is None else f.rows}</td><td>{f.size_bytes}</td>"
            f"<td><code>{f.sha256}</code></td></tr>"
        )
    if not rows:
        rows.append('<tr><td colspan="4"><em>data folder empty</em></td></tr>')
    return (
        "<table><tr><th>data file</th><th>rows</th><th>bytes</th><th>sha256</th></tr>\n"
        + "\n".join(rows)
        + "</table>"
    )


def _skipped_page(spec: NotebookSpec, missing: Sequence[str], data_label: str,
                  data_files: Sequence[DataFile], version: str) -> str:
    miss = ", ".join(f"<code>{html.escape(m)}</code>" for m in missing)
    body = (
        f'<p><a href="{INDEX_PAGE}">← all reports</a> · built by <strong>kintsugi {version}</strong> '
        f"from data folder <code>{html.escape(data_label)}</code> · source "
        f"<code>analyses/{html.escape(spec.source.name)}</code></p>\n"
        f"<h1>{html.escape(spec.title)}</h1>\n<p>{_inline_code(spec.question)}</p>\n"
        f'<p class="note"><span class="skipped">Skipped:</span> this analysis needs {miss}, '
        f"which the data folder does not hold. Add the table and rebuild with "
        f"<code>kintsugi report build</code>.</p>\n<h2>Data folder</h2>\n{_data_table_html(data_files)}"
    )
    return _page_shell(spec.title, body)


def _index_page(pages: Sequence[PageResult], data_label: str, data_files: Sequence[DataFile],
                version: str) -> str:
    rows = []
    for p in pages:
        spec = p.notebook
        if p.status == "built":
            status = '<span class="built">built</span>'
        else:
            missing = "<br>".join(f"<code>{html.escape(m)}</code>" for m in p.missing)
            status = f'<span class="skipped">skipped</span> — {missing} absent'
        inputs = "<br>".join(f"<code>{html.escape(r)}</code>" for r in spec.requires) or "none"
        rows.append(
            f'<tr><td><a href="{spec.page}">{html.escape(spec.title)}</a></td>'
            f"<td>{_inline_code(spec.question)}</td><td>{inputs}</td><td>{status}</td></tr>"
        )
    libs = " · ".join(f"{k} {v}" for k, v in _library_versions().items())
    body = (
        "<h1>Kintsugi reports</h1>\n"
        f"<p>Built by <strong>kintsugi {version}</strong> with <code>kintsugi report build</code> from the "
        f"data folder <code>{html.escape(data_label)}</code>. Each page is an executed notebook from "
        "<code>analyses/</code>; paper values (Isaac Lab) appear beside ours where the paper reports one, "
        "labelled as such.</p>\n"
        f"<p><small>{html.escape(libs)}</small></p>\n"
        "<h2>Analyses</h2>\n<table><tr><th>page</th><th>question</th><th>input tables</th><th>status</th></tr>\n"
        + "\n".join(rows)
        + "</table>\n<h2>Data folder</h2>\n"
        + _data_table_html(data_files)
    )
    return _page_shell("Kintsugi reports", body)


# ----------------------------------------------------------------------------------------------------
# The build
# ----------------------------------------------------------------------------------------------------


async def _run_all(specs: Sequence[NotebookSpec], data_dir: Path, jobs: int, timeout_s: float):
    gate = asyncio.Semaphore(jobs)

    async def one(spec: NotebookSpec):
        async with gate:
            start = time.perf_counter()
            try:
                nb = await _execute_async(spec, data_dir, timeout_s)
            except NotebookExecutionError as err:
                return spec, err, time.perf_counter() - start
            return spec, nb, time.perf_counter() - start

    return await asyncio.gather(*(one(s) for s in specs))


def _replace_pages(staging: Path, out_dir: Path, remove_stale: bool) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("*.html") if remove_stale else ():
        try:
            head = old.read_text(encoding="utf-8", errors="replace")[:4096]
        except OSError:
            continue
        if GENERATOR_MARK in head:
            old.unlink()
    for new in sorted(staging.iterdir()):
        shutil.move(str(new), str(out_dir / new.name))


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
) -> ReportBuild:
    """Execute every analysis notebook against ``data_dir`` and write HTML pages plus an index.

    Parameters
    ----------
    data_dir : path-like
        Folder with the tables (parquet).  Its files' sha256 appear on every page.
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
    """
    start = time.perf_counter()
    data_dir = Path(data_dir)
    out_dir = Path(out_dir)
    label = str(data_dir) if data_label is None else data_label
    data_files = hash_data_files(data_dir)
    specs = discover_notebooks(analyses_dir if analyses_dir is not None else default_analyses_dir())
    if only:
        specs = [s for s in specs if any(s.name.startswith(prefix) for prefix in only)]
        if not specs:
            raise FileNotFoundError(f"no notebook name starts with any of {list(only)}")
    version = package_version()
    jobs = max(1, jobs if jobs is not None else min(4, os.cpu_count() or 1))

    runnable, skipped = [], {}
    for spec in specs:
        missing = tuple(r for r in spec.requires if not (data_dir / r).is_file())
        if missing:
            skipped[spec.name] = missing
        else:
            runnable.append(spec)

    outcomes = asyncio.run(_run_all(runnable, data_dir, jobs, timeout_s))
    failures = [result for _, result, _ in outcomes if isinstance(result, NotebookExecutionError)]
    if failures:
        raise ReportBuildError(failures)
    executed = {spec.name: (nb, seconds) for spec, nb, seconds in outcomes}

    import nbformat

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.staging-", dir=out_dir.parent))
    pages: list[PageResult] = []
    try:
        for spec in specs:
            if spec.name in skipped:
                text = _skipped_page(spec, skipped[spec.name], label, data_files, version)
                pages.append(PageResult(spec, "skipped", skipped[spec.name]))
            else:
                nb, seconds = executed[spec.name]
                provenance = nbformat.v4.new_markdown_cell(
                    _provenance_markdown(spec, label, data_files, version)
                )
                provenance.id = "kintsugi-provenance"
                first_md = next((i for i, c in enumerate(nb.cells) if c.cell_type == "markdown"), -1)
                nb.cells.insert(first_md + 1, provenance)
                text = render_html(nb, spec.title, show_code=show_code)
                pages.append(PageResult(spec, "built", (), seconds))
            (staging / spec.page).write_text(text, encoding="utf-8")
        (staging / INDEX_PAGE).write_text(
            _index_page(pages, label, data_files, version), encoding="utf-8"
        )
        _replace_pages(staging, out_dir, remove_stale=not only)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return ReportBuild(out_dir, tuple(pages), tuple(data_files), version, time.perf_counter() - start)
