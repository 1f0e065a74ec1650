"""``kintsugi audit ...``: audits of the shipped artefacts (train / evaluation leakage)."""

from __future__ import annotations

from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import FORCE, check_output, fail, one_line_errors, require_file
from kintsugi_stats.layout import DataLayout, ProtocolGLayout

app = typer.Typer(no_args_is_help=True)

_SHIPPED = DataLayout()
#: Exit code when the audit finds an overlap (bad input is 2, like every command).
EXIT_LEAKAGE = 1


def _same_input_key(spec: str | Path) -> str:
    """Key under which two spellings of one input (``data/x.parquet`` and ``./data/x.parquet``) are equal."""
    spec = str(spec)
    return spec if spec.startswith("nominal:") else str(Path(spec).resolve())


def _without_repeats(specs: list) -> list:
    """``specs`` in order, each input once (so ``--campaign`` plus an explicit ``--eval`` is not audited twice)."""
    seen: set[str] = set()
    kept = []
    for spec in specs:
        key = _same_input_key(spec)
        if key not in seen:
            seen.add(key)
            kept.append(spec)
    return kept


@app.command()
def leakage(
    train: list[Path] = typer.Option(
        [], "--train", help="Training manifest: a demo_manifest, episodes (e.g. the source corpus episodes a "
        "recovery dataset is built from) or snapshots parquet; repeat for several."),
    eval_sets: list[str] = typer.Option(
        [], "--eval", help="Evaluation start set: nominal:EVAL_SEED:COUNT (nominal resets, e.g. nominal:2026:64), "
        "a snapshots parquet, or a frozen set with its .sha256.json; repeat for several."),
    protocol_g_dir: Path | None = typer.Option(
        None, "--protocol-g-dir", help="Protocol G folder: its frozen set is audited too when present."),
    campaign: Path | None = typer.Option(
        None, "--campaign", help=f"Downstream campaign JSON (e.g. {_SHIPPED.downstream.config}): audit the training "
        "inputs it uses (recovery starts and, once matched, its training manifest and sources) against the "
        "evaluation sets it uses (Protocol A frozen set and snapshots, Protocol B nominal starts, Protocol G), "
        "in addition to any --train / --eval."),
    out: Path | None = typer.Option(
        None, "--out", help="Write the per (manifest, eval set, key kind) summary here as parquet (written before "
        "the exit code is decided, so a failing audit leaves its record too)."),
    force: bool = FORCE,
) -> None:
    """Fail (exit 1) if a training manifest shares an episode ID, seed, state ID or snapshot hash with an eval set."""
    train, eval_sets = list(train), list(eval_sets)
    if campaign is not None:
        require_file(campaign, "--campaign")
        from kintsugi_stats.downstream.config import load_config

        with one_line_errors(f"kintsugi audit leakage --campaign {campaign}"):
            inputs = load_config(campaign).leakage_audit_inputs()
        train += list(inputs.train)
        eval_sets += list(inputs.eval_specs)
    train, eval_sets = _without_repeats(train), _without_repeats(eval_sets)
    if not train or not eval_sets:
        fail("give at least one --train and one --eval (or --campaign)")
    for path in train:
        require_file(path, "--train")
    for spec in eval_sets:
        if not spec.startswith("nominal:"):
            require_file(Path(spec), "--eval")
    if out is not None:
        check_output(out, "--out", force)
    import pandas as pd

    from kintsugi_sim.audit.leakage import audit_leakage, load_eval_set, load_training_manifest, overlap_lines

    specs = list(eval_sets)
    note = ""
    if protocol_g_dir is not None:
        if not protocol_g_dir.is_dir():
            fail(f"--protocol-g-dir: folder {protocol_g_dir} does not exist")
        frozen = ProtocolGLayout(protocol_g_dir).frozen_set
        if frozen.is_file():
            specs = _without_repeats(specs + [str(frozen)])
        else:
            note = f"Protocol G frozen set {frozen} not present: not audited."
    with one_line_errors("kintsugi audit leakage"):
        train_sets = [load_training_manifest(p) for p in train]
        eval_keys = [load_eval_set(s) for s in specs]
        result = audit_leakage(train_sets, eval_keys)
    if out is not None:
        from kintsugi_stats.tables import write_table

        with one_line_errors("kintsugi audit leakage --out"):
            write_table(result.summary, out, "leakage_audit")
    with pd.option_context("display.width", 250, "display.max_columns", 20, "display.max_colwidth", 70):
        typer.echo(result.summary.to_string(index=False))
    if note:
        typer.echo(note)
    if not result.clean:
        for line in overlap_lines(result.overlaps):
            typer.echo(line)
        raise typer.Exit(code=EXIT_LEAKAGE)
    typer.echo(f"no leakage: {len(train_sets)} training manifest(s) × {len(eval_keys)} evaluation set(s) share no "
               "episode ID, seed, state ID or snapshot hash")
