"""The ``kintsugi`` command.

Thin by design: every sub-command parses its options and calls a library function.  Each command group
lives in its own module under :mod:`kintsugi_sim.commands` and imports its heavy dependencies (MuJoCo,
torch, Ray, nbclient) inside the command body, so ``kintsugi --help`` and ``kintsugi report build`` work
on the core install without the simulator stack.
"""

from __future__ import annotations

import typer

from kintsugi_sim.commands import (
    audit,
    demos,
    design,
    downstream,
    policy,
    protocol_g,
    recovery,
    report,
    sim,
    stats,
    teacher,
)
from kintsugi_sim.commands._cli_errors import OneLineErrorGroup
from kintsugi_stats.layout import DATA_DIR

app = typer.Typer(
    name="kintsugi",
    cls=OneLineErrorGroup,
    help="Kintsugi: recoverability measurement of failed simulator rollouts, statistics and reports.",
    no_args_is_help=True,
    add_completion=False,
    # Click's plain help: wraps at the terminal width (80 columns included) without cutting option names,
    # and prints bracketed text such as "[default: <out>.store/]" as written (Rich reads it as markup).
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
)
app.add_typer(report.app, name="report", help=f"Build the HTML reports from the tables in {DATA_DIR}/.")
app.add_typer(stats.app, name="stats", help="Statistics on branch outcome and evaluation tables.")
app.add_typer(sim.app, name="sim", help="The MuJoCo Franka task: nominal runs, rollouts, branching.")
app.add_typer(teacher.app, name="teacher", help="PPO privileged teachers (rsl-rl-lib).")
app.add_typer(protocol_g.app, name="protocol-g",
             help="Protocol G: shifted clutter-physics pool, calibration, frozen set, teacher evaluation.")
app.add_typer(demos.app, name="demos", help="Expert demonstrations as LeRobot datasets: record, QA.")
app.add_typer(policy.app, name="policy", help="Visuomotor policy (LeRobot conventions): train, eval.")
app.add_typer(recovery.app, name="recovery", help="Recovery data: start selection (V1-V4) and recovery demos.")
app.add_typer(audit.app, name="audit", help="Audits of shipped artefacts: train / evaluation leakage.")
app.add_typer(design.app, name="design", help="The pre-registered design: recipe decision, sequential looks.")
app.add_typer(downstream.app, name="downstream",
              help="The resumable V1-V4 campaign: record, match, train, evaluate (Protocols A, B, G).")


@app.command()
def version() -> None:
    """Print the installed package version."""
    from kintsugi_stats import __version__

    typer.echo(__version__)


if __name__ == "__main__":  # pragma: no cover
    app()
