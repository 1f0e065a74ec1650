"""Small, seeded stand-ins for the tables that ``kintsugi report build`` reads from ``data/``.

Column sets are exactly those of docs/method.md §3 (plus the optional ``warmup_success`` / ``wall_time_s`` on
branch outcomes and the ``budget`` column of the downstream eval tables).  The recoverability profiles are chosen so
that the report's curve analyses meet every frontier case (see ``_PROFILES``).

This module never imports ``kintsugi_stats``: the fixture is an independent producer of the tables.
"""

from __future__ import annotations

import json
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
    # control steps each continuation ran (the real corpus campaign records them): to success, else the horizon
    branch["policy_steps"] = branch["steps_to_success"].fillna(branch["horizon"]).astype(int)
    return branch, episodes


# ---------------------------------------------------------------------------------------------------
# The downstream campaign (data/downstream/): eval tables per run and kind, V0's protocol B tables,
# training manifest, acquisition tables, unit log and campaign settings.
# ---------------------------------------------------------------------------------------------------

DOWNSTREAM_SEEDS = (42, 1234, 2026)
#: Seed offsets of the success counts (every run's count is exact: round(rate x attempts) + offset x {0, 1, 2}).
_SEED_OFFSET = {42: -1, 1234: 0, 2026: 1}
#: Success rates of the fixture's downstream runs: (kind, matching, budget) -> variant -> rate.
DOWNSTREAM_RATES = {
    ("A_recovery", "difficulty", 1.0): {"V1": 0.26, "V2": 0.30, "V3": 0.40, "V4": 0.42},
    ("A_recovery", "frame_budget", 1.0): {"V1": 0.28, "V2": 0.32, "V3": 0.38, "V4": 0.40},
    ("A_recovery", "difficulty", 0.5): {"V2": 0.20, "V3": 0.28},
    ("A_recovery", "difficulty", 1.5): {"V2": 0.42, "V3": 0.48},
    ("B_clean", "difficulty", 1.0): {"V1": 0.75, "V2": 0.75, "V3": 0.75, "V4": 0.75},
    ("B_disturbed", "difficulty", 1.0): {"V1": 0.56, "V2": 0.6, "V3": 0.62, "V4": 0.62},
    ("G_recovery", "difficulty", 1.0): {"V1": 0.22, "V2": 0.25, "V3": 0.29},  # V4's G units not run yet
    ("A_recovery", "none", 0.0): {"V0": 0.12},
    ("G_recovery", "none", 0.0): {"V0": 0.10},
}
#: V0's protocol B rates (the issue-11 files under vla/).
V0_B_RATES = {"clean": 0.77, "disturbed": 0.56}
#: Units the fixture campaign has not run yet (besides V4's G evaluations).
DOWNSTREAM_MISSING = ("eval/V4_frame_budget_b1_s2026__A_recovery",)
#: The campaign settings (data/downstream/campaign.json's planning keys, as shipped).
DOWNSTREAM_CAMPAIGN = {
    "variants": ["V1", "V2", "V3", "V4"], "matchings": ["difficulty", "frame_budget"], "budgets": [0.5, 1.0, 1.5],
    "main_budget": 1.0, "budget_variants": ["V2", "V3"], "training_seeds": list(DOWNSTREAM_SEEDS),
    "nominal_datasets": {"demos_v0": 0, "demos_v0_part2": 1},
    "evals_main": ["A_recovery", "B_clean", "B_disturbed", "G_recovery"], "evals_budget": ["A_recovery"],
    "evals_v0": ["A_recovery", "G_recovery"],
    "evals_main_matchings": {"B_clean": ["difficulty"], "B_disturbed": ["difficulty"], "G_recovery": ["difficulty"]},
}
_KIND = {"A_recovery": ("A", "recovery"), "B_clean": ("B", "clean"), "B_disturbed": ("B", "disturbed"),
         "G_recovery": ("G", "recovery")}
_A_BINS = ("hard", "medium", "easy")


def _downstream_eval(rng, variant, matching, budget, seed, kind, rate, with_budget=True) -> pd.DataFrame:
    """One policy's eval table: 12 frozen states x 2 attempts (A, G) or 16 nominal starts (B)."""
    protocol, track = _KIND[kind]
    n_states, attempts = (16, 1) if protocol == "B" else (12, 2)
    n = n_states * attempts
    k = int(np.clip(round(rate * n) + _SEED_OFFSET[seed] * int(rng.integers(0, 3)), 0, n))
    success = np.zeros(n, dtype=bool)
    success[rng.permutation(n)[:k]] = True
    rows = []
    for i in range(n):
        j, a = divmod(i, attempts)
        ok = bool(success[i])
        steps = int(rng.integers(20, 200)) if ok else 240
        row = {"protocol": protocol, "track": track, "variant": variant, "matching": matching,
               "training_seed": seed,
               "start_id": f"{protocol}-state-{j:02d}" if protocol != "B" else f"nominal-{j:02d}",
               "attempt_index": a, "eval_seed": 50_000 + 10 * j + a,
               "condition_id": f"G-cond-{j % 2}" if protocol == "G" else "nominal", "success": ok, "steps": steps,
               "termination": "success" if ok else "timeout", "warmup_success": False,
               "recovery_time_s": 0.02 * steps if ok else np.nan, "failure_mode": "success" if ok else "timeout"}
        if protocol != "B":
            row["bin"] = _A_BINS[j % 3]
        if with_budget:
            row["budget"] = float(budget)
        rows.append(row)
    return pd.DataFrame(rows)


def _run_id(variant, matching, budget, seed) -> str:
    return f"{variant}_{matching}_b{budget:g}_s{seed}"


def downstream_frames(rng: np.random.Generator) -> dict[str, pd.DataFrame]:
    """The downstream tables, {path relative to the data folder: frame}.

    Every planned run is trained (training manifest, unit log); V4's Protocol G evaluations and one
    frame-budget evaluation are not run yet (:data:`DOWNSTREAM_MISSING`), so the pages meet missing units.
    """
    tables, log = {}, []
    for (kind, matching, budget), rates in DOWNSTREAM_RATES.items():
        for variant, rate in rates.items():
            for seed in DOWNSTREAM_SEEDS:
                rid = _run_id(variant, matching, budget, seed)
                unit = f"eval/{rid}__{kind}"
                if unit in DOWNSTREAM_MISSING:
                    continue
                tables[f"downstream/eval/{rid}__{kind}.parquet"] = _downstream_eval(
                    rng, variant, matching, budget, seed, kind, rate)
                log.append((unit, "eval", float(rng.uniform(60, 120))))
    for track, rate in V0_B_RATES.items():
        for seed in DOWNSTREAM_SEEDS:
            tables[f"vla/v0_s{seed}_eval_{track}_nominal.parquet"] = _downstream_eval(
                rng, "V0", "none", 0.0, seed, f"B_{track}", rate, with_budget=False)
    # acquisition: 20 starts per variant, up to 3 attempts until the first success (which is kept)
    success_p = {"V1": 0.5, "V2": 0.7, "V3": 0.8, "V4": 0.8}
    for variant, p in success_p.items():
        rows = []
        for start in range(20):
            for attempt in range(3):
                ok = bool(rng.random() < p)
                sim_steps = int(rng.integers(60, 150)) + 20 if ok else 240
                rows.append({"variant": variant, "start_id": f"{variant}-start-{start:02d}",
                             "source_episode_id": f"corpus-v0-{start % 3}", "parent_state_id": f"parent-{start:02d}",
                             "state_id": f"{variant}-state-{start:02d}", "start_step": 10 * (start % 20),
                             "attempt": attempt, "seed": 1000 * start + attempt, "success": ok,
                             "termination": "success" if ok else "timeout",
                             "policy_steps": sim_steps - 20 if ok else 240,
                             "sim_steps": sim_steps, "n_frames": sim_steps if ok else 0, "hold_frames": 20 if ok else 0,
                             "wall_time_s": 0.03 * sim_steps, "kept": ok})
                if ok:
                    break
        tables[f"downstream/recovery/{variant}_acquisition.parquet"] = pd.DataFrame(rows)
        log.append((f"record/{variant}", "record", float(sum(r["wall_time_s"] for r in rows))))
    # training manifest: difficulty runs take 5 / 10 / 15 demos at budget 0.5 / 1 / 1.5, frame budget 9
    demo_frames = {v: rng.integers(80, 160, 20) for v in success_p}
    manifest = []
    nominal_frames, steps, batch = 20_000, 7000, 32
    runs = [(m, 1.0, v) for m in ("difficulty", "frame_budget") for v in success_p]
    runs += [("difficulty", b, v) for b in (0.5, 1.5) for v in ("V2", "V3")]
    for matching, budget, variant in runs:
        n = 9 if matching == "frame_budget" else int(round(10 * budget))
        frames = demo_frames[variant][:n]
        for seed in DOWNSTREAM_SEEDS:
            run_frames = int(frames.sum())
            for d in range(n):
                manifest.append({
                    "matching": matching, "budget": float(budget), "variant": variant, "training_seed": seed,
                    "demo_id": f"{variant}-demo-{d:02d}", "source_episode_id": f"corpus-v0-{d % 3}",
                    "start_state_id": f"{variant}-state-{d:02d}", "seed": 1000 * d, "difficulty_bin": _A_BINS[d % 3],
                    "n_frames": int(frames[d]), "sim_steps": int(frames[d]), "selection_rank": d, "run_demos": n,
                    "run_frames": run_frames, "run_sim_steps": run_frames, "nominal_frames": nominal_frames,
                    "training_frames": run_frames + nominal_frames, "optimizer_steps": steps, "batch_size": batch,
                    "optimizer_exposure": steps * batch / (run_frames + nominal_frames),
                    "frame_allowance": 1400.0 if matching == "frame_budget" else np.nan, "dataset_episode_index": d})
            log.append((f"train/{_run_id(variant, matching, budget, seed)}", "train", float(rng.uniform(900, 1500))))
    tables["downstream/training_manifest.parquet"] = pd.DataFrame(manifest)
    log = [("nominal/demos_v0", "nominal", 600.0), ("nominal/demos_v0_part2", "nominal", 640.0)] + log
    log.append(("match", "match", 2.5))
    tables["downstream/units.parquet"] = pd.DataFrame({
        "unit_id": [u for u, _, _ in log], "stage": [s for _, s, _ in log], "status": "done",
        "wall_time_s": [t for _, _, t in log], "finished_utc": "2026-12-17T00:00:00+00:00", "host": "fixture",
        "executor": "LocalPoolExecutor(2)", "config": "fixture", "detail": "{}"})
    # the audit's summary (kintsugi audit leakage --out), with 2 planted overlapping seeds and a key kind
    # one side lacks (not compared, so left out of the page's sums)
    tables["downstream/leakage_audit.parquet"] = pd.DataFrame({
        "manifest": "training_manifest.parquet", "manifest_kind": "demo_manifest",
        "eval_set": ["protocol_a_frozen.parquet"] * 3, "eval_kind": "frozen_set",
        "key_kind": ["episode_id", "seed", "snapshot_hash"], "train_keys": [12, 40, 0], "eval_keys": [9, 30, 30],
        "overlapping_keys": [0, 2, 0]})
    return tables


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
                       with_downstream: bool = True, with_campaign_record: bool = True,
                       with_teacher_nominal: bool = True, with_corpus: bool = True,
                       seed: int = FIXTURE_SEED) -> dict[str, Path]:
    """Write the fixture tables to ``folder`` as parquet and return {file name: path}.

    Parameters
    ----------
    folder : path-like
        Created if needed.
    with_teacher_audit, with_downstream : bool
        Whether to write the optional tables (their notebooks are skipped without them): the teacher
        audit; the downstream campaign's tables under ``downstream/`` (:func:`downstream_frames`, with
        ``downstream/campaign.json``) and V0's protocol B tables under ``vla/``.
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
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(9)]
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
    if with_downstream:
        tables.update(downstream_frames(rngs[8]))
    if with_corpus:
        tables["branch_outcomes_corpus.parquet"], tables["source_corpus/source_episodes.parquet"] = (
            corpus_frames(rngs[7]))
    paths = {}
    for name, frame in tables.items():
        paths[name] = folder / name
        paths[name].parent.mkdir(parents=True, exist_ok=True)
        frame.to_parquet(paths[name], index=False)
    if with_downstream:
        paths["downstream/campaign.json"] = folder / "downstream" / "campaign.json"
        paths["downstream/campaign.json"].write_text(json.dumps(DOWNSTREAM_CAMPAIGN, indent=2) + "\n")
    return paths
