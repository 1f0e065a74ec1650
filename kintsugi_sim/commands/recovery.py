"""``kintsugi recovery ...``: select recovery start states from a measured campaign; record recovery demos."""

from __future__ import annotations

from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import (
    FORCE,
    check_output,
    fail,
    one_line_errors,
    require_dir,
    require_extra,
    require_file,
)
from kintsugi_sim.commands._setting_options import checked_settings, setting_option
from kintsugi_stats.downstream.config import DownstreamConfig, RecordingSettings
from kintsugi_stats.layout import PARQUET, DataLayout, DatasetLayout, FrozenSetFiles, SourceTables, side_file
from kintsugi_stats.protocol import STATES_PER_BIN, TAU

app = typer.Typer(no_args_is_help=True)
_SHIPPED = DataLayout()
_TEACHER = _SHIPPED.teacher(42)
_CORPUS_OUTCOMES, _HELDOUT_OUTCOMES = _SHIPPED.branch_outcomes("corpus"), _SHIPPED.branch_outcomes("heldout")


@app.command()
def select(
    campaign: Path = typer.Option(_CORPUS_OUTCOMES,
                                  help="Branch outcomes table of the measured source campaign."),
    corpus: Path = typer.Option(_SHIPPED.source_corpus.folder,
                                help="Source corpus folder (source_episodes, source_traces, snapshots)."),
    out: Path = typer.Option(_SHIPPED.recovery_starts,
                             help="recovery_starts table to write; the per-episode windows go beside it "
                                  f"(<out stem>_episodes{PARQUET})."),
    tau: float = typer.Option(TAU, help="Threshold τ of the curves."),
    depths: str = typer.Option("0.15,0.5,0.85", help="Targeted depths of V3 / V4, comma-separated."),
    uniform: int = typer.Option(3, help="V2 starts per episode."),
    random_starts: int = typer.Option(3, "--random", help="V1 (perturbed) starts per episode."),
    seed: int = typer.Option(0, help="Seed of the V1 / V2 draws and of the V1 perturbation seeds."),
    variants: str = typer.Option("V1,V2,V3,V4", help="Variants to select, comma-separated."),
    campaign_id: str = typer.Option(None, help="campaign_id to use when the table holds several."),
    expert_id: str = typer.Option(None, help="expert_id to use when the table holds several."),
    force: bool = FORCE,
) -> None:
    """Select V1–V4 recovery starts from the campaign's curves, deviation times and windows."""
    require_file(campaign, "--campaign")
    require_dir(corpus, "--corpus")
    episodes_out = side_file(out, "episodes")
    check_output(out, "--out", force)
    check_output(episodes_out, "--out", force, what="per-episode windows")
    try:
        depth_values = tuple(float(d) for d in depths.split(","))
    except ValueError:
        fail(f"--depths must be comma-separated numbers, got {depths!r}")
    from kintsugi_sim.recovery.select import SelectionConfig, load_source_corpus, select_recovery_starts
    from kintsugi_stats.tables import read_table, write_table

    with one_line_errors("kintsugi recovery select"):
        config = SelectionConfig(tau=tau, depths=depth_values, uniform_per_episode=uniform,
                                 random_per_episode=random_starts, seed=seed,
                                 variants=tuple(v.strip() for v in variants.split(",") if v.strip()))
    with one_line_errors(f"reading {campaign}"):
        outcomes = read_table(campaign, "branch_outcomes")
    with one_line_errors(f"reading {corpus}"):
        episodes, traces, snapshots = load_source_corpus(corpus)
    with one_line_errors("kintsugi recovery select"):
        result = select_recovery_starts(outcomes, episodes, traces, snapshots, config, campaign_id=campaign_id,
                                        expert_id=expert_id)
    with one_line_errors("kintsugi recovery select"):
        # the episodes table first: select_recovery_starts has already validated the starts, so a bad table
        # leaves neither file
        write_table(result.episodes, episodes_out, "recovery_start_episodes")
        write_table(result.starts, out, "recovery_starts")
    starts = result.starts
    per_variant = starts.groupby("variant").size().to_dict()
    tags = result.episodes["source_tag"].replace("", "skipped").value_counts().to_dict()
    typer.echo(f"{len(starts)} starts {per_variant} from {int(result.episodes['selected'].sum())} of "
               f"{len(result.episodes)} failed episodes (windows: {tags}); campaign {result.campaign}; "
               f"wrote {out} and {episodes_out}")


@app.command()
def record(
    starts: Path = typer.Option(..., help="recovery_starts table (kintsugi recovery select)."),
    variant: str = typer.Option(..., help="Variant to record (V1, V2, V3 or V4)."),
    out: Path = typer.Option(..., help="Dataset folder to create (LeRobotDataset v3)."),
    snapshots: Path = typer.Option(_SHIPPED.source_corpus.snapshots, help="Snapshots table with the starts' bytes."),
    teacher: Path = typer.Option(_TEACHER, help="PPO teacher checkpoint."),
    expert: str = setting_option(RecordingSettings, "expert"),
    noise_std: float = setting_option(RecordingSettings, "noise_std"),
    attempts: int = setting_option(RecordingSettings, "attempts"),
    seed: int = setting_option(RecordingSettings, "seed"),
    image_size: int = setting_option(DownstreamConfig, "image_size"),
    hold_steps: int = setting_option(RecordingSettings, "hold_steps"),
    horizon: int = setting_option(RecordingSettings, "horizon"),
    work_dir: Path = typer.Option(None, help="Folder of the resumable per-start units (default: OUT.units)."),
    overwrite: bool = typer.Option(False, "--force", "--overwrite",
                                   help="Replace an existing dataset folder (units are reused; refused without it)."),
) -> None:
    """Restore each start, run the teacher, keep successes as demos; log every attempt; export + manifest."""
    import os

    require_extra("vla", "lerobot", "torch", command="kintsugi recovery record")
    require_extra("sim", "mujoco", command="kintsugi recovery record")
    require_file(starts, "--starts")
    require_file(snapshots, "--snapshots")
    checked_settings(RecordingSettings, prefix="record", expert=expert, noise_std=noise_std, attempts=attempts,
                     seed=seed, hold_steps=hold_steps, horizon=horizon)
    if expert == "ppo":
        require_file(teacher, "--teacher")
    check_output(out, "--out", overwrite)
    from kintsugi_sim.commands._gl_backend import ensure_gl_backend

    ensure_gl_backend("kintsugi recovery record")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.experts.recording import recording_experts
    from kintsugi_sim.recovery.record import RecordConfig, record_recovery_demos
    from kintsugi_sim.recovery.select import validate_starts
    from kintsugi_stats.tables import read_table

    with one_line_errors(f"reading {starts}"):
        table = validate_starts(read_table(starts, "recovery_starts"))
    with one_line_errors(f"loading {teacher}" if expert == "ppo" else "kintsugi recovery record"):
        executed, labels, expert_id = recording_experts(expert, noise_std, teacher)
    with one_line_errors("kintsugi recovery record"):
        config = RecordConfig(attempts=attempts, seed=seed, image_size=image_size, hold_steps=hold_steps,
                              horizon=horizon, expert=expert_id)
        result = record_recovery_demos(table, snapshots, out, executed, labels, variant=variant, config=config,
                                       work_dir=work_dir, overwrite=overwrite, progress=True)
    acq = result.acquisition
    starts_done = acq["start_id"].nunique()
    summary = (f"{len(result.manifest)} demos kept from {starts_done} starts ({len(acq)} attempts, "
               f"{int(acq['success'].sum())} successes, {int(acq['sim_steps'].sum())} sim steps, "
               f"{acq['wall_time_s'].sum():.0f} s; terminations {acq['termination'].value_counts().to_dict()})")
    if result.dataset_root is None:
        fail(f"{summary}: no demonstration to export; the acquisition table is in "
             f"{work_dir or out.with_name(out.name + '.units')}")
    dataset = DatasetLayout(Path(result.dataset_root))
    typer.echo(f"{summary}; {int(result.manifest['n_frames'].sum())} frames; wrote {result.dataset_root} "
               f"({dataset.demo_manifest.name}, {dataset.acquisition.name})")


@app.command("protocol-a")
def protocol_a(
    campaign: Path = typer.Option(_HELDOUT_OUTCOMES,
                                  help="Branch outcomes of the campaign on the held-out (non-historical) failures."),
    corpus: Path = typer.Option(_SHIPPED.source_corpus.folder,
                                help="Source corpus folder (source_episodes, source_traces, snapshots)."),
    out: Path = typer.Option(_SHIPPED.protocol_a.path,
                             help="Frozen set to write once (read-only, with a .sha256.json record); the snapshots "
                                  f"of its states go to <out stem>_snapshots{PARQUET}, the candidate pool to "
                                  f"<out stem>_pool{PARQUET}."),
    per_bin: int = typer.Option(STATES_PER_BIN, min=1, help="States per difficulty bin (hard, medium, easy)."),
    tau: float = typer.Option(TAU, help="Threshold τ of the windows."),
    exclude: Path = typer.Option(None, help="A frozen set whose states are removed from the candidates first: a "
                                            "validation set disjoint from the test set, by the same rule."),
) -> None:
    """Select and freeze Protocol A's in-distribution recovery states from held-out failed episodes."""
    require_file(campaign, "--campaign")
    if exclude is not None:
        require_file(exclude, "--exclude")
    require_dir(corpus, "--corpus")
    if out.exists():
        fail(f"--out: the frozen set {out} already exists; a frozen set is written once and never reselected")
    files = FrozenSetFiles(out)
    for side, what in ((files.snapshots, "frozen-set snapshots"), (files.pool, "candidate pool")):
        check_output(side, "--out", False, what=what)
    check_output(out, "--out", False)
    from kintsugi_sim.recovery.protocol_a import protocol_a_candidates, select_protocol_a
    from kintsugi_sim.recovery.select import load_source_corpus
    from kintsugi_stats.frozen_set import calibration_digest, write_frozen_set
    from kintsugi_stats.tables import read_table, validate_table, write_table

    snapshots_out, pool_out = files.snapshots, files.pool
    if out.exists():
        fail(f"--out: the frozen set {out} already exists; a frozen set is written once and never reselected")
    with one_line_errors(f"reading {campaign}"):
        outcomes = read_table(campaign, "branch_outcomes")
    with one_line_errors(f"reading {corpus}"):
        episodes, traces, snapshots = load_source_corpus(corpus)
    with one_line_errors("kintsugi recovery protocol-a"):
        candidates, windows = protocol_a_candidates(outcomes, episodes, traces, snapshots, tau=tau)
        excluded = {}
        if exclude is not None:
            from kintsugi_stats.frozen_set import read_frozen_set

            other, record = read_frozen_set(exclude)
            candidates = candidates[~candidates["state_id"].isin(set(other["state_id"]))].reset_index(drop=True)
            excluded = {"excluded_frozen_set": str(exclude), "excluded_sha256": record["sha256"],
                        "excluded_states": int(len(other))}
        result = select_protocol_a(candidates, windows, per_bin=per_bin)
    frozen = result.frozen
    import pandas as pd

    wanted = frozen["state_id"].tolist()
    corpus_snapshots = SourceTables(corpus).snapshots
    with one_line_errors(f"reading {corpus_snapshots}"):
        states = pd.read_parquet(corpus_snapshots, filters=[("state_id", "in", wanted)])
        states = states.set_index("state_id").loc[wanted].reset_index()  # frozen-set order
        validate_table(states, "snapshots")
    with one_line_errors("kintsugi recovery protocol-a"):
        validate_table(frozen, "protocol_a_frozen")
        write_table(states, snapshots_out, "snapshots")
        write_table(result.pool, pool_out, "frozen_pool")
    provenance = {"calibration_sha256": calibration_digest(candidates), "per_bin": per_bin, "tau": tau,
                  "round_robin_order": sorted(frozen["source_policy"].unique().tolist()),
                  "campaign": str(campaign), "snapshots_file": snapshots_out.name,
                  "held_out_episodes": int(len(windows)), "candidates": int(len(candidates)), **excluded}
    write_frozen_set(frozen, out, provenance)
    counts = result.counts
    typer.echo(f"{len(frozen)} frozen states from {frozen['source_episode_id'].nunique()} held-out episodes "
               f"({len(candidates)} candidates in {int(windows['selected'].sum())} windows); per policy and bin "
               f"{counts.to_dict('index')}; wrote {out}, {snapshots_out} and {pool_out}")
