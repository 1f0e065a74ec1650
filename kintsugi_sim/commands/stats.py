"""``kintsugi stats ...`` commands (heavy imports stay inside the command bodies)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(no_args_is_help=True)


@app.command()
def structure(
    table: Path = typer.Argument(..., help="Branch outcomes parquet (DESIGN.md §3).", exists=True, dir_okay=True),
    tau: list[float] = typer.Option([0.1, 0.2, 0.5], "--tau", help="Threshold(s) τ; repeat for several."),
    episodes: Optional[Path] = typer.Option(
        None, "--episodes", help="Episodes parquet: its length_steps normalizes the frontier position, "
        "and only failed episodes are summarized."
    ),
) -> None:
    """Print the paper's curve-structure summary and the ladder's launches / branching time."""
    import pandas as pd

    from kintsugi_stats.curves import curve_table, structure_summary
    from kintsugi_stats.ladder import ladder_cost
    from kintsugi_stats.tables import TableValidationError, read_table

    try:
        outcomes = read_table(table, "branch_outcomes")
        episode_table = read_table(episodes, "episodes") if episodes is not None else None
        curves = curve_table(outcomes)
        if episode_table is not None:
            failed = set(episode_table.loc[~episode_table["success"].astype(bool), "episode_id"])
            curves = curves[curves["source_episode_id"].isin(failed)]
        summary = structure_summary(curves, taus=tuple(tau), episode_lengths=episode_table)
    except (TableValidationError, ValueError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(code=1) from None

    with pd.option_context("display.width", 200, "display.max_columns", 30, "display.precision", 3):
        typer.echo(f"Curve structure ({len(curves)} checkpoints; percentages of n_episodes):")
        typer.echo(summary.round(3).set_index("tau").astype(object).T.to_string())
        typer.echo("")
        typer.echo("Launches and branching time per ladder stage:")
        typer.echo(ladder_cost(outcomes).to_string(index=False))
