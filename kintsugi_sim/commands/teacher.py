"""``kintsugi teacher ...`` commands (heavy imports stay inside the command bodies)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(no_args_is_help=True)

_DEFAULT_DIR = Path("data/teachers")
_DEFAULT_SEEDS = (42, 1234, 2026)


def _echo(line: str) -> None:
    typer.echo(line)


@app.command()
def train(
    seed: int = typer.Option(..., help="Training seed (the shipped teachers use 42, 1234, 2026)."),
    out: Path = typer.Option(_DEFAULT_DIR, help="Directory for teacher_s<seed>.pt and its history CSV."),
    iterations: Optional[int] = typer.Option(None, help="PPO iterations (default: the config's)."),
    config: str = typer.Option("default", help="Training config: 'default' or 'smoke'."),
) -> None:
    """Train one PPO privileged teacher (imitation warm start, rsl-rl PPO fine-tuning); logs progress."""
    from kintsugi_sim.teachers.config import config_by_name
    from kintsugi_sim.teachers.train import train_teacher

    try:
        cfg = config_by_name(config)
        if iterations is not None:
            cfg = cfg.with_ppo_iterations(iterations)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err
    result = train_teacher(seed, out, cfg, log=_echo)
    typer.echo(f"teacher seed {seed}: {result.checkpoint} (selected {result.selected}, "
               f"validation {result.validation}, wall {result.wall_time_s / 60:.1f} min)")


@app.command("eval")
def evaluate(
    checkpoint: List[Path] = typer.Option(
        None, help="Teacher checkpoint(s); default data/teachers/teacher_s{42,1234,2026}.pt that exist."),
    batches: int = typer.Option(7, help="Reset batches (paper: 7)."),
    envs: int = typer.Option(32, help="Environments per batch (paper: 32)."),
    seed: int = typer.Option(2026, help="Evaluation seed (the canonical one is 2026)."),
    noise_std: float = typer.Option(0.1, help="Teacher continuation noise (action units)."),
    out: Path = typer.Option(Path("data/teacher_nominal_episodes.parquet"), help="Episodes table to write."),
) -> None:
    """Canonical nominal evaluation of teachers; writes one episodes table (all teachers) and prints k/n."""
    import pandas as pd

    from kintsugi_sim.teachers.evaluate import evaluate_checkpoint
    from kintsugi_stats.tables import write_table

    paths = list(checkpoint) if checkpoint else [p for s in _DEFAULT_SEEDS
                                                 if (p := _DEFAULT_DIR / f"teacher_s{s}.pt").is_file()]
    if not paths:
        raise typer.BadParameter(f"no checkpoint given and none found in {_DEFAULT_DIR}")
    frames = []
    for path in paths:
        if not path.is_file():
            raise typer.BadParameter(f"checkpoint {path} does not exist")
        result = evaluate_checkpoint(path, batches=batches, num_envs=envs, seed=seed, noise_std=noise_std,
                                     progress=True)
        episodes = result.episodes.copy()
        episodes["episode_id"] = episodes["episode_id"] + f"-{path.stem}"
        frames.append(episodes)
        counts = episodes["termination"].value_counts().to_dict()
        typer.echo(f"{path}: nominal success {result.successes}/{result.episodes_total} "
                   f"({100 * result.success_rate:.2f} %); terminations {counts}")
    write_table(pd.concat(frames, ignore_index=True), out, "episodes")
    typer.echo(f"wrote {out}")


@app.command()
def audit(
    checkpoint: List[Path] = typer.Option(
        None, help="Teacher checkpoints (label = file stem); default data/teachers/teacher_s{42,1234,2026}.pt."),
    states: Optional[Path] = typer.Option(None, help="Ready states parquet (campaign STATE_COLUMNS)."),
    snapshots: Optional[Path] = typer.Option(None, help="Source snapshots table (e.g. data/snapshots.parquet); "
                                                        "with --episodes, states are drawn from it."),
    episodes: Optional[Path] = typer.Option(None, help="Source episodes table (data/source_episodes.parquet)."),
    n_states: int = typer.Option(256, help="Off-nominal states to draw or collect (paper: 256)."),
    attempts: int = typer.Option(5, help="Attempts per state and expert (paper: 5)."),
    tau: float = typer.Option(0.2, help="Threshold of the binary agreement."),
    seed: int = typer.Option(0, help="Campaign seed (states, branch seeds, bootstrap)."),
    noise_std: float = typer.Option(0.1, help="Continuation noise of every expert (action units)."),
    scripted: bool = typer.Option(True, help="Include the scripted expert."),
    workers: int = typer.Option(1, help="Worker processes (1 = in-process)."),
    out: Path = typer.Option(Path("data/teacher_audit.parquet"), help="Branch outcome table."),
    agreement_out: Path = typer.Option(Path("data/teacher_agreement.parquet"), help="Pairwise agreement table."),
) -> None:
    """Teacher-dependence audit: every expert attempts the same off-nominal states; agreement per pair.

    States: --states as given; else drawn from --snapshots/--episodes source tables; else collected from
    fresh degraded-expert source rollouts.
    """
    import pandas as pd

    from kintsugi_sim.executors import make_executor
    from kintsugi_sim.teachers.audit import (audit_experts, collect_off_nominal_states, run_teacher_audit,
                                             states_from_source_tables)
    from kintsugi_stats.tables import write_table

    paths = list(checkpoint) if checkpoint else [p for s in _DEFAULT_SEEDS
                                                 if (p := _DEFAULT_DIR / f"teacher_s{s}.pt").is_file()]
    try:
        experts = audit_experts({p.stem: p for p in paths}, noise_std=noise_std, include_scripted=scripted)
    except FileNotFoundError as err:
        raise typer.BadParameter(str(err)) from err
    if len(experts) < 2:
        raise typer.BadParameter(f"the audit needs at least two experts, found {list(experts)}")
    if (snapshots is None) != (episodes is None):
        raise typer.BadParameter("--snapshots and --episodes go together")
    if states is not None:
        table = pd.read_parquet(states)
    elif snapshots is not None:
        try:
            table = states_from_source_tables(pd.read_parquet(snapshots), pd.read_parquet(episodes), n_states,
                                              seed=seed)
        except ValueError as err:
            raise typer.BadParameter(str(err)) from err
    else:
        table = collect_off_nominal_states(n_states, seed=seed, progress=True)
    typer.echo(f"audit: {len(table)} states x {attempts} attempts x {len(experts)} experts ({list(experts)})")
    executor = make_executor("serial" if workers <= 1 else "local", num_workers=workers)
    result = run_teacher_audit(table, experts, attempts=attempts, tau=tau, campaign_seed=seed,
                               executor=executor, progress=True)
    write_table(result.outcomes, out, "branch_outcomes")
    agreement_out.parent.mkdir(parents=True, exist_ok=True)
    result.agreement.to_parquet(agreement_out, index=False)
    for row in result.totals.itertuples():
        typer.echo(f"{row.teacher}: {row.successes}/{row.trials} recoveries ({100 * row.rate:.1f} %)")
    typer.echo(result.agreement.to_string(index=False))
    typer.echo(f"wrote {out} and {agreement_out}")


@app.command("train-scratch")
def train_scratch(
    seed: int = typer.Option(7, help="Training seed of the from-scratch teacher."),
    out: Path = typer.Option(Path("data/teachers/scratch_s7"), help="Run directory (state, learning curve, "
                                                                    "teacher checkpoint); an existing run continues."),
    iterations: Optional[int] = typer.Option(None, help="Total PPO iterations to reach (default: the config's)."),
    config: str = typer.Option("scratch", help="'scratch' (Isaac Lab lift PPO recipe) or 'scratch-smoke'."),
    save_every: int = typer.Option(10, help="Iterations between saves of state and curve."),
    eval_every: int = typer.Option(50, help="Iterations between validation evaluations (0: none)."),
) -> None:
    """Train a PPO teacher from random weights (no imitation warm start); resumable: rerun to continue."""
    from kintsugi_sim.teachers.scratch import scratch_config, scratch_smoke_config, train_from_scratch

    configs = {"scratch": scratch_config, "scratch-smoke": scratch_smoke_config}
    if config not in configs:
        raise typer.BadParameter(f"--config must be one of {sorted(configs)}, got {config!r}")
    try:
        result = train_from_scratch(seed, out, configs[config](), iterations, save_every=save_every,
                                    eval_every=eval_every, log=_echo)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err
    last = result.curve.dropna(subset=["eval_success"]).tail(1)
    validation = (f"last validation {int(last['eval_successes'].iloc[0])}/{int(last['eval_episodes'].iloc[0])} "
                  f"at iteration {int(last['iteration'].iloc[0]) + 1}" if len(last) else "no validation yet")
    typer.echo(f"scratch teacher seed {seed}: iterations {result.start_iteration} -> {result.end_iteration}, "
               f"{validation}; wrote {result.checkpoint} and {out / 'learning_curve.csv'}")
