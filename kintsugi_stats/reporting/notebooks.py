"""Discovery: find the analysis notebooks and read each one's contract without running it.

Contract with the notebooks
---------------------------
* The first markdown cell starts with a ``# Title`` line; the next paragraph states the question.
* The first code cell assigns ``REQUIRES = [...]``: the file names (relative to the data folder) of the
  tables it reads.  ``REQUIRES = []`` declares a notebook that needs no table.  A notebook whose required
  table is absent is not executed; its page says so and the index marks it *skipped*.
* The data folder reaches the kernel through the environment variable ``KINTSUGI_DATA_DIR``
  (:data:`DATA_DIR_ENV`, an absolute path).  Notebooks read it with
  ``Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))`` so that they also run by hand from
  ``analyses/``.
"""

from __future__ import annotations

import ast
import os
from dataclasses import dataclass
from pathlib import Path

DATA_DIR_ENV = "KINTSUGI_DATA_DIR"
"""Environment variable through which the kernel learns the (absolute) data folder."""

REQUIRES_VARIABLE = "REQUIRES"
"""Name of the list, assigned in a notebook's first code cell, of the tables it needs."""


class NotebookSpecError(ValueError):
    """A notebook does not follow the builder's contract (title, ``REQUIRES`` list)."""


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
        The first paragraph after the title (plain text with markdown code spans, for the index).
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


def default_analyses_dir() -> Path:
    """``./analyses`` when it exists, else the ``analyses/`` folder of the source checkout.

    Returns
    -------
    Path
    """
    here = Path.cwd() / "analyses"
    if here.is_dir():
        return here
    return Path(__file__).resolve().parents[2] / "analyses"


def read_notebook(path: str | os.PathLike):
    """Read a percent-format ``.py`` notebook with jupytext, with stable cell ids.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    nbformat.NotebookNode
    """
    import jupytext

    nb = jupytext.read(Path(path), fmt="py:percent")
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
    nb = read_notebook(path)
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
    NotebookSpecError
        A notebook lacks its title or ``REQUIRES`` list.
    """
    analyses_dir = Path(analyses_dir)
    if not analyses_dir.is_dir():
        raise FileNotFoundError(f"analyses folder {analyses_dir} does not exist")
    paths = sorted(p for p in analyses_dir.glob("*.py") if not p.name.startswith("_"))
    if not paths:
        raise FileNotFoundError(f"analyses folder {analyses_dir} holds no *.py notebook")
    return [load_notebook_spec(p) for p in paths]
