"""``kintsugi protocol-g ...``: conditions, candidate pool, calibration, frozen set, teacher evaluation.

Run in this order (each step reads the previous one's files under ``--dir``, default ``data/protocol_g``)::

    kintsugi protocol-g conditions      # conditions.parquet (profiles, families, distractor layouts)
    kintsugi protocol-g pool            # pool.parquet, pool_snapshots.parquet, pool_episodes.parquet
    kintsugi protocol-g calibrate       # calibration_outcomes.parquet (resumable: work/calibration.store/)
    kintsugi protocol-g freeze          # frozen_set.parquet + frozen_set.sha256.json (written once)
    kintsugi protocol-g evaluate        # teacher_eval.parquet (eval_outcomes rows)

Heavy imports stay inside the command bodies.
"""

from __future__ import annotations

import os
from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import (
    FORCE,
    check_output,
    fail,
    one_line_errors,
    parse_workers,
    require_extra,
    require_file,
)
from kintsugi_sim.commands.sim import ExecutorKind
from kintsugi_stats.layout import DataLayout, ProtocolGLayout
from kintsugi_stats.protocol import PROTOCOL_G_ATTEMPTS, STATES_PER_BIN

app = typer.Typer(no_args_is_help=True)

_DIR = DataLayout().protocol_g.folder
_TEACHER = DataLayout().teacher(42)
_NOISE = 0.1


def _teacher_factory(checkpoint: Path, noise_std: float):
    import functools

    from kintsugi_sim.experts.ppo import ppo_expert_factory

    require_file(checkpoint, "--teacher")
    return functools.partial(ppo_expert_factory, checkpoint=str(checkpoint), noise_std=float(noise_std))


def _single_threaded() -> None:
    # Worker processes inherit this; one intra-op thread per process is fastest on a 2-core machine.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def _check_outputs(directory: Path, names: tuple[str, ...], force: bool) -> None:
    """Refuse ``--dir`` when it is a file or holds the outputs ``names`` (:class:`ProtocolGLayout` properties)."""
    if directory.exists() and not directory.is_dir():
        fail(f"--dir: {directory} is a file, expected the Protocol G folder")
    for name in names:
        check_output(getattr(ProtocolGLayout(directory), name), "--dir", force)


def _executor(kind: ExecutorKind, workers: str):
    from kintsugi_sim.executors import make_executor

    return make_executor(kind.value, parse_workers(workers))


@app.command()
def conditions(directory: Path = typer.Option(_DIR, "--dir", help="Protocol G folder."), force: bool = FORCE) -> None:
    """Write the conditions table: the 8 conditions, their profile ranges, distractor family and layout."""
    require_extra("sim", "mujoco", command="protocol-g conditions")
    _check_outputs(directory, ("conditions",), force)
    from kintsugi_sim.protocol_g.tables import conditions_table
    from kintsugi_stats.tables import write_table

    with one_line_errors():
        table = conditions_table()
        path = write_table(table, ProtocolGLayout(directory).conditions, "protocol_g_conditions")
    typer.echo(table.drop(columns=["distractors"]).to_string(index=False))
    typer.echo(f"wrote {path}")


@app.command()
def pool(
    directory: Path = typer.Option(_DIR, "--dir", help="Protocol G folder."),
    teacher: Path = typer.Option(_TEACHER, help="Teacher checkpoint (paper: seed 42)."),
    noise_std: float = typer.Option(_NOISE, help="Teacher action noise during collection (action units)."),
    envs: int = typer.Option(16, help="Environments per condition (paper: 16)."),
    steps: int = typer.Option(160, help="Control steps per condition (paper: 160)."),
    snapshot_every: int = typer.Option(20, help="Snapshot period in control steps (paper: 20)."),
    perturbations: int = typer.Option(2, help="Cube XY/yaw perturbations per snapshot (paper: 2)."),
    condition: list[str] = typer.Option(None, help="Only these condition IDs (default: all 8)."),
    force: bool = FORCE,
) -> None:
    """Collect the candidate pool with the teacher in every condition; writes pool tables (about a minute; rerun from scratch)."""
    require_extra("rl", "mujoco", "torch", "rsl_rl", command="protocol-g pool")

    _check_outputs(directory, ("pool", "pool_snapshots", "pool_episodes"), force)
    _single_threaded()
    from tqdm.auto import tqdm

    from kintsugi_sim.protocol_g.pool import collect_candidates, merge_pools
    from kintsugi_sim.protocol_g.tables import write_pool
    from kintsugi_sim.task.conditions import condition_by_id, protocol_g_conditions

    with one_line_errors():
        factory = _teacher_factory(teacher, noise_std)
        chosen = [condition_by_id(c) for c in condition] if condition else protocol_g_conditions()
        pools = []
        for cond in tqdm(chosen, desc="pool", unit="condition"):
            pools.append(collect_candidates(cond, factory, num_envs=envs, steps=steps,
                                            snapshot_every=snapshot_every, perturbations=perturbations))
        merged = merge_pools(pools)
        paths = write_pool(merged, directory)
    kinds = merged.states["candidate_kind"].value_counts().to_dict()
    typer.echo(f"{len(merged.states)} candidates {kinds} in {len(chosen)} conditions; "
               f"{merged.missing_perturbations} perturbations without a valid draw; "
               f"wrote {', '.join(str(p) for p in paths)}")


@app.command()
def calibrate(
    directory: Path = typer.Option(_DIR, "--dir", help="Protocol G folder (pool tables)."),
    teacher: Path = typer.Option(_TEACHER, help="Teacher checkpoint."),
    noise_std: float = typer.Option(_NOISE, help="Teacher continuation noise ν (action units)."),
    trials: int = typer.Option(15, help="Calibration continuations per candidate (paper: 15)."),
    executor: ExecutorKind = typer.Option(ExecutorKind.local, help="Where work units run (local = process pool)."),
    workers: str = typer.Option("auto", help="Workers, or 'auto' (the machine's CPUs)."),
    envs: int = typer.Option(8, help="Slots per worker environment."),
    waves: int = typer.Option(12, help="Hash-drawn subsets measured one after the other (each spans all conditions)."),
    force: bool = FORCE,
) -> None:
    """15 teacher continuations from every candidate; resumable (rerun the same command after a stop)."""
    require_extra("rl", "mujoco", "torch", "rsl_rl", command="protocol-g calibrate")
    _check_outputs(directory, ("calibration",), force)
    _single_threaded()
    import time

    from kintsugi_sim.protocol_g.measure import calibrate as run_calibration
    from kintsugi_sim.protocol_g.tables import read_pool_states, work_dir
    from kintsugi_stats.tables import write_table

    out = ProtocolGLayout(directory).calibration
    with one_line_errors():
        states = read_pool_states(directory)
        factory = _teacher_factory(teacher, noise_std)
        started = time.perf_counter()
        with _executor(executor, workers) as pool:
            result = run_calibration(states, factory, trials=trials,
                                     store_dir=work_dir(directory) / "calibration.store",
                                     executor=pool, num_envs=envs, waves=waves, progress=True)
            described = pool.describe()
        if result.complete:
            write_table(result.outcomes, out, "branch_outcomes")
    wall = time.perf_counter() - started
    run_now = result.stats.trials
    typer.echo(f"{len(result.outcomes)} calibration trials on {len(states)} candidates ({result.waves_done}/{waves} "
               f"waves); {result.resumed_trials} resumed from the store; {run_now} run now in {wall:.0f} s "
               f"({run_now / max(wall, 1e-9):.1f} trials/s, {result.stats.policy_steps / max(wall, 1e-9):.0f} "
               f"policy steps/s) on {described}; " + (f"wrote {out}" if result.complete else "not complete"))


@app.command()
def freeze(
    directory: Path = typer.Option(_DIR, "--dir", help="Protocol G folder (pool + calibration)."),
    per_bin: int = typer.Option(STATES_PER_BIN, help="Frozen states per difficulty bin (paper: 30)."),
    allow_short_bins: bool = typer.Option(False, help="Let a bin with fewer candidates give all it has (pilots)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing pool bins table (the frozen set "
                                                      "itself is never replaced)."),
) -> None:
    """Select the balanced frozen set from the calibration counts and write it once (refuses to overwrite)."""
    from kintsugi_sim.protocol_g.tables import freeze_from_tables

    if ProtocolGLayout(directory).frozen_set.exists():
        fail(f"--dir: the frozen set {ProtocolGLayout(directory).frozen_set} already exists; it is written once and "
             f"never reselected")
    _check_outputs(directory, ("pool_bins",), force)

    with one_line_errors():
        try:
            frozen, path = freeze_from_tables(directory, per_bin=per_bin,
                                              short_bins="take_all" if allow_short_bins else "error")
        except FileExistsError as err:  # not an input error of the shared helper, but one here
            fail(str(err))
    counts = frozen.groupby(["condition_id", "bin"]).size().unstack(fill_value=0)
    typer.echo(counts.to_string())
    typer.echo(f"{len(frozen)} frozen states; wrote {path} (and its hash file)")


@app.command()
def evaluate(
    directory: Path = typer.Option(_DIR, "--dir", help="Protocol G folder (frozen set)."),
    teacher: Path = typer.Option(_TEACHER, help="Teacher checkpoint."),
    noise_std: float = typer.Option(_NOISE, help="Teacher continuation noise ν (action units)."),
    variant: str = typer.Option("teacher-s42", help="eval_outcomes variant label."),
    training_seed: int = typer.Option(42, help="Training seed of the teacher (eval_outcomes column)."),
    attempts: int = typer.Option(PROTOCOL_G_ATTEMPTS, help="Fresh attempts per frozen state (paper: 5)."),
    nominal: int = typer.Option(4, help="Nominal-start episodes per condition (paper: 4)."),
    executor: ExecutorKind = typer.Option(ExecutorKind.local, help="Where work units run (local = process pool)."),
    workers: str = typer.Option("auto", help="Workers, or 'auto'."),
    envs: int = typer.Option(8, help="Slots per worker environment."),
    resamples: int = typer.Option(10_000, help="State-bootstrap resamples (paper: 10 000)."),
    force: bool = FORCE,
) -> None:
    """Teacher evaluation on the frozen set (separate seed schedule) plus nominal starts; eval_outcomes rows."""
    require_extra("rl", "mujoco", "torch", "rsl_rl", command="protocol-g evaluate")
    _check_outputs(directory, ("teacher_eval",), force)
    _single_threaded()
    from kintsugi_sim.protocol_g.tables import evaluate_teacher_tables

    with one_line_errors():
        factory = _teacher_factory(teacher, noise_std)
        with _executor(executor, workers) as pool:
            summary, path = evaluate_teacher_tables(directory, factory, variant=variant, training_seed=training_seed,
                                                    attempts=attempts, nominal_episodes=nominal, executor=pool,
                                                    num_envs=envs, n_resamples=resamples)
    typer.echo(summary)
    typer.echo(f"wrote {path}")
