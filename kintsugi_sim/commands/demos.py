"""``kintsugi demos ...``: record expert demonstrations into a LeRobot dataset, and check datasets (QA)."""

from __future__ import annotations

from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import (
    check_output,
    fail,
    one_line_errors,
    require_dir,
    require_extra,
    require_file,
)
from kintsugi_sim.commands._setting_options import checked_settings, setting_option
from kintsugi_sim.demos.settings import DemoRecordingSettings
from kintsugi_stats.downstream.config import RecordingSettings
from kintsugi_stats.layout import DataLayout, DatasetLayout

app = typer.Typer(no_args_is_help=True)
_SHIPPED = DataLayout()
_DEMOS_OUT, _TEACHER = _SHIPPED.v0_demos.root, _SHIPPED.teacher(42)
#: The demo manifest's file name inside a dataset folder.
_MANIFEST = DatasetLayout(Path()).demo_manifest.name

#: ``--force`` (``--overwrite`` is its older spelling): replace an existing dataset folder.
_FORCE = typer.Option(False, "--force", "--overwrite", help="Replace an existing dataset folder (refused without it).")


@app.command()
def record(
    out: Path = typer.Option(_DEMOS_OUT, help="Dataset folder to create (LeRobotDataset v3)."),
    demos: int = typer.Option(200, help="Successful demonstrations to keep."),
    expert: str = typer.Option("ppo", help="ppo (PPO teacher, default) | scripted."),
    teacher: Path = typer.Option(_TEACHER, help="PPO teacher checkpoint."),
    noise_std: float = setting_option(RecordingSettings, "noise_std"),
    envs: int = setting_option(DemoRecordingSettings, "num_envs", "--envs"),
    seed: int = setting_option(DemoRecordingSettings, "seed"),
    image_size: int = setting_option(DemoRecordingSettings, "image_size"),
    variant: str = setting_option(DemoRecordingSettings, "variant"),
    hold_steps: int = setting_option(DemoRecordingSettings, "hold_steps"),
    overwrite: bool = _FORCE,
) -> None:
    """Run the expert from nominal resets; keep successes as demos; write dataset + episodes + manifest."""
    import os

    require_extra("vla", "lerobot", "torch", command="kintsugi demos record")
    settings = checked_settings(DemoRecordingSettings, {"num_envs": "--envs"}, num_envs=envs, seed=seed,
                                image_size=image_size, variant=variant, hold_steps=hold_steps)
    # the noise and the expert as the recovery recordings check them (their own defaults differ: V0's
    # nominal demonstrations come from the PPO teacher)
    checked_settings(RecordingSettings, prefix="record", expert=expert, noise_std=noise_std)
    if demos < 1:
        fail(f"--demos must be >= 1, got {demos}")
    if expert == "ppo":
        require_file(teacher, "--teacher")
    check_output(out, "--out", overwrite)
    from kintsugi_sim.commands._gl_backend import ensure_gl_backend

    ensure_gl_backend("kintsugi demos record")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.demos.record import record_demos
    from kintsugi_sim.experts.recording import recording_experts
    from kintsugi_stats.tables import write_table

    with one_line_errors(f"loading {teacher}" if expert == "ppo" else "kintsugi demos record"):
        executed, labels, _ = recording_experts(expert, noise_std, teacher)
    with one_line_errors("kintsugi demos record"):
        result = record_demos(executed, labels, demos, out, settings, overwrite=overwrite, progress=True)
        write_table(result.episodes, DatasetLayout(out).episodes, "episodes")
        write_table(result.manifest, DatasetLayout(out).demo_manifest, "demo_manifest")
    ep = result.episodes
    typer.echo(f"{len(result.manifest)} demos kept of {len(ep)} episodes ({int(ep['success'].sum())} successes; "
               f"terminations {ep['termination'].value_counts().to_dict()}); "
               f"{int(result.manifest['n_frames'].sum())} frames; wrote {out}")


@app.command()
def qa(
    dataset: Path = typer.Argument(..., help=f"Dataset folder (with {_MANIFEST} beside meta/)."),
    manifest: Path = typer.Option(None, help=f"Demo manifest (default: DATASET/{_MANIFEST})."),
) -> None:
    """Check a demonstration dataset; print one row per check; exit 1 naming episode and frame on failure."""
    require_extra("vla", "lerobot", command="kintsugi demos qa")
    require_dir(dataset, "DATASET")
    manifest = manifest or DatasetLayout(dataset).demo_manifest
    require_file(manifest, "--manifest")
    from kintsugi_sim.demos.qa import run_qa

    with one_line_errors(f"kintsugi demos qa {dataset}"):
        report = run_qa(dataset, manifest)
    for line in [*_dataset_summary(dataset, manifest), "", *_check_lines(report.results)]:
        typer.echo(line)
    if not report.passed:
        for line in report.failures():
            typer.echo(f"FAIL {line}", err=True)
        raise typer.Exit(code=1)
    typer.echo(f"all {len(report.table)} checks passed")


#: What each QA check counts in its ``examined`` column, and what it checks (one line).
_QA_CHECKS = {
    "no_privileged_keys": ("keys", "only views, state, action and flags"),
    "views_distinct": ("frames", "scene and wrist differ in every frame"),
    "views_synchronized": ("frames", "both views per frame, 0..T-1, t = i / fps, none frozen"),
    "ends_at_success": ("frames", "success and done on the last frame, after the hold"),
    "actions_valid": ("frames", "finite; actions in [-1, 1]"),
    "manifest_consistent": ("episodes", "manifest = these episodes and frame counts"),
}


def _aligned(rows: list[tuple[str, ...]], right: tuple[int, ...] = ()) -> list[str]:
    """Rows of cells as lines with aligned columns (``right``: right-aligned column indices)."""
    widths = [max(len(row[k]) for row in rows) for k in range(len(rows[0]))]
    return ["  ".join(cell.rjust(w) if k in right else cell.ljust(w)
                      for k, (cell, w) in enumerate(zip(row, widths))).rstrip() for row in rows]


def _dataset_summary(dataset: Path, manifest: Path) -> list[str]:
    """What the dataset holds, from ``meta/info.json`` and the demo manifest (fields absent there are left out)."""
    import json

    import pandas as pd

    try:
        info = json.loads(DatasetLayout(dataset).info.read_text())
    except (OSError, ValueError):
        info = {}
    features = info.get("features") or {}
    fps = info.get("fps")
    rows = [("dataset", f"{dataset} (LeRobotDataset {info.get('codebase_version', '?')}, "
                        f"{info.get('robot_type', 'robot ?')})")]
    if "total_episodes" in info:
        splits = ", ".join(f"{k} {v}" for k, v in (info.get("splits") or {}).items())
        rows.append(("episodes", f"{info['total_episodes']}" + (f" (split {splits})" if splits else "")))
    try:
        demos = pd.read_parquet(manifest)
    except (OSError, ValueError):
        demos = pd.DataFrame()
    if "total_frames" in info:
        text = f"{info['total_frames']}"
        if fps:
            text += f" at {fps} fps = {info['total_frames'] / fps:.1f} s"
        if "n_frames" in demos.columns and len(demos):
            n = demos["n_frames"]
            text += f"; per episode {n.min()}-{n.max()} frames (median {n.median():g})"
        rows.append(("frames", text))
    views = [f"{key.rsplit('.', 1)[-1]} {spec['shape'][0]}x{spec['shape'][1]} px"
             for key, spec in features.items()
             if key.startswith("observation.images.") and len(spec.get("shape", [])) == 3]
    if views:
        rows.append(("camera views", ", ".join(views)))
    dims = [f"{name} {features[key]['shape'][0]}-D"
            for name, key in (("state", "observation.state"), ("action", "action")) if key in features]
    if dims:
        rows.append(("state, action", ", ".join(dims)))
    if len(demos):
        parts = [f"{len(demos)} demos"]
        for column, label in (("variant", "variant"), ("source_tag", "source")):
            if column in demos.columns:
                parts.append(f"{label} {', '.join(sorted(str(v) for v in demos[column].dropna().unique()))}")
        if "hold_frames" in demos.columns:
            holds = sorted(int(v) for v in demos["hold_frames"].unique())
            parts.append(f"hold {'/'.join(map(str, holds))} frames after the first success")
        rows.append(("manifest", f"{manifest.name}: " + "; ".join(parts)))
    return _aligned(rows)


def _check_lines(results) -> list[str]:
    """One aligned row per check: result, what it examined (with its unit), the first failure or what it checks."""
    rows = [("check", "result", "examined", "", "what it checks / first failure")]
    for r in results:
        unit, what = _QA_CHECKS.get(r.check, ("rows", ""))
        where = ", ".join(part for part in (None if r.episode is None else f"episode {r.episode}",
                                            None if r.frame is None else f"frame {r.frame}") if part)
        detail = f"{where}: {r.detail}" if where else r.detail
        rows.append((r.check, "pass" if r.passed else "FAIL", str(r.examined), unit, what if r.passed else detail))
    return _aligned(rows, right=(2,))


@app.command("strip-hold")
def strip_hold(
    dataset: Path = typer.Argument(..., help="Dataset folder recorded with hold frames."),
    out: Path = typer.Option(..., help="Dataset folder to create: the same demos cut at their first success."),
    overwrite: bool = _FORCE,
) -> None:
    """Copy a dataset without its hold frames (the hold-frame ablation on otherwise identical demos)."""
    require_extra("vla", "lerobot", command="kintsugi demos strip-hold")
    require_dir(dataset, "DATASET")
    require_file(DatasetLayout(dataset).demo_manifest, f"DATASET/{_MANIFEST}")
    check_output(out, "--out", overwrite)
    import os

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.demos.strip import strip_hold_frames

    with one_line_errors(f"kintsugi demos strip-hold {dataset}"):
        root = strip_hold_frames(dataset, out, overwrite=overwrite)
    typer.echo(f"wrote {root} (demos cut at their first success)")
