"""The pages' formatting layer (kintsugi_stats.display): cells, tables, figures; and the index's questions."""

from __future__ import annotations

import struct

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest
from statsmodels.stats.proportion import proportion_confint

from kintsugi_stats.display import (
    DASH,
    MAX_FIGURE_WIDTH_PX,
    MIN_FIGURE_WIDTH_PX,
    FigureLayoutError,
    count,
    figure,
    figure_problems,
    fit_xtick_labels,
    fixed,
    integer,
    legend_below,
    percent_interval,
    show,
    table,
    wilson_percent,
    wrap_ytick_labels,
)
from kintsugi_stats.reporting.rendering import _index_question, short_question

# --- cells -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("k, n", [(12, 23), (0, 30), (30, 30), (683, 1280)])
def test_wilson_percent_matches_statsmodels_in_the_one_style(k, n):
    lower, upper = proportion_confint(k, n, alpha=0.05, method="wilson")  # statsmodels, independent
    assert wilson_percent(k, n) == f"{100 * k / n:.1f} % [{100 * lower:.1f}, {100 * upper:.1f}]"
    assert wilson_percent(k, n, decimals=2) == f"{100 * k / n:.2f} % [{100 * lower:.2f}, {100 * upper:.2f}]"


def test_percent_interval_refuses_percentages_and_reversed_bounds():
    assert percent_interval(0.522, 0.307, 0.738) == "52.2 % [30.7, 73.8]"
    assert percent_interval(np.nan, 0.1, 0.2) == DASH
    assert percent_interval(0.5, 0.2, np.inf) == "50.0 % [20.0, ∞]"
    with pytest.raises(ValueError, match="estimate = 52.2 is not a fraction"):
        percent_interval(52.2, 30.7, 73.8)
    with pytest.raises(ValueError, match="exceeds upper"):
        percent_interval(0.5, 0.6, 0.4)
    with pytest.raises(ValueError, match=r"successes must lie in \[0, n\]"):
        wilson_percent(5, 4)


def test_counts_integers_and_fixed_decimals():
    assert count(12, 42) == "12/42" and count(np.int64(3), 4.0) == "3/4" and count(None, 4) == DASH
    assert integer(4643048.0) == "4,643,048" and integer(np.nan) == DASH
    with pytest.raises(ValueError, match="whole number"):
        integer(2.5)
    assert [fixed(v, 2) for v in (0.6, 0.56, 1, np.inf)] == ["0.60", "0.56", "1.00", "∞"]


# --- tables ------------------------------------------------------------------------------------------


def test_table_drops_row_numbers_keeps_a_named_index_and_shows_every_row():
    frame = pd.DataFrame({"episode": [f"ep-{i:03d}" for i in range(65)], "rate": np.linspace(0, 1, 65)})
    shown = table(frame.sort_values("rate", ascending=False))  # permuted integer index = row numbers
    assert shown.parts[0].header == ("episode", "rate") and len(shown.parts[0].rows) == 65
    html = shown.to_html()
    assert html.count("<tr>") == 66 and "…" not in html and "ep-064" in html and "ep-000" in html
    named = table(frame.set_index("episode"))
    assert named.parts[0].header == ("episode", "rate")
    assert {row[1] for row in shown.parts[0].rows} >= {"0.00", "1.00", "0.52"}  # two decimals down the column


def test_missing_cells_need_a_reason_and_become_a_dash_with_its_footnote():
    frame = pd.DataFrame({"metric": ["a", "b", "c"], "ours": [0.6, np.nan, 2.0], "paper": ["1.0", "", None]})
    with pytest.raises(ValueError, match=r"column 'ours' has 1 missing cell\(s\) \(rows 1\)"):
        table(frame)
    with pytest.raises(ValueError, match="does not have"):
        table(frame, missing={"nope": "x"})
    one = table(frame, missing="not measured")
    assert [row[1:] for row in one.parts[0].rows] == [("0.60", "1.0"), (DASH, DASH), ("2.00", DASH)]
    assert one.footnotes == (f"{DASH} not measured",)
    two = table(frame, missing={"ours": "no frontier", "paper": "not in the paper"}, notes=["† derived"])
    assert two.parts[0].rows[1][1:] == (DASH + "¹", DASH + "²")
    assert two.footnotes == (f"{DASH}¹ no frontier", f"{DASH}²  not in the paper".replace("  ", " "), "† derived")
    assert "nan" not in two.to_html().lower()


def test_multiindex_rows_become_sparse_key_columns_and_cells_are_escaped():
    index = pd.MultiIndex.from_product([["τ = 0.1", "τ = 0.2"], ["<b>n</b>", "share"]], names=["", "metric"])
    shown = table(pd.DataFrame({"value": [1, 2, 3, 4]}, index=index))
    assert shown.parts[0].header == ("", "metric", "value")
    assert [row[0] for row in shown.parts[0].rows] == ["τ = 0.1", "", "τ = 0.2", ""]
    assert "&lt;b&gt;n&lt;/b&gt;" in shown.to_html() and "<b>n</b>" not in shown.to_html()


def test_wide_tables_are_transposed_when_short_and_split_when_long():
    wide = pd.DataFrame({f"a long column name {j}": [0.5, 0.25] for j in range(30)})
    wide.insert(0, "variant", ["V2", "V3"])
    short = table(wide)
    assert short.transposed and short.parts[0].header == ("variant", "V2", "V3") and len(short.parts[0].rows) == 30
    long = pd.concat([wide] * 10, ignore_index=True).assign(variant=[f"V{i}" for i in range(20)])
    split = table(long)
    assert not split.transposed and len(split.parts) > 1
    assert all(part.header[0] == "variant" for part in split.parts)  # the key column leads every part
    assert sorted(h for part in split.parts for h in part.header[1:]) == sorted(long.columns[1:])
    assert split.parts[0].caption.startswith("part 1 of")
    kept = table(long, wide="keep")
    assert len(kept.parts) == 1 and len(kept.parts[0].header) == 31


def test_explicit_pages_caption_their_rows():
    frame = pd.DataFrame({"i": range(65)})
    paged = table(frame, page_rows=40)
    assert [p.caption for p in paged.parts] == ["rows 1–40 of 65", "rows 41–65 of 65"]
    assert sum(len(p.rows) for p in paged.parts) == 65
    with pytest.raises(ValueError, match="page_rows"):
        table(frame, page_rows=0)


# --- figures -----------------------------------------------------------------------------------------


def test_figure_width_is_clamped_to_what_the_page_shows_unscaled():
    fig, _ = figure(width_px=200)
    assert fig.get_figwidth() * 100 == MIN_FIGURE_WIDTH_PX
    fig, _ = figure(1, 3, width_px=3000)
    assert fig.get_figwidth() * 100 == MAX_FIGURE_WIDTH_PX


def test_figure_problems_find_a_legend_over_the_tallest_bar_and_legend_below_fixes_it():
    fig, ax = figure()
    ax.bar([0, 1, 2], [10, 95, 30], label="ours")
    ax.legend(loc="upper center")
    assert any("legend covers" in p for p in figure_problems(fig))
    ax.get_legend().remove()
    legend_below(fig)
    assert figure_problems(fig) == []


def test_figure_problems_find_run_together_ticks_squeezed_axes_tiny_fonts_and_narrow_figures():
    import matplotlib.pyplot as plt

    fig, ax = figure()
    ax.bar(range(12), np.ones(12))
    ax.set_xticks(range(12), [f"42/{1000 + j}/2026/scr." for j in range(12)])
    assert any("x tick labels run together" in p for p in figure_problems(fig))
    fit_xtick_labels(ax)
    assert figure_problems(fig) == []

    fig, ax = figure(width_px=700)
    ax.barh(range(3), [1, 2, 3])
    ax.set_yticks(range(3), ["xxxxxxxxx " * 8] * 3)  # 80 characters of labels leave ~75 px for the bars
    assert any("plotting area is" in p for p in figure_problems(fig))
    ax.set_yticks(range(3), ["a very long label that squeezes the plot " * 3] * 3)
    problems = figure_problems(fig)  # so long that the layout gives up: the label is cut off
    assert any("constrained_layout not applied" in p for p in problems)
    assert any("reaches past the figure's edge" in p for p in problems)
    wrap_ytick_labels(ax, width=20)
    assert figure_problems(fig) == []

    fig, ax = figure()
    ax.set_title("tiny", fontsize=6)
    assert any("'tiny' is 6.0 pt" in p for p in figure_problems(fig))
    narrow = plt.figure(figsize=(4, 3))
    narrow.add_subplot().plot([0, 1])
    assert any("narrower than the 640 px minimum" in p for p in figure_problems(narrow))
    plt.close("all")


def test_show_refuses_an_unreadable_figure_and_displays_a_png_of_the_figure_width(monkeypatch):
    import IPython.display

    shown = []
    monkeypatch.setattr(IPython.display, "display", lambda obj: shown.append(obj))
    fig, ax = figure(width_px=800, height_in=3)
    ax.plot([0, 1], [0, 1], label="line")
    legend_below(fig)
    show(fig)
    png = shown[0].data
    width, height = struct.unpack(">II", png[16:24])  # IHDR: the PNG's own pixel size
    assert (width, height) == (800, 300) and b"Software" not in png[:200]

    fig, ax = figure()
    ax.bar([0, 1], [2, 2], label="x")
    ax.legend(loc="upper left")
    with pytest.raises(FigureLayoutError, match="legend covers"):
        show(fig)
    assert len(shown) == 1


# --- index questions ---------------------------------------------------------------------------------


def test_index_shows_the_question_short_and_rendered():
    paragraph = ("How uncertain is the rate? Three layers are nested, so the interval resamples **whole "
                 "episodes** (`kintsugi_stats.state_bootstrap_ci`).")
    assert short_question(paragraph) == "How uncertain is the rate?"
    assert short_question("No question here. A second sentence.") == "No question here."
    long = "Does " + "a *very* long `code span` clause, " * 20 + "hold?"
    cut = short_question(long, max_chars=120)
    assert len(cut) <= 120 and cut.endswith(" …") and cut.count("`") % 2 == 0 and cut.count("*") % 2 == 0
    html = str(_index_question("Does it *hold* its **level** at `tau = 0.2` and $p < 1$?"))
    assert "<em>hold</em>" in html and "<strong>level</strong>" in html and "<code>tau = 0.2</code>" in html
    assert "<math" in html and "**" not in html and not html.startswith("<p>")
