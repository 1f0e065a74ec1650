"""Kintsugi statistics: pure functions on recoverability tables.

Never imports :mod:`kintsugi_sim`.
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("kintsugi")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__: list[str] = []  # each section below adds the names it re-exports

# --- core (intervals … tables) ---
from kintsugi_stats.curves import (  # noqa: E402
    CurveSummary,
    analyze_curve,
    curve_table,
    structure_summary,
    summarize_curves,
)
from kintsugi_stats.intervals import (  # noqa: E402
    WILSON_Z,
    Interval,
    proportion_interval,
    threshold_status,
    wilson_interval,
)
from kintsugi_stats.ladder import frontier_decisions, plan_next_stage  # noqa: E402
from kintsugi_stats.ladder_replay import LadderReplay, compare_with_full_ladder, replay_ladder  # noqa: E402
from kintsugi_stats.selection import (  # noqa: E402
    DeviationResult,
    ProgressCorridor,
    SelectionWindow,
    default_corridor,
    deviation_time,
    deviation_times,
    island_aware_starts,
    nominal_corridor,
    recovery_depth,
    selection_window,
    targeted_starts,
    uniform_starts,
)
from kintsugi_stats.sequences import (  # noqa: E402
    ConfidenceSequence,
    EmptyIntersectionWarning,
    beta_binomial_cs,
    betting_cs,
    running_beta_binomial_cs,
)
from kintsugi_stats.coverage import adaptive_coverage_simulation, coverage_table  # noqa: E402
from kintsugi_stats.tables import (  # noqa: E402
    TABLE_NAMES,
    TableValidationError,
    read_table,
    validate_table,
    write_table,
)
__all__ += [
    "CurveSummary", "analyze_curve", "curve_table", "structure_summary", "summarize_curves", "WILSON_Z", "Interval",
    "proportion_interval", "threshold_status", "wilson_interval", "frontier_decisions", "plan_next_stage",
    "LadderReplay", "compare_with_full_ladder", "replay_ladder", "DeviationResult", "ProgressCorridor",
    "SelectionWindow", "default_corridor", "deviation_time", "deviation_times", "island_aware_starts",
    "nominal_corridor", "recovery_depth", "selection_window", "targeted_starts", "uniform_starts",
    "ConfidenceSequence", "EmptyIntersectionWarning", "beta_binomial_cs", "betting_cs", "running_beta_binomial_cs",
    "adaptive_coverage_simulation", "coverage_table", "TABLE_NAMES", "TableValidationError", "read_table",
    "validate_table", "write_table",
]
# --- end core (intervals … tables) ---

# --- analysis (matching … efficiency) ---
from kintsugi_stats.agreement import (  # noqa: E402
    AgreementResult,
    expert_recovery_totals,
    pairwise_teacher_agreement,
    per_state_expert_rates,
    teacher_agreement,
)
from kintsugi_stats.bootstrap import (  # noqa: E402
    BootstrapResult,
    UnequalTrialsWarning,
    hierarchical_bootstrap,
    state_bootstrap_ci,
)
from kintsugi_stats.comparisons import (  # noqa: E402
    DegenerateVarianceWarning,
    NonInferiorityResult,
    PairedDifference,
    PrecisionFloor,
    SeedRates,
    non_inferiority,
    paired_difference,
    per_seed_rates,
    precision_floor,
)
from kintsugi_stats import rao_blackwell  # noqa: E402
from kintsugi_stats.efficiency import (  # noqa: E402
    BudgetCensoredWarning,
    BudgetNotReachedWarning,
    EfficiencyRatio,
    budget_to_reach,
    efficiency_ratio,
)
from kintsugi_stats.matching import MatchResult, match_difficulty, match_frame_budget  # noqa: E402
from kintsugi_stats.resampling import Resampling  # noqa: E402
__all__ += [
    "AgreementResult", "expert_recovery_totals", "pairwise_teacher_agreement",
    "per_state_expert_rates", "teacher_agreement", "BootstrapResult", "UnequalTrialsWarning",
    "hierarchical_bootstrap", "state_bootstrap_ci", "DegenerateVarianceWarning", "NonInferiorityResult",
    "PairedDifference", "PrecisionFloor", "SeedRates", "non_inferiority", "paired_difference", "per_seed_rates",
    "precision_floor", "rao_blackwell", "BudgetCensoredWarning", "BudgetNotReachedWarning", "EfficiencyRatio",
    "budget_to_reach", "efficiency_ratio", "MatchResult", "match_difficulty", "match_frame_budget", "Resampling",
]
# --- end analysis (matching … efficiency) ---

# --- recoverability over the horizon ---
from kintsugi_stats.horizon import (  # noqa: E402
    CumulativeIncidence,
    aalen_johansen,
    curves_at_horizon,
    curves_at_remaining_budget,
    horizon_decomposition,
    recoverability_over_horizon,
    structure_over_horizon,
)
__all__ += [
    "CumulativeIncidence", "aalen_johansen", "curves_at_horizon", "curves_at_remaining_budget",
    "horizon_decomposition", "recoverability_over_horizon", "structure_over_horizon",
]
# --- end recoverability over the horizon ---

# --- protocol G frozen set ---
from kintsugi_stats.frozen_set import (  # noqa: E402
    FrozenSelection,
    FrozenSetIntegrityError,
    read_frozen_set,
    select_frozen_set,
    write_frozen_set,
)
__all__ += ["FrozenSelection", "FrozenSetIntegrityError", "read_frozen_set", "select_frozen_set", "write_frozen_set"]
# --- end protocol G frozen set ---

# --- design (variance components, power, stopping rule, pre-registration) ---
from kintsugi_stats import design  # noqa: E402
__all__ += ["design"]
# --- end design ---
