"""Training manifests: which recovery demonstrations each (variant, matching, training seed) run uses.

From recovery demo manifests of several variants (``demo_manifest`` rows, docs/method.md §3, with
``variant``, ``difficulty_bin`` and ``n_frames``) this builds the two matched comparisons of the paper
(Sec. III-F, Protocol A):

* **difficulty** — :func:`kintsugi_stats.matching.match_difficulty`: equal demonstration counts per shared
  difficulty bin across variants;
* **frame_budget** — :func:`kintsugi_stats.matching.match_frame_budget`: whole demonstrations toward the
  pooled difficulty histogram under one frame allowance per variant (default: the smallest total of frames
  any variant has in the target bins, so every variant can fill it to within one demonstration).

**Budgets** (for the data-efficiency curves S_v(B)): with ``budgets = (0.5, 1.0, 1.5)`` the
largest budget takes the whole difficulty-matched quota of every shared bin and budget ``b`` takes
``floor(b / max(budgets) × quota)`` demos of each bin — the first ones in the matching's selection order,
so the sets are nested and every budget keeps the bins' proportions.  The main comparison (every variant,
both matchings) runs at ``main_budget`` (1.0, i.e. two thirds of the quota); the other budgets are trained
for ``budget_variants`` only (V2 and V3), under difficulty matching.  The frame-budget allowance at the main
budget is the same fraction of the smallest frame total any variant holds.  With the default
``budgets = (1.0,)`` the whole quota is used, as without budgets.

The result is one tidy ``training_manifest`` table (schema in :mod:`kintsugi_stats.tables`): one row per
selected demonstration per (matching, budget, variant, training seed), carrying the run's accounting — demos,
recovery frames, the shared nominal frames, optimizer steps, batch size and the optimizer exposure
``steps × batch_size / training_frames`` (how many times each training frame is drawn on average).
Rows keep the demo manifest's ``source_episode_id``, ``start_state_id`` and ``seed``, so the table itself
can be given to the leakage audit (``kintsugi audit leakage --train``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from kintsugi_stats.matching import MatchResult, match_difficulty, match_frame_budget
from kintsugi_stats.protocol import TRAINING_SEEDS
from kintsugi_stats.tables import validate_table
from kintsugi_stats.validation import check_int_at_least

__all__ = ["MATCHINGS", "TrainingSettings", "TrainingManifests", "combine_demo_manifests",
           "build_training_manifests", "run_summary"]

#: The two matched comparisons, in report order.
MATCHINGS = ("difficulty", "frame_budget")

_DEMO_COLUMNS = ["demo_id", "source_episode_id", "start_state_id", "seed", "difficulty_bin", "n_frames", "sim_steps"]
_RUN_KEY = ["matching", "budget", "variant", "training_seed"]


@dataclass(frozen=True)
class TrainingSettings:
    """Optimizer settings shared by every run of the comparison.

    Attributes
    ----------
    steps : int
        Optimizer steps per run.
    batch_size : int
        Frames per optimizer step.
    seeds : tuple of int
        Training seeds; each variant × matching is trained once per seed.
    nominal_frames : int
        Frames of the nominal dataset every recovery variant also trains on (0: recovery data only).
    """

    steps: int
    batch_size: int
    seeds: tuple[int, ...] = TRAINING_SEEDS
    nominal_frames: int = 0

    def __post_init__(self) -> None:
        check_int_at_least(self.steps, "TrainingSettings.steps", 1)
        check_int_at_least(self.batch_size, "TrainingSettings.batch_size", 1)
        check_int_at_least(self.nominal_frames, "TrainingSettings.nominal_frames", 0)
        seeds = tuple(self.seeds)
        if not seeds:
            raise ValueError("TrainingSettings.seeds is empty")
        for seed in seeds:
            check_int_at_least(seed, "TrainingSettings.seeds entry", 0)
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"TrainingSettings.seeds has duplicates: {seeds}")
        object.__setattr__(self, "seeds", tuple(int(s) for s in seeds))


@dataclass(frozen=True)
class TrainingManifests:
    """Result of :func:`build_training_manifests`.

    Attributes
    ----------
    table : pandas.DataFrame
        The ``training_manifest`` table (one row per selected demo per matching, variant and training seed).
    difficulty, frame_budget : MatchResult
        The two matchings it was built from (accounting, bin counts, parameters).
    settings : TrainingSettings
    """

    table: pd.DataFrame
    difficulty: MatchResult
    frame_budget: MatchResult
    settings: TrainingSettings


def combine_demo_manifests(manifests: Sequence[pd.DataFrame] | Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """Stack per-variant demo manifests into one, checking each holds one variant and no demo ID repeats.

    Parameters
    ----------
    manifests : sequence of DataFrame, or mapping name → DataFrame
        Demo manifests (names, e.g. file paths, are used in error messages).

    Returns
    -------
    pandas.DataFrame
        All rows, index reset.
    """
    items = list(manifests.items()) if isinstance(manifests, Mapping) else [
        (f"manifest {i}", m) for i, m in enumerate(manifests)]
    if not items:
        raise ValueError("no demo manifests given")
    seen: dict = {}
    for name, manifest in items:
        if not isinstance(manifest, pd.DataFrame):
            raise TypeError(f"{name}: expected a pandas DataFrame, got {type(manifest).__name__}")
        if "variant" not in manifest.columns:
            raise KeyError(f"{name}: demo manifest has no 'variant' column; it has {list(manifest.columns)}")
        variants = sorted(map(str, pd.unique(manifest["variant"])))
        if len(variants) != 1:
            raise ValueError(f"{name}: a per-variant demo manifest holds one variant, found {variants}")
        if variants[0] in seen:
            raise ValueError(f"variant {variants[0]!r} appears in both {seen[variants[0]]} and {name}")
        seen[variants[0]] = name
    return pd.concat([m for _, m in items], ignore_index=True)


def _run_rows(selected: pd.DataFrame, variants: Sequence, matching: str, budget: float, settings: TrainingSettings,
              frame_allowance: int | None) -> pd.DataFrame:
    selected = selected[["variant", *_DEMO_COLUMNS]].copy()
    selected["selection_rank"] = selected.groupby("variant", sort=False).cumcount()
    accounting = (selected.groupby("variant").agg(run_demos=("demo_id", "size"), run_frames=("n_frames", "sum"),
                                                  run_sim_steps=("sim_steps", "sum"))
                  .reindex(list(variants), fill_value=0).reset_index())
    empty = accounting.loc[accounting["run_demos"] == 0, "variant"].tolist()
    if empty:
        raise ValueError(f"{matching} matching at budget {budget:g} selected no demonstration for variant(s) {empty}")
    selected = selected.merge(accounting, on="variant", how="left", validate="many_to_one")
    seeds = pd.DataFrame({"training_seed": list(settings.seeds)})
    rows = selected.merge(seeds, how="cross")
    rows.insert(0, "matching", matching)
    rows.insert(1, "budget", float(budget))
    rows["nominal_frames"] = int(settings.nominal_frames)
    rows["training_frames"] = rows["run_frames"] + rows["nominal_frames"]
    rows["optimizer_steps"] = int(settings.steps)
    rows["batch_size"] = int(settings.batch_size)
    rows["optimizer_exposure"] = settings.steps * settings.batch_size / rows["training_frames"].astype(float)
    rows["frame_allowance"] = float(frame_allowance) if frame_allowance is not None else np.nan
    return rows


def build_training_manifests(
    demos: pd.DataFrame | Sequence[pd.DataFrame] | Mapping[str, pd.DataFrame],
    settings: TrainingSettings,
    *,
    bins: Sequence | None = None,
    balance_bins: bool = False,
    frame_allowance: int | None = None,
    target_histogram: Mapping | None = None,
    salt: str = "",
    budgets: Sequence[float] = (1.0,),
    main_budget: float = 1.0,
    budget_variants: Sequence[str] | None = None,
) -> TrainingManifests:
    """Difficulty-matched and frame-budget-matched training manifests for every variant and training seed.

    Parameters
    ----------
    demos : DataFrame, or sequence / mapping of per-variant DataFrames
        Recovery demo manifests with ``demo_id, variant, source_episode_id, start_state_id, seed,
        difficulty_bin, n_frames, sim_steps`` (several variants; ``difficulty_bin`` non-null).
    settings : TrainingSettings
        Steps, batch size, training seeds and the shared nominal frames.
    bins, balance_bins :
        Passed to :func:`~kintsugi_stats.matching.match_difficulty`.
    frame_allowance : int, optional
        Frames per variant under frame-budget matching at the main budget (synchronized frame records of
        recovery data).  Default: ``main_budget / max(budgets)`` times the smallest total of ``n_frames`` any
        variant has in the target bins.  A larger value than some variant holds raises (that variant could
        not be matched to it).
    target_histogram : mapping bin → weight, optional
        Passed to :func:`~kintsugi_stats.matching.match_frame_budget` (default: pooled histogram).
    salt : str
        Changes the deterministic selection order of both matchings.
    budgets : sequence of float
        Normalized demonstration budgets (module docstring), each > 0; must contain ``main_budget``.
    main_budget : float
        Budget of the main comparison (every variant, both matchings).
    budget_variants : sequence of str, optional
        Variants trained at the other budgets (difficulty matching only); default: every variant.

    Returns
    -------
    TrainingManifests
        ``table`` rows are ordered by matching (:data:`MATCHINGS`), budget, variant, training seed and the
        matching's selection order; the same inputs give the identical table.  ``difficulty`` is the
        matching at the largest budget (the whole quota).
    """
    if not isinstance(settings, TrainingSettings):
        raise TypeError(f"settings must be a TrainingSettings, got {type(settings).__name__}")
    manifest = demos if isinstance(demos, pd.DataFrame) else combine_demo_manifests(demos)
    # match_frame_budget picks rows by index label: a stacked input with repeated labels must be renumbered
    manifest = manifest.reset_index(drop=True)
    missing = [c for c in ["variant", *_DEMO_COLUMNS] if c not in manifest.columns]
    if missing:
        raise KeyError(f"demo manifest is missing column(s) {missing}; it has {list(manifest.columns)}")
    nulls = [c for c in ("source_episode_id", "start_state_id", "seed", "difficulty_bin") if manifest[c].isna().any()]
    if nulls:
        rows = list(manifest.index[manifest[nulls[0]].isna()][:5])
        raise ValueError(f"demo manifest column {nulls[0]!r} has missing values at rows {rows} (recovery demos "
                         "need a difficulty bin, source episode, start state and seed)")
    levels = sorted({float(b) for b in budgets})
    if not levels or any(not np.isfinite(b) or b <= 0 for b in levels):
        raise ValueError(f"budgets must be finite and > 0, got {list(budgets)}")
    if float(main_budget) not in levels:
        raise ValueError(f"main_budget {main_budget!r} is not among budgets {levels}")
    variants = sorted(pd.unique(manifest["variant"]), key=str)
    extra_variants = variants if budget_variants is None else [str(v) for v in budget_variants]
    unknown = sorted(set(extra_variants) - set(variants))
    if unknown:
        raise ValueError(f"budget_variants {unknown} are not variants of the demo manifests {variants}")
    difficulty = match_difficulty(manifest, bins=bins, balance_bins=balance_bins, salt=salt)
    quota = difficulty.parameters["per_bin_quota"]
    within_bin = difficulty.manifest.groupby(["variant", "difficulty_bin"], sort=False).cumcount().to_numpy()
    difficulty_runs = []
    for budget in levels:
        share = budget / levels[-1]
        kept = difficulty.manifest["difficulty_bin"].map(
            {b: int(np.floor(share * q + 1e-9)) for b, q in quota.items()}).to_numpy()
        runs = difficulty.manifest[within_bin < kept]
        if budget != float(main_budget):
            runs = runs[runs["variant"].isin(extra_variants)]
        run_variants = variants if budget == float(main_budget) else [v for v in variants if v in extra_variants]
        difficulty_runs.append(_run_rows(runs, run_variants, "difficulty", budget, settings, None))
    target_bins = (list(target_histogram) if target_histogram is not None
                   else list(pd.unique(manifest["difficulty_bin"])))
    in_target = manifest[manifest["difficulty_bin"].isin(target_bins)]
    available = in_target.groupby("variant")["n_frames"].sum().reindex(
        sorted(pd.unique(manifest["variant"]), key=str), fill_value=0).astype(int)
    if frame_allowance is None:
        frame_allowance = int(np.floor(float(main_budget) / levels[-1] * int(available.min()) + 1e-9))
    else:
        frame_allowance = check_int_at_least(frame_allowance, "frame_allowance", 1)
        short = available[available < frame_allowance]
        if len(short):
            raise ValueError(f"frame_allowance {frame_allowance} exceeds the frames variant(s) hold in the target "
                             f"bins: {short.to_dict()}")
    frame_budget = match_frame_budget(manifest, frame_allowance, target_histogram=target_histogram, salt=salt)
    table = pd.concat([*difficulty_runs, _run_rows(frame_budget.manifest, variants, "frame_budget",
                                                   float(main_budget), settings, frame_allowance)],
                      ignore_index=True)
    table = table.sort_values(["matching", "budget", "variant", "training_seed", "selection_rank"],
                              key=lambda s: s.map(MATCHINGS.index) if s.name == "matching" else s,
                              kind="stable").reset_index(drop=True)
    return TrainingManifests(table=table, difficulty=difficulty, frame_budget=frame_budget, settings=settings)


def run_summary(table: pd.DataFrame) -> pd.DataFrame:
    """One row per training run (matching, budget, variant, training_seed) of a ``training_manifest`` table.

    Returns
    -------
    pandas.DataFrame
        ``matching, budget, variant, training_seed, demos, unique_start_states, run_frames, training_frames,
        optimizer_steps, batch_size, optimizer_exposure, frame_allowance``; ``demos`` and ``run_frames`` are
        recomputed from the rows and must equal the recorded ``run_demos`` / ``run_frames``.
    """
    validate_table(table, "training_manifest")
    grouped = table.groupby(_RUN_KEY, sort=False)
    out = grouped.agg(demos=("demo_id", "size"), unique_start_states=("start_state_id", "nunique"),
                      frames=("n_frames", "sum"), run_demos=("run_demos", "first"), run_frames=("run_frames", "first"),
                      training_frames=("training_frames", "first"), optimizer_steps=("optimizer_steps", "first"),
                      batch_size=("batch_size", "first"), optimizer_exposure=("optimizer_exposure", "first"),
                      frame_allowance=("frame_allowance", "first")).reset_index()
    bad = out[(out["demos"] != out["run_demos"]) | (out["frames"] != out["run_frames"])]
    if len(bad):
        raise ValueError(f"training_manifest: recorded run_demos / run_frames disagree with the rows for runs "
                         f"{bad[_RUN_KEY].to_dict('records')[:5]}")
    return out.drop(columns=["run_demos", "frames"])
