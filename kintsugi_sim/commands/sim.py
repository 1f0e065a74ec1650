"""``kintsugi sim ...`` commands.

Every command validates its options and input files first (one-line errors, exit code 2, see
:mod:`kintsugi_sim.commands._cli_errors`) and imports MuJoCo / Ray only inside the command body after that.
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
    parse_int_list,
    parse_workers,
    require_dir,
    require_extra,
    require_file,
)
from kintsugi_sim.commands._source_options import (
    BATCHES,
    CHECKPOINT_EVERY,
    DISTURBANCE_SEED,
    ENVS,
    KEEP,
    SEED,
    KeepSnapshots,
    check_source_folder,
    disturbance_schedule,
    rollout_settings,
)
from kintsugi_stats.layout import PARQUET, DataLayout, SourceTables, branch_campaigns_beside

app = typer.Typer(no_args_is_help=True)

_SIM_MODULES = ("mujoco", "gymnasium")

_SHIPPED = DataLayout()


_BRANCH_OUT = _SHIPPED.branch_outcomes()
_CAMPAIGN_OUT_HELP = (
    "Per-stage campaign record (branch_campaigns table); default: beside --out, named from it "
    f"({_SHIPPED.branch_outcomes('X').name} gives {_SHIPPED.branch_campaigns('X').name}, "
    f"other{PARQUET} gives {branch_campaigns_beside(Path(f'other{PARQUET}'))}).")


class ExecutorKind(str, Enum):
    """Where branch work units run."""

    serial = "serial"
    local = "local"
    ray = "ray"


class LadderRule(str, Enum):
    """Refinement rule of the budget ladder (``kintsugi_stats.plan_next_stage``)."""

    batch = "batch"
    per_slot = "per_slot"
    anytime = "anytime"
    frontier = "frontier"


class ClockMode(str, Enum):
    """How the episode clock bounds a continuation (see :mod:`kintsugi_sim.campaign_config`)."""

    remaining_budget = "remaining_budget"
    fixed = "fixed"


class TeacherNoise(str, Enum):
    """Continuation randomness ν of a PPO teacher branching (``sim branch --teacher``)."""

    policy = "policy"
    ar1 = "ar1"


def _check_noise(noise_std: float, noise_correlation: float | None = None) -> None:
    if not noise_std >= 0:
        fail(f"--noise-std must be >= 0, got {noise_std}")
    if noise_correlation is not None and not 0.0 <= noise_correlation < 1.0:
        fail(f"--noise-correlation must lie in [0, 1), got {noise_correlation}")


@app.command()
def nominal(
    batches: int = typer.Option(7, min=1, help="Reset batches (paper: 7)."),
    envs: int = typer.Option(32, min=1, help="Environments per batch (paper: 32)."),
    seed: int = typer.Option(2026, min=0, help="Evaluation seed (reset and expert seeds derive from it)."),
    noise_std: float = typer.Option(0.1, help="Scripted expert continuation noise (action units, >= 0)."),
    noise_correlation: float = typer.Option(0.0, help="AR(1) coefficient ρ of that noise, in [0, 1) (0 = i.i.d.)."),
    out: Path = typer.Option(_SHIPPED.nominal_episodes, help="Episodes table to write."),
    force: bool = FORCE,
) -> None:
    """Canonical nominal evaluation of the scripted expert; writes the episodes table and prints k/n."""
    _check_noise(noise_std, noise_correlation)
    require_extra("sim", *_SIM_MODULES, command="kintsugi sim")
    check_output(out, "--out", force)
    from kintsugi_sim.episodes import run_nominal_evaluation
    from kintsugi_stats.tables import write_table

    with one_line_errors():
        result = run_nominal_evaluation(batches=batches, num_envs=envs, seed=seed, noise_std=noise_std,
                                        noise_correlation=noise_correlation, progress=True)
        write_table(result.episodes, out, "episodes")
    counts = result.episodes["termination"].value_counts().to_dict()
    typer.echo(f"nominal success {result.successes}/{result.episodes_total} ({100 * result.success_rate:.2f} %); "
               f"terminations {counts}; wrote {out}")


# ===================================================================================================
# Source rollouts and restore-and-branch measurement.  Kept as one block so the two command groups can be
# edited independently.
# ===================================================================================================


@app.command()
def rollouts(
    batches: int = BATCHES,
    envs: int = ENVS,
    seed: int = SEED,
    checkpoint_every: int = CHECKPOINT_EVERY,
    noise_std: float = typer.Option(0.3, help="Action noise of the degraded scripted expert (>= 0)."),
    keep: KeepSnapshots = KEEP,
    out_dir: Path = typer.Option(Path("source_rollouts"),
                                 help="Folder for source_episodes / source_traces / snapshots (a new folder "
                                      f"under the current one by default, never {_SHIPPED.root}/)."),
    policy_checkpoint: Path | None = typer.Option(
        None, help="Visuomotor policy folder (kintsugi policy train --out): roll it out instead of the degraded expert."),
    teacher: Path | None = typer.Option(
        None, help="PPO teacher checkpoint: roll the teacher out (noise-free mean actions) instead of the degraded expert."),
    disturbed: bool = typer.Option(False, help="Run under Protocol B's disturbance schedule (kintsugi_sim.disturbances)."),
    disturbance_seed: int = DISTURBANCE_SEED,
    tag: str | None = typer.Option(None, help="Head of the episode IDs (default: from the policy ID)."),
    force: bool = FORCE,
) -> None:
    """Run a source policy (degraded expert by default); write episodes, traces and snapshots of its failures."""
    _check_noise(noise_std)
    settings = rollout_settings(batches, envs, seed, checkpoint_every, keep)
    schedule = disturbance_schedule(disturbance_seed)
    if policy_checkpoint is not None and teacher is not None:
        fail("--policy-checkpoint and --teacher are alternatives; pass one")
    if teacher is not None:
        require_file(teacher, "--teacher")
    if policy_checkpoint is not None:
        require_dir(policy_checkpoint, "--policy-checkpoint")
    require_extra("sim", *_SIM_MODULES, command="kintsugi sim")
    check_source_folder(out_dir, force)
    if policy_checkpoint is not None:
        from kintsugi_sim.commands._gl_backend import ensure_gl_backend
        from kintsugi_sim.commands.policy import checked_image_size

        image_size = checked_image_size(policy_checkpoint, None)
        ensure_gl_backend("kintsugi sim rollouts --policy-checkpoint")
    import functools

    from kintsugi_sim.experts.degraded import degraded_expert_factory
    from kintsugi_sim.rollouts import run_source_rollouts, write_source_rollouts

    with one_line_errors():
        disturbances = schedule if disturbed else None
        env_factory = None
        if disturbances is not None:
            from kintsugi_sim.disturbances import DisturbedEnv
            from kintsugi_sim.task.env import make_env

            def env_factory(n: int):
                return DisturbedEnv(make_env(n, seed=seed), disturbances)
        if policy_checkpoint is not None:  # a learned policy's failures as recovery sources
            from kintsugi_sim.policy.rollout import policy_source_rollouts

            result = policy_source_rollouts(policy_checkpoint, settings, progress=True, disturbances=disturbances,
                                            source_tag=tag, image_size=image_size)
        else:
            if teacher is not None:
                from kintsugi_sim.experts.ppo import PPOExpert

                factory = functools.partial(PPOExpert.from_checkpoint, teacher, noise_std=0.0)
            else:
                factory = functools.partial(degraded_expert_factory, noise_std=noise_std)
            result = run_source_rollouts(factory, settings, progress=True, env_factory=env_factory, source_tag=tag)
        paths = write_source_rollouts(result, out_dir)
    ep = result.episodes
    failed = int((~ep["success"]).sum())
    modes = ep.loc[~ep["success"], "failure_mode"].value_counts().to_dict() if "failure_mode" in ep else {}
    typer.echo(f"{len(ep)} episodes, {failed} failed (by mode {modes}); {len(result.snapshots)} snapshots; "
               f"wrote {', '.join(str(p) for p in paths.values())}")


@app.command()
def corpus(
    part: list[str] = typer.Option(..., help="GROUP=FOLDER of a source-rollout folder (repeat; a group may have several)."),
    failures: list[str] = typer.Option(..., help="GROUP=N failed episodes to keep per group (repeat), e.g. v0=167."),
    historical: int = typer.Option(127, min=0, help="Historical subset size (split over groups like the mix)."),
    seed: int = typer.Option(0, min=0, help="Seed of the selection order."),
    out_dir: Path = typer.Option(_SHIPPED.source_corpus.folder, help="Folder for the corpus tables."),
    force: bool = FORCE,
) -> None:
    """Assemble the source corpus (paper: 167 learned-policy + 33 teacher failures, 127 historical)."""
    def pairs(values: list[str], name: str) -> list[tuple[str, str]]:
        out = []
        for value in values:
            key, sep, rest = value.partition("=")
            if not sep or not key or not rest:
                fail(f"--{name}: expected GROUP=VALUE, got {value!r}")
            out.append((key, rest))
        return out

    parts = pairs(part, "part")
    for _, folder in parts:
        require_dir(Path(folder), "--part")
    counts = {}
    for key, value in pairs(failures, "failures"):
        if not value.isdigit():
            fail(f"--failures: {key}={value!r} is not a non-negative integer")
        counts[key] = int(value)
    check_source_folder(out_dir, force)
    from kintsugi_sim.source_corpus import assemble_source_corpus, write_source_corpus

    with one_line_errors("kintsugi sim corpus"):
        result = assemble_source_corpus(parts, counts, historical, seed=seed)
        paths = write_source_corpus(result, out_dir)
    typer.echo(result.summary().to_string(index=False))
    typer.echo(f"{len(result.episodes)} failed episodes, {int(result.episodes['historical'].sum())} historical; "
               f"{len(result.snapshots)} snapshots; wrote {', '.join(str(p) for p in paths.values())}")


@app.command()
def branch(
    data: Path = typer.Option(_SHIPPED.root, help=f"Folder with {_SHIPPED.historical_sources.episodes.name} and "
                                                  f"{_SHIPPED.historical_sources.snapshots.name}."),
    out: Path = typer.Option(_BRANCH_OUT, help="Branch outcome table to write."),
    campaign_out: Path | None = typer.Option(None, help=_CAMPAIGN_OUT_HELP),
    store: Path | None = typer.Option(None, help="Resumable trial store [default: <out>.store/]."),
    keep_store: bool = typer.Option(False, help="Keep the trial store after the tables are written."),
    executor: ExecutorKind = typer.Option(ExecutorKind.local, help="Where work units run (local = process pool)."),
    workers: str = typer.Option("auto", help="Worker processes: a positive integer, or 'auto' (the machine's CPUs)."),
    ray_address: str | None = typer.Option(None, help="Existing Ray cluster address (with --executor ray)."),
    physics_threads: int = typer.Option(
        0, min=0, help="Threads per worker env on MuJoCo's batch executor (bit-identical tables); 0 = the loop "
                       "engine. One machine: --executor serial --physics-threads <cores>."),
    budgets: str = typer.Option("5,15,30", help="Ladder of total trials per state (strictly increasing)."),
    tau: float = typer.Option(0.2, help="Recoverability threshold τ in (0, 1)."),
    horizon: int = typer.Option(240, min=1, help="Policy-step limit H per continuation."),
    clock: ClockMode = typer.Option(ClockMode.remaining_budget,
                                    help="remaining_budget: at most min(H, 250 - episode step) steps (paper); "
                                         "fixed: H steps whatever the episode clock (sensitivity variant)."),
    rule: LadderRule = typer.Option(LadderRule.batch, help="Ladder refinement rule."),
    seed: int = typer.Option(0, min=0, help="Campaign seed of the branch-seed schedule."),
    noise_std: float = typer.Option(0.3, help="Continuation noise ν of the scripted expert, or of the teacher with "
                                              "--teacher-noise ar1 (stationary std, action units, >= 0)."),
    noise_correlation: float = typer.Option(
        0.8, help="AR(1) coefficient ρ of the continuation noise per control step, in [0, 1) (0 = i.i.d.)."),
    envs: int = typer.Option(8, min=1, help="Slots per worker environment."),
    teacher: Path | None = typer.Option(
        None, help="Branch with this PPO teacher checkpoint instead of the scripted expert (see --teacher-noise)."),
    teacher_noise: TeacherNoise = typer.Option(
        TeacherNoise.policy,
        help="With --teacher: policy = sample the teacher's own Gaussian per trial seed (--noise-std/"
             "--noise-correlation unused); ar1 = the teacher's mean action plus the scripted expert's AR(1) "
             "noise of --noise-std / --noise-correlation, seeded per trial (docs/horizon_experts.md)."),
    only_episodes: str | None = typer.Option(
        None, "--episodes", help="Comma-separated source_episode_id values to branch [default: every failed episode]."),
    historical_only: bool = typer.Option(
        False, help="Branch only the episodes flagged historical (the source corpus of kintsugi sim corpus)."),
    force: bool = FORCE,
) -> None:
    """Restore-and-branch every snapshot along the budget ladder; resumable (rerun the same command)."""
    from kintsugi_sim.campaign_config import CampaignConfig

    ladder = parse_int_list(budgets, "--budgets", minimum=1, increasing=True)
    num_workers = parse_workers(workers)
    if ray_address is not None and executor is not ExecutorKind.ray:
        fail(f"--ray-address needs --executor ray (got --executor {executor.value})")
    campaign_out = campaign_out or branch_campaigns_beside(out)
    if campaign_out.resolve() == out.resolve():
        fail(f"--campaign-out: {campaign_out} is --out itself; name another file")
    with one_line_errors("invalid campaign settings"):
        config = CampaignConfig(budgets=ladder, tau=tau, horizon=horizon, clock=clock.value, rule=rule.value,
                                campaign_seed=seed, noise_std=noise_std, noise_correlation=noise_correlation,
                                num_envs=envs, expert="scripted" if teacher is None else "external")
    expert_factory = None
    if teacher is None and teacher_noise is not TeacherNoise.policy:
        fail(f"--teacher-noise {teacher_noise.value} needs --teacher (the scripted expert always uses AR(1) noise)")
    if teacher is not None:
        import functools

        from kintsugi_sim.experts.ppo import ppo_expert_factory

        require_file(teacher, "--teacher checkpoint")
        if teacher_noise is TeacherNoise.policy:
            expert_factory = functools.partial(ppo_expert_factory, checkpoint=str(teacher), sample_policy=True)
        else:
            expert_factory = functools.partial(ppo_expert_factory, checkpoint=str(teacher), noise_std=noise_std,
                                               noise_correlation=noise_correlation)
    require_dir(data, "--data")
    snapshots_path = require_file(SourceTables(data).snapshots, "snapshots table")
    episodes_path = require_file(SourceTables(data).episodes, "source episodes table")
    require_extra("sim", *_SIM_MODULES, command="kintsugi sim branch")
    if executor is ExecutorKind.ray:
        require_extra("ray", "ray", command="kintsugi sim branch --executor ray")
    check_output(out, "--out", force)
    check_output(campaign_out, "--campaign-out", force, what="campaign record")
    import shutil
    import time

    from kintsugi_sim.campaign import branch_states, measure_recoverability
    from kintsugi_sim.executors import make_executor
    from kintsugi_sim.store import StoreIntegrityError
    from kintsugi_stats.tables import read_table, write_table

    with one_line_errors(f"reading {snapshots_path}"):
        snapshots = read_table(snapshots_path, "snapshots")
    with one_line_errors(f"reading {episodes_path}"):
        episodes = read_table(episodes_path, "episodes")
    with one_line_errors(f"joining {snapshots_path} and {episodes_path}"):
        states = branch_states(snapshots, episodes)
    states = states[states["eligible"]]
    if states.empty:
        fail(f"{snapshots_path}: no snapshot belongs to a failed episode of {episodes_path}; nothing to branch")
    if only_episodes is not None:
        wanted = [e.strip() for e in only_episodes.split(",") if e.strip()]
        unknown = sorted(set(wanted) - set(states["source_episode_id"]))
        if not wanted or unknown:
            fail(f"--episodes: {unknown or only_episodes!r} not among the failed source episodes of {episodes_path}")
        states = states[states["source_episode_id"].isin(wanted)]
    if historical_only:
        if "historical" not in episodes.columns:
            fail(f"--historical-only: {episodes_path} has no 'historical' column (write it with kintsugi sim corpus)")
        flagged = set(episodes.loc[episodes["historical"].astype(bool), "episode_id"])
        states = states[states["source_episode_id"].isin(flagged)]
        if states.empty:
            fail(f"--historical-only: no failed episode of {episodes_path} is flagged historical")
    store = store or out.with_name(out.name + ".store")
    started = time.perf_counter()
    with one_line_errors(f"trial store {store}", StoreIntegrityError):
        with make_executor(executor.value, num_workers, ray_address, physics_threads=physics_threads) as pool:
            result = measure_recoverability(states, config, expert_factory, store_dir=store, executor=pool,
                                            progress=True)
    with one_line_errors():
        write_table(result.outcomes, out, "branch_outcomes")
        write_table(result.stages, campaign_out, "branch_campaigns")
    wall = time.perf_counter() - started
    if not keep_store:
        shutil.rmtree(store, ignore_errors=True)
    per_state = result.outcomes.groupby("state_id").size().value_counts().sort_index().to_dict()
    typer.echo(f"{len(result.outcomes)} trials on {len(states)} states (trials per state: {per_state}); "
               f"{result.resumed_trials} resumed from the store; {result.stats.trials} run now in {wall:.1f} s "
               f"({result.stats.trials / max(wall, 1e-9):.1f} trials/s, "
               f"{result.stats.policy_steps / max(wall, 1e-9):.0f} policy steps/s) on {pool.describe()}; "
               f"wrote {out} and {campaign_out}")
