"""The downstream comparison (paper Sec. V-F, V-G): the campaign's plan, Table IV, paired differences,
acquisition cost, S_v(B).

The campaign's settings and plan, and pure functions on the tables it writes under ``data/downstream/``
(``kintsugi_sim.downstream`` executes the units); nothing here runs a simulator.  The campaign fills its
tables unit by unit over days, so every function accepts any subset of them and says which cells are still
empty rather than failing.

One module per topic (each docstring names the tables it reads):

* :mod:`~kintsugi_stats.downstream.config` — :class:`DownstreamConfig` (every campaign setting, its
  digest) and :func:`load_config`;
* :mod:`~kintsugi_stats.downstream.plan` — :data:`STAGES`, :class:`Unit`, :func:`plan_units`,
  the run ids (:func:`kintsugi_stats.layout.run_id`), the files each unit writes (:func:`unit_outputs`) and the earlier units' files it reads
  (:func:`unit_inputs`), all named by :mod:`kintsugi_stats.layout`;
* :mod:`~kintsugi_stats.downstream.evals` — the Table IV columns, variants and eval kinds, and
  :func:`load_downstream_evals` (the eval tables, labelled with their Table IV column);
* :mod:`~kintsugi_stats.downstream.comparisons` — :func:`table_iv`, :func:`per_bin_rates`,
  :func:`paired_comparisons`, :func:`clean_non_inferiority` and :func:`attempt_agreement`; the training
  seed is the unit of replication (seed-level t intervals, Welch's t between arms);
* :mod:`~kintsugi_stats.downstream.costs` — :func:`measurement_steps`, :func:`acquisition_cost`;
* :mod:`~kintsugi_stats.downstream.budget` — :class:`BudgetCurves`, :func:`budget_curves`,
  :func:`overlap_level` (the data-efficiency curves);
* :mod:`~kintsugi_stats.downstream.progress` — the planned units as a table, their progress and wall time.

Everything is importable from here: ``from kintsugi_stats import downstream as ds; ds.table_iv(evals)``.
"""

from kintsugi_stats.downstream.budget import BudgetCurves, budget_curves, overlap_level
from kintsugi_stats.downstream.comparisons import (
    COMPARISONS,
    NON_INFERIORITY_MARGIN,
    attempt_agreement,
    clean_non_inferiority,
    floored_comparisons,
    paired_comparisons,
    per_bin_rates,
    table_iv,
)
from kintsugi_stats.downstream.config import V0_POLICIES, DownstreamConfig, load_config
from kintsugi_stats.downstream.costs import acquisition_cost, measurement_steps
from kintsugi_stats.downstream.evals import (
    EVAL_KINDS,
    TABLE_IV_COLUMNS,
    VARIANTS,
    load_downstream_evals,
    parse_eval_name,
)
from kintsugi_stats.downstream.plan import STAGES, Unit, plan_units, unit_inputs, unit_outputs
from kintsugi_stats.downstream.progress import (
    campaign_projection,
    campaign_times,
    detail_field,
    planned_units,
    read_unit_log,
    unit_progress,
)
from kintsugi_stats.layout import run_id

__all__ = [
    "TABLE_IV_COLUMNS",
    "VARIANTS",
    "EVAL_KINDS",
    "STAGES",
    "V0_POLICIES",
    "DownstreamConfig",
    "load_config",
    "Unit",
    "plan_units",
    "run_id",
    "unit_inputs",
    "unit_outputs",
    "COMPARISONS",
    "NON_INFERIORITY_MARGIN",
    "parse_eval_name",
    "load_downstream_evals",
    "table_iv",
    "per_bin_rates",
    "paired_comparisons",
    "floored_comparisons",
    "clean_non_inferiority",
    "attempt_agreement",
    "acquisition_cost",
    "measurement_steps",
    "BudgetCurves",
    "budget_curves",
    "overlap_level",
    "campaign_times",
    "campaign_projection",
    "planned_units",
    "unit_progress",
    "read_unit_log",
    "detail_field",
]
