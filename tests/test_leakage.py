"""Leakage audit (kintsugi_sim.audit.leakage, ``kintsugi audit leakage``): planted overlaps of every key kind
are caught and named, clean pairs pass, the shipped manifests pass against the V0 eval starts, bad input is
one line with exit code 2.

Runs on the core install: snapshots come as bytes from the shipped source corpus, no simulator is started.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from kintsugi_sim.audit.leakage import (
    KEY_KINDS,
    audit_leakage,
    demo_manifest_keys,
    episodes_keys,
    load_eval_set,
    load_training_manifest,
    nominal_keys,
    overlap_lines,
    snapshots_keys,
)
from kintsugi_sim.cli import app
from kintsugi_sim.seeds import reset_seeds

REPO = Path(__file__).resolve().parents[1]
EXAMPLE_MANIFEST = REPO / "data/vla/example_demos/demo_manifest.parquet"
CORPUS_EPISODES = REPO / "data/source_corpus/source_episodes.parquet"
CORPUS_SNAPSHOTS = REPO / "data/source_corpus/snapshots.parquet"
runner = CliRunner()


@pytest.fixture(scope="module")
def corpus_snapshots() -> pd.DataFrame:
    """Six shipped source-corpus snapshots from two episodes (real serialized Snapshot bytes)."""
    table = pd.read_parquet(CORPUS_SNAPSHOTS)
    episodes = sorted(table["episode_id"].unique())[:2]
    return table[table["episode_id"].isin(episodes)].groupby("episode_id").head(3).reset_index(drop=True)


def _reset_seed(blob: bytes) -> int:
    with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
        return int(npz["reset_seed"])


def _manifest(n: int = 3, **columns) -> pd.DataFrame:
    base = pd.DataFrame({
        "demo_id": [f"V3-{i:04d}" for i in range(n)], "variant": "V3",
        "source_episode_id": [f"train-episode-{i}" for i in range(n)],
        "start_state_id": [f"train-state-{i}" for i in range(n)],
        "start_step": 10, "depth": 0.5, "source_tag": "frontier", "difficulty_bin": "hard", "n_frames": 100,
        "sim_steps": 120, "seed": [7_000 + i for i in range(n)], "split": "train",
    })
    for name, values in columns.items():
        base[name] = values
    return base


def _kinds(result) -> set[str]:
    return set(result.overlaps["key_kind"])


def test_clean_pair_passes(corpus_snapshots):
    result = audit_leakage([demo_manifest_keys(_manifest(), "m")],
                           [snapshots_keys(corpus_snapshots, "frozen"), nominal_keys(2026, 64)])
    assert result.clean and result.overlaps.empty
    summary = result.summary
    assert len(summary) == 2 * len(KEY_KINDS) and (summary["overlapping_keys"] == 0).all()
    # the snapshot set contributes every key kind, each counted
    frozen = summary[summary["eval_set"] == "frozen"].set_index("key_kind")
    assert frozen.loc["state_id", "eval_keys"] == 6 and frozen.loc["snapshot_hash", "eval_keys"] == 6
    assert frozen.loc["episode_id", "eval_keys"] == 2 and frozen.loc["seed", "eval_keys"] == 2
    assert frozen.loc["seed", "train_keys"] == 3


def test_planted_episode_overlap_is_caught_and_named(corpus_snapshots):
    leaked = corpus_snapshots["episode_id"].iloc[0]
    manifest = _manifest(source_episode_id=["train-episode-0", leaked, "train-episode-2"])
    result = audit_leakage([demo_manifest_keys(manifest, "recovery.parquet")],
                           [snapshots_keys(corpus_snapshots, "protocol_a.parquet")])
    assert _kinds(result) == {"episode_id"}
    assert set(result.overlaps["key"]) == {leaked} and set(result.overlaps["train_record"]) == {"V3-0001"}
    # every eval state saved from that episode is named
    expected = set(corpus_snapshots.loc[corpus_snapshots["episode_id"] == leaked, "state_id"])
    assert set(result.overlaps["eval_record"]) == expected and len(expected) == 3
    (line,) = overlap_lines(result.overlaps)
    assert "recovery.parquet" in line and "protocol_a.parquet" in line and "episode_id" in line and leaked in line
    assert "V3-0001" in line


def test_planted_seed_overlap_with_nominal_starts():
    leaked = int(reset_seeds(2026, 0, 64)[17])
    manifest = _manifest(seed=[1, leaked, 2])
    result = audit_leakage([demo_manifest_keys(manifest, "m")], [nominal_keys(2026, 64)])
    assert result.overlaps[["key_kind", "key", "train_record", "eval_record"]].values.tolist() == [
        ["seed", str(leaked), "V3-0001", f"nominal-{leaked}"]]
    # the same demo against another eval seed's starts is clean
    assert audit_leakage([demo_manifest_keys(manifest, "m")], [nominal_keys(2027, 64)]).clean


def test_planted_state_id_overlap(corpus_snapshots):
    leaked = corpus_snapshots["state_id"].iloc[4]
    manifest = _manifest(start_state_id=[leaked, "train-state-1", "train-state-2"])
    result = audit_leakage([demo_manifest_keys(manifest, "m")], [snapshots_keys(corpus_snapshots, "e")])
    assert result.overlaps[["key_kind", "key", "train_record", "eval_record"]].values.tolist() == [
        ["state_id", leaked, "V3-0000", leaked]]
    summary = result.summary.set_index("key_kind")
    assert summary.loc["state_id", "overlapping_keys"] == 1 and summary["overlapping_keys"].sum() == 1


def test_planted_snapshot_hash_overlap_under_another_state_id(corpus_snapshots):
    # the same saved state relabelled: other state ID and episode, identical bytes
    train = corpus_snapshots.iloc[[2]].assign(state_id="relabelled-state", episode_id="relabelled-episode")
    result = audit_leakage([snapshots_keys(train, "train_states")], [snapshots_keys(corpus_snapshots, "e")])
    digest = hashlib.sha256(train["bytes"].iloc[0]).hexdigest()
    hashes = result.overlaps[result.overlaps["key_kind"] == "snapshot_hash"]
    assert hashes[["key", "train_record", "eval_record"]].values.tolist() == [
        [digest, "relabelled-state", corpus_snapshots["state_id"].iloc[2]]]
    # the blob's recorded reset seed is shared too (all three states of that episode); nothing else
    assert _kinds(result) == {"snapshot_hash", "seed"}
    seeds = result.overlaps[result.overlaps["key_kind"] == "seed"]
    assert set(seeds["key"]) == {str(_reset_seed(train["bytes"].iloc[0]))} and len(seeds) == 3
    # a demo manifest's start_snapshot_hash column is audited as a snapshot hash
    manifest = _manifest(start_snapshot_hash=["a" * 64, digest, "b" * 64])
    result = audit_leakage([demo_manifest_keys(manifest, "m")], [snapshots_keys(corpus_snapshots, "e")])
    assert _kinds(result) == {"snapshot_hash"} and result.overlaps["train_record"].tolist() == ["V3-0001"]


def test_overlap_lines_list_ten_then_count():
    seeds = [int(s) for s in reset_seeds(5, 0, 13)]
    manifest = _manifest(13, seed=seeds)
    result = audit_leakage([demo_manifest_keys(manifest, "m")], [nominal_keys(5, 13)])
    (line,) = overlap_lines(result.overlaps)
    assert "13 overlapping key(s)" in line and "and 3 more key(s)" in line
    assert sum(f"nominal-{s}" in line for s in seeds) == 10


def test_episodes_table_and_every_pair_is_audited(corpus_snapshots):
    episodes = pd.DataFrame({"episode_id": ["a", "b"], "seed": [int(reset_seeds(9, 0, 3)[2]), 11]})
    result = audit_leakage([episodes_keys(episodes, "corpus"), demo_manifest_keys(_manifest(), "m")],
                           [nominal_keys(8, 3), nominal_keys(9, 3)])
    assert result.overlaps[["manifest", "eval_set", "key_kind", "train_record"]].values.tolist() == [
        ["corpus", "nominal(eval_seed=9, n=3)", "seed", "a"]]
    assert len(result.summary) == 2 * 2 * len(KEY_KINDS)


def test_bad_tables_raise_naming_column():
    with pytest.raises(ValueError, match="'seed'.*integer"):
        demo_manifest_keys(_manifest(seed=[1.5, 2, 3]), "m")
    with pytest.raises(ValueError, match="'source_episode_id'.*missing"):
        demo_manifest_keys(_manifest(source_episode_id=[None, "x", "y"]), "m")
    with pytest.raises(ValueError, match="needs column"):
        demo_manifest_keys(_manifest().drop(columns=["start_state_id"]), "m")
    with pytest.raises(ValueError, match="nominal start count must be an integer >= 1"):
        nominal_keys(2026, 0)
    with pytest.raises(ValueError, match="more than once"):
        audit_leakage([demo_manifest_keys(_manifest(), "m")] * 2, [nominal_keys(1, 2)])


def test_frozen_set_is_read_with_its_hash_check(tmp_path, corpus_snapshots):
    from kintsugi_stats.frozen_set import FrozenSetIntegrityError, write_frozen_set

    frozen = corpus_snapshots.rename(columns={"bytes": "snapshot_bytes", "episode_id": "source_episode_id"})
    path = write_frozen_set(frozen, tmp_path / "frozen_set.parquet", {"calibration_digest": "x"})
    keys = load_eval_set(path)
    assert keys.kind == "frozen_set" and keys.count("snapshot_hash") == 6 and keys.count("episode_id") == 2
    record = path.with_name(path.name + ".sha256.json")
    record.write_text(record.read_text().replace('"sha256": "', '"sha256": "0'))
    with pytest.raises(FrozenSetIntegrityError):
        load_eval_set(path)


def test_shipped_manifests_pass_against_v0_eval_starts():
    train = [load_training_manifest(EXAMPLE_MANIFEST), load_training_manifest(CORPUS_EPISODES)]
    assert [t.kind for t in train] == ["demo_manifest", "episodes"]
    result = audit_leakage(train, [load_eval_set("nominal:2026:64")])
    assert result.clean
    seeds = result.summary[result.summary["key_kind"] == "seed"]
    assert seeds["train_keys"].tolist() == [3, 200] and (seeds["eval_keys"] == 64).all()


# ------------------------------------------------------------------------------------------------ CLI


def test_cli_clean_prints_summary_and_exits_0():
    result = runner.invoke(app, ["audit", "leakage", "--train", str(EXAMPLE_MANIFEST), "--train", str(CORPUS_EPISODES),
                                 "--eval", "nominal:2026:64", "--protocol-g-dir", str(REPO / "data/protocol_g")])
    assert result.exit_code == 0, result.output
    # The shipped Protocol G frozen set (when present) is the second evaluation set.
    n_eval = 2 if (REPO / "data/protocol_g/frozen_set.parquet").is_file() else 1
    assert f"no leakage: 2 training manifest(s) × {n_eval} evaluation set(s)" in result.output
    assert "overlapping_keys" in result.output and "nominal(eval_seed=2026, n=64)" in result.output


def test_cli_overlap_exits_1_naming_records(tmp_path):
    leaked = int(reset_seeds(2026, 0, 64)[3])
    path = tmp_path / "demo_manifest.parquet"
    _manifest(seed=[leaked, 1, 2]).to_parquet(path)
    out = tmp_path / "audit" / "leakage_audit.parquet"
    result = runner.invoke(app, ["audit", "leakage", "--train", str(path), "--eval", "nominal:2026:64",
                                 "--out", str(out)])
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("leakage:")]
    assert len(lines) == 1 and str(path) in lines[0] and "nominal(eval_seed=2026, n=64)" in lines[0]
    assert "seed" in lines[0] and str(leaked) in lines[0] and "V3-0000" in lines[0]
    # the failing audit still leaves its summary: one overlapping seed, nothing else
    summary = pd.read_parquet(out).set_index("key_kind")
    assert summary.loc["seed", "overlapping_keys"] == 1 and summary["overlapping_keys"].sum() == 1


def test_shipped_leakage_audit_matches_a_fresh_audit_of_the_shipped_manifests(tmp_path):
    """``data/downstream/leakage_audit.parquet`` is the record of CI step 4(b): re-running it on the shipped
    files must give the same summary, every overlap 0."""
    shipped_path = REPO / "data/downstream/leakage_audit.parquet"
    if not shipped_path.is_file():
        pytest.skip("no shipped downstream leakage audit")
    out = tmp_path / "audit.parquet"
    # CI step 4(b) verbatim, plus --out (paths relative to the repository, as the shipped record names them)
    args = ["audit", "leakage", "--campaign", "data/downstream/campaign.json", "--out", str(out)]
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(REPO)
        result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    fresh, shipped = pd.read_parquet(out), pd.read_parquet(shipped_path)
    pd.testing.assert_frame_equal(fresh, shipped)
    assert len(shipped) > 0 and (shipped["overlapping_keys"] == 0).all()


def test_cli_audits_each_input_once_however_it_is_spelled():
    """``--campaign`` already audits Protocol G; naming its folder again (or one manifest twice, spelled two
    ways) must not add duplicate summary rows."""
    relative = EXAMPLE_MANIFEST.relative_to(REPO)
    args = ["audit", "leakage", "--train", str(relative), "--train", f"./{relative}",
            "--eval", "nominal:2026:64", "--eval", "nominal:2026:64"]
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(REPO)
        once = runner.invoke(app, args)
        if (REPO / "data/protocol_g/frozen_set.parquet").is_file():
            both = runner.invoke(app, ["audit", "leakage", "--campaign", "data/downstream/campaign.json",
                                       "--protocol-g-dir", "data/protocol_g"])
            alone = runner.invoke(app, ["audit", "leakage", "--campaign", "data/downstream/campaign.json"])
            assert both.exit_code == 0 and both.output == alone.output, both.output
    assert once.exit_code == 0, once.output
    assert "no leakage: 1 training manifest(s) × 1 evaluation set(s)" in once.output


@pytest.mark.parametrize("args, needle", [
    (["--train", "missing.parquet", "--eval", "nominal:1:2"], "missing.parquet"),
    (["--train", "EXAMPLE", "--eval", "nominal:1"], "nominal:EVAL_SEED:COUNT"),
    (["--train", "EXAMPLE", "--eval", "nominal:1:2", "--protocol-g-dir", "no_such_dir"], "no_such_dir"),
    (["--train", "BRANCH_CAMPAIGNS", "--eval", "nominal:1:2"], "not a demo manifest"),
    (["--train", "EXAMPLE", "--eval", "EXAMPLE"], "state_id"),
    (["--eval", "nominal:1:2"], "--train"),
    (["--campaign", "no_such_campaign.json"], "no_such_campaign.json"),
])
def test_cli_bad_input_is_one_line_exit_2(args, needle):
    paths = {"EXAMPLE": str(EXAMPLE_MANIFEST), "BRANCH_CAMPAIGNS": str(REPO / "data/branch_campaigns.parquet")}
    result = runner.invoke(app, ["audit", "leakage", *[paths.get(a, a) for a in args]])
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and "error" in lines[0] and needle in lines[0], result.output


def test_training_manifest_table_is_audited_like_a_demo_manifest():
    from kintsugi_sim.audit.leakage import table_keys
    from kintsugi_stats.training_manifest import TrainingSettings, build_training_manifests

    leaked = int(reset_seeds(2026, 0, 64)[0])
    v2 = _manifest(4, variant="V2", demo_id=[f"V2-{i}" for i in range(4)], seed=[leaked, 1, 2, 3])
    v3 = _manifest(4, variant="V3")
    table = build_training_manifests([v2, v3], TrainingSettings(steps=10, batch_size=2)).table
    keys = table_keys(table, "training_manifest.parquet")
    assert keys.kind == "demo_manifest" and keys.count("seed") == 8
    result = audit_leakage([keys], [nominal_keys(2026, 64)])
    assert result.overlaps[["key_kind", "key", "train_record"]].drop_duplicates().values.tolist() == [
        ["seed", str(leaked), "V2-0"]]


def test_campaign_audit_inputs_follow_the_config(tmp_path):
    """Before the match unit only the recovery starts are audited; after it also the manifest and sources;
    Protocol B's starts come from the config's seed and count."""
    from kintsugi_stats.downstream.config import DownstreamConfig

    files = {name: tmp_path / f"{name}.parquet" for name in ("starts", "frozen", "frozen_snapshots", "g")}
    for path in files.values():
        path.write_bytes(b"")
    config = DownstreamConfig.from_dict(dict(starts=str(files["starts"]), protocol_a=str(files["frozen"]),
                              protocol_a_snapshots=str(files["frozen_snapshots"]), protocol_g=str(tmp_path / "none"),
                              eval_seed_b=7, nominal_episodes=3, out_dir=str(tmp_path / "out")))
    before = config.leakage_audit_inputs()
    assert before.train == (files["starts"],)
    assert before.eval_specs == ("nominal:7:3", str(files["frozen"]), str(files["frozen_snapshots"]))
    (tmp_path / "out").mkdir()
    for name in ("training_manifest", "training_sources"):
        (tmp_path / "out" / f"{name}.parquet").write_bytes(b"")
    config = DownstreamConfig.from_dict(dict(**{**config.to_dict(), "protocol_g": str(files["g"])}))
    after = config.leakage_audit_inputs()
    assert [p.name for p in after.train] == ["starts.parquet", "training_manifest.parquet", "training_sources.parquet"]
    assert after.eval_specs[-1] == str(files["g"])
    with pytest.raises(FileNotFoundError, match="protocol_a_snapshots"):
        DownstreamConfig.from_dict(dict(**{**config.to_dict(), "protocol_a_snapshots": str(tmp_path / "gone")})).leakage_audit_inputs()
