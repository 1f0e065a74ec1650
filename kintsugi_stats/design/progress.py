"""Where a pre-registered design stands: open fields, the recipe stage, the sequential campaign, the answer.

Tables read (under a data folder's ``downstream/``)
---------------------------------------------------
``design.json``
    The design (:mod:`kintsugi_stats.design.registration`).
``recipe/<name>/eval/*.parquet``
    The recipe stage's eval tables, one folder per recipe (``baseline``, ``ema``).
``sequential/eval/*.parquet``
    The sequential campaign's eval tables.

Everything is read-only; a folder that does not exist yet counts as a stage not started.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from kintsugi_stats.design.analysis import PrimaryAnalysis, RecipeStage, primary_analysis, recipe_stage
from kintsugi_stats.design.paths import resolve_design_path
from kintsugi_stats.design.registration import design_hash, load_design, start_set_digest
from kintsugi_stats.downstream.evals import load_eval_folder
from kintsugi_stats.frozen_set import read_frozen_set
from kintsugi_stats.layout import CampaignLayout, DataLayout

__all__ = ["RECIPE_FOLDERS", "DesignProgress", "design_progress"]

#: The recipe stage's campaign folders under ``recipe/``: baseline first, then the candidate.
RECIPE_FOLDERS = ("baseline", "ema")


@dataclass(frozen=True)
class DesignProgress:
    """The state of a design's stages.

    Attributes
    ----------
    design_hash : str
    open_fields : list of str
        Freezable fields still null.
    recipe_units : pandas.DataFrame
        ``recipe, label, evaluated, rate`` (rate: validation success rate, NaN until evaluated).
    recipe : RecipeStage or None
        The recipe decision once both recipes are evaluated on every recipe label.
    primary : PrimaryAnalysis or None
        The primary look once the campaign has eval rows.
    answer : str
        One sentence: the pre-registered answer, or what it still waits for.
    """

    design_hash: str
    open_fields: list
    recipe_units: pd.DataFrame
    recipe: RecipeStage | None
    primary: PrimaryAnalysis | None
    answer: str


def _folder_evals(campaign: CampaignLayout) -> pd.DataFrame:
    return load_eval_folder(campaign.evals)


def _is_open(design: dict, dotted: str) -> bool:
    node = design
    for part in dotted.split("."):
        node = node[part]
    return node is None


def design_progress(data_dir: str | Path) -> DesignProgress:
    """Read the design and stage outputs under ``data_dir/downstream`` (module docstring) and say where
    they stand.

    Parameters
    ----------
    data_dir : path-like
        The data folder (the design's ``data/...`` paths are resolved under it).

    Returns
    -------
    DesignProgress

    Raises
    ------
    FileNotFoundError
        No ``design.json`` in the folder, or (once the campaign has eval rows) no primary test set where
        the design names it.
    """
    data_dir = Path(data_dir)
    root = DataLayout(data_dir).downstream
    path = DataLayout(data_dir).design
    if not path.is_file():
        raise FileNotFoundError(f"no design file at {path}")
    design, sha = load_design(path), design_hash(path)
    open_fields = [f for f in design["freezable"] if _is_open(design, f)]
    labels = list(design["labels"]["recipe"])
    evals = {name: _folder_evals(root.recipe(name)) for name in RECIPE_FOLDERS}
    rows = []
    for name, table in evals.items():
        rates = table.groupby("training_seed")["success"].mean() if not table.empty else pd.Series(dtype=float)
        for label in labels:
            rows.append({"recipe": name, "label": int(label), "evaluated": label in rates.index,
                         "rate": float(rates.get(label, float("nan")))})
    recipe_units = pd.DataFrame(rows, columns=["recipe", "label", "evaluated", "rate"])
    recipe = None
    if recipe_units["evaluated"].all():
        recipe = recipe_stage(evals["baseline"], evals["ema"], design)
    campaign = _folder_evals(root.sequential)
    primary = None
    if not campaign.empty:
        test_set = f"start_sets.test.{design['primary']['protocol']}.frozen_set"
        frozen, _ = read_frozen_set(resolve_design_path(design, test_set, data_dir))
        primary = primary_analysis(campaign, design, sha, start_set_digest(frozen["state_id"]))
    return DesignProgress(design_hash=sha, open_fields=open_fields, recipe_units=recipe_units, recipe=recipe,
                          primary=primary, answer=_answer(design, recipe_units, recipe, primary))


def _answer(design: dict, recipe_units: pd.DataFrame, recipe: RecipeStage | None,
            primary: PrimaryAnalysis | None) -> str:
    p = design["primary"]
    contrast = f"{p['b']} − {p['a']} (Protocol {p['protocol']}, {p['matching']} matching, budget {p['budget']:g})"
    if primary is not None and primary.n_labels > 0:
        low, high = primary.repeated_ci
        decision = primary.sequential.decision.replace("_", " ")
        qualifier = "" if primary.status.primary else " — not yet citable as the primary result: " + \
            "; ".join(primary.status.reasons)
        return (f"{contrast}: {100 * primary.difference:+.1f} pp, repeated 95 % CI [{100 * low:+.1f}, {100 * high:+.1f}] "
                f"pp, paired t p = {primary.p_value:.3g} on {primary.n_labels} seed labels; stopping rule: "
                f"{decision}{qualifier}.")
    done = int(recipe_units["evaluated"].sum())
    if recipe is None:
        return (f"No pre-registered answer for {contrast} yet: the recipe stage has {done} of {len(recipe_units)} "
                f"validation evaluations; the campaign's seed labels start once its decision is frozen.")
    verdict = "adopts the candidate" if recipe.decision.adopt else "keeps the baseline"
    return (f"No pre-registered answer for {contrast} yet: the recipe stage is complete and {verdict}; the "
            f"sequential campaign has no finished block.")
