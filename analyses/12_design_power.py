# %% [markdown]
# # Design and power: how many seed labels the V3 − V2 comparison needs, and the registered plan
#
# How many seed labels does the V3 − V2 comparison need for 80 % power at the paper's +5.8 pp?
#
# The page measures how much of the shipped campaign's variance sits on the seed label, on the states and on
# repeated attempts; what power the three-seed comparison had; how many seed labels a paired (shared labels)
# and an unpaired design need; how a core-hour budget is best split between states, labels and attempts;
# and what the pre-registered design (`data/downstream/design.json`, prose in
# `docs/design.md`) fixes before any new unit runs: the primary contrast, its stopping boundaries and its
# hash. Components are method-of-moments estimates on the probability scale (`kintsugi_stats.design`), with
# a logit mixed model beside them; V1–V4 enter the decomposition (V0 barely succeeds on Protocol A).

# %%
REQUIRES = ["downstream/units.parquet", "downstream/design.json"]

import os
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats import design as dz
from kintsugi_stats import downstream as ds
from kintsugi_stats.display import figure, legend_below, note, show, table
from kintsugi_stats.display.records import record_table
from kintsugi_stats.frozen_set import BINS
from kintsugi_stats.protocol import STATES_PER_BIN

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
DESIGN_PATH = DATA_DIR / "downstream" / "design.json"
design = dz.load_design(DESIGN_PATH)
PRIMARY = design["primary"]
EFFECT = PRIMARY["planning_effect"]
VARIANTS = ["V1", "V2", "V3", "V4"]
N_STATES = len(BINS) * STATES_PER_BIN  # the frozen Protocol A set: 30 states in each difficulty bin
evals = ds.load_downstream_evals(DATA_DIR)
columns = [c for c in ("A_difficulty", "A_frames", "G") if set(VARIANTS) <= set(evals.loc[evals["column"] == c, "variant"])]

# %% [markdown]
# ## Variance components of the shipped campaign
#
# Per Protocol A / G column: the variance of one 0/1 outcome split into seed label, variant × label, state,
# variant × state, label × state, variant × label × state (the run × state residual) and attempt
# (probability units squared; `share` of the summed random variances). `mixed_outcome_fraction` is the
# fraction of (variant, label, state) cells whose 5 attempts disagree.

# %%
components = {c: dz.variance_components(evals[evals["column"] == c], VARIANTS) for c in columns}
FIXED_OR_INESTIMABLE = ("not a variance: the variant is a fixed effect (and attempt's variance is inestimable "
                        "with one attempt per state)")
table(pd.concat({c: v.table.set_index("component")[["df", "variance", "sd", "share"]] for c, v in components.items()},
                axis=1), decimals=4, missing=FIXED_OR_INESTIMABLE)

# %%
summary = []
for c, vc in components.items():
    sd = dz.seed_design_sd(vc, n_attempts=1)
    anova = dz.seed_rate_anova(evals[evals["column"] == c], VARIANTS).table.set_index("term").loc["label"]
    summary.append({"column": c, "mixed_outcome_fraction": vc.mixed_outcome_fraction, "sd_rate": sd.sd_rate,
                    "sd_difference": sd.sd_difference, "label_icc": sd.label_icc,
                    "label_F": anova["F"], "label_df": f"({int(anova['df'])}, {int((len(VARIANTS) - 1) * (vc.n_labels - 1))})",
                    "label_p": anova["p_value"], "sd_state_sampling": np.sqrt(sd.state_variance)})
summary = pd.DataFrame(summary)
table(summary, decimals=4,
      missing={"mixed_outcome_fraction": "one attempt per state (Protocol G since its re-measurement): nothing to compare"})

# %% [markdown]
# `sd_rate` is the SD of one seed's rate, `sd_difference` that of one label's paired difference between two
# variants, `label_icc` the label's share of a seed rate's variance (the two-way ANOVA of seed rates gives
# the same share and the F test of the label), `sd_state_sampling` the extra SD of a difference if the 90
# states were a fresh sample each time (a claim about states in general rather than the frozen set).
#
# The logit mixed model (statsmodels' `BinomialBayesMixedGLM`, variational Bayes, first attempt of each
# state) on A_difficulty, for the logit scale; mean-field VB shrinks the small interaction SDs.

# %%
logit = dz.logit_variance_components(evals[evals["column"] == "A_difficulty"], VARIANTS)
table(logit.table, decimals=3)

# %% [markdown]
# ## Power at the shipped design and sample size at +5.8 pp
#
# Analytic power (noncentral t) of the paired t on label differences and of the unpaired two-sample t on
# seed rates, with the A_difficulty SDs; the unpaired design trains as many runs for n labels per arm as
# the paired one for n label pairs. Welch's own power is measured below by simulation.

# %%
a_sd = dz.seed_design_sd(components["A_difficulty"], n_attempts=1)
effects = np.linspace(0.0, 0.20, 41)
fig, axes = figure(1, 2, height_in=4.2)
for n, style in ((3, ":"), (12, "--"), (30, "-")):
    axes[0].plot(effects * 100, 100 * dz.paired_power(effects, a_sd.sd_difference, n), "C0" + style,
                 label=f"paired, {n} pairs")
    axes[0].plot(effects * 100, 100 * dz.unpaired_power(effects, a_sd.sd_rate, n), "C1" + style,
                 label=f"unpaired, {n} per arm")
axes[0].axvline(EFFECT * 100, color="grey", lw=0.8, label=f"planning effect +{EFFECT * 100:.1f} pp")
axes[0].set(xlabel="true V3 − V2 (pp)", ylabel="power (%, two-sided α = 0.05)", title="Power against effect")
labels = np.arange(2, 101)
axes[1].plot(labels, 100 * dz.paired_power(EFFECT, a_sd.sd_difference, labels), "C0", lw=2.5,
             label="paired, any number of pairs")
axes[1].plot(labels, 100 * dz.unpaired_power(EFFECT, a_sd.sd_rate, labels), "C1", lw=2.5,
             label="unpaired, any number per arm")
axes[1].axhline(80, color="grey", lw=0.8, label="80 % power")
axes[1].set(xlabel="labels (pairs, or per arm)", ylabel=f"power at +{EFFECT * 100:.1f} pp (%)",
            title="Power against labels")
legend_below(fig, ncol=3)
show(fig)

# %%
sizes = pd.DataFrame([
    {"design": "paired t on label differences", "SD (probability)": a_sd.sd_difference,
     "power with 3 labels (%)": 100 * dz.paired_power(EFFECT, a_sd.sd_difference, 3),
     "labels for 80 % power": dz.sample_size(EFFECT, a_sd.sd_difference, "paired"),
     "trainings for 80 % power": 2 * dz.sample_size(EFFECT, a_sd.sd_difference, "paired")},
    {"design": "unpaired (seed rates, labels per arm)", "SD (probability)": a_sd.sd_rate,
     "power with 3 labels (%)": 100 * dz.unpaired_power(EFFECT, a_sd.sd_rate, 3),
     "labels for 80 % power": dz.sample_size(EFFECT, a_sd.sd_rate, "unpaired"),
     "trainings for 80 % power": 2 * dz.sample_size(EFFECT, a_sd.sd_rate, "unpaired")},
])
table(sizes, decimals={"SD (probability)": 4, "power with 3 labels (%)": 2})

# %% [markdown]
# **Check by simulation.** A logit-normal model with the fitted logit components (deterministic attempts:
# one Bernoulli draw per run and state) generates whole evaluation tables on one fixed set of 90 states; the
# paired t (`ttest_rel`) and Welch's t (`ttest_ind(equal_var=False)`) are applied to each. The analytic
# power beside it uses the probability-scale components of a 1 000-label pilot simulated from the same model
# on the same states, so both columns describe one model; they differ from the rows above where the VB
# fit's components differ from the moments (its shrunk interaction SDs give a smaller paired SD).

# %%
fitted = dz.LogitModel.from_fit(logit)
model = dz.LogitModel({"V2": fitted.variant_logits["V2"], "V3": fitted.variant_logits["V3"]},
                      sd_label=fitted.sd_label, sd_variant_label=fitted.sd_variant_label, sd_state=fitted.sd_state,
                      sd_variant_state=fitted.sd_variant_state, sd_label_state=fitted.sd_label_state)
checks = []
for design_name, n in (("unpaired", 3), ("paired", 3), ("paired", 12), ("unpaired", 40)):
    sim = dz.simulated_power(model, "V2", "V3", n, N_STATES, design=design_name, effect=EFFECT, n_sims=2000,
                             pilot_labels=1000, rng=1000 + n)
    checks.append({"design": design_name, "labels": n, "effect on the states (pp)": 100 * sim.effect,
                   "simulated power (%)": 100 * sim.power, "MC SE (pp)": 100 * sim.mc_se,
                   "analytic power (%)": 100 * sim.analytic_power, "pilot SD (probability)": sim.pilot_sd,
                   "seed": sim.seed})
null = dz.simulated_power(model, "V2", "V3", 3, N_STATES, design="unpaired", effect=0.0, n_sims=4000, pilot_labels=0,
                          rng=7)
display(table(pd.DataFrame(checks), decimals={"effect on the states (pp)": 2, "simulated power (%)": 2,
                                              "MC SE (pp)": 2, "analytic power (%)": 2, "pilot SD (probability)": 4}))
display(note(f"Welch's t with 3 labels per arm under no difference rejects in {100 * null.power:.1f} % "
             f"(MC SE {100 * null.mc_se:.1f} pp) of simulated campaigns at α = 0.05."))

# %% [markdown]
# ## States × labels × attempts per core-hour
#
# Measured unit costs (core-seconds; one core per unit), then a 20 core-hour budget spent on label pairs
# for each number of states and attempts per state. Designs with more than 90 states extrapolate the
# per-state terms and need a larger frozen set; `se_states_random` adds the variant × state term for a
# claim about states in general.

# %%
costs = dz.unit_costs(ds.read_unit_log(DATA_DIR / "downstream" / "units.parquet"))
table(costs.table, decimals=3, missing="a training unit: no evaluation kind, no attempts")

# %%
tradeoff = dz.design_tradeoff(components["A_difficulty"], costs, budget_core_hours=20.0,
                              n_states=[30, 90, 180, 300], n_attempts=[1, 2, 5], effect=EFFECT)
table(tradeoff.assign(power=100 * tradeoff["power"]).rename(columns={
    "n_states": "states", "n_attempts": "attempts per state", "core_s_per_pair": "core-s per label pair",
    "n_pairs": "label pairs", "half_width": "half-width", "power": "power (%)", "information_per_core_hour": "information per core-hour"}),
      decimals={"core-s per label pair": 1, "sd_difference": 4, "se": 4, "se_states_random": 4, "half-width": 4,
                "power (%)": 2, "information per core-hour": 1})

# %% [markdown]
# ## The registered stopping rule
#
# Lan–DeMets O'Brien–Fleming-type boundaries for the design's looks (z scale, two-sided), and the critical
# |t| of the paired t on the labels of each look (nominal-p matching).

# %%
seq = design["sequential"]
looks = seq["max_labels"] // seq["block_size"]
bounds = dz.group_sequential_boundaries(looks, alpha=seq["alpha"], spending=seq["spending"])
n_at_look = [seq["block_size"] * (k + 1) for k in range(looks)]
boundary_table = bounds.table.assign(labels=n_at_look, t_critical=bounds.t_critical(n_at_look),
                                     power_fixed_sample=[dz.paired_power(EFFECT, PRIMARY["planning_sd_difference"], n)
                                                         for n in n_at_look])
table(boundary_table.assign(power_fixed_sample=100 * boundary_table["power_fixed_sample"])
      .rename(columns={"power_fixed_sample": "fixed-sample power (%)"}),
      decimals={"information_fraction": 1, "z": 5, "nominal_p": 5, "alpha_spent": 5, "alpha_increment": 5,
                "t_critical": 5, "fixed-sample power (%)": 3})

# %% [markdown]
# ## The design file
#
# Its SHA-256 (canonical JSON), which every new unit records; a result is called primary only if every
# unit of the primary contrast carries it (`kintsugi_stats.design.primary_status`).

# %%
display(note(f"Design hash: `{dz.design_hash(DESIGN_PATH)}`"))
table(record_table(design))

# %% [markdown]
# ## Where the design stands
#
# The registered stages in order: the recipe stage (V3 on the recipe labels under the baseline and the
# candidate recipe, Protocol A validation starts, one attempt) and then the sequential campaign (V2 and V3 on
# the campaign labels, blocks of 6). `kintsugi_stats.design.design_progress` reads their eval tables; the
# answer sentence is the one page 11 opens with.

# %%
progress = dz.design_progress(DATA_DIR)
display(note(progress.answer))
display(note("Open fields of the design: " + (", ".join(f"`{f}`" for f in progress.open_fields) or "none")))
recipe_rates = progress.recipe_units.pivot(index="label", columns="recipe", values="rate")
recipe_rates = (recipe_rates * 100).rename(columns={"baseline": "baseline (%)", "ema": "weight EMA (%)"})
display(table(recipe_rates.reset_index(), decimals={"baseline (%)": 1, "weight EMA (%)": 1},
              missing="not evaluated yet"))
if progress.recipe is not None:
    decision = progress.recipe.decision
    display(note(f"Recipe rule: seed SD {100 * decision.sd_baseline:.1f} pp (baseline) vs "
                 f"{100 * decision.sd_candidate:.1f} pp (candidate), ratio {decision.sd_ratio:.2f} (adopt at ≤ "
                 f"{design['recipe']['decision_rule']['sd_ratio_max']}), mean difference "
                 f"{100 * decision.mean_difference:+.1f} pp: "
                 + ("adopt the candidate." if decision.adopt else "keep the baseline.")))
