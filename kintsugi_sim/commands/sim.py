"""``kintsugi sim ...`` commands (heavy imports stay inside the command bodies)."""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(no_args_is_help=True)


@app.command()
def nominal(
    batches: int = typer.Option(7, help="Reset batches (paper: 7)."),
    envs: int = typer.Option(32, help="Environments per batch (paper: 32)."),
    seed: int = typer.Option(2026, help="Evaluation seed (reset and expert seeds derive from it)."),
    noise_std: float = typer.Option(0.1, help="Scripted expert continuation noise (action units)."),
    noise_correlation: float = typer.Option(0.0, help="AR(1) coefficient ρ of that noise (0 = i.i.d.)."),
    out: Path = typer.Option(Path("data/nominal_episodes.parquet"), help="Episodes table to write."),
) -> None:
    """Canonical nominal evaluation of the scripted expert; writes the episodes table and prints k/n."""
    from kintsugi_sim.episodes import run_nominal_evaluation
    from kintsugi_stats.tables import write_table

    result = run_nominal_evaluation(batches=batches, num_envs=envs, seed=seed, noise_std=noise_std,
                                    noise_correlation=noise_correlation, progress=True)
    write_table(result.episodes, out, "episodes")
    counts = result.episodes["termination"].value_counts().to_dict()
    typer.echo(f"nominal success {result.successes}/{result.episodes_total} ({100 * result.success_rate:.2f} %); "
               f"terminations {counts}; wrote {out}")


# ===================================================================================================
# Source rollouts and restore-and-branch measurement (issue 4; owner: branching).  Kept as one block
# so the two command groups' authors can edit the file independently.
# ===================================================================================================

from typing import Optional  # noqa: E402  (kept inside this block on purpose)


@app.command()
def rollouts(
    batches: int = typer.Option(4, help="Reset batches (reset_id 0..batches-1)."),
    envs: int = typer.Option(16, help="Slots per reset batch."),
    seed: int = typer.Option(0, help="Campaign seed: reset and perturbation seeds derive from it."),
    checkpoint_every: int = typer.Option(10, help="Snapshot period k in control steps."),
    noise_std: float = typer.Option(0.3, help="Action noise of the degraded scripted expert."),
    keep: str = typer.Option("failed", help="Snapshots to keep: failed | all | none."),
    out_dir: Path = typer.Option(Path("data"), help="Folder for source_episodes / source_traces / snapshots."),
) -> None:
    """Run the degraded source policy; write episodes, traces and snapshots of its failed episodes."""
    import functools

    from kintsugi_sim.experts.degraded import degraded_expert_factory
    from kintsugi_sim.rollouts import run_source_rollouts, write_source_rollouts

    result = run_source_rollouts(functools.partial(degraded_expert_factory, noise_std=noise_std), batches, envs,
                                 campaign_seed=seed, checkpoint_every=checkpoint_every, keep=keep, progress=True)
    paths = write_source_rollouts(result, out_dir)
    ep = result.episodes
    failed = int((~ep["success"]).sum())
    modes = ep.loc[~ep["success"], "failure_mode"].value_counts().to_dict() if "failure_mode" in ep else {}
    typer.echo(f"{len(ep)} episodes, {failed} failed (by mode {modes}); {len(result.snapshots)} snapshots; "
               f"wrote {', '.join(str(p) for p in paths.values())}")


@app.command()
def branch(
    data: Path = typer.Option(Path("data"), help="Folder with source_episodes.parquet and snapshots.parquet."),
    out: Path = typer.Option(Path("data/branch_outcomes.parquet"), help="Branch outcome table to write."),
    store: Optional[Path] = typer.Option(None, help="Resumable trial store (default: <out>.store/)."),
    keep_store: bool = typer.Option(False, help="Keep the trial store after the table is written."),
    executor: str = typer.Option("local", help="serial | local (process pool) | ray."),
    workers: Optional[int] = typer.Option(None, help="Workers (default: the machine's CPUs)."),
    ray_address: Optional[str] = typer.Option(None, help="Existing Ray cluster address (with --executor ray)."),
    budgets: str = typer.Option("5,15,30", help="Ladder of total trials per state."),
    tau: float = typer.Option(0.2, help="Recoverability threshold τ."),
    horizon: int = typer.Option(240, help="Policy-step limit H per continuation."),
    rule: str = typer.Option("batch", help="Ladder rule: batch | per_slot | anytime."),
    seed: int = typer.Option(0, help="Campaign seed of the branch-seed schedule."),
    noise_std: float = typer.Option(0.3, help="Continuation noise ν of the scripted expert (action units)."),
    noise_correlation: float = typer.Option(
        0.8, help="AR(1) coefficient ρ of the continuation noise per control step (0 = i.i.d.)."),
    envs: int = typer.Option(8, help="Slots per worker environment."),
) -> None:
    """Restore-and-branch every snapshot along the budget ladder; resumable (rerun the same command)."""
    import functools
    import shutil
    import time

    from kintsugi_sim.campaign import branch_states, measure_recoverability
    from kintsugi_sim.executors import make_executor
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_stats.tables import read_table, write_table

    try:
        ladder = tuple(int(b) for b in budgets.split(","))
    except ValueError:
        raise typer.BadParameter(f"--budgets must be comma-separated integers, got {budgets!r}") from None
    states = branch_states(read_table(data / "snapshots.parquet", "snapshots"),
                           read_table(data / "source_episodes.parquet", "episodes"))
    states = states[states["eligible"]]
    store = store or out.with_name(out.name + ".store")
    started = time.perf_counter()
    with make_executor(executor, workers, ray_address) as pool:
        result = measure_recoverability(
            states, functools.partial(ScriptedExpert, noise_std=noise_std, noise_correlation=noise_correlation),
            ladder, tau, horizon, rule=rule,
            campaign_seed=seed, store_dir=store, executor=pool, num_envs=envs, progress=True,
        )
    write_table(result.outcomes, out, "branch_outcomes")
    wall = time.perf_counter() - started
    if not keep_store:
        shutil.rmtree(store, ignore_errors=True)
    per_state = result.outcomes.groupby("state_id").size().value_counts().sort_index().to_dict()
    typer.echo(f"{len(result.outcomes)} trials on {len(states)} states (trials per state: {per_state}); "
               f"{result.resumed_trials} resumed from the store; {result.stats.trials} run now in {wall:.1f} s "
               f"({result.stats.trials / max(wall, 1e-9):.1f} trials/s, "
               f"{result.stats.policy_steps / max(wall, 1e-9):.0f} policy steps/s) on {pool.describe()}; wrote {out}")
