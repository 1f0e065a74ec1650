# %% [markdown]
# # Visuomotor policy V0: clean nominal success per training seed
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

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.paper import VARIANT_SUCCESS_PCT
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
GATE = 0.5

outcomes = read_table(DATA_DIR / "vla" / "v0_eval_clean_nominal.parquet", "eval_outcomes")
paper_v0 = float(VARIANT_SUCCESS_PCT.set_index("variant").loc["V0", "B_clean"]) / 100.0
per_seed = (outcomes.groupby("training_seed")["success"].agg(successes="sum", attempts="size").reset_index())
band = wilson_interval(per_seed["successes"].to_numpy(), per_seed["attempts"].to_numpy())
per_seed["rate"] = per_seed["successes"] / per_seed["attempts"]
per_seed["wilson_lower"], per_seed["wilson_upper"] = band.lower, band.upper
per_seed["gate_50pct"] = np.where(per_seed["rate"] >= GATE, "met", "not met")
print(f"{outcomes['start_id'].nunique()} shared clean nominal starts; paper V0 (B clean): {100 * paper_v0:.1f} %")
per_seed.round(3)

# %%
fig, ax = plt.subplots(figsize=(6, 3.2))
x = np.arange(len(per_seed))
ax.errorbar(x, per_seed["rate"], yerr=[per_seed["rate"] - per_seed["wilson_lower"],
                                       per_seed["wilson_upper"] - per_seed["rate"]], fmt="o", capsize=4,
            label="ours (Wilson 95 %)")
ax.axhline(paper_v0, color="tab:red", ls="--", label="paper V0, B clean (76.8 %)")
ax.axhline(GATE, color="grey", ls=":", label="quality gate (50 %)")
ax.set_xticks(x, [f"seed {s}" for s in per_seed["training_seed"]])
ax.set_ylim(0, 1)
ax.set_ylabel("success rate")
ax.legend(fontsize=8, loc="upper right")
ax.set_title("V0 on 64 clean nominal starts")
fig.tight_layout()

# %% [markdown]
# ## How V0 fails
#
# A failure that changes the physical state (a drop, a slip, a missed grasp that pushes the cube) is what
# the recovery-data work needs; a timeout while carrying only loses time.

# %%
if "failure_mode" in outcomes.columns:
    modes = (outcomes.loc[~outcomes["success"]].groupby(["training_seed", "failure_mode"]).size()
             .unstack(fill_value=0))
    display_modes = modes.assign(total=modes.sum(axis=1))
else:
    display_modes = pd.DataFrame({"note": ["this eval table has no failure_mode column"]})
display_modes
