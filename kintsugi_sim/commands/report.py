"""``kintsugi report ...`` commands (heavy imports stay inside the command bodies)."""

from __future__ import annotations

from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import (
    FORCE,
    check_output,
    echo_error,
    fail,
    one_line_errors,
    require_dir,
    require_extra,
    require_writable,
)
from kintsugi_stats.layout import DataLayout

app = typer.Typer(no_args_is_help=True)
_SHIPPED = DataLayout()
_MANIFEST = _SHIPPED.media_manifest.name
_DATA_MANIFEST = Path("DATA") / _SHIPPED.media_manifest.relative_to(_SHIPPED.root)


@app.command("build")
def build(
    data: Path = typer.Option(_SHIPPED.root, "--data", help="Folder with the input tables (parquet)."),
    out: Path = typer.Option(..., "--out", help="Folder the HTML pages are written to (no default: the shipped "
                                                "pages live in reports/, name it to rebuild them); pages of an "
                                                "earlier build there are replaced, other files are kept."),
    analyses: Path | None = typer.Option(
        None, "--analyses", help="Folder of jupytext notebooks [default: ./analyses, else the repository's]."
    ),
    only: list[str] | None = typer.Option(
        None, "--only", help="Build only notebooks whose name starts with this prefix (repeatable)."
    ),
    jobs: int | None = typer.Option(None, "--jobs", min=1, help="Notebooks run at once [default: min(4, CPUs)]."),
    timeout: float = typer.Option(600.0, "--timeout", min=1.0, help="Per-cell time limit in seconds."),
    show_code: bool = typer.Option(False, "--show-code", help="Include the notebooks' code cells on the pages."),
) -> None:
    """Execute every notebook in analyses/ against DATA and write one HTML page each plus index.html.

    Notebooks whose input tables are absent are skipped with a note; a failing cell stops the build with
    the notebook and cell named, and leaves OUT untouched.
    """
    from kintsugi_stats.reporting import MathRenderError, NotebookSpecError, ReportBuildError, build_reports

    require_writable(out, "--out")
    try:
        result = build_reports(data, out, analyses, only=only, jobs=jobs, timeout_s=timeout,
                               show_code=show_code, progress=True)
    except ReportBuildError as err:
        # the one error line first; then each failing notebook's cell and traceback, which a fix needs
        first, _, details = str(err).partition("\n")
        echo_error(f"report build: {first}; {out} is left as it was")
        typer.echo(details.strip("\n"), err=True)
        raise typer.Exit(code=1) from err
    except MathRenderError as err:
        fail(f"report build: {err}", code=1)
    except (FileNotFoundError, NotebookSpecError, ValueError) as err:
        fail(f"report build: {err}")
    built = sum(page.status == "built" for page in result.pages)
    typer.echo(f"wrote {result.out_dir / 'index.html'}: {built} built, {len(result.pages) - built} skipped "
               f"of {len(result.pages)} pages in {result.seconds:.1f} s")


@app.command("media")
def media(
    data: Path = typer.Option(_SHIPPED.root, "--data", help="Data folder with the shipped policies and tables."),
    out: Path = typer.Option(..., "--out", help=f"Folder the clips, frame sheets and {_MANIFEST} are written to "
                                                f"(no default: the shipped media live in {_SHIPPED.media}/, name it and "
                                                "pass --force to regenerate them)."),
    only: list[str] | None = typer.Option(
        None, "--only", help="Render only this clip or image ID (repeatable; an image comes with its clip); other "
                             f"entries of an existing OUT/{_MANIFEST} are kept."),
    reselect: bool = typer.Option(
        False, "--reselect", help="Choose the rollouts afresh by the selection rules "
                                  "(kintsugi_sim.policy.media.selection) instead of reading them from "
                                  f"{_DATA_MANIFEST}."),
    force: bool = FORCE,
) -> None:
    """Render the report pages' rollout clips (MP4) and frame sheets (PNG) again, each checked against the
    shipped evaluation row it shows, and write OUT/manifest.json.

    The rollouts are those recorded in DATA/media/manifest.json (or chosen by the fixed rules with
    --reselect); a rerun that does not reproduce its row stops with the clip named and writes nothing for it.
    Needs the simulator and the policy stack (the 'vla' extra) and offscreen OpenGL (MUJOCO_GL=egl).
    """
    import os

    from kintsugi_stats.display.media import MANIFEST_NAME, MEDIA_DIR

    require_dir(data, "--data")
    manifest = data / MEDIA_DIR / MANIFEST_NAME
    if not reselect and not manifest.is_file():
        fail(f"--data: {manifest} does not exist; pass --reselect to choose the rollouts by the selection rules")
    require_extra("vla", "mujoco", "torch", "lerobot", "av", "PIL", command="kintsugi report media")
    from kintsugi_sim.policy.media import media_outputs, render_media, select_clips, specs_from_manifest

    with one_line_errors("kintsugi report media"):
        specs = select_clips(data) if reselect else specs_from_manifest(manifest)
        names = media_outputs(specs, only)
    for name in names:
        check_output(out / name, "--out", force)
    from kintsugi_sim.commands._gl_backend import ensure_gl_backend

    ensure_gl_backend("kintsugi report media")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.policy.media import MediaMismatchError

    with one_line_errors("kintsugi report media", MediaMismatchError):
        written = render_media(specs, data, out, only=only, log=typer.echo)
    typer.echo(f"wrote {len(names) - 1} files and {written}")
