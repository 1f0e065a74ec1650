# %% [markdown]
# # Visuomotor policy V0: clean nominal success per training seed
#
# How often does the visuomotor policy V0 succeed from clean nominal starts, per training seed?
#
# V0 is the visuomotor policy trained on nominal expert demonstrations only (PPO teacher s42, clean action
# labels). Each training seed is evaluated on the same 64 clean nominal starts (Protocol B, clean track);
# the policy sees the scene and wrist views, the 8-D state and the instruction. Success per seed is shown
# with its Wilson interval (z = 1.95996) beside the paper's V0 B-clean rate (76.8 %). The failure modes of
# the failed attempts come from the evaluation's trace summary (never reached the cube, missed grasp,
# slipped, dropped, timeout carrying, timeout near the goal). The data folder comes from
# `KINTSUGI_DATA_DIR` (set by `kintsugi report build`).

# %%
REQUIRES = ["vla/v0_eval_clean_nominal.parquet"]

import os
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats.display import figure, legend_right, note, show, table
from kintsugi_stats.display.rates import rate_table
from kintsugi_stats.paper import VARIANT_SUCCESS_PCT
from kintsugi_stats.success_rates import success_rates, wilson_rates
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
GATE = 0.5

outcomes = read_table(DATA_DIR / "vla" / "v0_eval_clean_nominal.parquet", "eval_outcomes")
paper_v0 = float(VARIANT_SUCCESS_PCT.set_index("variant").loc["V0", "B_clean"]) / 100.0
per_seed = success_rates(outcomes, "training_seed")
per_seed["gate_50pct"] = np.where(per_seed["rate"] >= GATE, "met", "not met")
display(note(f"{outcomes['start_id'].nunique()} shared clean nominal starts; paper V0 (B clean): {100 * paper_v0:.1f} %."))
table(rate_table(per_seed, ["training_seed"]).assign(**{"50 % gate": per_seed["gate_50pct"]})
      .rename(columns={"training_seed": "training seed"}))

# %%
fig, ax = figure(width_px=800, height_in=3.6)
x = np.arange(len(per_seed))
ax.errorbar(x, per_seed["rate"], yerr=[per_seed["rate"] - per_seed["wilson_lower"],
                                       per_seed["wilson_upper"] - per_seed["rate"]], fmt="o", capsize=4,
            label="ours (Wilson 95 %)")
ax.axhline(paper_v0, color="tab:red", ls="--", label="paper V0, B clean (76.8 %)")
ax.axhline(GATE, color="grey", ls=":", label="quality gate (50 %)")
ax.set_xticks(x, [f"seed {s}" for s in per_seed["training_seed"]])
ax.set_ylim(0, 1)
ax.set_ylabel("success rate")
legend_right(ax)
ax.set_title("V0 on 64 clean nominal starts")
show(fig)

# %% [markdown]
# ## How V0 fails
#
# A failure that changes the physical state (a drop, a slip, a missed grasp that pushes the cube) is what
# the recovery-data work needs; a timeout while carrying only loses time.

# %%
if "failure_mode" in outcomes.columns:
    modes = (outcomes.loc[~outcomes["success"]].groupby(["training_seed", "failure_mode"]).size()
             .unstack(fill_value=0))
    display(table(modes.assign(total=modes.sum(axis=1)).rename_axis(index="training seed", columns=None),
                  notes=["Cells: failed attempts of each mode."]))
else:
    display(note("This eval table has no `failure_mode` column."))


# %% [markdown]
# ## Protocol B disturbed track
#
# The same 64 starts under the fixed disturbance schedule of `kintsugi_sim.disturbances` (a cube push at
# step 30, the gripper forced open at steps 90–99; push directions seeded per start, identical for every
# policy), beside the paper's V0 disturbed rate. Shown when the per-seed disturbed tables exist.

# %%
disturbed_paths = sorted((DATA_DIR / "vla").glob("v0_s*_eval_disturbed_nominal.parquet"))
if disturbed_paths:
    disturbed = pd.concat([read_table(path, "eval_outcomes") for path in disturbed_paths], ignore_index=True)
    paper_disturbed = float(VARIANT_SUCCESS_PCT.set_index("variant").loc["V0", "B_disturbed"]) / 100.0
    tracks = success_rates(pd.concat([outcomes, disturbed]), ["training_seed", "track"])
    display(note(f"Paper V0: clean {100 * paper_v0:.1f} %, disturbed {100 * paper_disturbed:.1f} %."))
    display(table(rate_table(tracks, ["training_seed", "track"]).rename(columns={"training_seed": "training seed"}),
                  key_columns=2))
else:
    display(note("No `v0_s*_eval_disturbed_nominal.parquet` tables in `data/vla`."))

# %% [markdown]
# ## Levers measured on the way to V0
#
# Every training run listed in `data/vla/levers/levers.csv` with its clean nominal success (Wilson 95 %).
# The runs with the goal drawn as a 2 cm dot predate the success-ball marker; runs A–N used 32 starts (eval
# seed 1), the V0 rows 64 starts (eval seed 2026). Rows "V0 (shipped)" point at the shipped evaluation.

# %%
levers_csv = DATA_DIR / "vla" / "levers" / "levers.csv"
if levers_csv.is_file():
    levers = pd.read_csv(levers_csv)
    counts = [read_table(levers_csv.parent / name, "eval_outcomes")["success"].agg(["sum", "size"])
              for name in levers["eval_table"]]
    levers["successes"] = [int(c["sum"]) for c in counts]
    levers["attempts"] = [int(c["size"]) for c in counts]
    shown = rate_table(wilson_rates(levers),
                       [c for c in levers.columns if c not in ("eval_table", "successes", "attempts")])
    display(table(shown, missing="not recorded for this run"))
else:
    display(note("No `data/vla/levers/levers.csv`."))

# %% [markdown]
# ## Watch the rollouts
#
# V0 s42 on four of its 64 clean nominal starts: the first success and the first attempt of each failure
# mode in the evaluation's row order (modes by falling count; a fixed rule of `kintsugi_sim.policy.media`,
# no choice by hand). Each clip is the policy re-run on that start with the evaluation's seed and renders
# what the policy saw (scene | wrist at the checkpoint's 96 × 96 input size, one frame per control step);
# its outcome is the row of `data/vla/v0_s42_eval_clean_nominal.parquet`, checked when the clip was
# rendered. The banner gives the episode clock and the outcome. Files: `data/media/` (`manifest.json`).
# Size budget of this page: page ≤ 1 MB, of which media ≤ 0.4 MB.

# %%
from kintsugi_stats.display.media import MediaPage

media = MediaPage(DATA_DIR, "09", media_budget_mb=0.4, page_budget_mb=1.0)
display(media.budget_note())
if media.items:
    display(media.gallery(media.ids("p09-")))
