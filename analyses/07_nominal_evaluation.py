# %% [markdown]
# # Nominal evaluation of the expert
#
# Does the expert solve the task from nominal resets? Successes k out of the nominal episodes with a
# Wilson 95 % interval (z = 1.95996), beside the paper's teacher result (Isaac Lab, 223/224), plus how
# the episodes ended and how long they took.

# %%
REQUIRES = ["nominal_episodes.parquet"]

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
PAPER_K, PAPER_N = 223, 224  # DESIGN.md §5: teacher nominal 223/224

nominal = read_table(DATA_DIR / "nominal_episodes.parquet", "episodes")
success = nominal["success"].astype(bool)
k, n = int(success.sum()), len(nominal)
lower, upper = wilson_interval(k, n)
paper_lower, paper_upper = wilson_interval(PAPER_K, PAPER_N)

# %% [markdown]
# ## Nominal evaluation: ours beside paper (Isaac Lab)
#
# The paper's interval is not reported there; we compute its Wilson interval from the paper's counts.

# %%
pd.DataFrame([
    {"source": "ours (MuJoCo)", "policies": ", ".join(sorted(nominal["policy_id"].unique())),
     "successes": f"{k}/{n}", "rate (%)": round(100 * k / n, 2),
     "Wilson 95 % CI (%)": f"{100 * lower:.2f}–{100 * upper:.2f}"},
    {"source": "paper (Isaac Lab)", "policies": "PPO teacher", "successes": f"{PAPER_K}/{PAPER_N}",
     "rate (%)": round(100 * PAPER_K / PAPER_N, 2),
     "Wilson 95 % CI (%)": f"{100 * paper_lower:.2f}–{100 * paper_upper:.2f} (from the paper's counts)"},
]).set_index("source")

# %% [markdown]
# ## How episodes ended

# %%
ended = nominal.groupby(["condition_id", "termination"]).size().rename("episodes").reset_index()
ended["share (%)"] = (100 * ended["episodes"] / n).round(1)
ended.set_index(["condition_id", "termination"])

# %%
fig, (ax_rate, ax_len) = plt.subplots(1, 2, figsize=(12, 3.8), gridspec_kw={"width_ratios": [2, 3]})
rates = np.array([k / n, PAPER_K / PAPER_N])
bounds = np.array([[lower, upper], [paper_lower, paper_upper]])
ax_rate.errorbar(100 * rates, [1, 0], xerr=[100 * (rates - bounds[:, 0]), 100 * (bounds[:, 1] - rates)],
                 fmt="o", capsize=4, color="tab:blue")
ax_rate.set_yticks([1, 0], [f"ours {k}/{n}", f"paper (Isaac Lab) {PAPER_K}/{PAPER_N}"])
ax_rate.set_ylim(-0.6, 1.6)
ax_rate.set_xlabel("nominal success (% of episodes, Wilson 95 %)")
ax_rate.set_xlim(max(0, 100 * bounds.min() - 5), 100.5)
bins = np.arange(10 * (nominal["length_steps"].min() // 10), nominal["length_steps"].max() + 11, 10)
ax_len.hist([nominal.loc[success, "length_steps"], nominal.loc[~success, "length_steps"]], bins=bins,
            stacked=True, color=["tab:green", "tab:red"], label=["success", "failure"])
ax_len.set_xlabel("episode length (control steps of 0.02 s)")
ax_len.set_ylabel("episodes")
ax_len.legend(fontsize=8)
fig.tight_layout()
plt.show()
