"""``kintsugi report ...`` commands (heavy imports stay inside the command bodies)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(no_args_is_help=True)


@app.command("build")
def build(
    data: Path = typer.Option(Path("data"), "--data", help="Folder with the input tables (parquet)."),
    out: Path = typer.Option(Path("reports"), "--out", help="Folder the HTML pages are written to."),
    analyses: Optional[Path] = typer.Option(
        None, "--analyses", help="Folder of jupytext notebooks [default: ./analyses, else the repository's]."
    ),
    only: Optional[List[str]] = typer.Option(
        None, "--only", help="Build only notebooks whose name starts with this prefix (repeatable)."
    ),
    jobs: Optional[int] = typer.Option(None, "--jobs", min=1, help="Notebooks run at once [default: min(4, CPUs)]."),
    timeout: float = typer.Option(600.0, "--timeout", min=1.0, help="Per-cell time limit in seconds."),
    show_code: bool = typer.Option(False, "--show-code", help="Include the notebooks' code cells on the pages."),
) -> None:
    """Execute every notebook in analyses/ against DATA and write one HTML page each plus index.html.

    Notebooks whose input tables are absent are skipped with a note; a failing cell stops the build with
    the notebook and cell named, and leaves OUT untouched.
    """
    from kintsugi_stats.reporting import MathRenderError, NotebookSpecError, ReportBuildError, build_reports

    try:
        result = build_reports(data, out, analyses, only=only, jobs=jobs, timeout_s=timeout,
                               show_code=show_code, progress=True)
    except ReportBuildError as err:
        typer.secho(f"report build FAILED\n{err}", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=1) from err
    except MathRenderError as err:
        typer.secho(f"report build FAILED: {err}", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=1) from err
    except (FileNotFoundError, NotebookSpecError, ValueError) as err:
        typer.secho(f"report build FAILED: {err}", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=2) from err
    built = sum(page.status == "built" for page in result.pages)
    typer.echo(f"wrote {result.out_dir / 'index.html'}: {built} built, {len(result.pages) - built} skipped "
               f"of {len(result.pages)} pages in {result.seconds:.1f} s")
