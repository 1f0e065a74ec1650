"""Rendering: executed notebooks to HTML pages with nbconvert, plus the skipped and index pages (Jinja2).

All three page kinds are self-contained: figures are PNG data URIs, styles are inlined, math is MathML
rendered here (:mod:`kintsugi_stats.reporting.mathml`), and no page loads a script or stylesheet from
anywhere.  Templates live in ``templates/``: ``kintsugi_page`` is an nbconvert template extending the
``lab`` template, ``site`` holds the builder's own pages.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from markupsafe import Markup
from nbconvert import HTMLExporter
from nbconvert.filters.markdown_mistune import markdown2html_mistune

from kintsugi_stats.reporting.mathml import MathMLPreprocessor, markdown_math_to_mathml
from kintsugi_stats.reporting.notebooks import NotebookSpec
from kintsugi_stats.reporting.provenance import DataFile, library_versions

TEMPLATES_DIR = Path(__file__).resolve().parent / "templates"
"""Folder of the builder's templates (package data)."""

NOTEBOOK_TEMPLATE = "kintsugi_page"
"""nbconvert template (a folder of :data:`TEMPLATES_DIR`) for executed notebooks."""

GENERATOR_MARK = '<meta content="kintsugi report build" name="generator"/>'
"""Marker in every page the builder writes; only files carrying it are replaced on a rebuild.

Spelled as nbconvert's HTML post-processing (BeautifulSoup) writes it, attributes sorted, so that the
notebook pages and the builder's own pages carry the identical string."""

GENERATOR_CONTENT = 'content="kintsugi report build"'
"""The part of :data:`GENERATOR_MARK` that also identifies pages of earlier builds (other attribute order)."""

INDEX_PAGE = "index.html"


@dataclass(frozen=True)
class PageContext:
    """What every page shows besides its own content.

    Attributes
    ----------
    data_label : str
        How the data folder is named on the pages (e.g. ``"data"``).
    data_files : tuple of DataFile
        The data folder's files with their hashes (table at the end of each page).
    package_version : str
        Installed ``kintsugi`` version.
    """

    data_label: str
    data_files: tuple[DataFile, ...]
    package_version: str


QUESTION_MAX_CHARS = 240
"""Longest question the index shows (characters of markdown source); longer ones are cut at a word."""

_CODE_SPAN = re.compile(r"`[^`]*`")


def _balanced(markdown: str) -> bool:
    """No code span or emphasis left open in ``markdown``."""
    outside_code = _CODE_SPAN.sub("", markdown)
    return markdown.count("`") % 2 == 0 and outside_code.count("**") % 2 == 0 and (
        outside_code.replace("**", "").count("*") % 2 == 0)


def short_question(paragraph: str, max_chars: int = QUESTION_MAX_CHARS) -> str:
    """The question a notebook's lead paragraph asks, short enough for one cell of the index.

    Parameters
    ----------
    paragraph : str
        The notebook's first paragraph (markdown), :attr:`NotebookSpec.question`.
    max_chars : int
        Longest result; a longer question is cut at a word boundary, outside code spans and emphasis,
        and ends with ``…``.

    Returns
    -------
    str
        Markdown: the paragraph up to its first question mark when it asks one, else its first sentence.
    """
    masked = _CODE_SPAN.sub(lambda m: "x" * len(m.group(0)), paragraph)  # no sentence ends inside code
    end = re.search(r"\?(?=\s|$)", masked) or re.search(r"[.!](?=\s+[A-Z(*`])", masked)
    text = paragraph[: end.end()] if end else paragraph
    if len(text) <= max_chars:
        return text
    words = text.split(" ")
    cut = ""
    for i in range(1, len(words)):
        candidate = " ".join(words[:i])
        if len(candidate) > max_chars - 2:
            break
        if _balanced(candidate):
            cut = candidate
    return (cut or text[: max_chars - 2]).rstrip(",;: ") + " …"


def _markdown_inline(markdown: str) -> Markup:
    """Markdown of one paragraph (emphasis, code spans, ``$`` math as MathML) as inline HTML."""
    rendered = markdown2html_mistune(markdown_math_to_mathml(markdown)).strip()
    if rendered.startswith("<p>") and rendered.endswith("</p>") and rendered.count("<p>") == 1:
        rendered = rendered[3:-4]
    return Markup(rendered)


def _index_question(paragraph: str) -> Markup:
    return _markdown_inline(short_question(paragraph))


def _stylesheet() -> Markup:
    return Markup((TEMPLATES_DIR / "kintsugi.css").read_text(encoding="utf-8"))


def _template_globals(context: PageContext) -> dict:
    return {
        "generator_mark": Markup(GENERATOR_MARK),
        "index_page": INDEX_PAGE,
        "data_label": context.data_label,
        "data_files": context.data_files,
        "version": context.package_version,
        "stylesheet": _stylesheet(),
    }


@lru_cache(maxsize=1)
def _site_environment():
    import jinja2

    env = jinja2.Environment(
        # the provenance macros are shared with the nbconvert template, whose folder holds them
        loader=jinja2.FileSystemLoader([str(TEMPLATES_DIR / "site"), str(TEMPLATES_DIR / NOTEBOOK_TEMPLATE)]),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["markdown_inline"] = _markdown_inline
    env.filters["index_question"] = _index_question
    return env


def render_notebook_page(nb, spec: NotebookSpec, context: PageContext, show_code: bool = False) -> str:
    """Render an executed notebook to a standalone HTML page.

    Parameters
    ----------
    nb : nbformat.NotebookNode
        The executed notebook (left unchanged).
    spec : NotebookSpec
    context : PageContext
    show_code : bool
        Include code cells' sources; by default pages show prose and outputs only (each page names its
        ``analyses/`` source).

    Returns
    -------
    str
        HTML text carrying :data:`GENERATOR_MARK`, with a header line (back link, version, data folder,
        source), the notebook's content, and the data folder's hashes collapsed at the end.

    Raises
    ------
    kintsugi_stats.reporting.mathml.MathRenderError
        A markdown formula cannot be converted to MathML.
    """
    exporter = HTMLExporter(template_name=NOTEBOOK_TEMPLATE, extra_template_basedirs=[str(TEMPLATES_DIR)])
    exporter.exclude_input = not show_code
    exporter.exclude_input_prompt = True
    exporter.exclude_output_prompt = True
    exporter.register_preprocessor(MathMLPreprocessor(), enabled=True)
    resources = {
        "metadata": {"name": spec.title},
        "kintsugi": {
            **_template_globals(context),
            "source": f"analyses/{spec.source.name}",
            "requires": spec.requires,
        },
    }
    body, _ = exporter.from_notebook_node(copy.deepcopy(nb), resources=resources)
    return body


def render_skipped_page(spec: NotebookSpec, missing: Sequence[str], context: PageContext) -> str:
    """The page of a notebook that was not run because tables it needs are absent.

    Parameters
    ----------
    spec : NotebookSpec
    missing : sequence of str
        The required data files that are absent.
    context : PageContext

    Returns
    -------
    str
    """
    template = _site_environment().get_template("skipped.html.j2")
    return template.render(spec=spec, missing=list(missing), source=f"analyses/{spec.source.name}",
                           **_template_globals(context))


def render_index_page(pages: Sequence, context: PageContext) -> str:
    """The index: one row per notebook (title, question, input tables, built / skipped).

    Parameters
    ----------
    pages : sequence of PageResult
        In notebook order.
    context : PageContext

    Returns
    -------
    str
    """
    template = _site_environment().get_template("index.html.j2")
    return template.render(pages=list(pages), libraries=library_versions(), **_template_globals(context))
