"""Server-side math: LaTeX between ``$…$`` / ``$$…$$`` in markdown cells becomes MathML.

Browsers render MathML natively, so pages need no MathJax (nor any other script) and show their
formulas offline.  Code spans and fenced code blocks are left untouched, and ``\\$`` stays a dollar sign.
"""

from __future__ import annotations

import re

from nbconvert.preprocessors import Preprocessor

_CODE = re.compile(r"(```.*?```|~~~.*?~~~|`[^`\n]+`)", re.DOTALL)
_DISPLAY = re.compile(r"\$\$(.+?)\$\$", re.DOTALL)
# $x$ with no space just inside the dollars and none of \$, $$ or a word character just outside them
_INLINE = re.compile(r"(?<![\\$\w])\$(?=[^\s$])([^$\n]*?[^\s\\$])\$(?![\w$])")


class MathRenderError(ValueError):
    """A formula of a markdown cell could not be converted to MathML."""


def latex_to_mathml(latex: str, display: bool = False) -> str:
    """One LaTeX formula as a MathML ``<math>`` element.

    Parameters
    ----------
    latex : str
        The formula without its dollar signs, e.g. ``r"\\hat p_{rec} < \\tau"``.
    display : bool
        Block (``$$``) rather than inline (``$``) math.

    Returns
    -------
    str

    Raises
    ------
    MathRenderError
        latex2mathml cannot parse the formula; the message quotes it.
    """
    from latex2mathml.converter import convert

    try:
        return convert(latex.strip(), display="block" if display else "inline")
    except Exception as err:  # latex2mathml raises its own exception types per construct
        raise MathRenderError(
            f"cannot render the formula ${latex}$ as MathML: {type(err).__name__} {err}".rstrip()
        ) from err


def markdown_math_to_mathml(markdown: str) -> str:
    """Replace every ``$$…$$`` and ``$…$`` formula of ``markdown`` (outside code) by MathML.

    Parameters
    ----------
    markdown : str

    Returns
    -------
    str
        The markdown with ``<math>`` elements in place of the formulas.
    """
    pieces = _CODE.split(markdown)
    for i in range(0, len(pieces), 2):  # even pieces lie outside code spans and fences
        text = _DISPLAY.sub(lambda m: latex_to_mathml(m.group(1), display=True), pieces[i])
        pieces[i] = _INLINE.sub(lambda m: latex_to_mathml(m.group(1)), text)
    return "".join(pieces)


class MathMLPreprocessor(Preprocessor):
    """nbconvert preprocessor applying :func:`markdown_math_to_mathml` to every markdown cell."""

    def preprocess_cell(self, cell, resources, index):
        if cell.cell_type == "markdown" and "$" in cell.source:
            try:
                cell.source = markdown_math_to_mathml(cell.source)
            except MathRenderError as err:
                raise MathRenderError(f"markdown cell {index}: {err}") from err
        return cell, resources
