"""Small, seeded stand-ins for the tables that ``kintsugi report build`` reads from ``data/``.

Column sets are exactly those of docs/method.md §3 (plus the optional ``warmup_success`` / ``wall_time_s`` on
branch outcomes and the ``budget`` column of the R_q table).  The recoverability profiles are chosen so
that the report's curve analyses meet every frontier case (see ``_PROFILES``).

This module never imports ``kintsugi_stats``: the fixture is an independent producer of the tables.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from statsmodels.stats.proportion import proportion_confint

FIXTURE_SEED = 20260612
CHECKPOINT_STEPS = np.arange(0, 250, 10)  # 25 checkpoints, every 10 control steps
EPISODE_STEPS = 250
LADDER = (5, 15, 30)
TAU = 0.2

# True recoverability per checkpoint (length 25) for the five failed source episodes: a localized
# frontier, an island after an early drop, every checkpoint hopeless (all below), a terminal checkpoint
# that stays recoverable (no frontier, terminal above) and one hovering at τ (often terminal unresolved).
_PROFILES = {
    "ep-frontier": np.r_[np.full(15, 0.9), np.linspace(0.8, 0.25, 5), np.zeros(5)],
    "ep-island": np.r_[np.full(6, 0.85), np.full(5, 0.0), np.full(6, 0.7), np.zeros(8)],
    "ep-lost": np.zeros(25),
    "ep-open": np.r_[np.full(10, 0.95), np.full(10, 0.6), np.full(5, 0.55)],
    "ep-hover": np.r_[np.linspace(0.7, 0.3, 10), np.full(15, 0.2)],
}


def _wilson_unresolved(k: int, n: int, tau: float) -> bool:
    # statsmodels' Wilson interval (independent of kintsugi_stats.intervals)
    lower, upper = proportion_confint(k, n, alpha=0.05, method="wilson")
    return not (upper < tau or lower >= tau)


def branch_outcomes_frame(rng: np.random.Generator) -> pd.DataFrame:
    """Branch outcomes for the five profiles under a per-checkpoint 5→15→30 Wilson ladder at τ=0.2."""
    rows = []
    for e, (episode_id, profile) in enumerate(_PROFILES.items()):
        for i, (step, p) in enumerate(zip(CHECKPOINT_STEPS, profile)):
            state_id = f"state-{e}-{i:02d}"
            outcomes: list[bool] = []
            for stage, total in enumerate(LADDER, start=1):
                if stage > 1 and not _wilson_unresolved(sum(outcomes), len(outcomes), TAU):
                    break
                for trial_index in range(len(outcomes), total):
                    success = bool(rng.random() < p)
                    outcomes.append(success)
                    horizon = int(min(240, EPISODE_STEPS - step))
                    steps = float(rng.integers(1, horizon + 1)) if success else np.nan
                    rows.append(
                        {
                            "campaign_id": "fixture",
                            "expert_id": "scripted",
                            "state_id": state_id,
                            "source_episode_id": episode_id,
                            "source_policy": "scripted-degraded",
                            "reset_id": e,
                            "slot": 0,
                            "checkpoint_index": i,
                            "checkpoint_step": int(step),
                            "trial_index": trial_index,
                            "branch_seed": 1000 * (100 * e + i) + trial_index,
                            "ladder_stage": stage,
                            "horizon": horizon,
                            "success": success,
                            "steps_to_success": steps,
                            "termination": "success" if success else "timeout",
                            "condition_id": "nominal",
                            "warmup_success": False,
                            "wall_time_s": float(rng.uniform(0.05, 0.2)),
                        }
                    )
    return pd.DataFrame(rows)


def episodes_frame(rng: np.random.Generator, n: int, p_success: float, prefix: str,
                   failed_ids: tuple[str, ...] = ()) -> pd.DataFrame:
    """Episodes table: ``failed_ids`` first (all failures), then ``n - len(failed_ids)`` random episodes."""
    rows = []
    for j in range(n):
        if j < len(failed_ids):
            episode_id, success = failed_ids[j], False
        else:
            episode_id, success = f"{prefix}-{j:03d}", bool(rng.random() < p_success)
        length = int(rng.integers(80, 200)) if success else EPISODE_STEPS
        rows.append(
            {
                "episode_id": episode_id,
                "policy_id": "scripted",
                "reset_id": j,
                "slot": j % 16,
                "seed": 7000 + j,
                "condition_id": "nominal",
                "success": success,
                "length_steps": length,
                "termination": "success" if success else "timeout",
                "t_dev": 0 if success else int(rng.integers(40, 120)),
            }
        )
    return pd.DataFrame(rows)


def traces_frame(rng: np.random.Generator, episodes: pd.DataFrame) -> pd.DataFrame:
    """Per-step traces of every episode: a noisy progress ramp that stalls for failures."""
    frames = []
    for ep in episodes.itertuples():
        steps = np.arange(ep.length_steps)
        stall = ep.t_dev if not ep.success else ep.length_steps
        progress = np.clip(np.minimum(steps, stall) / 150 + rng.normal(0, 0.01, steps.size), 0, 1)
        frames.append(
            pd.DataFrame(
                {
                    "episode_id": ep.episode_id,
                    "step": steps,
                    "cube_height": 0.02 + 0.2 * progress,
                    "cube_goal_dist": 0.4 * (1 - progress),
                    "ee_cube_dist": np.abs(rng.normal(0.02, 0.01, steps.size)),
                    "grasped": progress > 0.3,
                    "progress": progress,
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def teacher_audit_frame(rng: np.random.Generator, n_states: int = 40, attempts: int = 5) -> pd.DataFrame:
    """Three PPO teachers × ``n_states`` shared states × ``attempts`` trials, correlated recoverability."""
    base = rng.beta(0.8, 0.8, n_states)
    rows = []
    for t, expert in enumerate(("ppo-seed42", "ppo-seed1234", "ppo-seed2026")):
        p = np.clip(base + rng.normal(0, 0.15 + 0.1 * t, n_states), 0, 1)
        for s in range(n_states):
            for trial in range(attempts):
                success = bool(rng.random() < p[s])
                rows.append(
                    {
                        "campaign_id": "fixture-audit",
                        "expert_id": expert,
                        "state_id": f"audit-{s:03d}",
                        "source_episode_id": f"audit-ep-{s // 8}",
                        "source_policy": "scripted-degraded",
                        "reset_id": s // 8,
                        "slot": s % 8,
                        "checkpoint_index": s % 25,
                        "checkpoint_step": 10 * (s % 25),
                        "trial_index": trial,
                        "branch_seed": 500_000 + 1000 * s + trial,
                        "ladder_stage": 1,
                        "horizon": 240,
                        "success": success,
                        "steps_to_success": float(rng.integers(20, 200)) if success else np.nan,
                        "termination": "success" if success else "timeout",
                        "condition_id": "nominal",
                    }
                )
    return pd.DataFrame(rows)


TEACHER_IDS = ("ppo-v1(s2026-cccccccccccc,noise=0.1)", "ppo-v1(s42-aaaaaaaaaaaa,noise=0.1)",
               "ppo-v1(s1234-bbbbbbbbbbbb,noise=0.1)")  # not in the paper's order on purpose


def teacher_nominal_frame(rng: np.random.Generator, n: int = 224) -> pd.DataFrame:
    """The canonical nominal evaluation of three PPO teachers: one episodes table, ``policy_id`` per teacher."""
    frames = []
    for t, policy_id in enumerate(TEACHER_IDS):
        frame = episodes_frame(rng, n, (0.99, 0.97, 1.0)[t], f"nominal-t{t}")
        frames.append(frame.assign(policy_id=policy_id, episode_id=frame["episode_id"] + f"-t{t}"))
    return pd.concat(frames, ignore_index=True)


# The source corpus's groups (issue 12): each fixture profile relabelled as a V0 or a teacher failure.
_CORPUS_GROUPS = {"ep-frontier": "v0", "ep-island": "v0", "ep-lost": "v0", "ep-open": "teacher",
                  "ep-hover": "teacher"}
_CORPUS_POLICIES = {"v0": "kintsugi_cnn(fixture)", "teacher": "ppo-v1(s42-fixture,noise=0)"}


def corpus_frames(rng: np.random.Generator) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A tiny source corpus: (branch outcomes of its historical episodes, its episodes table).

    The five profiles of :func:`branch_outcomes_frame` branched again under new ids, three from the V0
    group and two from the teacher group; the episodes table adds two failed episodes outside the
    historical subset (no branch outcomes), as the real corpus has.
    """
    ids = {old: f"corpus-{group}-{old.removeprefix('ep-')}" for old, group in _CORPUS_GROUPS.items()}
    branch = branch_outcomes_frame(rng)
    branch = branch.assign(
        campaign_id="fixture-corpus",
        state_id="corpus-" + branch["state_id"],
        source_policy=branch["source_episode_id"].map(lambda e: _CORPUS_POLICIES[_CORPUS_GROUPS[e]]),
        source_episode_id=branch["source_episode_id"].map(ids),
    )
    episodes = episodes_frame(rng, len(ids) + 2, 0.0, "corpus-extra", failed_ids=tuple(ids.values()))
    group = {new: _CORPUS_GROUPS[old] for old, new in ids.items()}
    episodes["source_group"] = [group.get(e, "v0") for e in episodes["episode_id"]]
    episodes["policy_id"] = episodes["source_group"].map(_CORPUS_POLICIES)
    episodes["historical"] = episodes["episode_id"].isin(set(ids.values()))
    return branch, episodes


def branch_campaigns_frame(branch: pd.DataFrame) -> pd.DataFrame:
    """The campaign's own record, one row per ladder stage, counted from the branch outcomes themselves."""
    rows = []
    for stage, trials in branch.groupby("ladder_stage"):
        rows.append({
            "campaign_id": "fixture", "expert_id": "scripted", "ladder_stage": int(stage),
            "budget": LADDER[int(stage) - 1], "states": int(trials["state_id"].nunique()),
            "trials": len(trials), "batch_launches": int(trials.groupby(["reset_id", "checkpoint_index"]).ngroups),
            "policy_steps": int(trials["steps_to_success"].fillna(240).sum()), "work_units": int(stage) * 3,
            "runs": 1, "trials_timed": len(trials), "wall_time_s": 12.5 * int(stage), "workers": 2, "executor": "local", "rule": "batch",
            "tau": TAU, "clock": "remaining_budget",
        })
    return pd.DataFrame(rows)


def budget_curves_frame(rng: np.random.Generator) -> pd.DataFrame:
    """Eval outcomes of V2 (uniform) and V3 (targeted) at normalized budgets, both matchings, 2 seeds."""
    budgets = (0.25, 0.5, 1.0, 1.5)
    rates = {"V2": (0.12, 0.22, 0.31, 0.42), "V3": (0.18, 0.32, 0.40, 0.46)}
    rows = []
    for matching in ("difficulty", "frames"):
        for variant, curve in rates.items():
            for b, rate in zip(budgets, curve):
                for seed in (1, 2):
                    for start in range(20):
                        for attempt in range(2):
                            success = bool(rng.random() < rate)
                            rows.append(
                                {
                                    "protocol": "A",
                                    "track": "recovery",
                                    "variant": variant,
                                    "matching": matching,
                                    "training_seed": seed,
                                    "start_id": f"start-{start:03d}",
                                    "attempt_index": attempt,
                                    "eval_seed": 90_000 + 100 * start + attempt,
                                    "condition_id": "nominal",
                                    "success": success,
                                    "steps": int(rng.integers(30, 240)),
                                    "termination": "success" if success else "timeout",
                                    "budget": b,
                                }
                            )
    return pd.DataFrame(rows)


# (check, function, method, role, setting, metric, nominal, rate, n_replicates): a hand-made stand-in for
# data/coverage.parquet with every metric and both roles, so page 08 meets each of its branches.
_COVERAGE_ROWS = (
    ("paired_difference: two-sided test of no difference", "paired_difference", "welch_t", "primary",
     "sigma_seed=0.05, seeds/arm=3, difference=0", "false_rejection_rate", 0.05, 0.045, 200),
    ("paired_difference: two-sided test of no difference", "paired_difference", "welch_t", "primary",
     "sigma_seed=0.05, seeds/arm=3, difference=0", "coverage", 0.95, 0.955, 200),
    ("paired_difference: two-sided test of no difference", "paired_difference", "welch_t", "primary",
     "sigma_seed=0.05, seeds/arm=3, difference=0.15", "power", np.nan, 0.62, 200),
    ("paired_difference: two-sided test of no difference", "paired_difference", "gee", "secondary",
     "sigma_seed=0.05, seeds/arm=3, difference=0", "false_rejection_rate", 0.05, 0.41, 100),
    ("paired_difference (seeds paired by label): two-sided test of no difference", "paired_difference",
     "paired_t", "primary", "sigma_seed=0.10, rho=0.5, seed pairs=3, difference=0", "false_rejection_rate",
     0.05, 0.055, 200),
    ("paired_difference (seeds paired by label): two-sided test of no difference", "paired_difference",
     "paired_t", "primary", "sigma_seed=0.10, rho=0.5, seed pairs=3, difference=0.15", "power", np.nan, 0.27, 200),
    ("non_inferiority: one-sided test at margin 0.05", "non_inferiority", "welch_t", "primary",
     "sigma_seed=0.05, seeds/arm=3, difference=-0.05 (null boundary)", "false_claim_rate", 0.05, 0.03, 200),
    ("state_bootstrap_ci under the adaptive ladder", "state_bootstrap_ci", "percentile, estimand=first_stage",
     "primary", "unit=state_id", "coverage", 0.95, 0.94, 150),
    ("state_bootstrap_ci under the adaptive ladder", "state_bootstrap_ci", "percentile, estimand=first_stage",
     "primary", "unit=state_id", "mean_estimate", 0.25, 0.249, 150),
    ("state_bootstrap_ci under the adaptive ladder", "state_bootstrap_ci", "percentile, estimand=pooled",
     "secondary", "unit=state_id", "coverage", 0.95, 0.13, 150),
    ("checkpoint interval under the 5/15/30 ladder", "wilson_interval", "wilson_ladder", "secondary", "p=0.2",
     "coverage_at_stop", 0.95, 0.905, 1000),
    ("efficiency_ratio: bootstrap CI of R_q at q = 0.34", "efficiency_ratio",
     "percentile, starts shared x seeds within budget", "primary", "sigma_seed=0.25 (logit)", "coverage", 0.95,
     0.9, 200),
    ("efficiency_ratio: bootstrap CI of R_q at q = 0.34", "efficiency_ratio",
     "percentile, starts shared x seeds within budget", "primary", "sigma_seed=0.25 (logit)", "censored_share",
     np.nan, 0.02, 200),
)


def coverage_frame() -> pd.DataFrame:
    """The coverage table's columns (docs/method.md §3) from :data:`_COVERAGE_ROWS`.

    ``mc_se = sqrt(r (1 − r) / n)``; the verdict rule (within 2 MC SE of nominal) is restated here.
    """
    rows = []
    for check, function, method, role, setting, metric, nominal, rate, n in _COVERAGE_ROWS:
        mc_se = float(np.sqrt(rate * (1 - rate) / n))
        if metric in ("false_rejection_rate", "false_claim_rate"):
            verdict = "holds" if rate <= nominal + 2 * mc_se else "fails"
        elif metric.startswith("coverage"):
            verdict = "holds" if rate >= nominal - 2 * mc_se else "fails"
        else:
            verdict = ""
        rows.append({"check": check, "function": function, "method": method, "role": role,
                     "model": f"fixture model for {check.split(':')[0]}", "setting": setting, "metric": metric,
                     "nominal": float(nominal), "rate": float(rate), "mc_se": mc_se, "n_replicates": int(n),
                     "verdict": verdict, "seed": 20260612})
    return pd.DataFrame(rows)


def write_fixture_data(folder: str | Path, *, with_teacher_audit: bool = True,
                       with_budget_curves: bool = True, with_campaign_record: bool = True,
                       with_teacher_nominal: bool = True, with_corpus: bool = True,
                       seed: int = FIXTURE_SEED) -> dict[str, Path]:
    """Write the fixture tables to ``folder`` as parquet and return {file name: path}.

    Parameters
    ----------
    folder : path-like
        Created if needed.
    with_teacher_audit, with_budget_curves : bool
        Whether to write the optional tables (their notebooks are skipped without them).
    with_campaign_record, with_teacher_nominal : bool
        Whether to write ``branch_campaigns`` / ``teacher_nominal_episodes`` (pages 03 / 07 then show a
        note in place of their section).
    with_corpus : bool
        Whether to write the source corpus (``branch_outcomes_corpus.parquet`` and
        ``source_corpus/source_episodes.parquet``; page 02 falls back to the degraded campaign without).
    seed : int
        Root seed; each table draws from its own child of ``SeedSequence(seed)``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(8)]
    source = episodes_frame(rngs[1], 10, 0.5, "src", failed_ids=tuple(_PROFILES))
    tables = {
        "branch_outcomes.parquet": branch_outcomes_frame(rngs[0]),
        "source_episodes.parquet": source,
        "source_traces.parquet": traces_frame(rngs[2], source),
        "nominal_episodes.parquet": episodes_frame(rngs[3], 224, 0.985, "nominal"),
        "coverage.parquet": coverage_frame(),
    }
    if with_campaign_record:
        tables["branch_campaigns.parquet"] = branch_campaigns_frame(tables["branch_outcomes.parquet"])
    if with_teacher_nominal:
        tables["teacher_nominal_episodes.parquet"] = teacher_nominal_frame(rngs[6])
    if with_teacher_audit:
        tables["teacher_audit.parquet"] = teacher_audit_frame(rngs[4])
    if with_budget_curves:
        tables["budget_curves.parquet"] = budget_curves_frame(rngs[5])
    if with_corpus:
        tables["branch_outcomes_corpus.parquet"], tables["source_corpus/source_episodes.parquet"] = (
            corpus_frames(rngs[7]))
    paths = {}
    for name, frame in tables.items():
        paths[name] = folder / name
        paths[name].parent.mkdir(parents=True, exist_ok=True)
        frame.to_parquet(paths[name], index=False)
    return paths
