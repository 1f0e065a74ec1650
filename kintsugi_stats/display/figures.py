"""Figures for report pages: a width the page shows unscaled, readable fonts, labels that fit.

The pages' content column is 1 100 px wide and shows a PNG at its own pixel size up to that width; a wider
PNG is scaled down and its fonts with it.  So :func:`figure` makes figures between
:data:`MIN_FIGURE_WIDTH_PX` and :data:`MAX_FIGURE_WIDTH_PX` at :data:`DPI`, with constrained layout and the
report font sizes, and :func:`show` draws the figure, checks it (:func:`figure_problems`: width, axes
squeezed by long labels, fonts below :data:`MIN_FONT_PT`, tick labels running together, a legend over
the data, text cut off at the figure's edge) and displays it as a PNG, raising
:class:`FigureLayoutError` rather than showing a figure a reader cannot read.
"""

from __future__ import annotations

import io
import math
import textwrap
import warnings
from collections.abc import Iterable, Sequence

import numpy as np

DPI = 100
"""Pixels per inch of the PNG a page shows (1 inch of figure = 100 px on the page)."""

MIN_FIGURE_WIDTH_PX = 640
"""No page figure is narrower than this (px)."""

MAX_FIGURE_WIDTH_PX = 1050
"""No page figure is wider than this (px): wider ones would be scaled down, fonts too."""

MIN_AXES_WIDTH_PX = 150
"""A plotting area narrower than this (px) counts as squeezed (by long tick labels or a legend)."""

MIN_FONT_PT = 8.0
"""Smallest font size on a figure (points; 8 pt = 11 px at :data:`DPI`)."""

STYLE = {
    "figure.dpi": DPI,
    "savefig.dpi": DPI,
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "legend.fontsize": 9,
    "figure.titlesize": 12,
}
"""matplotlib settings that :func:`figure` applies (readable at the page's unscaled size)."""


class FigureLayoutError(ValueError):
    """A figure would be unreadable on the page; the message lists every problem found."""


def figure(nrows: int = 1, ncols: int = 1, *, width_px: int | None = None, height_in: float = 4.0, **subplots):
    """A figure and its axes in the report style, sized for the page.

    Parameters
    ----------
    nrows, ncols : int
        Grid of axes (as :func:`matplotlib.pyplot.subplots`).
    width_px : int, optional
        Width on the page, in px; default :data:`MAX_FIGURE_WIDTH_PX` for two or more columns of axes,
        800 px for one.  Clamped to [:data:`MIN_FIGURE_WIDTH_PX`, :data:`MAX_FIGURE_WIDTH_PX`].
    height_in : float
        Height in inches (100 px each).
    **subplots
        Passed to :func:`matplotlib.pyplot.subplots` (``sharey``, ``squeeze``, ``gridspec_kw`` …).

    Returns
    -------
    (matplotlib.figure.Figure, axes)
        ``axes`` as :func:`~matplotlib.pyplot.subplots` returns them.

    Notes
    -----
    Applies :data:`STYLE` to ``matplotlib.rcParams`` (the page's kernel draws every figure in it).
    """
    import matplotlib.pyplot as plt

    plt.rcParams.update(STYLE)
    if width_px is None:
        width_px = MAX_FIGURE_WIDTH_PX if ncols > 1 else 800
    width_px = min(max(int(width_px), MIN_FIGURE_WIDTH_PX), MAX_FIGURE_WIDTH_PX)
    if not height_in > 0:
        raise ValueError(f"height_in must be > 0 inches, got {height_in}")
    return plt.subplots(nrows, ncols, figsize=(width_px / DPI, height_in), layout="constrained", **subplots)


def wrap_labels(labels: Iterable[str], width: int = 24) -> list[str]:
    """Break each label into lines of at most ``width`` characters (at spaces).

    Parameters
    ----------
    labels : iterable of str
    width : int
        Characters per line.

    Returns
    -------
    list of str
    """
    return [textwrap.fill(str(label), width=width, break_long_words=False, break_on_hyphens=False)
            for label in labels]


def wrap_ytick_labels(ax, labels: Sequence[str] | None = None, width: int = 24) -> None:
    """Set the y tick labels of ``ax`` wrapped to ``width`` characters a line, so that long names do not
    squeeze the plotting area.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    labels : sequence of str, optional
        One per current y tick; default the current tick labels.
    width : int
    """
    ticks = ax.get_yticks()
    if labels is None:
        labels = [t.get_text() for t in ax.get_yticklabels()]
    if len(labels) != len(ticks):
        raise ValueError(f"{len(labels)} labels for {len(ticks)} y ticks")
    ax.set_yticks(ticks, wrap_labels(labels, width))


def _overlaps(boxes, axis: int, gap_px: float = 1.0) -> bool:
    spans = sorted((b.x0, b.x1) if axis == 0 else (b.y0, b.y1) for b in boxes)
    return any(nxt[0] < prev[1] + gap_px for prev, nxt in zip(spans, spans[1:]))


def _labels_collide(labels, axis: int, renderer, gap_px: float = 0.0) -> bool:
    """Whether neighbouring tick labels collide.  Labels rotated by θ (all alike) are parallel strips:
    they collide when the tick spacing times sin θ is less than the height of one line of text."""
    angle = labels[0].get_rotation() % 180 if labels else 0.0
    if axis == 1 or angle == 0 or len(labels) < 2:
        return _overlaps([t.get_window_extent(renderer) for t in labels], axis=axis, gap_px=gap_px)
    anchors = sorted(t.get_transform().transform(t.get_position())[0] for t in labels)
    line_px = max(t.get_fontsize() for t in labels) * DPI / 72
    spacing = min(b - a for a, b in zip(anchors, anchors[1:]))
    return spacing * abs(math.sin(math.radians(angle))) < line_px


def _visible_ticklabels(ax, axis: str):
    """Tick labels drawn on ``axis`` of ``ax``: visible, non-empty, at a tick inside the view limits."""
    if axis == "x":
        labels, (low, high), position = ax.get_xticklabels(), sorted(ax.get_xlim()), 0
    else:
        labels, (low, high), position = ax.get_yticklabels(), sorted(ax.get_ylim()), 1
    slack = 1e-9 * max(abs(low), abs(high), 1.0)
    return [t for t in labels if t.get_visible() and t.get_text().strip()
            and low - slack <= t.get_position()[position] <= high + slack]


def fit_xtick_labels(ax, rotation: float = 30.0) -> None:
    """Rotate the x tick labels of ``ax`` (anchored at their right end) when neighbours run together.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    rotation : float
        Degrees, used only when the horizontal labels overlap.
    """
    fig = ax.figure
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a collapsed layout is reported by figure_problems
        fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    labels = _visible_ticklabels(ax, "x")
    if not _labels_collide(labels, 0, renderer, gap_px=1.0):
        return
    for angle in (rotation, 45.0, 90.0):
        for t in labels:
            t.set_rotation(angle)
            t.set_horizontalalignment("right")
            t.set_rotation_mode("anchor")
        if not _labels_collide(labels, 0, renderer):
            return


def _unique_handles(axes) -> tuple[list, list[str]]:
    handles: dict[str, object] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            if label and not label.startswith("_"):
                handles.setdefault(label, handle)
    return list(handles.values()), list(handles.keys())


def legend_below(fig, axes=None, ncol: int | None = None, **kwargs):
    """One legend for the whole figure, below the axes (outside the data), duplicates merged.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        Made by :func:`figure` (constrained layout makes room for the legend).
    axes : iterable of Axes, optional
        Whose entries to collect; default all of the figure's axes.
    ncol : int, optional
        Legend columns; default as many as fit, at most 4.
    **kwargs
        Passed to :meth:`~matplotlib.figure.Figure.legend`.

    Returns
    -------
    matplotlib.legend.Legend or None
        None when no artist carries a label.
    """
    handles, labels = _unique_handles(fig.axes if axes is None else axes)
    if not handles:
        return None
    if ncol is None:
        longest = max(len(label) for label in labels)
        ncol = max(1, min(len(labels), 4, int(fig.get_figwidth() * DPI // (8 * longest + 60))))
    return fig.legend(handles, labels, loc="outside lower center", ncol=ncol, frameon=False, **kwargs)


def legend_right(ax, **kwargs):
    """The legend of ``ax`` to the right of its plotting area (outside the data).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    **kwargs
        Passed to :meth:`~matplotlib.axes.Axes.legend`.

    Returns
    -------
    matplotlib.legend.Legend or None
    """
    handles, labels = _unique_handles([ax])
    if not handles:
        return None
    return ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                     frameon=False, **kwargs)


def _data_boxes(ax, renderer):
    """Display-space boxes of the plotted data of ``ax``: points of lines, scatter points, bars."""
    from matplotlib.collections import PathCollection
    from matplotlib.container import BarContainer
    from matplotlib.transforms import Bbox

    points = []
    for line in ax.get_lines():
        if not line.get_visible() or line.get_transform() is not ax.transData:
            continue  # axhline / axvline span the axes in axes coordinates: reference lines, not data
        xy = np.asarray(line.get_xydata(), dtype=float)
        xy = xy[np.isfinite(xy).all(axis=1)] if xy.ndim == 2 else xy[:0]
        if len(xy):
            points.append(line.get_transform().transform(xy))
    for collection in ax.collections:
        if isinstance(collection, PathCollection) and collection.get_visible():
            offsets = np.asarray(collection.get_offsets(), dtype=float)
            if len(offsets):
                points.append(collection.get_offset_transform().transform(offsets))
    boxes = []
    for container in ax.containers:
        if isinstance(container, BarContainer):
            for patch in container.patches:
                if patch.get_visible() and patch.get_height() and np.isfinite(patch.get_height()):
                    boxes.append(patch.get_window_extent(renderer))
    if points:
        all_points = np.concatenate(points)
        boxes.extend(Bbox.from_extents(x - 2, y - 2, x + 2, y + 2) for x, y in all_points)
    return boxes


def figure_problems(fig) -> list[str]:
    """Everything that would make ``fig`` hard to read on a report page (empty when none).

    Checks, after drawing: width within [:data:`MIN_FIGURE_WIDTH_PX`, :data:`MAX_FIGURE_WIDTH_PX`] at
    :data:`DPI`; each visible axes at least :data:`MIN_AXES_WIDTH_PX` wide; no visible text smaller than
    :data:`MIN_FONT_PT`; neighbouring x tick labels (and y tick labels) not overlapping; no legend drawn
    inside an axes on top of its data points or bars; no text reaching past the figure's edge.

    Parameters
    ----------
    fig : matplotlib.figure.Figure

    Returns
    -------
    list of str
        One sentence per problem, naming the axes by its title (or position).
    """
    from matplotlib.text import Text

    fig.set_dpi(DPI)
    problems = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fig.canvas.draw()
    problems += [f"matplotlib: {w.message}" for w in caught if "layout" in str(w.message)]
    renderer = fig.canvas.get_renderer()
    width_px = fig.get_figwidth() * DPI
    if width_px < MIN_FIGURE_WIDTH_PX - 0.5:
        problems.append(f"figure is {width_px:.0f} px wide, narrower than the {MIN_FIGURE_WIDTH_PX} px minimum")
    if width_px > MAX_FIGURE_WIDTH_PX + 0.5:
        problems.append(f"figure is {width_px:.0f} px wide; the page would scale it (and its fonts) down "
                        f"to {MAX_FIGURE_WIDTH_PX} px")
    figure_box = fig.bbox
    for n, ax in enumerate(fig.axes):
        if not ax.get_visible() or not ax.axison:
            continue
        name = f"axes {n + 1}" + (f" ({ax.get_title()!r})" if ax.get_title() else "")
        box = ax.get_window_extent(renderer)
        if box.width < MIN_AXES_WIDTH_PX:
            problems.append(f"{name}: plotting area is {box.width:.0f} px wide (< {MIN_AXES_WIDTH_PX} px); "
                            "wrap long tick labels (wrap_ytick_labels) or move the legend")
        for axis, index in (("x", 0), ("y", 1)):
            labels = _visible_ticklabels(ax, axis)
            if _labels_collide(labels, index, renderer):
                problems.append(f"{name}: {axis} tick labels run together "
                                f"({', '.join(t.get_text() for t in labels[:4])} …); use fit_xtick_labels or fewer ticks")
        legend = ax.get_legend()
        if legend is not None and legend.get_visible():
            legend_box = legend.get_window_extent(renderer)
            if legend_box.overlaps(box):
                hidden = [b for b in _data_boxes(ax, renderer) if legend_box.overlaps(b)]
                if hidden:
                    problems.append(f"{name}: the legend covers {len(hidden)} data point(s) or bar(s); "
                                    "use legend_below or legend_right")
    drawn_ticklabels = {id(t) for ax in fig.axes for axis in ("x", "y") for t in _visible_ticklabels(ax, axis)}
    hidden_axes_texts = {id(t) for a in fig.axes if not a.get_visible() for t in a.findobj(Text)}
    all_ticklabels = {id(t) for ax in fig.axes for t in (*ax.get_xticklabels(), *ax.get_yticklabels())}
    for text in fig.findobj(Text):
        if not text.get_visible() or not text.get_text().strip() or text.figure is None:
            continue
        if id(text) in all_ticklabels and id(text) not in drawn_ticklabels:
            continue
        if id(text) in hidden_axes_texts:
            continue
        if text.get_fontsize() < MIN_FONT_PT:
            problems.append(f"text {text.get_text()[:30]!r} is {text.get_fontsize():.1f} pt (< {MIN_FONT_PT} pt)")
        extent = text.get_window_extent(renderer)
        if extent.width and (extent.x0 < figure_box.x0 - 1 or extent.x1 > figure_box.x1 + 1
                             or extent.y0 < figure_box.y0 - 1 or extent.y1 > figure_box.y1 + 1):
            problems.append(f"text {text.get_text()[:30]!r} reaches past the figure's edge")
    return list(dict.fromkeys(problems))


def show(fig) -> None:
    """Check ``fig`` (:func:`figure_problems`) and display it as a PNG at :data:`DPI`, then close it.

    The PNG carries no software version (pages rebuilt with another matplotlib keep their bytes where
    the drawing is the same).

    Parameters
    ----------
    fig : matplotlib.figure.Figure

    Raises
    ------
    FigureLayoutError
        The figure has a problem; the message lists them all.
    """
    import matplotlib.pyplot as plt
    from IPython.display import Image, display

    problems = figure_problems(fig)
    if problems:
        plt.close(fig)
        raise FigureLayoutError("figure not shown, it would be hard to read:\n  " + "\n  ".join(problems))
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    display(Image(data=buffer.getvalue(), format="png"))
