"""``kintsugi teacher ...`` commands.

Options and files are validated first (one-line errors, exit code 2, :mod:`kintsugi_sim.commands._cli_errors`);
torch, rsl-rl and MuJoCo are imported inside the command bodies after that.
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import (
    FORCE,
    check_output,
    fail,
    one_line_errors,
    require_extra,
    require_file,
    require_writable,
)
from kintsugi_stats.layout import DataLayout, ScratchRun, TeacherFiles
from kintsugi_stats.protocol import AUDIT_ATTEMPTS, TAU

app = typer.Typer(no_args_is_help=True)

_SHIPPED = DataLayout()
_DEFAULT_DIR = _SHIPPED.teachers
_DEFAULT_SEEDS = (42, 1234, 2026)
_DEFAULT_NAMES = ", ".join(TeacherFiles(_DEFAULT_DIR).checkpoint(seed).name for seed in _DEFAULT_SEEDS)
_RL_MODULES = ("mujoco", "torch", "rsl_rl")


class TrainConfig(str, Enum):
    """Teacher training configs (:data:`kintsugi_sim.teachers.config.CONFIGS`)."""

    default = "default"
    smoke = "smoke"


class ScratchConfig(str, Enum):
    """From-scratch PPO configs."""

    scratch = "scratch"
    scratch_smoke = "scratch-smoke"


def _require_rl(command: str) -> None:
    require_extra("rl", *_RL_MODULES, command=command)


def _default_checkpoints(given: list[Path] | None) -> list[Path]:
    if given:
        for path in given:
            require_file(path, "--checkpoint")
        return list(given)
    return [p for s in _DEFAULT_SEEDS if (p := TeacherFiles(_DEFAULT_DIR).checkpoint(s)).is_file()]


def _echo(line: str) -> None:
    typer.echo(line)


@app.command()
def train(
    seed: int = typer.Option(..., min=0, help="Training seed (the shipped teachers use 42, 1234, 2026)."),
    out: Path = typer.Option(_DEFAULT_DIR, help="Directory for teacher_s<seed>.pt and its history CSV."),
    iterations: int | None = typer.Option(None, min=1, help="PPO iterations (default: the config's)."),
    config: TrainConfig = typer.Option(TrainConfig.default, help="Training config."),
    force: bool = FORCE,
) -> None:
    """Train one PPO privileged teacher (imitation warm start, rsl-rl PPO fine-tuning); tqdm progress with ETA."""
    if out.exists() and not out.is_dir():
        fail(f"--out: {out} is a file, expected a folder")
    _require_rl("kintsugi teacher train")
    check_output(TeacherFiles(out).checkpoint(seed), "--out", force)
    check_output(TeacherFiles(out).history(seed), "--out", force)
    from kintsugi_sim.teachers.config import config_by_name
    from kintsugi_sim.teachers.train import train_teacher

    with one_line_errors():
        cfg = config_by_name(config.value)
        if iterations is not None:
            cfg = cfg.with_ppo_iterations(iterations)
    with one_line_errors():
        result = train_teacher(seed, out, cfg, log=_echo, progress=True)
    typer.echo(f"teacher seed {seed}: {result.checkpoint} (selected {result.selected}, "
               f"validation {result.validation}, wall {result.wall_time_s / 60:.1f} min)")


@app.command("eval")
def evaluate(
    checkpoint: list[Path] = typer.Option(
        None, help=f"Teacher checkpoint(s); default those of {_DEFAULT_NAMES} in {_DEFAULT_DIR} that exist."),
    batches: int = typer.Option(7, min=1, help="Reset batches (paper: 7)."),
    envs: int = typer.Option(32, min=1, help="Environments per batch (paper: 32)."),
    seed: int = typer.Option(2026, min=0, help="Evaluation seed (the canonical one is 2026)."),
    noise_std: float = typer.Option(0.1, min=0.0, help="Teacher continuation noise (action units, >= 0)."),
    out: Path = typer.Option(_SHIPPED.teacher_nominal_episodes, help="Episodes table to write."),
    force: bool = FORCE,
) -> None:
    """Canonical nominal evaluation of teachers; writes one episodes table (all teachers) and prints k/n."""
    paths = _default_checkpoints(checkpoint)
    if not paths:
        fail(f"no --checkpoint given and none of {_DEFAULT_NAMES} found in {_DEFAULT_DIR}")
    _require_rl("kintsugi teacher eval")
    check_output(out, "--out", force)
    import pandas as pd

    from kintsugi_sim.teachers.evaluate import evaluate_checkpoint
    from kintsugi_stats.tables import write_table

    frames = []
    for path in paths:
        with one_line_errors(f"checkpoint {path}"):
            result = evaluate_checkpoint(path, batches=batches, num_envs=envs, seed=seed, noise_std=noise_std,
                                         progress=True)
        episodes = result.episodes.copy()
        episodes["episode_id"] = episodes["episode_id"] + f"-{path.stem}"
        frames.append(episodes)
        counts = episodes["termination"].value_counts().to_dict()
        typer.echo(f"{path}: nominal success {result.successes}/{result.episodes_total} "
                   f"({100 * result.success_rate:.2f} %); terminations {counts}")
    with one_line_errors():
        write_table(pd.concat(frames, ignore_index=True), out, "episodes")
    typer.echo(f"wrote {out}")


@app.command()
def audit(
    checkpoint: list[Path] = typer.Option(
        None, help=f"Teacher checkpoints (label = file stem); default {_DEFAULT_NAMES} in {_DEFAULT_DIR}."),
    states: Path | None = typer.Option(None, help="Ready states parquet (campaign STATE_COLUMNS)."),
    snapshots: Path | None = typer.Option(None, help=f"Source snapshots table (e.g. {_SHIPPED.historical_sources.snapshots}); "
                                                        "with --episodes, states are drawn from it."),
    episodes: Path | None = typer.Option(None, help=f"Source episodes table ({_SHIPPED.historical_sources.episodes})."),
    n_states: int = typer.Option(256, min=1, help="Off-nominal states to draw or collect (paper: 256)."),
    attempts: int = typer.Option(AUDIT_ATTEMPTS, min=1, help="Attempts per state and expert (paper: 5)."),
    tau: float = typer.Option(TAU, help="Threshold of the binary agreement, in (0, 1)."),
    seed: int = typer.Option(0, min=0, help="Campaign seed (states, branch seeds, bootstrap)."),
    noise_std: float = typer.Option(0.1, min=0.0, help="Continuation noise of every expert (action units, >= 0)."),
    scripted: bool = typer.Option(True, help="Include the scripted expert."),
    workers: int = typer.Option(1, min=1, help="Worker processes (1 = in-process)."),
    out: Path = typer.Option(_SHIPPED.teacher_audit, help="Branch outcome table."),
    agreement_out: Path = typer.Option(_SHIPPED.teacher_agreement, help="Pairwise agreement table."),
    force: bool = FORCE,
) -> None:
    """Teacher-dependence audit: every expert attempts the same off-nominal states; agreement per pair.

    States: --states as given; else drawn from --snapshots/--episodes source tables; else collected from
    fresh degraded-expert source rollouts.
    """
    if not 0.0 < tau < 1.0:
        fail(f"--tau must lie in (0, 1), got {tau}")
    if (snapshots is None) != (episodes is None):
        fail("--snapshots and --episodes go together")
    paths = _default_checkpoints(checkpoint)
    if len(paths) + int(scripted) < 2:
        fail(f"the audit needs at least two experts, found {[p.stem for p in paths] + ['scripted'] * scripted}")
    for path, option in ((states, "--states"), (snapshots, "--snapshots"), (episodes, "--episodes")):
        if path is not None:
            require_file(path, option)
    _require_rl("kintsugi teacher audit")
    check_output(out, "--out", force)
    check_output(agreement_out, "--agreement-out", force)
    import pandas as pd

    from kintsugi_sim.executors import make_executor
    from kintsugi_sim.teachers.audit import (
        audit_experts,
        collect_off_nominal_states,
        run_teacher_audit,
        states_from_source_tables,
    )
    from kintsugi_stats.tables import read_table, write_table

    with one_line_errors():
        experts = audit_experts({p.stem: p for p in paths}, noise_std=noise_std, include_scripted=scripted)
    if states is not None:
        with one_line_errors(f"reading {states}"):
            table = pd.read_parquet(states)
    elif snapshots is not None:
        with one_line_errors(f"drawing states from {snapshots} and {episodes}"):
            table = states_from_source_tables(read_table(snapshots, "snapshots"), read_table(episodes, "episodes"),
                                              n_states, seed=seed)
    else:
        table = collect_off_nominal_states(n_states, seed=seed, progress=True)
    typer.echo(f"audit: {len(table)} states x {attempts} attempts x {len(experts)} experts ({list(experts)})")
    executor = make_executor("serial" if workers <= 1 else "local", num_workers=workers)
    with one_line_errors():
        result = run_teacher_audit(table, experts, attempts=attempts, tau=tau, campaign_seed=seed,
                                   executor=executor, progress=True)
        write_table(result.outcomes, out, "branch_outcomes")
        write_table(result.agreement, agreement_out, "teacher_agreement")
    for row in result.totals.itertuples():
        typer.echo(f"{row.teacher}: {row.successes}/{row.trials} recoveries ({100 * row.rate:.1f} %)")
    typer.echo(result.agreement.to_string(index=False))
    typer.echo(f"wrote {out} and {agreement_out}")


@app.command("train-scratch")
def train_scratch(
    seed: int = typer.Option(7, help="Training seed of the from-scratch teacher."),
    out: Path | None = typer.Option(
        None, help="Run folder (state, learning curve, teacher checkpoint); an existing run continues (the run is "
                   f"resumable).  Default: scratch_s<seed> in the current folder, a new one, never {_SHIPPED.root}/."),
    iterations: int | None = typer.Option(None, min=1,
                                             help="Total PPO iterations to reach (default: the config's)."),
    config: ScratchConfig = typer.Option(ScratchConfig.scratch,
                                         help="scratch (Isaac Lab lift PPO recipe) or scratch-smoke."),
    save_every: int = typer.Option(10, min=1, help="Iterations between saves of state and curve."),
    eval_every: int = typer.Option(50, min=0, help="Iterations between validation evaluations (0: none)."),
    max_wall_minutes: float | None = typer.Option(None, min=0.001,
                                                     help="Training wall-time budget of the whole run, minutes "
                                                          "summed over resumptions (shipped scratch teacher: 180)."),
) -> None:
    """Train a PPO teacher from random weights (no imitation warm start); resumable: rerun to continue."""
    out = out if out is not None else TeacherFiles(Path()).scratch_run(seed).folder
    if out.exists() and not out.is_dir():
        fail(f"--out: {out} is a file, expected a run folder")
    _require_rl("kintsugi teacher train-scratch")
    require_writable(out, "--out")
    from kintsugi_sim.teachers.scratch import scratch_config, scratch_smoke_config, train_from_scratch

    configs = {"scratch": scratch_config, "scratch-smoke": scratch_smoke_config}
    with one_line_errors():
        result = train_from_scratch(seed, out, configs[config.value](), iterations, save_every=save_every,
                                    eval_every=eval_every, log=_echo,
                                    max_wall_time_s=None if max_wall_minutes is None else 60.0 * max_wall_minutes)
    last = result.curve.dropna(subset=["eval_success"]).tail(1)
    validation = (f"last validation {int(last['eval_successes'].iloc[0])}/{int(last['eval_episodes'].iloc[0])} "
                  f"at iteration {int(last['iteration'].iloc[0]) + 1}" if len(last) else "no validation yet")
    typer.echo(f"scratch teacher seed {seed}: iterations {result.start_iteration} -> {result.end_iteration}, "
               f"{validation}; wrote {result.checkpoint} and {ScratchRun(out, seed).curve}")
