"""``kintsugi stats ...`` commands (one-line errors, exit code 2; heavy imports inside the command bodies)."""

from __future__ import annotations

from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import fail, one_line_errors, require_file

app = typer.Typer(no_args_is_help=True)


@app.command()
def structure(
    table: Path = typer.Argument(..., help="Branch outcomes parquet (docs/method.md §3)."),
    tau: list[float] = typer.Option([0.1, 0.2, 0.5], "--tau", help="Threshold(s) τ in (0, 1); repeat for several."),
    episodes: Path | None = typer.Option(
        None, "--episodes", help="Episodes parquet: its length_steps normalizes the frontier position, "
        "and only failed episodes are summarized."
    ),
) -> None:
    """Print the paper's curve-structure summary and the ladder's launches and simulated time."""
    require_file(table, "branch outcomes table")
    if episodes is not None:
        require_file(episodes, "--episodes")
    bad = [t for t in tau if not 0.0 < t < 1.0]
    if bad:
        fail(f"--tau must lie in (0, 1), got {bad}")
    from kintsugi_stats.curves import curve_table, structure_summary
    from kintsugi_stats.ladder import ladder_cost
    from kintsugi_stats.tables import read_table

    with one_line_errors():
        outcomes = read_table(table, "branch_outcomes")
        episode_table = read_table(episodes, "episodes") if episodes is not None else None
        curves = curve_table(outcomes)
        if episode_table is not None:
            failed = set(episode_table.loc[~episode_table["success"].astype(bool), "episode_id"])
            curves = curves[curves["source_episode_id"].isin(failed)]
        summary = structure_summary(curves, taus=tuple(tau), episode_lengths=episode_table)

    typer.echo(f"Curve structure per τ over {len(curves)} checkpoints (failed episodes, with the % of them;\n"
               f"frontier position as a fraction of the episode; fields of structure_summary):")
    typer.echo(_text_table(*_structure_rows(summary)))
    typer.echo("— : no episode has a stable frontier at that τ, so there is no frontier position.")
    typer.echo("")
    typer.echo("Launches and simulated time per ladder stage (simulated_s = policy steps × 0.02 s,\n"
               "the robot time simulated, not wall-clock time):")
    typer.echo(_text_table(*_cost_rows(ladder_cost(outcomes))))


_MISSING = "—"

#: (field of structure_summary, label, kind): count, count with its percentage, position, mean.
_STRUCTURE_ROWS = (
    ("n_episodes", "failed episodes", "count"),
    ("frontier_count", "stable frontier", "count_pct"),
    ("all_below_count", "all below τ", "count"),
    ("none_count", "no frontier", "count"),
    ("non_monotone_count", "separated rise", "count_pct"),
    ("island_count", "recovery island", "count_pct"),
    ("frontier_position_median", "position median", "position"),
    ("frontier_position_p5", "position p5", "position"),
    ("frontier_position_p95", "position p95", "position"),
    ("mean_crossings", "crossings, mean", "mean"),
)


def _number(value, kind: str) -> str:
    import math

    if value is None or (isinstance(value, float) and math.isnan(value)):
        return _MISSING
    if kind == "count":
        return f"{int(value):,}"
    if kind == "position":
        return f"{float(value):.3f}"
    return f"{float(value):.2f}"


def _structure_rows(summary) -> tuple[list[str], list[list[str]], int]:
    """Header and rows of the structure table: one row per field, one column per τ."""
    header = ["", "field", *(f"τ = {t:g}" for t in summary["tau"])]
    rows = []
    for field, label, kind in _STRUCTURE_ROWS:
        if field not in summary.columns:
            continue
        cells = []
        for _, row in summary.iterrows():
            cell = _number(row[field], "count" if kind == "count_pct" else kind)
            pct_field = field.replace("_count", "_pct")
            if kind == "count_pct" and pct_field in summary.columns:
                cell += f" ({float(row[pct_field]):.1f} %)"
            cells.append(cell)
        rows.append([label, field, *cells])
    return header, rows, 2


def _cost_rows(cost) -> tuple[list[str], list[list[str]], int]:
    """Header and rows of the ladder-cost table; counts with thousands separators, seconds to 0.1 s."""
    header = list(cost.columns)
    rows = []
    for _, row in cost.iterrows():
        cells = []
        for column in header:
            value = row[column]
            if column == "ladder_stage":
                cells.append(str(value))
            elif column.endswith("_s"):
                cells.append(_MISSING if value != value else f"{float(value):,.1f}")
            else:
                cells.append(_number(value, "count"))
        rows.append(cells)
    return header, rows, 0


def _text_table(header: list[str], rows: list[list[str]], left_columns: int) -> str:
    """A plain-text table: the first ``left_columns`` columns left-aligned, the others right-aligned."""
    widths = [max(len(str(line[i])) for line in [header, *rows]) for i in range(len(header))]

    def line(cells) -> str:
        return "  ".join(str(c).ljust(w) if i < left_columns else str(c).rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return "\n".join([line(header), *(line(r) for r in rows)])
