"""``kintsugi stats ...`` commands (one-line errors, exit code 2; heavy imports inside the command bodies)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from kintsugi_sim.commands._cli_errors import fail, one_line_errors, require_file

app = typer.Typer(no_args_is_help=True)


@app.command()
def structure(
    table: Path = typer.Argument(..., help="Branch outcomes parquet (docs/method.md §3)."),
    tau: list[float] = typer.Option([0.1, 0.2, 0.5], "--tau", help="Threshold(s) τ in (0, 1); repeat for several."),
    episodes: Optional[Path] = typer.Option(
        None, "--episodes", help="Episodes parquet: its length_steps normalizes the frontier position, "
        "and only failed episodes are summarized."
    ),
) -> None:
    """Print the paper's curve-structure summary and the ladder's launches / branching time."""
    require_file(table, "branch outcomes table")
    if episodes is not None:
        require_file(episodes, "--episodes")
    bad = [t for t in tau if not 0.0 < t < 1.0]
    if bad:
        fail(f"--tau must lie in (0, 1), got {bad}")
    import pandas as pd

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

    with pd.option_context("display.width", 200, "display.max_columns", 30, "display.precision", 3):
        typer.echo(f"Curve structure ({len(curves)} checkpoints; percentages of n_episodes):")
        typer.echo(summary.round(3).set_index("tau").astype(object).T.to_string())
        typer.echo("")
        typer.echo("Launches and branching time per ladder stage:")
        typer.echo(ladder_cost(outcomes).to_string(index=False))
