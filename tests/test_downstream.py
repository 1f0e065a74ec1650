"""The downstream campaign (kintsugi_sim.downstream) on a tiny campaign: 2 variants × 2 seeds × 2 starts.

One scripted source episode (success after ~120 steps, snapshots every 10 steps) gives the recovery starts
(its late checkpoints) and a two-state Protocol A set; one nominal demo at 32 px stands in for the V0
data; training runs 4 optimizer steps.  The campaign is run once in one call and once piecewise (as if
stopped after a few units); the tables must be identical.
"""

from __future__ import annotations

import functools
import json
import os
import shutil

import pandas as pd
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("lerobot")
pytest.importorskip("torch")

from kintsugi_sim.downstream.campaign import campaign_status, pending_units, run_campaign  # noqa: E402
from kintsugi_sim.recovery.select import STARTS_COLUMNS  # noqa: E402
from kintsugi_stats.cache_dirs import is_cache_dir  # noqa: E402
from kintsugi_stats.downstream.config import DownstreamConfig, load_config  # noqa: E402
from kintsugi_stats.downstream.plan import plan_units  # noqa: E402

SIZE = 32


def _quiet(_line: str) -> None:
    pass


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Starts, snapshots and a Protocol A frozen set on disk, and the tiny campaign's settings."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.rollout_settings import RolloutSettings
    from kintsugi_sim.rollouts import run_source_rollouts
    from kintsugi_stats.frozen_set import write_frozen_set

    root = tmp_path_factory.mktemp("downstream")
    rollouts = run_source_rollouts(functools.partial(ScriptedExpert, noise_std=0.0),
                                   RolloutSettings(1, 1, campaign_seed=3, keep="all"))
    snaps = rollouts.snapshots.sort_values("checkpoint_step").reset_index(drop=True)
    snaps.to_parquet(root / "snapshots.parquet", index=False)
    rollouts.episodes.to_parquet(root / "episodes.parquet", index=False)
    rows = []
    for variant, picks in (("V2", (-1, -2)), ("V3", (-1, -3))):
        for k, pick in enumerate(picks):
            snap = snaps.iloc[pick]
            rows.append(dict(variant=variant, start_id=f"{variant}-{snap['episode_id']}-k{k:02d}",
                             source_episode_id=snap["episode_id"], state_id=snap["state_id"],
                             checkpoint_index=int(snap["checkpoint_index"]), start_step=int(snap["checkpoint_step"]),
                             depth=0.9, target_depth=0.9, t_dev=0, t_f=130,
                             start_kind="uniform" if variant == "V2" else "targeted",
                             source_tag="frontier", difficulty=0.6, difficulty_bin="medium", perturbation_seed=-1,
                             condition_id="nominal", tau=0.2))
    pd.DataFrame(rows, columns=list(STARTS_COLUMNS)).to_parquet(root / "starts.parquet", index=False)
    # Protocol A states taken from the same episode as the training starts: a planted leak for the audit.
    frozen_states = snaps.iloc[[-2, -4]]
    frozen = pd.DataFrame({"state_id": frozen_states["state_id"], "source_episode_id": frozen_states["episode_id"],
                           "bin": ["medium", "easy"]})
    write_frozen_set(frozen, root / "frozen.parquet", {"test": True})
    frozen_states.to_parquet(root / "frozen_snapshots.parquet", index=False)
    settings = dict(variants=("V2", "V3"), matchings=("difficulty",), budgets=(1.0,), budget_variants=(),
                    training_seeds=(1, 2), starts=str(root / "starts.parquet"), snapshots=str(root / "snapshots.parquet"),
                    source_episodes=str(root / "episodes.parquet"),
                    nominal_datasets={"nominal": 0}, nominal_demos=1, nominal_envs=1, noise_std=0.05,
                    record_attempts=2, image_size=SIZE, hold_steps=4, horizon=30, steps=4, batch_size=4,
                    model={"scene_size": SIZE, "wrist_size": SIZE}, evals_main=("A_recovery", "B_clean"),
                    evals_main_matchings={}, evals_v0=(), protocol_a=str(root / "frozen.parquet"),
                    protocol_a_snapshots=str(root / "frozen_snapshots.parquet"), attempts_a=2, nominal_episodes=1,
                    eval_envs=4)
    return root, settings


def _config(inputs, name: str) -> DownstreamConfig:
    root, settings = inputs
    return DownstreamConfig.from_dict(dict(**settings, out_dir=str(root / name / "out"), work_dir=str(root / name / "work")))


@pytest.fixture(scope="module")
def whole(inputs):
    config = _config(inputs, "whole")
    log = run_campaign(config, executor="serial", echo=_quiet)
    return config, log


def _eval_tables(config: DownstreamConfig) -> dict[str, pd.DataFrame]:
    return {p.name: pd.read_parquet(p) for p in sorted((config.out / "eval").glob("*.parquet"))}


def test_plan_has_every_unit_once(inputs):
    config = _config(inputs, "plan")
    ids = [u.unit_id for u in plan_units(config)]
    assert len(ids) == len(set(ids))
    runs = [i for i in ids if i.startswith("train/")]
    assert sorted(runs) == ["train/V2_difficulty_b1_s1", "train/V2_difficulty_b1_s2", "train/V3_difficulty_b1_s1",
                            "train/V3_difficulty_b1_s2"]
    assert len([i for i in ids if i.startswith("eval/")]) == 4 * 2
    # nothing has run: only the units without inputs from earlier stages are ready
    assert {u.stage for u in pending_units(config)} == {"nominal", "record"}


@pytest.mark.slow  # 40-100 s in CI (--durations)
def test_whole_campaign_writes_every_table(whole):
    config, log = whole
    assert (log["status"] == "done").all() and len(log) == len(plan_units(config))
    manifest = pd.read_parquet(config.out / "training_manifest.parquet")
    # difficulty matching on one shared bin: each variant keeps min(2, 2) demos, for each training seed
    assert manifest.groupby(["variant", "training_seed"]).size().to_dict() == {
        ("V2", 1): 2, ("V2", 2): 2, ("V3", 1): 2, ("V3", 2): 2}
    nominal = json.loads((config.work / "nominal" / "meta" / "info.json").read_text())["total_frames"]
    assert (manifest["nominal_frames"] == nominal).all()
    run = json.loads((config.out / "policies" / "V3_difficulty_b1_s2" / "run.json").read_text())
    assert run["demos"] == 2 and run["training_frames"] == nominal + run["recovery_frames"]
    assert not (config.out / "policies" / "V3_difficulty_b1_s2" / "checkpoint").exists()
    acquisition = pd.read_parquet(config.out / "recovery" / "V2_acquisition.parquet")
    assert set(acquisition["start_id"]) == {"V2-" + acquisition["source_episode_id"].iloc[0] + "-k00",
                                            "V2-" + acquisition["source_episode_id"].iloc[0] + "-k01"}
    status = campaign_status(config).set_index("stage")
    assert (status["planned"] == status["done"]).all()
    assert not pending_units(config)
    assert is_cache_dir(config.work)  # the datasets are scratch: tagged, so the report provenance skips them


def test_eval_rows_are_paired_across_policies(whole):
    config, _ = whole
    tables = _eval_tables(config)
    a = {name: t for name, t in tables.items() if name.endswith("__A_recovery.parquet")}
    assert len(a) == 4
    keys = [t[["start_id", "attempt_index", "eval_seed"]].reset_index(drop=True) for t in a.values()]
    for other in keys[1:]:
        pd.testing.assert_frame_equal(keys[0], other)
    first = next(iter(a.values()))
    assert len(first) == 2 * 2 and set(first["bin"]) == {"medium", "easy"}
    assert (first["protocol"] == "A").all() and (first["budget"] == 1.0).all()
    b = tables["V2_difficulty_b1_s1__B_clean.parquet"]
    assert (b["protocol"] == "B").all() and (b["track"] == "clean").all() and len(b) == 1


@pytest.mark.slow  # 40-100 s in CI (--durations)
def test_piecewise_campaign_gives_identical_tables(inputs, whole):
    config, _ = whole
    piece = _config(inputs, "piecewise")
    piece.work.mkdir(parents=True)
    shutil.copytree(config.work / "nominal", piece.work / "nominal")  # the nominal recording is tested above
    run_campaign(piece, stages=["record", "match"], executor="serial", echo=_quiet)
    run_campaign(piece, only=["train/V2_*"], executor="serial", echo=_quiet)
    assert {u.unit_id for u in pending_units(piece, stages=["train"])} == {
        "train/V3_difficulty_b1_s1", "train/V3_difficulty_b1_s2"}
    run_campaign(piece, executor="serial", echo=_quiet)
    again = run_campaign(piece, executor="serial", echo=_quiet)
    assert again.empty  # nothing left to do
    pd.testing.assert_frame_equal(pd.read_parquet(piece.out / "training_manifest.parquet"),
                                  pd.read_parquet(config.out / "training_manifest.parquet"))
    whole_tables, piece_tables = _eval_tables(config), _eval_tables(piece)
    assert whole_tables.keys() == piece_tables.keys()
    for name in whole_tables:
        pd.testing.assert_frame_equal(piece_tables[name], whole_tables[name], obj=name)
    weights = "pretrained_model/model.safetensors"
    assert ((piece.out / "policies" / "V3_difficulty_b1_s1" / weights).read_bytes()
            == (config.out / "policies" / "V3_difficulty_b1_s1" / weights).read_bytes())


def test_leakage_audit_catches_the_planted_overlap(inputs, whole):
    from kintsugi_sim.audit.leakage import audit_leakage, load_eval_set, load_training_manifest, nominal_keys

    root, _ = inputs
    config, _ = whole
    train = load_training_manifest(config.out / "training_manifest.parquet")
    clean = audit_leakage([train], [nominal_keys(config.eval.seed_b, 1)])
    assert clean.overlaps.empty
    sources = load_training_manifest(config.out / "training_sources.parquet")
    assert len(pd.read_parquet(config.out / "training_sources.parquet")) == 1  # the one source episode
    leaked = audit_leakage([train, sources], [load_eval_set(root / "frozen.parquet"),
                                              load_eval_set(root / "frozen_snapshots.parquet")])
    kinds = leaked.overlaps.groupby("eval_set")["key_kind"].agg(set).to_dict()
    assert kinds[str(root / "frozen.parquet")] >= {"episode_id", "state_id"}
    # with the bytes, the snapshot hashes and the episode's reset seed are caught too
    assert kinds[str(root / "frozen_snapshots.parquet")] >= {"episode_id", "state_id", "seed"}


def test_config_file_round_trip_and_errors(inputs, tmp_path):
    config = _config(inputs, "json")
    path = tmp_path / "campaign.json"
    path.write_text(json.dumps(config.to_dict()))
    assert load_config(path) == config
    moved = load_config(path, work_dir="/elsewhere")
    assert moved.work_dir == "/elsewhere" and moved.digest() == config.digest()  # the work dir changes no row
    assert DownstreamConfig.from_dict(dict(**{**config.to_dict(), "steps": 5})).digest() != config.digest()
    path.write_text(json.dumps({**config.to_dict(), "stepz": 3}))
    with pytest.raises(ValueError, match="stepz"):
        load_config(path)
    with pytest.raises(ValueError, match="main_budget"):
        DownstreamConfig.from_dict(dict(budgets=(0.5,), main_budget=1.0))
    with pytest.raises(ValueError, match="unknown stage"):
        run_campaign(config, stages=["training"], executor="serial", echo=_quiet)


def test_episode_selection_keeps_only_the_named_episodes(whole):
    from kintsugi_sim.policy.data import load_training_data

    config, _ = whole
    root = config.dataset_dir("V2")
    manifest = pd.read_parquet(root / "demo_manifest.parquet")
    every = load_training_data(root, 5, SIZE, SIZE)
    first = load_training_data(root, 5, SIZE, SIZE, episodes=[0])
    assert first.episodes == 1 and len(first) == int(manifest.loc[manifest["dataset_episode_index"] == 0, "n_frames"].iloc[0])
    assert len(first) < len(every) and (first.chunk_index < len(first)).all()
    with pytest.raises(ValueError, match=r"episode_index \[99\] not in the dataset"):
        load_training_data(root, 5, SIZE, SIZE, episodes=[99])
    with pytest.raises(ValueError, match="empty"):
        load_training_data(root, 5, SIZE, SIZE, episodes=[])


def test_rerecording_must_reproduce_the_shipped_tables(inputs, whole):
    """A new machine re-records a dataset whose tables are shipped: identical rows pass, a changed row stops it."""
    from kintsugi_sim.downstream.units import run_unit
    from kintsugi_stats.downstream.plan import Unit

    config, _ = whole
    again = _config(inputs, "rerecord")
    (again.out / "recovery").mkdir(parents=True)
    shutil.copy(config.out / "recovery" / "V2_demo_manifest.parquet", again.out / "recovery")
    first_recording = pd.read_parquet(config.out / "recovery" / "V2_acquisition.parquet").assign(wall_time_s=12.5)
    first_recording.to_parquet(again.out / "recovery" / "V2_acquisition.parquet", index=False)
    row = run_unit(Unit("record", "record/V2", {"variant": "V2"}), again)
    assert row["status"] == "done"
    shipped = pd.read_parquet(config.out / "recovery" / "V2_demo_manifest.parquet")
    pd.testing.assert_frame_equal(pd.read_parquet(again.dataset_dir("V2") / "demo_manifest.parquet"), shipped)
    # the shipped acquisition table keeps the first recording's wall times; the log has this one's
    pd.testing.assert_frame_equal(pd.read_parquet(again.out / "recovery" / "V2_acquisition.parquet"), first_recording)
    assert json.loads(row["detail"])["record_wall_time_s"] != 12.5 * len(first_recording)

    tampered = _config(inputs, "rerecord_tampered")
    (tampered.out / "recovery").mkdir(parents=True)
    changed = shipped.copy()
    changed.loc[0, "n_frames"] += 1
    changed.to_parquet(tampered.out / "recovery" / "V2_demo_manifest.parquet", index=False)
    with pytest.raises(RuntimeError, match=f"differs from the shipped.*{changed.loc[0, 'demo_id']}"):
        run_unit(Unit("record", "record/V2", {"variant": "V2"}), tampered)
    # the shipped table is kept as it was
    pd.testing.assert_frame_equal(pd.read_parquet(tampered.out / "recovery" / "V2_demo_manifest.parquet"), changed)


def test_training_refuses_a_dataset_that_holds_other_demos(whole):
    from kintsugi_sim.downstream.units import _check_dataset_rows

    config, _ = whole
    manifest = pd.read_parquet(config.out / "training_manifest.parquet")
    rows = manifest[manifest["variant"] == "V2"]
    _check_dataset_rows(rows, config.dataset_dir("V2"), "V2_run")  # the real rows pass
    shifted = rows.copy()
    shifted["dataset_episode_index"] = shifted["dataset_episode_index"] + 1
    with pytest.raises(ValueError, match=f"V2_run.*{shifted['demo_id'].iloc[0]}"):
        _check_dataset_rows(shifted, config.dataset_dir("V2"), "V2_run")


def _append_rows(args) -> None:
    from kintsugi_sim.downstream.campaign import _append_log

    settings, name, count = args
    config = DownstreamConfig.from_dict(dict(**settings))
    for k in range(count):
        _append_log(config, {"unit_id": f"{name}/{k}", "stage": "eval", "status": "done", "wall_time_s": 0.0,
                             "finished_utc": "", "host": "", "executor": "", "config": "", "detail": "{}"})


def test_two_drivers_appending_to_the_unit_log_lose_no_row(inputs, tmp_path):
    """Drivers on disjoint --only selections may run side by side: the log's read-modify-write is locked."""
    import multiprocessing

    from kintsugi_sim.downstream.campaign import _read_log

    settings = {**_config(inputs, "log").to_dict(), "out_dir": str(tmp_path / "out")}
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_append_rows, [(settings, "a", 25), (settings, "b", 25)])
    log = _read_log(DownstreamConfig.from_dict(dict(**settings)))
    assert len(log) == 50 and log["unit_id"].is_unique
    # the lock file is hidden, so the report provenance of a data folder does not list it
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".units.parquet.lock", "units.parquet"]


@pytest.mark.slow
def test_local_pool_runs_units_as_their_inputs_appear_with_the_serial_tables(inputs, whole):
    """Two worker processes, one call: training starts once its datasets exist, each eval once its policy does."""
    config, _ = whole
    pooled = _config(inputs, "pooled")
    pooled.work.mkdir(parents=True)
    shutil.copytree(config.work / "nominal", pooled.work / "nominal")
    log = run_campaign(pooled, executor="local", workers=2, echo=_quiet)
    assert sorted(log["unit_id"]) == sorted(u.unit_id for u in plan_units(pooled) if u.stage != "nominal")
    assert (log["status"] == "done").all()
    pd.testing.assert_frame_equal(pd.read_parquet(pooled.out / "training_manifest.parquet"),
                                  pd.read_parquet(config.out / "training_manifest.parquet"))
    serial_tables, pooled_tables = _eval_tables(config), _eval_tables(pooled)
    assert serial_tables.keys() == pooled_tables.keys()
    for name in serial_tables:
        pd.testing.assert_frame_equal(pooled_tables[name], serial_tables[name], obj=name)
    # every unit was logged after the units it needs
    order = {unit_id: i for i, unit_id in enumerate(log["unit_id"])}
    for unit_id in order:
        if unit_id.startswith("eval/"):
            assert order["train/" + unit_id.removeprefix("eval/").split("__")[0]] < order[unit_id]
        if unit_id.startswith("train/"):
            assert order["match"] < order[unit_id]
