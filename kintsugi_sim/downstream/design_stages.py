"""Campaign configs of a pre-registered design's stages, derived from the design file.

A design (``kintsugi_stats.design``) names its variants, seed labels, start sets, eval seeds, attempts and
the training recipe; the stages that produce its data are ordinary downstream campaigns
(:class:`~kintsugi_stats.downstream.config.DownstreamConfig`) whose settings come from it, so a stage cannot
drift from what was registered:

``recipe``
    one campaign per recipe (``baseline`` and the candidate): the design's recipe variant on
    ``labels.recipe``, evaluated on the *validation* Protocol A set at the design's attempts;
``campaign``
    the sequential campaign: the primary's two variants on ``labels.campaign`` (run block by block, see
    :func:`block_patterns`), evaluated on the *test* Protocol A set, Protocol B clean and disturbed and
    Protocol G, with V0's shipped policies on B clean as the non-inferiority reference; the recipe is the
    one ``recipe.adopted`` froze.

Every stage config carries the design path and the hash of the design it was derived from, and derives
its training manifest from the base campaign's (``parent_manifest``).
"""

from __future__ import annotations

import json
from pathlib import Path

from kintsugi_stats.design import design_hash, load_design
from kintsugi_stats.downstream.config import DownstreamConfig
from kintsugi_stats.layout import FrozenSetFiles

__all__ = ["RECIPE_NAMES", "recipe_configs", "campaign_config", "block_patterns", "write_config"]

#: Folder names of the two recipe campaigns under ``<base out_dir>/recipe/``.
RECIPE_NAMES = ("baseline", "ema")


def _design(design_path: str | Path) -> tuple[dict, str]:
    return load_design(design_path), design_hash(design_path)


def _common(base: DownstreamConfig, design: dict, design_path: str | Path, sha: str, **changes) -> DownstreamConfig:
    primary = design["primary"]
    return base.with_settings(matchings=(primary["matching"],), budgets=(float(primary["budget"]),),
                   main_budget=float(primary["budget"]), budget_variants=(), evals_budget=(),
                   evals_main_matchings={}, design=str(design_path), design_sha256=sha,
                   parent_manifest=str(base.layout.training_manifest), **changes)


def _recipe_settings(recipe: dict, base: DownstreamConfig, name: str) -> dict:
    unknown = sorted(set(recipe) - {"steps", "batch_size", "cosine_decay", "ema_decay", "change", "reason"})
    if unknown:
        raise ValueError(f"design: recipe.{name} has setting(s) {unknown} that a campaign cannot apply")
    if not recipe.get("cosine_decay", True):
        raise ValueError(f"design: recipe.{name}.cosine_decay false is not a campaign setting")
    return {"steps": int(recipe.get("steps", base.train.steps)), "batch_size": int(recipe.get("batch_size", base.train.batch_size)),
            "ema_decay": recipe.get("ema_decay")}


def recipe_configs(design_path: str | Path, base: DownstreamConfig) -> dict[str, DownstreamConfig]:
    """The recipe stage's two campaigns (:data:`RECIPE_NAMES`), derived from the design.

    Parameters
    ----------
    design_path : path-like
        The design file, with ``recipe.candidate`` and the validation set's SHA-256 filled in.
    base : DownstreamConfig
        The shipped campaign (datasets, recording, model and evaluation settings the stage shares).

    Returns
    -------
    dict
        ``{"baseline": config, "ema": config}``; out dirs ``<base out_dir>/recipe/<name>``.

    Raises
    ------
    ValueError
        The candidate is not yet named, or names a setting a campaign cannot apply.
    """
    design, sha = _design(design_path)
    recipe = design["recipe"]
    if recipe["candidate"] is None:
        raise ValueError("design: recipe.candidate is null; name the candidate before the recipe stage")
    validation = design["start_sets"]["validation"][recipe["protocol"]]
    frozen = FrozenSetFiles(Path(validation["frozen_set"]))
    configs = {}
    for name, key in zip(RECIPE_NAMES, ("baseline", "candidate")):
        configs[name] = _common(
            base, design, design_path, sha, variants=(recipe["variant"],),
            training_seeds=tuple(design["labels"]["recipe"]), evals_main=("A_recovery",), evals_v0=(),
            protocol_a=str(frozen.path), protocol_a_snapshots=str(frozen.snapshots),
            attempts_a=int(design["evaluation"]["attempts"]["A"]), eval_seed_a=int(validation["eval_seed"]),
            out_dir=str(base.layout.recipe(name).out), **_recipe_settings(recipe[key], base, key))
    return configs


def campaign_config(design_path: str | Path, base: DownstreamConfig) -> DownstreamConfig:
    """The sequential campaign, derived from the final design (``recipe.adopted`` frozen).

    Parameters
    ----------
    design_path : path-like
    base : DownstreamConfig
        The shipped campaign.

    Returns
    -------
    DownstreamConfig
        Out dir ``<base out_dir>/sequential``.

    Raises
    ------
    ValueError
        ``recipe.adopted`` or Protocol G's SHA-256 is still null.
    """
    design, sha = _design(design_path)
    adopted = design["recipe"]["adopted"]
    if adopted is None or design["start_sets"]["test"]["G"]["sha256"] is None:
        raise ValueError("design: recipe.adopted and start_sets.test.G.sha256 must be frozen before the campaign "
                         "(kintsugi design recipe --freeze)")
    test = design["start_sets"]["test"]
    attempts = design["evaluation"]["attempts"]
    primary = design["primary"]
    return _common(
        base, design, design_path, sha, variants=(primary["a"], primary["b"]),
        training_seeds=tuple(design["labels"]["campaign"]),
        evals_main=("A_recovery", "B_clean", "B_disturbed", "G_recovery"), evals_v0=("B_clean",),
        protocol_a=test["A"]["frozen_set"], attempts_a=int(attempts["A"]), eval_seed_a=int(test["A"]["eval_seed"]),
        eval_seed_b=int(test["B"]["eval_seed"]), nominal_episodes=int(test["B"]["episodes"]),
        protocol_g=test["G"]["frozen_set"], attempts_g=int(attempts["G"]), eval_seed_g=int(test["G"]["eval_seed"]),
        out_dir=str(base.layout.sequential.out), **_recipe_settings(adopted["settings"], base, "adopted.settings"))


def block_patterns(design_path: str | Path, block: int) -> list[str]:
    """``kintsugi downstream run --only`` patterns of one block of the sequential campaign (1-based).

    The block's labels (``labels.campaign[(block − 1) · size : block · size]``), plus the stages every
    block shares (nominal, record, match) and, in block 1, V0's reference evaluations.
    """
    design, _ = _design(design_path)
    size = int(design["sequential"]["block_size"])
    labels = design["labels"]["campaign"][(int(block) - 1) * size:int(block) * size]
    if int(block) < 1 or not labels:
        raise ValueError(f"block must lie in 1 … {len(design['labels']['campaign']) // size}, got {block!r}")
    patterns = ["nominal/*", "record/*", "match"]
    patterns += [f"*_s{label}" for label in labels] + [f"*_s{label}__*" for label in labels]
    if int(block) == 1:
        patterns.append("eval/V0_*")
    return patterns


def write_config(config: DownstreamConfig, path: str | Path) -> Path:
    """Write ``config`` as a campaign JSON file (the format :func:`~kintsugi_stats.downstream.config.load_config`
    reads); unset optional settings are written as null."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    return path
