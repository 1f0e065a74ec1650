"""The report builder: ``analyses/*.py`` (jupytext) → executed notebooks (nbclient) → HTML (nbconvert).

Not a pure function like the rest of :mod:`kintsugi_stats`: it starts kernels and writes files, so it
lives apart, one module per step:

* :mod:`~kintsugi_stats.reporting.notebooks` — discovery and the notebook contract (title, ``REQUIRES``);
* :mod:`~kintsugi_stats.reporting.provenance` — data-file hashes and versions shown on the pages;
* :mod:`~kintsugi_stats.reporting.execution` — kernels of this interpreter over ipc sockets;
* :mod:`~kintsugi_stats.reporting.mathml` — LaTeX in markdown → MathML (no script needed to show math);
* :mod:`~kintsugi_stats.reporting.rendering` — nbconvert / Jinja2 templates for pages and the index;
* :mod:`~kintsugi_stats.reporting.build` — :func:`build_reports`, staging and progress.
"""

from kintsugi_stats.reporting.build import PageResult, ReportBuild, ReportBuildError, build_reports
from kintsugi_stats.reporting.execution import ExecutedNotebook, NotebookExecutionError, execute_notebook
from kintsugi_stats.reporting.mathml import MathRenderError, latex_to_mathml, markdown_math_to_mathml
from kintsugi_stats.reporting.notebooks import (
    DATA_DIR_ENV,
    REQUIRES_VARIABLE,
    NotebookSpec,
    NotebookSpecError,
    default_analyses_dir,
    discover_notebooks,
    load_notebook_spec,
)
from kintsugi_stats.reporting.provenance import DataFile, hash_data_files, package_version
from kintsugi_stats.reporting.rendering import GENERATOR_MARK, INDEX_PAGE, PageContext

__all__ = [
    "DATA_DIR_ENV",
    "GENERATOR_MARK",
    "INDEX_PAGE",
    "REQUIRES_VARIABLE",
    "DataFile",
    "ExecutedNotebook",
    "MathRenderError",
    "NotebookExecutionError",
    "NotebookSpec",
    "NotebookSpecError",
    "PageContext",
    "PageResult",
    "ReportBuild",
    "ReportBuildError",
    "build_reports",
    "default_analyses_dir",
    "discover_notebooks",
    "execute_notebook",
    "hash_data_files",
    "latex_to_mathml",
    "load_notebook_spec",
    "markdown_math_to_mathml",
    "package_version",
]
