"""The data layout (kintsugi_stats.layout) is the one place that spells a shipped file name, and every path
it names for a shipped table exists in the repository's data/ folder."""

from __future__ import annotations

import ast
import json
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from kintsugi_stats.downstream.config import V0_POLICIES, DownstreamConfig, load_config
from kintsugi_stats.downstream.evals import EVAL_KINDS, V0_SEEDS
from kintsugi_stats.downstream.plan import plan_units, unit_outputs
from kintsugi_stats.layout import (
    DATA_DIR,
    CampaignLayout,
    DataLayout,
    DatasetLayout,
    FrozenSetFiles,
    PolicyFolder,
    SavedPolicy,
    eval_table_fields,
    run_id,
    side_file,
)

REPO = Path(__file__).resolve().parents[1]
LAYOUT_MODULE = REPO / "kintsugi_stats" / "layout.py"
#: Every module of the package but the layout: each names data paths only through the layout.
MODULES = sorted(p for package in ("kintsugi_stats", "kintsugi_sim") for p in (REPO / package).rglob("*.py")
                 if p != LAYOUT_MODULE)
#: Spellings not converted yet, per module: the branch engine's trial store, the cache tag, a media item
#: name, and the table specs' descriptions (shown on the pages).
NOT_YET = {
    "kintsugi_sim/policy/media/selection.py": {"p02-frontier-strip.png"},
    "kintsugi_sim/store.py": {"*.parquet", ".parquet", "manifest.json"},
    "kintsugi_stats/cache_dirs.py": {"CACHEDIR.TAG"},
    "kintsugi_stats/table_specs.py": {
        "data/downstream/leakage_audit.parquet", "data/downstream/recovery/<V>_acquisition.parquet",
        "data/downstream/units.parquet", "data/protocol_g/conditions.parquet", "data/protocol_g/frozen_set.parquet",
        "data/protocol_g/pool.parquet", "data/protocol_g/pool_bins.parquet", "data/protocol_g/pool_snapshots.parquet",
        "data/recovery/protocol_a_*_pool.parquet", "data/recovery/protocol_a_frozen.parquet",
        "data/recovery/recovery_starts.parquet", "data/recovery/recovery_starts_episodes.parquet",
        "data/teacher_agreement.parquet", "protocol_a_validation.parquet"},
}
#: Shipped names that are not Kintsugi's to spell (git's and documentation files).
NOT_DATA = {"README.md", ".gitignore"}


def _shipped_files() -> list[str]:
    """Repository paths of the files under data/ that git tracks (every file there without git)."""
    try:
        listed = subprocess.run(["git", "ls-files", "data"], cwd=REPO, capture_output=True, text=True,
                                check=True).stdout.split("\n")
        return [name for name in listed if name]
    except (OSError, subprocess.CalledProcessError):
        return [str(p.relative_to(REPO)) for p in (REPO / "data").rglob("*") if p.is_file()]


SHIPPED = _shipped_files()
SHIPPED_NAMES = {Path(name).name for name in SHIPPED} - NOT_DATA


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the string constants that are docstrings (a bare string statement)."""
    return {id(node.value) for node in ast.walk(tree)
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)}


def _spellings(text: str) -> list[str]:
    """The words of ``text`` that name a shipped data file or a path into the data folder."""
    found = []
    for word in text.replace("`", " ").replace("'", " ").replace('"', " ").split():
        word = word.strip("()[]{},;:")
        if not word:
            continue
        if (word.lower().endswith(".parquet") or Path(word).name in SHIPPED_NAMES
                or word.startswith(f"{DATA_DIR}/")):
            found.append(word)
    return found


def literal_spellings(path: Path) -> list[str]:
    """``file:line: word`` for every string constant of ``path`` (docstrings aside) that spells a data file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _docstrings(tree)
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
            name = path.relative_to(REPO) if path.is_relative_to(REPO) else path
            hits += [f"{name}:{node.lineno}: {word}" for word in _spellings(node.value)]
    return hits


def test_the_scanner_finds_a_planted_spelling(tmp_path):
    planted = tmp_path / "planted.py"
    planted.write_text('"""Reads ``units.parquet`` (a docstring may name it)."""\n'
                       'A = "units.parquet"\nB = f"{x}_demo_manifest.parquet"\nC = Path("data/vla")\n'
                       'D = "config.json"\nE = "a README.md and the recovery folder"\n')
    words = [hit.split(": ", 1)[1] for hit in literal_spellings(planted)]
    assert sorted(words) == sorted(["units.parquet", "_demo_manifest.parquet", "data/vla", "config.json"])


@pytest.mark.parametrize("module", MODULES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_module_but_the_layout_spells_a_data_file(module):
    allowed = NOT_YET.get(str(module.relative_to(REPO)), set())
    assert [hit for hit in literal_spellings(module) if hit.split(": ", 1)[1] not in allowed] == []


def test_the_not_yet_list_holds_only_spellings_still_there():
    """An entry goes once its spelling does, so the list stays the exact remainder."""
    for name, words in NOT_YET.items():
        found = {hit.split(": ", 1)[1] for hit in literal_spellings(REPO / name)}
        assert words <= found, (name, sorted(words - found))


def test_the_layout_spells_the_names_the_modules_do_not():
    assert literal_spellings(LAYOUT_MODULE), "the scanner sees the layout's own names"


# --- every path the layout names for a shipped table exists ---------------------------------------------

SHIPPED_CONFIGS = [REPO / name for name in SHIPPED if name.endswith("/campaign.json")]


def _shipped_campaign_paths(config: DownstreamConfig) -> list[Path]:
    """The shipped outputs of a shipped campaign's record and match units that its unit log says are done
    (datasets under work_dir are not shipped; a derived match writes the manifest of the parent's)."""
    layout = config.layout
    paths = [layout.config, layout.unit_log]
    log = pd.read_parquet(REPO / layout.unit_log)
    done = set(log.loc[log["status"] == "done", "unit_id"])
    for unit in plan_units(config):
        outputs = unit_outputs(unit, config)
        if unit.unit_id not in done:
            continue
        if unit.stage == "record":
            paths += outputs[:2]
        elif unit.stage == "match" and config.parent_manifest is None:
            paths += [*outputs, layout.training_sources]
    return paths


def _data_layout_paths(data: DataLayout) -> list[Path]:
    sources = [*data.historical_sources.all(), *data.source_corpus.all(), *data.v0_rollouts.all()]
    g = data.protocol_g
    protocol_g = [g.conditions, g.pool, g.pool_episodes, g.pool_snapshots, g.calibration, g.pool_bins, g.frozen_set,
                  g.teacher_eval]
    frozen = [data.protocol_a, data.protocol_a_validation]
    tags = ["", "clock_fixed", "corpus", "corpus_clock_fixed", "corpus_teacher_sampled", "frontier_subset", "heldout"]
    v0 = [data.v0_policy(seed) for seed in V0_SEEDS]
    v0 += [data.v0_eval(seed, track) for seed in V0_SEEDS for track in ("clean", "disturbed")]
    downstream = data.downstream
    return [*sources, *protocol_g, *(f.path for f in frozen), *(f.snapshots for f in frozen), *(f.pool for f in frozen),
            *(data.branch_outcomes(t) for t in tags + ["teacher_sampled"]), *(data.branch_campaigns(t) for t in tags),
            data.nominal_episodes, data.coverage, data.teacher_nominal_episodes, data.teacher_audit,
            data.teacher_agreement, data.recovery_starts, side_file(data.recovery_starts, "episodes"),
            *(data.teacher(seed) for seed in (42, 1234, 2026)), *v0, data.design, downstream.config,
            downstream.unit_log, downstream.training_manifest, downstream.training_sources, downstream.leakage_audit,
            data.media, *(downstream.recipe(name).config for name in ("baseline", "ema")), downstream.sequential.config]


def test_every_path_the_layout_names_for_a_shipped_table_exists():
    shipped = {REPO / name for name in SHIPPED}
    folders = {parent for path in shipped for parent in path.parents}
    paths = _data_layout_paths(DataLayout(REPO / DATA_DIR))
    for config_path in SHIPPED_CONFIGS:
        config = load_config(config_path)
        # the shipped configs name repository paths: read them from the repository's root
        relocated = CampaignLayout(REPO / config.layout.out, REPO / config.layout.work)
        assert relocated.out == (REPO / DATA_DIR).joinpath(*Path(config.out_dir).parts[1:])
        paths += [REPO / p for p in _shipped_campaign_paths(config)]
    missing = sorted(str(p.relative_to(REPO)) for p in paths if p not in shipped and p not in folders)
    assert missing == []


def test_every_shipped_campaign_table_is_a_path_the_layout_names():
    """The other direction for the downstream half: no shipped eval table, demo manifest or run record sits
    where the layout would not look."""
    named = set()
    for config_path in SHIPPED_CONFIGS:
        config = load_config(config_path)
        named |= {REPO / p for unit in plan_units(config) for p in unit_outputs(unit, config)}
        named |= {REPO / p for p in _shipped_campaign_paths(config)}
    for name in SHIPPED:
        parts = Path(name).parts
        if parts[:2] == ("data", "downstream") and (name.endswith("run.json") or "/eval/" in name
                                                    or "/recovery/" in name):
            assert REPO / name in named, name


def test_the_shipped_defaults_are_the_repository_paths_they_always_were():
    """File names and folders are unchanged: the defaults spell the same strings as before the layout."""
    config = DownstreamConfig()
    assert (config.starts, config.snapshots, config.source_episodes) == (
        "data/recovery/recovery_starts.parquet", "data/source_corpus/snapshots.parquet",
        "data/source_corpus/source_episodes.parquet")
    assert (config.eval.protocol_a, config.eval.protocol_a_snapshots, config.eval.protocol_g) == (
        "data/recovery/protocol_a_frozen.parquet", "data/recovery/protocol_a_frozen_snapshots.parquet",
        "data/protocol_g/frozen_set.parquet")
    assert (config.out_dir, config.work_dir) == ("data/downstream", "data/downstream/work")
    assert V0_POLICIES == {42: "data/vla/v0_s42", 1234: "data/vla/v0_s1234", 2026: "data/vla/v0_s2026"}
    layout = config.layout
    assert str(layout.eval_table("V3_difficulty_b1_s42", "A_recovery")) == \
        "data/downstream/eval/V3_difficulty_b1_s42__A_recovery.parquet"
    assert str(layout.demo_manifest("V2")) == "data/downstream/recovery/V2_demo_manifest.parquet"
    assert str(layout.run_record("V2_difficulty_b1_s7")) == "data/downstream/policies/V2_difficulty_b1_s7/run.json"
    assert str(layout.dataset("V2").units.folder) == "data/downstream/work/V2.units"
    assert str(layout.dataset("V2").units.recording) == "data/downstream/work/V2.units/recording.json"
    assert str(layout.unit_log_lock) == "data/downstream/.units.parquet.lock"
    assert str(DataLayout().v0_eval(42, "clean")) == "data/vla/v0_s42_eval_clean_nominal.parquet"
    assert FrozenSetFiles(Path("x/protocol_a_validation.parquet")).snapshots == \
        Path("x/protocol_a_validation_snapshots.parquet")
    assert DatasetLayout(Path("w/demos_v0")).info == Path("w/demos_v0/meta/info.json")


def test_a_layout_without_work_folder_names_no_dataset():
    with pytest.raises(ValueError, match="no work folder given, so no dataset 'V3'"):
        CampaignLayout(Path("data/downstream/sequential")).dataset("V3")


def test_eval_table_names_read_back_to_the_fields_that_wrote_them():
    for kind in EVAL_KINDS:
        for variant, matching, budget, seed in (("V3", "frame_budget", 0.5, 1234), ("V0", "none", 0.0, 42),
                                                ("V12", "difficulty", 1.5, 7101)):
            name = CampaignLayout(Path("out")).eval_table(run_id(variant, matching, budget, seed), kind).name
            assert eval_table_fields(name) == {"run_id": run_id(variant, matching, budget, seed), "variant": variant,
                                               "matching": matching, "budget": budget, "training_seed": seed,
                                               "kind": kind}
    for bad in ("V3_difficulty_s42__A_recovery.parquet", "V3_difficulty_b1_s42.parquet", "X3_difficulty_b1_s4__A",
                "V3_difficulty_b1.0_s42__A_recovery.parquet", "V3__b1_s42__A_recovery.parquet"):
        with pytest.raises(ValueError, match="expected '<variant>_<matching>_b<budget>_s<seed>__<kind>.parquet'"):
            eval_table_fields(bad)


def test_shipped_configs_round_trip_through_the_layout():
    """A shipped config's folder is where its own campaign.json sits."""
    for config_path in SHIPPED_CONFIGS:
        config = load_config(config_path)
        assert REPO / config.layout.config == config_path
        assert json.loads(config_path.read_text())["out_dir"] == str(config.layout.out)


# --- policy folders and datasets: Kintsugi's names agree with lerobot's and huggingface_hub's ---------------


def test_policy_file_names_are_lerobots_and_huggingface_hubs():
    hub = pytest.importorskip("huggingface_hub.constants")
    lerobot_constants = pytest.importorskip("lerobot.utils.constants")
    lerobot_datasets = pytest.importorskip("lerobot.datasets.utils")
    assert (SavedPolicy.CONFIG_NAME, SavedPolicy.WEIGHTS_NAME) == (hub.CONFIG_NAME, hub.SAFETENSORS_SINGLE_FILE)
    assert PolicyFolder.MODEL_DIR == lerobot_constants.PRETRAINED_MODEL_DIR
    assert DatasetLayout.INFO_PATH == lerobot_datasets.INFO_PATH


def test_a_policy_folder_loads_its_final_policy_or_itself(tmp_path):
    bare = PolicyFolder(tmp_path / "bare")
    assert bare.model == SavedPolicy(bare.root)  # nothing saved yet: the folder itself
    trained = PolicyFolder(tmp_path / "trained")
    trained.final.folder.mkdir(parents=True)
    trained.final.config.write_text("{}")
    assert trained.model == trained.final
    assert trained.model.files == (trained.root / "pretrained_model" / "config.json",
                                   trained.root / "pretrained_model" / "model.safetensors")
    assert trained.checkpoint_model.folder == trained.checkpoint / "pretrained_model"


def test_every_shipped_policy_folder_has_its_final_policy_and_logs():
    runs = [REPO / name for name in SHIPPED if name.endswith("/run.json")]
    assert runs, "no shipped trained runs"
    for record in runs:
        folder = PolicyFolder(record.parent)
        assert folder.run_record == record
        assert folder.model == folder.final, folder.root
        for path in (*folder.final.files, folder.loss_log, folder.training_manifest):
            assert path.relative_to(REPO).as_posix() in SHIPPED, path
        assert not folder.checkpoint.exists(), f"{folder.checkpoint} is left behind"


def test_a_datasets_data_files_are_its_parquet_parts_in_path_order(tmp_path):
    dataset = DatasetLayout(tmp_path / "ds")
    for part in ("data/chunk-001/file-000.parquet", "data/chunk-000/file-001.parquet",
                 "data/chunk-000/file-000.parquet", "meta/episodes.parquet"):
        (dataset.root / part).parent.mkdir(parents=True, exist_ok=True)
        (dataset.root / part).write_bytes(b"")
    assert [p.relative_to(dataset.root).as_posix() for p in dataset.data_files] == [
        "data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet", "data/chunk-001/file-000.parquet"]
    assert dataset.info == dataset.root / "meta" / "info.json"
