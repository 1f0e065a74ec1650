"""``kintsugi downstream ...``: the resumable V1–V4 campaign (record → match → train → evaluate)."""

from __future__ import annotations

from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import one_line_errors, require_extra, require_file
from kintsugi_sim.commands.sim import ExecutorKind
from kintsugi_stats.layout import DataLayout

app = typer.Typer(no_args_is_help=True)

_CONFIG = typer.Option(DataLayout().downstream.config, help="Campaign settings (JSON).")
_WORK = typer.Option(None, help="Folder of the large regenerable parts (datasets, recording units); "
                                "default: the config's work_dir.")


def _load(config: Path, work_dir: Path | None):
    require_file(config, "--config")
    from kintsugi_stats.downstream.config import load_config

    with one_line_errors(f"reading {config}"):
        return load_config(config, work_dir=None if work_dir is None else str(work_dir))


@app.command()
def run(
    config: Path = _CONFIG,
    work_dir: Path | None = _WORK,
    stage: list[str] = typer.Option(None, help="Stage(s) to run: nominal, record, match, train, eval (repeat); "
                                               "default all, in that order."),
    only: list[str] = typer.Option(None, help="Unit-ID pattern(s), e.g. 'train/V3_*' (fnmatch; repeat)."),
    executor: ExecutorKind = typer.Option(ExecutorKind.local, help="Where units run (local = process pool)."),
    workers: int | None = typer.Option(None, min=1, help="Worker processes (default: the CPUs)."),
    address: str | None = typer.Option(None, help="Ray cluster address (--executor ray)."),
) -> None:
    """Run every pending unit; rerun to continue after a stop (finished units are kept and skipped)."""
    import os

    require_extra("vla", "lerobot", "torch", command="kintsugi downstream run")
    require_extra("sim", "mujoco", command="kintsugi downstream run")
    settings = _load(config, work_dir)
    from kintsugi_sim.commands._gl_backend import ensure_gl_backend

    ensure_gl_backend("kintsugi downstream run")  # recording and evaluation units render camera views
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.downstream.campaign import run_campaign

    with one_line_errors("kintsugi downstream run"):
        log = run_campaign(settings, stages=stage or None, only=only or None, executor=executor.value, workers=workers,
                           address=address, echo=typer.echo)
    typer.echo(f"{int((log['status'] == 'done').sum())} unit(s) finished; wrote {settings.layout.unit_log}")


@app.command()
def status(config: Path = _CONFIG, work_dir: Path | None = _WORK,
           pending: bool = typer.Option(False, help="Also list the pending units that are ready to run.")) -> None:
    """Planned / done units and logged wall time per stage."""
    settings = _load(config, work_dir)
    from kintsugi_sim.downstream.campaign import campaign_status, pending_units

    table = campaign_status(settings)
    typer.echo(table.to_string(index=False))
    total = table["logged_wall_time_s"].sum()
    typer.echo(f"logged wall time of done units: {total / 3600:.2f} h (units run in parallel, so the campaign's "
               f"own wall time is shorter)")
    if pending:
        for unit in pending_units(settings):
            typer.echo(f"pending {unit.unit_id}")
