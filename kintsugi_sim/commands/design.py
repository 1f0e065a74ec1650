"""``kintsugi design ...``: the pre-registered design's stages — the recipe decision and the sequential looks.

Both read only shipped tables (eval folders, the design file) and need neither MuJoCo nor torch.
"""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import check_output, fail, one_line_errors, require_dir, require_file
from kintsugi_stats.layout import CampaignLayout, DataLayout

app = typer.Typer(no_args_is_help=True)

_SHIPPED = DataLayout()
_DESIGN = typer.Option(_SHIPPED.design, help="The pre-registered design file.")
_BASELINE, _CANDIDATE = _SHIPPED.downstream.recipe("baseline").out, _SHIPPED.downstream.recipe("ema").out
_DATA = typer.Option(_SHIPPED.root, "--data", help=f"The data folder the design's {_SHIPPED.root}/... paths name.")


def _campaign_evals(folder: Path, design_sha256: str | None, option: str):
    """Eval rows of one campaign folder, each required to carry ``design_sha256``."""
    from kintsugi_stats.downstream.evals import load_eval_folder

    eval_dir = CampaignLayout(folder).evals
    require_dir(eval_dir, option)
    with one_line_errors(f"reading {eval_dir}"):
        evals = load_eval_folder(eval_dir)
    if evals.empty:
        fail(f"{option}: {eval_dir} holds no eval table yet")
    if design_sha256 is not None:
        hashes = sorted(map(str, evals["design_hash"].dropna().unique())) if "design_hash" in evals else []
        if hashes != [design_sha256]:
            fail(f"{option}: the eval rows of {folder} carry design hash(es) {[h[:12] for h in hashes]}, not the "
                 f"campaign's {design_sha256[:12]}…")
    return evals


def _campaign_hash(folder: Path, option: str) -> str | None:
    config = CampaignLayout(folder).config
    require_file(config, option)
    return json.loads(config.read_text()).get("design_sha256")


class Stage(str, Enum):
    recipe = "recipe"
    campaign = "campaign"


@app.command()
def configure(
    stage: Stage = typer.Argument(..., help="recipe: the two recipe campaigns; campaign: the sequential campaign."),
    design: Path = _DESIGN,
    base: Path = typer.Option(_SHIPPED.downstream.config, help="The shipped campaign the stages share "
                                                                         "datasets and settings with."),
    force: bool = typer.Option(False, help="Replace existing stage configs."),
) -> None:
    """Write a stage's campaign config(s), derived from the design (<base out_dir>/recipe/*, /sequential)."""
    require_file(design, "--design")
    require_file(base, "--base")
    from kintsugi_sim.downstream.design_stages import block_patterns, campaign_config, recipe_configs, write_config
    from kintsugi_stats.downstream.config import load_config

    with one_line_errors("kintsugi design configure"):
        shipped = load_config(base)
        configs = recipe_configs(design, shipped) if stage is Stage.recipe else {"sequential": campaign_config(design, shipped)}
    paths = {name: config.layout.config for name, config in configs.items()}
    for path in paths.values():
        check_output(path, "--design", force, what="stage config")
    for name, config in configs.items():
        typer.echo(f"wrote {write_config(config, paths[name])}")
    if stage is Stage.campaign:
        only = " ".join(f"--only '{p}'" for p in block_patterns(design, 1))
        typer.echo(f"block 1: kintsugi downstream run --config {paths['sequential']} {only}")


@app.command()
def recipe(
    design: Path = _DESIGN,
    baseline: Path = typer.Option(_BASELINE, help="The baseline recipe's campaign folder."),
    candidate: Path = typer.Option(_CANDIDATE, help="The candidate recipe's campaign folder."),
    freeze: bool = typer.Option(False, help="Write the decision (recipe.adopted) and the Protocol G test set's "
                                            "hash into the design file: the amendment the campaign runs under."),
    data: Path = _DATA,
) -> None:
    """The recipe stage's decision on the validation starts (the design's recipe.decision_rule)."""
    require_file(design, "--design")
    from kintsugi_stats.design import check_amendment, design_hash, load_design, recipe_stage, resolve_design_path
    from kintsugi_stats.display.cells import percent

    with one_line_errors(f"reading {design}"):
        registered = load_design(design)
    hashes = {name: _campaign_hash(folder, f"--{name}") for name, folder in (("baseline", baseline),
                                                                            ("candidate", candidate))}
    if len(set(hashes.values())) != 1 or None in hashes.values():
        fail(f"--baseline / --candidate: the two recipe campaigns must run under one design; their design_sha256 "
             f"are {hashes}")
    with one_line_errors("kintsugi design recipe"):
        stage = recipe_stage(_campaign_evals(baseline, hashes["baseline"], "--baseline"),
                             _campaign_evals(candidate, hashes["candidate"], "--candidate"), registered)
    decision = stage.decision
    typer.echo(f"{'label':>6}  {'baseline':>9}  {'candidate':>9}  {'difference':>10}")
    for row in stage.rates.itertuples(index=False):
        typer.echo(f"{row.label:>6}  {percent(row.baseline):>9}  {percent(row.candidate):>9}  "
                   f"{100 * row.difference:>+9.1f}pp")
    verdict = "adopt the candidate" if decision.adopt else "keep the baseline (" + "; ".join(decision.reasons) + ")"
    typer.echo(f"seed SD {100 * decision.sd_baseline:.1f} pp (baseline) vs {100 * decision.sd_candidate:.1f} pp "
               f"(candidate), ratio {decision.sd_ratio:.2f}; mean difference {100 * decision.mean_difference:+.1f} pp "
               f"over {decision.n_labels} labels: {verdict}")
    if not freeze:
        return
    if registered["recipe"]["adopted"] is not None:
        fail(f"--freeze: {design} already records recipe.adopted = {registered['recipe']['adopted']!r}")
    if hashes["baseline"] != design_hash(design):
        fail(f"--freeze: {design} is not the design the recipe stage ran under (hash {design_hash(design)[:12]}…, "
             f"the stage's {hashes['baseline'][:12]}…)")
    from kintsugi_stats.frozen_set import read_frozen_set

    amended = json.loads(design.read_text(encoding="utf-8"))
    chosen = "candidate" if decision.adopt else "baseline"
    amended["recipe"]["adopted"] = {
        "recipe": chosen, "settings": amended["recipe"][chosen],
        "sd_baseline": round(decision.sd_baseline, 6), "sd_candidate": round(decision.sd_candidate, 6),
        "sd_ratio": round(decision.sd_ratio, 6), "mean_difference": round(decision.mean_difference, 6),
        "n_labels": decision.n_labels, "reasons": decision.reasons, "stage_design_hash": hashes["baseline"]}
    with one_line_errors(f"reading {design}"):
        g_path = resolve_design_path(amended, "start_sets.test.G.frozen_set", data)
    with one_line_errors(f"reading {g_path}"):
        _, record = read_frozen_set(g_path)
    if amended["start_sets"]["test"]["G"]["sha256"] is None:
        amended["start_sets"]["test"]["G"]["sha256"] = record["sha256"]
    with one_line_errors("kintsugi design recipe --freeze"):
        filled = check_amendment(registered, amended)
    design.write_text(json.dumps(amended, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    typer.echo(f"froze {', '.join(filled)} in {design}; its hash is now {design_hash(design)}")


@app.command()
def look(
    design: Path = _DESIGN,
    campaign: Path = typer.Option(_SHIPPED.downstream.sequential.out, help="The sequential campaign's folder."),
    out: Path | None = typer.Option(None, help="Also write the look as JSON to this file."),
    force: bool = typer.Option(False, help="Replace an existing --out."),
    data: Path = _DATA,
) -> None:
    """The registered primary analysis at the looks reached so far, and the secondary family once it stops."""
    require_file(design, "--design")
    if out is not None:
        check_output(out, "--out", force)
    from kintsugi_stats.design import (
        design_hash,
        load_design,
        primary_analysis,
        resolve_design_path,
        secondary_family,
        start_set_digest,
    )
    from kintsugi_stats.frozen_set import read_frozen_set

    with one_line_errors(f"reading {design}"):
        registered = load_design(design)
    expected = design_hash(design)
    evals = _campaign_evals(campaign, None, "--campaign")
    with one_line_errors(f"reading {design}"):
        test_set = resolve_design_path(registered, f"start_sets.test.{registered['primary']['protocol']}.frozen_set",
                                       data)
    with one_line_errors(f"reading {test_set}"):
        frozen, _ = read_frozen_set(test_set)
    with one_line_errors("kintsugi design look"):
        result = primary_analysis(evals, registered, expected, start_set_digest(frozen["state_id"]))
    p = registered["primary"]
    typer.echo(f"primary: {p['b']} − {p['a']}, protocol {p['protocol']}, {p['matching']} matching, budget "
               f"{p['budget']:g}; {len(result.differences)} label(s) complete, {result.n_labels} at the last look")
    looks = result.sequential.looks
    for row in looks.itertuples(index=False):
        typer.echo(f"  look {row.look}: {row.n_labels} labels, difference {100 * row.difference:+.1f} pp, "
                   f"t = {row.t:.2f} (critical {row.t_critical:.2f}), p = {row.p_value:.4f}, "
                   f"conditional power {row.conditional_power:.2f}")
    typer.echo(f"decision: {result.sequential.decision}"
               + (f" at look {result.sequential.stopped_at}" if result.sequential.stopped_at else ""))
    if result.n_labels:
        typer.echo(f"difference {100 * result.difference:+.1f} pp, repeated 95 % CI "
                   f"[{100 * result.repeated_ci[0]:+.1f}, {100 * result.repeated_ci[1]:+.1f}] pp")
    typer.echo("primary: yes" if result.status.primary else "primary: no — " + "; ".join(result.status.reasons))
    record = {"design_hash": expected, "decision": result.sequential.decision,
              "stopped_at": result.sequential.stopped_at, "n_labels": result.n_labels,
              "difference": result.difference, "repeated_ci": list(result.repeated_ci),
              "fixed_ci": list(result.fixed_ci), "p_value": result.p_value, "primary": result.status.primary,
              "reasons": result.status.reasons, "looks": looks.to_dict("records"),
              "differences": result.differences.to_dict("records")}
    if result.sequential.stopped_at is not None:
        labels = result.differences["label"].tolist()[:result.n_labels]
        # V0 is not trained per label: its shipped policies are evaluated on the same test starts inside the
        # campaign (evals_v0), and enter the non-inferiority test as the reference arm
        with one_line_errors("kintsugi design look (secondary family)"):
            family = secondary_family(evals, registered, labels, reference_evals=evals[evals["variant"] == "V0"])
        for row in family.itertuples(index=False):
            typer.echo(f"  {row.name}: {row.b} − {row.a} {100 * row.difference:+.1f} pp, p = {row.p_value:.4f}, "
                       f"Holm p = {row.p_holm:.4f}, {'reject' if row.reject else 'do not reject'} H0")
        record["secondary"] = family.to_dict("records")
    if out is not None:
        from kintsugi_stats.atomic_io import atomic_replace

        with atomic_replace(out) as tmp:
            tmp.write_text(json.dumps(record, indent=2, default=float) + "\n")
        typer.echo(f"wrote {out}")
