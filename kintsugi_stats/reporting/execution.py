"""Execution: run notebooks in fresh kernels of *this* interpreter with nbclient.

Kernels talk to the builder over ZeroMQ ``ipc`` sockets (Unix domain sockets in a private temporary
folder) rather than TCP, so nothing listens on the network and ipykernel has no reason to warn about an
unencrypted TCP transport.

The outputs a kernel sends depend on timing: ipykernel flushes ``print`` output every few tenths of a
second, so two prints arrive as one stream message or as two.  :func:`normalize_outputs` makes the
collected outputs a function of the printed text alone (adjacent streams of one name merged, empty outputs
dropped), so that a rebuild from the same data gives the same pages byte for byte.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from kintsugi_stats.reporting.notebooks import DATA_DIR_ENV, NotebookSpec, read_notebook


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


@dataclass(frozen=True)
class ExecutedNotebook:
    """A notebook after a successful run.

    Attributes
    ----------
    spec : NotebookSpec
    notebook : nbformat.NotebookNode
        The notebook with its outputs.
    seconds : float
        Wall-clock execution time, in seconds.
    """

    spec: NotebookSpec
    notebook: object
    seconds: float


@contextmanager
def ipc_socket_folder() -> Iterator[Path]:
    """A private temporary folder for the kernels' Unix sockets, removed afterwards.

    Short on purpose: a Unix socket path must stay under ~100 characters.
    """
    base = "/tmp" if os.path.isdir("/tmp") else None
    with tempfile.TemporaryDirectory(prefix="ks-", dir=base) as folder:
        yield Path(folder)


#: Environment of every kernel: single-threaded BLAS / OpenMP, so page numbers are reproducible anywhere.
SINGLE_THREADED_MATH = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def kernel_manager_class(socket_folder: Path):
    """An nbclient kernel manager running ``sys.executable -m ipykernel_launcher`` over ipc sockets.

    The ``python3`` kernelspec that the ipykernel wheel installs runs whatever ``python`` is first on
    PATH; pinning the current interpreter makes ``.venv/bin/kintsugi report build`` work without an
    activated venv and without a separate ``ipykernel install`` step.

    Parameters
    ----------
    socket_folder : Path
        Folder for the sockets; every kernel gets its own socket prefix inside it, so concurrent kernels
        never pick the same socket files.

    Returns
    -------
    type
        A subclass of :class:`jupyter_client.manager.AsyncKernelManager`.
    """
    from jupyter_client.kernelspec import KernelSpec
    from jupyter_client.manager import AsyncKernelManager

    counter = itertools.count()

    class ThisInterpreterIpcKernelManager(AsyncKernelManager):
        def __init__(self, **kwargs):
            kwargs.setdefault("transport", "ipc")
            kwargs.setdefault("ip", str(socket_folder / f"kernel{next(counter)}"))
            super().__init__(**kwargs)

        @property
        def kernel_spec(self):  # noqa: D401 - property
            if self._kernel_spec is None:
                self._kernel_spec = KernelSpec(
                    argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                    display_name=f"Python {platform.python_version()} ({sys.executable})",
                    language="python",
                    resource_dir="",
                    # One BLAS thread: multi-threaded reductions (and so an optimizer's last digits, e.g. the
                    # logit mixed model of page 12) would depend on the machine's cores and the load.
                    env=dict(SINGLE_THREADED_MATH),
                )
            return self._kernel_spec

    return ThisInterpreterIpcKernelManager


def kernel_environment(data_dir: Path) -> dict[str, str]:
    """The kernel's environment: ours plus the data folder, a fixed hash seed and the inline backend."""
    env = os.environ.copy()
    env[DATA_DIR_ENV] = str(data_dir.resolve())
    env["PYTHONHASHSEED"] = "0"
    # The inline backend embeds figures; an inherited MPLBACKEND=Agg (pytest, CI) would swallow them.
    env["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    # debugpy (imported by ipykernel) prints a "frozen modules" note on stderr without this.
    env["PYDEVD_DISABLE_FILE_VALIDATION"] = "1"
    return env


def warm_font_cache(data_dir: Path) -> None:
    """Build matplotlib's font cache once, in a throwaway interpreter with the kernels' environment.

    Under a home where matplotlib has never run (a fresh machine, CI) the first import builds the cache and,
    if that takes more than a few seconds (a loaded machine), warns "Matplotlib is building the font cache"
    on stderr.  Inside a kernel that warning would become an output of the first figure cell, so a page's
    bytes would depend on the machine's history and load; built here first, every kernel finds the cache.

    Parameters
    ----------
    data_dir : pathlib.Path
        The data folder the kernels will get (only to form the same environment).

    Raises
    ------
    RuntimeError
        The interpreter could not import matplotlib; the message holds its stderr.
    """
    proc = subprocess.run([sys.executable, "-c", "import matplotlib.font_manager"], env=kernel_environment(data_dir),
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"building matplotlib's font cache failed: {proc.stderr.strip()}")


def _stream_text(output) -> str:
    text = output.get("text", "")
    return "".join(text) if isinstance(text, list) else str(text)  # nbformat allows a list of lines


def _is_empty_output(output) -> bool:
    kind = output.get("output_type")
    if kind == "stream":
        return not _stream_text(output).strip()
    if kind in ("display_data", "execute_result"):
        return not output.get("data")
    return False


def normalize_outputs(nb):
    """Make each code cell's outputs independent of the kernel's flush timing (in place).

    Adjacent ``stream`` outputs of the same name (stdout, stderr) become one, as a notebook front end shows
    them; then streams holding only whitespace and display outputs without data are dropped (an empty box
    on a page).  Streams separated by a figure or a table stay apart, in order.

    Parameters
    ----------
    nb : nbformat.NotebookNode
        An executed notebook.

    Returns
    -------
    nbformat.NotebookNode
        ``nb`` itself.
    """
    for cell in nb.cells:
        if cell.get("cell_type") != "code" or not cell.get("outputs"):
            continue
        merged = []
        for output in cell.outputs:
            previous = merged[-1] if merged else None
            if (output.get("output_type") == "stream" and previous is not None
                    and previous.get("output_type") == "stream" and previous.get("name") == output.get("name")):
                previous["text"] = _stream_text(previous) + _stream_text(output)
            else:
                merged.append(output)
        cell.outputs = [output for output in merged if not _is_empty_output(output)]
    return nb


def _strip_ansi(text: str) -> str:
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


async def execute_notebook_async(
    spec: NotebookSpec, data_dir: Path, timeout_s: float, manager_class
) -> ExecutedNotebook:
    """Run one notebook in a fresh kernel (coroutine form of :func:`execute_notebook`)."""
    import nbformat
    from nbclient import NotebookClient

    start = time.perf_counter()
    nb = read_notebook(spec.source)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    client = NotebookClient(
        nb,
        timeout=timeout_s,
        kernel_name="python3",
        kernel_manager_class=manager_class,
        allow_errors=False,
        record_timing=False,
        resources={"metadata": {"path": str(spec.source.parent.resolve())}},
    )
    try:
        await client.async_execute(env=kernel_environment(data_dir), cwd=str(spec.source.parent.resolve()))
    except Exception as err:  # CellExecutionError, CellTimeoutError, DeadKernelError, ...
        raise _failure_from_notebook(nb, spec.source, err) from err
    normalize_outputs(nb)
    nbformat.validate(nb)
    return ExecutedNotebook(spec, nb, time.perf_counter() - start)


def execute_notebook(spec: NotebookSpec, data_dir: str | os.PathLike, timeout_s: float = 600.0) -> ExecutedNotebook:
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
    ExecutedNotebook

    Raises
    ------
    NotebookExecutionError
        Naming the notebook and the cell that broke.
    """
    with ipc_socket_folder() as sockets:
        return asyncio.run(
            execute_notebook_async(spec, Path(data_dir), timeout_s, kernel_manager_class(sockets))
        )


def execute_notebooks(
    specs: Sequence[NotebookSpec],
    data_dir: str | os.PathLike,
    *,
    jobs: int,
    timeout_s: float,
    on_done: Callable[[ExecutedNotebook | NotebookExecutionError], None] | None = None,
) -> list[ExecutedNotebook | NotebookExecutionError]:
    """Run notebooks, ``jobs`` at a time, each in its own kernel.

    Parameters
    ----------
    specs : sequence of NotebookSpec
    data_dir : path-like
    jobs : int
        Kernels running at once (>= 1).
    timeout_s : float
        Per-cell time limit, in seconds.
    on_done : callable, optional
        Called with each result as soon as its notebook finishes (for progress output).

    Returns
    -------
    list
        One :class:`ExecutedNotebook` or :class:`NotebookExecutionError` per spec, in ``specs`` order.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    data_dir = Path(data_dir)

    async def run_all(manager_class) -> list:
        gate = asyncio.Semaphore(jobs)

        async def one(spec: NotebookSpec) -> Awaitable:
            async with gate:
                try:
                    result = await execute_notebook_async(spec, data_dir, timeout_s, manager_class)
                except NotebookExecutionError as err:
                    result = err
            if on_done is not None:
                on_done(result)
            return result

        return await asyncio.gather(*(one(s) for s in specs))

    with ipc_socket_folder() as sockets:
        return asyncio.run(run_all(kernel_manager_class(sockets)))
