"""How report pages show numbers: one style for table cells, tables and figures.

Used by the notebooks in ``analyses/`` (never by the statistics modules, which return numbers, not text):

* :mod:`~kintsugi_stats.display.cells` — one cell: a percentage with its interval
  (``52.2 % [30.7, 73.8]``), a count ``k/n``, fixed decimals, a dash for a missing value;
* :mod:`~kintsugi_stats.display.tables` — :func:`table`: a DataFrame as an HTML table with no index
  column, every row shown (or explicitly paged), missing cells as a dash with a footnote saying why,
  and wide tables transposed or split into parts that fit the page;
* :mod:`~kintsugi_stats.display.figures` — :func:`figure` and :func:`show`: figures of a width the page
  shows unscaled, readable fonts, legends outside the data, tick labels that fit, all checked before the
  figure is shown;
* :mod:`~kintsugi_stats.display.media` — :class:`MediaPage`: the shipped rollout clips and frame sheets of
  ``data/media/`` embedded in the page (base64 data URIs, hash-checked) within the budget the page states;
* :mod:`~kintsugi_stats.display.rates` — success rates a column at a time (``k/n``, rate with its Wilson
  interval); :mod:`~kintsugi_stats.display.records` — a JSON record as a table of its leaves;
  :mod:`~kintsugi_stats.display.coverage` — titles and bar labels of the coverage figures;
  :mod:`~kintsugi_stats.display.horizon` — the clock-versus-physics decomposition's tables.
"""

from kintsugi_stats.display.cells import (
    DASH,
    count,
    fixed,
    integer,
    is_missing,
    percent,
    percent_interval,
    wilson_percent,
)
from kintsugi_stats.display.figures import (
    DPI,
    MAX_FIGURE_WIDTH_PX,
    MIN_AXES_WIDTH_PX,
    MIN_FIGURE_WIDTH_PX,
    MIN_FONT_PT,
    FigureLayoutError,
    figure,
    figure_problems,
    fit_xtick_labels,
    legend_below,
    legend_right,
    show,
    wrap_labels,
    wrap_ytick_labels,
)
from kintsugi_stats.display.media import MediaBudgetError, MediaPage, read_media_manifest
from kintsugi_stats.display.tables import WIDTH_BUDGET_CHARS, ReportTable, note, table

__all__ = [
    "DASH",
    "DPI",
    "MAX_FIGURE_WIDTH_PX",
    "MIN_AXES_WIDTH_PX",
    "MIN_FIGURE_WIDTH_PX",
    "MIN_FONT_PT",
    "WIDTH_BUDGET_CHARS",
    "FigureLayoutError",
    "MediaBudgetError",
    "MediaPage",
    "ReportTable",
    "count",
    "figure",
    "figure_problems",
    "fit_xtick_labels",
    "fixed",
    "integer",
    "is_missing",
    "legend_below",
    "legend_right",
    "note",
    "percent",
    "percent_interval",
    "read_media_manifest",
    "show",
    "table",
    "wilson_percent",
    "wrap_labels",
    "wrap_ytick_labels",
]
