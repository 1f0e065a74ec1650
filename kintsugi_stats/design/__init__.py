"""Design of the downstream comparison: variance components, power, cost trade-offs, stopping rule, registration.

Pure functions on eval tables and the unit log; nothing here runs a simulator.  One module per topic:

* :mod:`~kintsugi_stats.design.components` — variance components of an eval table (method of moments on
  the probability scale, a logit mixed model), the seed-rate ANOVA, and the seed-rate SDs they imply;
* :mod:`~kintsugi_stats.design.power` — analytic power and sample size of paired and unpaired seed designs
  (noncentral t) and their check by simulated evaluation tables;
* :mod:`~kintsugi_stats.design.tradeoff` — measured unit costs and the states × labels × attempts trade-off
  per core-hour;
* :mod:`~kintsugi_stats.design.sequential` — group-sequential boundaries (Lan–DeMets O'Brien–Fleming,
  classic O'Brien–Fleming, Pocock), conditional power and the stopping decision;
* :mod:`~kintsugi_stats.design.registration` — the pre-registered design file: schema, hash, amendments,
  whether a result may be called primary, and the recipe stage's decision rule;
* :mod:`~kintsugi_stats.design.paths` — the files the design names (``data/...``) under a data folder;
* :mod:`~kintsugi_stats.design.analysis` — the registered analyses on eval rows: the recipe stage, the
  primary look (group-sequential paired t, repeated confidence interval) and the Holm-adjusted secondaries;
* :mod:`~kintsugi_stats.design.progress` — where the design's stages stand and its answer so far.

Everything is importable from here: ``from kintsugi_stats import design; design.sample_size(...)``.
"""

from kintsugi_stats.design.analysis import (
    PrimaryAnalysis,
    RecipeStage,
    label_differences,
    label_rates,
    primary_analysis,
    recipe_stage,
    secondary_family,
)
from kintsugi_stats.design.components import (
    COMPONENTS,
    LOGIT_COMPONENTS,
    LogitVarianceComponents,
    SeedDesignSD,
    SeedRateAnova,
    VarianceComponents,
    logit_variance_components,
    outcome_cube,
    seed_design_sd,
    seed_rate_anova,
    variance_components,
)
from kintsugi_stats.design.paths import DATA_PREFIX, resolve_design_path
from kintsugi_stats.design.power import (
    DESIGNS,
    LogitModel,
    SimulatedPower,
    marginal_rate,
    paired_power,
    power_curve,
    sample_size,
    simulate_eval_table,
    simulated_power,
    unpaired_power,
    with_effect,
)
from kintsugi_stats.design.progress import DesignProgress, design_progress
from kintsugi_stats.design.registration import (
    DESIGN_SCHEMA,
    DesignValidationError,
    PrimaryStatus,
    RecipeDecision,
    canonical_json,
    check_amendment,
    design_hash,
    load_design,
    primary_status,
    recipe_decision,
    start_set_digest,
    validate_design,
)
from kintsugi_stats.design.sequential import (
    SPENDING,
    GroupSequentialBoundaries,
    SequentialDecision,
    conditional_power,
    group_sequential_boundaries,
    obrien_fleming_spending,
    sequential_decision,
)
from kintsugi_stats.design.tradeoff import UnitCosts, design_tradeoff, unit_costs

__all__ = [
    "COMPONENTS", "LOGIT_COMPONENTS", "VarianceComponents", "LogitVarianceComponents", "SeedRateAnova",
    "SeedDesignSD", "outcome_cube", "variance_components", "logit_variance_components", "seed_rate_anova",
    "seed_design_sd",
    "DESIGNS", "paired_power", "unpaired_power", "sample_size", "power_curve", "LogitModel", "marginal_rate",
    "with_effect", "simulate_eval_table", "SimulatedPower", "simulated_power",
    "UnitCosts", "unit_costs", "design_tradeoff",
    "SPENDING", "obrien_fleming_spending", "GroupSequentialBoundaries", "group_sequential_boundaries",
    "conditional_power", "SequentialDecision", "sequential_decision",
    "DESIGN_SCHEMA", "DesignValidationError", "canonical_json", "design_hash", "start_set_digest",
    "validate_design", "load_design", "check_amendment", "PrimaryStatus", "primary_status", "RecipeDecision",
    "recipe_decision", "DATA_PREFIX", "resolve_design_path",
    "label_rates", "label_differences", "RecipeStage", "recipe_stage", "PrimaryAnalysis", "primary_analysis",
    "secondary_family", "DesignProgress", "design_progress",
]
