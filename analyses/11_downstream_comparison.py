# %% [markdown]
# # Downstream comparison: recovery-data variants V0–V4 on Protocols A, B and G (Table IV)
#
# Does training on recovery demonstrations from targeted states (V3) give a visuomotor policy that
# recovers more often than nominal-only training (V0), random perturbations (V1) or a uniform window
# (V2), without losing clean nominal success — and does island-aware selection (V4, ours) add to it?
# Every variant is trained with three seeds (42, 1234, 2026) and evaluated on the same frozen starts:
# Protocol A (90 frozen recovery states × 5 attempts, difficulty and frame-budget matching), Protocol B
# (64 nominal starts, clean and disturbed tracks) and Protocol G (90 frozen states under shifted
# conditions × 5 attempts). The training seed is the unit of replication: a cell's interval is the t
# interval on its seed-level rates (n_seeds − 1 degrees of freedom), a difference is Welch's t on the
# two arms' seed-level rates (`kintsugi_stats.downstream`, `kintsugi_stats.comparisons`). The paper's
# values (Isaac Lab, point values only) stand beside ours; V4 has none.
#
# The campaign (`kintsugi downstream run`) fills `data/downstream/` unit by unit; this page builds with
# whatever part is present and lists the units still missing at the end.

# %%
REQUIRES = ["downstream/units.parquet"]

import json
import os
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kintsugi_stats import downstream as ds

pd.set_option("display.max_colwidth", None)
pd.set_option("display.max_rows", 500)
DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
DOWNSTREAM = DATA_DIR / "downstream"
MARGIN = ds.NON_INFERIORITY_MARGIN  # 0.05 = 5 percentage points, fixed before any result
notes = []


def collect(caught):
    """Warnings of a computation, shown as notes on the page (not as stderr)."""
    notes.extend(f"{w.category.__name__}: {w.message}" for w in caught)


units_log = ds.read_unit_log(DOWNSTREAM / "units.parquet")
campaign_path = DOWNSTREAM / "campaign.json"
campaign = json.loads(campaign_path.read_text()) if campaign_path.exists() else None
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    evals = ds.load_downstream_evals(DATA_DIR)
    table = ds.table_iv(evals)
    bins = ds.per_bin_rates(evals)
    differences = ds.paired_comparisons(evals)
    clean = ds.clean_non_inferiority(evals, margin=MARGIN)
collect(caught)
acquisitions = {path.name.removesuffix("_acquisition.parquet"): pd.read_parquet(path)
                for path in sorted((DOWNSTREAM / "recovery").glob("*_acquisition.parquet"))}
branch_path = DATA_DIR / "branch_outcomes_corpus.parquet"
branch = pd.read_parquet(branch_path, columns=["state_id", "policy_steps"]) if branch_path.exists() else None
planned = ds.planned_units(campaign)
present = [f"eval/{r}__{k}" for r, k in evals[["run_id", "kind"]].drop_duplicates().itertuples(index=False)]
progress = ds.unit_progress(planned, units_log, present)
print(f"{len(evals[['run_id', 'kind']].drop_duplicates())} eval tables ({evals['source_file'].nunique()} files), "
      f"{int(progress['done'].sum())} of {len(progress)} planned units done; campaign settings: "
      f"{'downstream/campaign.json' if campaign else 'defaults (no campaign.json)'}")
for note in notes:
    print("Note:", note)

# %% [markdown]
# ## Table IV: ours (MuJoCo) beside the paper (Isaac Lab)
#
# Each cell: mean over training seeds of the per-seed success rate (%), with the 95 % t interval on the
# seed-level rates (n_seeds − 1 df, clipped to [0, 100]; none with fewer than 2 seeds), the between-seed
# SD (pp), the seeds present and the pooled successes / attempts. A_difficulty and A_frames: Protocol A
# under difficulty and frame-budget matching at the main budget (1.0); V0 (trained on nominal data only)
# is the same policy in both. B and G columns: the difficulty-matched main runs and V0. An empty cell is
# a unit not run yet (listed at the end).


# %%
def cell(row) -> str:
    if row.n_seeds == 0:
        return "not run yet"
    interval = "" if np.isnan(row.lower) else f" [{100 * row.lower:.1f}, {100 * row.upper:.1f}]"
    return f"{100 * row.mean_rate:.1f}{interval}"


long = []
for row in table.itertuples():
    long.append({
        "column": row.column, "variant": row.variant, "ours % [95 % CI]": cell(row),
        "SD between seeds (pp)": "" if np.isnan(row.sd_between_seeds) else f"{100 * row.sd_between_seeds:.1f}",
        "seeds": row.seeds or "—", "k/n (pooled)": f"{row.successes}/{row.attempts}" if row.attempts else "—",
        "paper (Isaac Lab) %": "—" if np.isnan(row.paper_pct) else f"{row.paper_pct:.1f}"})
table_iv_view = pd.DataFrame(long).set_index(["column", "variant"])
table_iv_view

# %%
fig, axes = plt.subplots(1, len(ds.TABLE_IV_COLUMNS), figsize=(3.2 * len(ds.TABLE_IV_COLUMNS), 3.6), sharey=True)
x = np.arange(len(ds.VARIANTS))
for ax, column in zip(axes, ds.TABLE_IV_COLUMNS):
    part = table[table["column"] == column].set_index("variant").reindex(list(ds.VARIANTS))
    have = part["n_seeds"] > 0
    mean = 100 * part["mean_rate"]
    ax.bar(x[have.to_numpy()], mean[have], color="tab:blue", alpha=0.7, label="ours (seed mean)")
    bounded = have & part["lower"].notna()
    ax.errorbar(x[bounded.to_numpy()], mean[bounded],
                yerr=[mean[bounded] - 100 * part.loc[bounded, "lower"],
                      100 * part.loc[bounded, "upper"] - mean[bounded]],
                fmt="none", color="black", capsize=3, label="95 % t (seeds)")
    ax.scatter(x, part["paper_pct"], marker="D", color="tab:red", zorder=3, label="paper (Isaac Lab)")
    ax.set_xticks(x, list(ds.VARIANTS))
    ax.set_title(column, fontsize=10)
    ax.set_ylim(0, 100)
axes[0].set_ylabel("success (% of attempts)")
axes[-1].legend(fontsize=7, loc="upper right")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Attempts within a state
#
# A policy is deterministic and the simulator restores a frozen state bit-exactly, so the repeated
# attempts of one policy (training seed) from one frozen state mostly repeat the same outcome: the
# attempts are not independent replications. The unit of replication is the training seed, and within
# a seed the state. The table counts, per cell, the policy × state pairs whose attempts disagree (mixed:
# some succeed, some fail). No interval on this page treats attempts as independent: every one is a t
# interval on seed-level rates (a state's attempts enter only through their seed's rate), and the
# state bootstrap behind page 06's secondary interval resamples a state with all its attempts. The
# pooled k/n above are counts, not samples of independent trials.

# %%
agreement = ds.attempt_agreement(evals)
if agreement.empty:
    agreement_view = pd.DataFrame({"note": ["no Table IV evaluation present yet"]})
else:
    agreement_view = agreement.assign(**{
        "mixed pairs (%)": (100 * agreement["mixed_share"]).round(1),
        "pooled attempt rate (%)": (100 * agreement["pooled_attempt_rate"]).round(1),
        "mean over pairs (%)": (100 * agreement["state_rate"]).round(1),
        "attempts per pair": agreement["attempts_per_pair"].round(2),
    })[["column", "variant", "policies", "states", "pairs", "attempts per pair", "mixed_pairs", "mixed pairs (%)",
        "pooled attempt rate (%)", "mean over pairs (%)"]].set_index(["column", "variant"])
agreement_view

# %% [markdown]
# ## Paired differences and the clean-track non-inferiority of V3
#
# b − a in percentage points on the starts and attempt indices both arms were evaluated on (the state
# effects cancel); primary interval: Welch's t on the seed-level rates (the arms are trained
# independently; Welch–Satterthwaite df), 95 % two-sided. With 3 seeds per arm this holds its level
# (page 08); a bootstrap over 3 seeds or a GEE clustered by state does not, so neither is shown here.
# Non-inferiority of V3 against V0 on the clean track: H1 is V3 − V0 > −5 pp (margin 0.05, fixed
# before the campaign); claimed when the one-sided 95 % lower bound of the Welch t lies above −5 pp.

# %%
shown = differences.copy()
for column in ("difference", "lower", "upper", "se"):
    shown[f"{column} (pp)"] = (100 * shown[column]).round(2)
shown["df"] = shown["df"].round(2)
shown["p_value"] = shown["p_value"].round(4)
shown = shown[["column", "comparison", "difference (pp)", "lower (pp)", "upper (pp)", "se (pp)", "df", "p_value",
               "method", "n_states", "n_seeds_a", "n_seeds_b", "status"]]
shown.set_index(["column", "comparison"])

# %%
if clean["status"] == "ok":
    verdict = "non-inferior" if clean["non_inferior"] else "non-inferiority not shown"
    clean_view = pd.DataFrame([{
        "test": f"{clean['tested']} vs {clean['reference']}, {clean['column']}",
        "difference (pp)": round(100 * clean["difference"], 2),
        "one-sided 95 % lower bound (pp)": round(100 * clean["lower_bound"], 2),
        "margin (pp)": -100 * clean["margin"], "p_value": round(clean["p_value"], 4), "df": round(clean["df"], 2),
        "method": clean["method"], "result": verdict}]).set_index("test")
else:
    clean_view = pd.DataFrame([{"test": f"{clean['tested']} vs {clean['reference']}, {clean['column']}",
                                "result": f"not computed: {clean['status']}"}]).set_index("test")
clean_view

# %% [markdown]
# ## Protocol A by difficulty bin
#
# The frozen recovery states are balanced over three difficulty bins (hard, medium, easy; 30 states
# each when complete); the seed-level mean per bin and the pooled successes / attempts.

# %%
if bins.empty:
    bins_view = pd.DataFrame({"note": ["no Protocol A evaluation present yet"]})
else:
    bins_view = bins.assign(**{"mean (%)": (100 * bins["mean_rate"]).round(1),
                               "SD (pp)": (100 * bins["sd_between_seeds"]).round(1),
                               "k/n": bins["successes"].astype(str) + "/" + bins["attempts"].astype(str)})
    bins_view = bins_view.pivot_table(index=["column", "variant"], columns="bin", values=["mean (%)", "k/n"],
                                      aggfunc="first", sort=False)
bins_view

# %% [markdown]
# ## What the recovery data cost to acquire
#
# Per variant, from its acquisition table: starts tried, recording attempts, kept demonstrations,
# failed continuations, simulator steps (control steps, each an `env.step`) of all attempts and of the
# failed ones, frames kept and recording wall time — in total and per kept demonstration. V2, V3 and V4
# select their starts from the recoverability measurement (the branch campaign on the source corpus,
# `branch_outcomes_corpus.parquet`); its simulator steps are charged in full to each of them (each would
# need the whole campaign on its own) and not to V1, whose random perturbations need no measurement.

# %%
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    cost = ds.acquisition_cost(acquisitions, branch)
measurement = ds.measurement_steps(branch)
if cost.empty:
    cost_view = pd.DataFrame({"note": ["no acquisition table yet (record stage not run)"]})
else:
    def number(value) -> str:
        value = float(value)
        if not np.isfinite(value):
            return "—"
        return f"{value:,.0f}" if value.is_integer() else f"{value:,.1f}"

    cost_view = cost.set_index("variant").T.map(number)
print(f"recoverability measurement: {measurement['trials']} continuations from {measurement['states']} states, "
      f"{measurement['sim_steps']:,.0f} simulator steps" if branch is not None else
      "recoverability measurement: branch_outcomes_corpus.parquet absent (measurement cost not charged)")
cost_view

# %% [markdown]
# ## Leakage audit of the training data against the evaluation sets
#
# The shipped record of CI's audit (`downstream/leakage_audit.parquet`, `kintsugi audit leakage --out`; a
# test re-runs it on the shipped files and requires the same table): every training input (the V1–V4
# recovery starts, the matched training manifest, its source episodes with reset seeds) against every
# evaluation set (Protocol B's 64 nominal resets, Protocol A's frozen states and their snapshots,
# Protocol G's frozen set), over the four key kinds. Per pair: distinct keys on each side, summed over
# the key kinds both sides carry, and the overlapping ones.

# %%
audit_path = DOWNSTREAM / "leakage_audit.parquet"
if audit_path.exists():
    audit = pd.read_parquet(audit_path)
    compared = audit[(audit["train_keys"] > 0) & (audit["eval_keys"] > 0)]
    audit_view = compared.groupby(["manifest", "eval_set"], sort=False).agg(
        key_kinds=("key_kind", ", ".join), train_keys=("train_keys", "sum"), eval_keys=("eval_keys", "sum"),
        overlapping_keys=("overlapping_keys", "sum"))
    print(f"{audit['manifest'].nunique()} training inputs × {audit['eval_set'].nunique()} evaluation sets; "
          f"overlapping keys in all: {int(audit['overlapping_keys'].sum())}")
else:
    audit_view = pd.DataFrame({"note": ["no shipped leakage audit (downstream/leakage_audit.parquet)"]})
audit_view

# %% [markdown]
# ## Campaign time per stage
#
# Wall time of the units logged as done (`downstream/units.parquet`; the last `done` row of a unit
# counts), on the machines named in the log.

# %%
times = ds.campaign_times(units_log)
hosts = ", ".join(sorted(map(str, units_log["host"].dropna().unique()))) if "host" in units_log else "?"
print(f"hosts: {hosts}")
times.assign(**{"total (h)": (times["total_wall_time_s"] / 3600).round(2),
                "mean (min)": (times["mean_wall_time_s"] / 60).round(1)}).set_index("stage").round(1)

# %% [markdown]
# ## Projected campaign time (issue target: ≤ 8 h on 2 cores)
#
# Every unit runs on one core, so a group's mean logged wall time × its planned units is its core time
# (`ds.campaign_projection`; evaluations split by kind). The wall-time figure divides by 2 cores, the
# packing the campaign's as-soon-as-ready scheduling approaches. A group with no timed unit yet is named
# and left out, so the total is then a lower bound.

# %%
projection = ds.campaign_projection(progress, workers=2)
unmeasured = projection.loc[projection["group"] == "total", "unmeasured"].iloc[0]
print("not yet timed (left out of the total): " + (unmeasured or "none"))
projection.assign(**{"mean (min)": (projection["mean_wall_time_s"] / 60).round(1),
                     "whole campaign, 2 cores (h)": (projection["projected_wall_s"] / 3600).round(2),
                     "still to run, 2 cores (h)": (projection["remaining_wall_s"] / 3600).round(2)}
                  )[["group", "planned", "done", "timed", "mean (min)", "whole campaign, 2 cores (h)",
                     "still to run, 2 cores (h)"]].set_index("group")

# %% [markdown]
# ## Units not yet run
#
# Planned: 4 variants × 2 matchings × 3 seeds main runs (24) plus V2 and V3 × 2 further budgets
# (0.5, 1.5) × 3 seeds (12) = 36 training runs, each with its evaluations (main difficulty runs: A, B
# clean, B disturbed, G; main frame-budget runs and the budget runs: A), plus V0's A and G evaluations.
# A unit counts as done when the log records it or its output table is present.

# %%
per_stage = progress.groupby("stage", sort=False)["done"].agg(planned="size", done="sum")
per_stage["missing"] = per_stage["planned"] - per_stage["done"]
print(per_stage.to_string())
missing = progress.loc[~progress["done"], ["unit_id", "stage", "variant", "matching", "budget", "training_seed",
                                            "kind"]]
if missing.empty:
    missing_view = pd.DataFrame({"note": ["every planned unit is done"]})
else:
    missing_view = missing.set_index("unit_id")
print(f"{len(missing)} of {len(progress)} planned units not yet run")
missing_view
