"""The batch physics engine (``mujoco.batch``) against the loop engine: the same bits everywhere.

Every test runs the same slots, controls and snapshots through ``LiftEnv(physics="loop")`` and
``LiftEnv(physics="batch", nthread=...)`` and compares observations, rewards, terminations, trace columns,
state rows and branch tables with exact equality (``np.array_equal`` / ``assert_frame_equal`` without
tolerance), including shipped snapshots, per-slot heavy-object models and divergence.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

mujoco = pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

from kintsugi_sim.campaign import branch_states, measure_recoverability  # noqa: E402
from kintsugi_sim.campaign_config import CampaignConfig  # noqa: E402
from kintsugi_sim.executors import LocalPoolExecutor, SerialExecutor, make_executor  # noqa: E402
from kintsugi_sim.experts.scripted import ScriptedExpert  # noqa: E402
from kintsugi_sim.task.batch_physics import default_physics, use_physics  # noqa: E402
from kintsugi_sim.task.conditions import condition_by_id  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402
from kintsugi_sim.task.failure_modes import FailureTracker  # noqa: E402
from kintsugi_sim.task.snapshot import Snapshot  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data"
SUPERSEDED = DATA / "protocol_g" / "superseded_v1"
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
ENGINES = [("loop", 1), ("batch", 1), ("batch", 2)]


def _rows(env) -> np.ndarray:
    """(N, nstate) integration state rows of every slot, from the env's own ``MjData``."""
    out = np.empty((env.num_envs, mujoco.mj_stateSize(env.base_model, STATE_SPEC)))
    for slot in range(env.num_envs):
        mujoco.mj_getState(env.models[slot], env.datas[slot], out[slot], STATE_SPEC)
    return out


def _drive(env, expert, steps: int, trace: bool = True) -> list[dict]:
    """Run ``expert`` for up to ``steps`` control steps on the running slots; one record per step."""
    obs = env.privileged_obs()
    tracker = FailureTracker.empty(env.num_envs) if trace else None
    records = []
    for _ in range(steps):
        active = env.active_slots()
        if not active.size:
            break
        result = env.step(expert.act(obs), slots=active)
        obs = result.obs
        record = {"obs": result.obs, "reward": result.reward, "success": result.success,
                  "terminated": result.terminated, "truncated": result.truncated,
                  "termination": result.termination.astype(str), "diverged": env.diverged.copy(),
                  "snapshots": [env.snapshot(int(s)).state_id for s in range(env.num_envs)]}
        if trace:
            record.update({f"trace_{k}": v for k, v in env.trace_rows().items()})
            tracker.observe(env, active)
        records.append(record)
    if trace:
        records.append({f"tracker_{k}": np.asarray(v) for k, v in vars(tracker).items()})
    records.append({"rows": _rows(env), "termination": env.termination.astype(str)})
    return records


def _assert_same(reference: list[dict], other: list[dict], label: str) -> None:
    assert len(reference) == len(other), label
    for step, (a, b) in enumerate(zip(reference, other)):
        assert a.keys() == b.keys(), (label, step)
        for key in a:
            left, right = a[key], b[key]
            if isinstance(left, list):
                assert left == right, (label, step, key)
            else:
                assert _bits(left) == _bits(right), (label, step, key)


def _bits(value) -> tuple:
    """Exact identity of an array: dtype, shape and bytes (floats compared bit for bit, NaN included)."""
    arr = np.ascontiguousarray(np.asarray(value))
    if arr.dtype.kind in "fciub":
        return arr.dtype.str, arr.shape, arr.tobytes()
    return arr.dtype.str, arr.shape, arr.tolist()


def test_engine_options_are_checked_and_default_to_the_loop():
    assert default_physics().engine == "loop"
    assert make_env(1, seed=0).physics.engine == "loop"
    with pytest.raises(ValueError, match="unknown engine 'gpu'"):
        make_env(1, seed=0, physics="gpu")
    with pytest.raises(ValueError, match="nthread must be >= 1"):
        make_env(1, seed=0, physics="batch", nthread=0)
    with use_physics("batch", 2):
        env = make_env(2, seed=0)
    assert (env.physics.engine, env.physics.nthread) == ("batch", 2)
    assert make_env(1, seed=0).physics.engine == "loop"  # the context is gone


def test_closed_loop_episodes_are_bit_identical():
    runs = {}
    for engine, nthread in ENGINES:
        env = make_env(6, seed=5, physics=engine, nthread=nthread)
        expert = ScriptedExpert(6, noise_std=0.3, noise_correlation=0.8)
        env.reset(seeds=np.arange(6) + 40)
        expert.reset(np.arange(6), np.arange(6) + 1)
        records = _drive(env, expert, 260)
        # a second episode in half of the slots while the others stay finished
        env.reset(seeds=[91, 92, 93], slots=[1, 3, 4])
        expert.reset(np.array([1, 3, 4]), np.array([7, 8, 9]))
        runs[(engine, nthread)] = records + _drive(env, expert, 80)
    reference = runs[("loop", 1)]
    terminations = set(reference[-1]["termination"])
    assert len(reference) > 100 and terminations & {"success", "timeout"}  # real episodes ran
    for key, records in runs.items():
        _assert_same(reference, records, str(key))


def test_slots_in_any_order_and_subsets_step_identically():
    runs = {}
    for engine, nthread in ENGINES:
        env = make_env(5, seed=2, physics=engine, nthread=nthread)
        env.reset(seeds=np.arange(5) + 3)
        rng = np.random.default_rng(0)
        records = []
        for step in range(30):
            slots = rng.permutation(5)[: 1 + step % 5]  # unsorted subsets of every size
            result = env.step(rng.uniform(-1, 1, (5, 7)), slots=slots)
            records.append({"slots": slots, "obs": result.obs, "reward": result.reward,
                            "episode_step": env.episode_step.copy()})
        records.append({"rows": _rows(env)})
        runs[(engine, nthread)] = records
    for key, records in runs.items():
        _assert_same(runs[("loop", 1)], records, str(key))


def _shipped_snapshots(count: int) -> list[Snapshot]:
    table = pd.read_parquet(DATA / "source_corpus" / "snapshots.parquet", columns=["state_id", "checkpoint_step",
                                                                                  "bytes"])
    table = table.sort_values("state_id", kind="stable")
    picked = table.groupby(table["checkpoint_step"] // 60).head(count // 4).head(count)
    return [Snapshot.from_bytes(blob) for blob in picked["bytes"]]


def test_shipped_snapshots_restore_and_step_identically():
    snaps = _shipped_snapshots(8)
    assert {s.condition_id for s in snaps} == {"nominal"} and len(snaps) == 8
    runs = {}
    for engine, nthread in ENGINES:
        env = make_env(4, seed=0, physics=engine, nthread=nthread)
        expert = ScriptedExpert(4, noise_std=0.3, noise_correlation=0.8)
        records = []
        for first in (0, 4):  # two rounds of four snapshots in reversed slots: restore over a used slot
            for slot, snap in enumerate(snaps[first:first + 4][::-1]):
                env.restore(slot, snap, verify=True)
            records.append({"warm_up": env.warm_up(range(4), 5), "obs": env.privileged_obs()})
            expert.reset(np.arange(4), np.arange(4) + first)
            records += _drive(env, expert, 60)
        runs[(engine, nthread)] = records
    for key, records in runs.items():
        _assert_same(runs[("loop", 1)], records, str(key))


def _heavy_pool_states(count: int) -> pd.DataFrame:
    """Per heavy-object condition, the ``count`` pool states whose v1 continuations diverged most often."""
    outcomes = pd.read_parquet(SUPERSEDED / "calibration_outcomes.parquet",
                               columns=["state_id", "condition_id", "termination"])
    heavy = outcomes[outcomes["condition_id"].str.endswith("heavy_object")]
    rate = (heavy["termination"] == "unstable").groupby([heavy["condition_id"], heavy["state_id"]]).mean()
    worst = (rate.rename("unstable_rate").reset_index()
             .sort_values(["condition_id", "unstable_rate", "state_id"], ascending=[True, False, True])
             .groupby("condition_id").head(count))
    blobs = pd.read_parquet(SUPERSEDED / "pool_snapshots.parquet")
    return worst.merge(blobs, on="state_id", validate="one_to_one").reset_index(drop=True)


def test_heavy_object_slots_with_their_own_masses_step_identically():
    states = _heavy_pool_states(3)
    for condition_id, group in list(states.groupby("condition_id"))[:2]:
        condition = condition_by_id(condition_id)
        snaps = [Snapshot.from_bytes(blob) for blob in group["snapshot_bytes"]]
        runs = {}
        for engine, nthread in ENGINES:
            env = make_env(len(snaps) + 2, seed=3, condition=condition, physics=engine, nthread=nthread)
            env.reset(seeds=np.arange(env.num_envs) + 11)  # fresh draws of the heavy mass multiplier
            for slot, snap in enumerate(snaps):
                env.restore(slot, snap, verify=True)
            masses = [float(m.body_mass[env.index.cube_body]) for m in env.models]
            expert = ScriptedExpert(env.num_envs, noise_std=0.3, noise_correlation=0.8)
            expert.reset(np.arange(env.num_envs), np.arange(env.num_envs))
            runs[(engine, nthread)] = _drive(env, expert, 80)
        # the slots really carry different masses (restored snapshots and fresh draws; two pool states may
        # share an episode and so a mass)
        assert len(set(masses)) >= 3, masses
        for key, records in runs.items():
            _assert_same(runs[("loop", 1)], records, f"{condition_id} {key}")


def test_divergence_is_flagged_in_the_same_steps():
    runs = {}
    for engine, nthread in ENGINES:
        env = make_env(3, seed=1, physics=engine, nthread=nthread)
        env.reset(seeds=[3, 4, 5])
        start = env.snapshot(1)
        dof = env.index.cube_dof
        records = []
        # Slot 1 diverges, is restored and diverges again (the restore zeroes MuJoCo's warning counters,
        # which mj_setState alone keeps), then is reset and diverges once more: every kick is flagged.
        for kick in range(4):
            if kick == 3:
                env.reset(slots=[1], seeds=[4])
            env.datas[1].qvel[dof] = 1e12  # beyond mjMAXVAL: MuJoCo warns and resets the data to qpos0
            result = env.step(np.zeros((3, 7)), slots=env.active_slots())
            records.append({"obs": result.obs, "termination": result.termination.astype(str),
                            "diverged": env.diverged.copy(),
                            "warnings": [env.datas[s].warning[w].number for s in range(3)
                                         for w in range(int(mujoco.mjtWarning.mjNWARNING))]})
            env.restore(1, start)
        records.append({"rows": _rows(env)})
        runs[(engine, nthread)] = records
    reference = runs[("loop", 1)]
    for kick in range(4):
        assert reference[kick]["termination"].tolist() == ["none", "unstable", "none"], kick
    for key, records in runs.items():
        _assert_same(reference, records, str(key))


def test_writes_through_a_kept_reference_reach_the_physics():
    runs = {}
    for engine, nthread in ENGINES:
        env = make_env(2, seed=1, physics=engine, nthread=nthread)
        env.reset(seeds=[3, 4])
        data = env.datas[1]  # kept across steps
        records = []
        for step in range(4):
            if step == 2:
                data.qvel[env.index.cube_dof:env.index.cube_dof + 2] = [0.3, -0.2]  # a push, written late
            result = env.step(np.zeros((2, 7)))
            records.append({"obs": result.obs, "termination": result.termination.astype(str)})
        runs[(engine, nthread)] = records
    reference = runs[("loop", 1)]
    assert abs(reference[1]["obs"][1, 25]) < 1e-3 < 0.05 < reference[2]["obs"][1, 25]  # the push acted
    for key, records in runs.items():
        _assert_same(reference, records, str(key))


def test_stale_mass_constants_diverge_identically(monkeypatch):
    """The superseded heavy-object bug (no ``mj_setConst`` after a new mass) diverges the same way in both."""
    states = _heavy_pool_states(4)
    group = states[states["condition_id"] == states["condition_id"].iloc[0]]
    condition = condition_by_id(group["condition_id"].iloc[0])
    snaps = [Snapshot.from_bytes(blob) for blob in group["snapshot_bytes"]]
    monkeypatch.setattr(mujoco, "mj_setConst", lambda model, data: None)
    runs = {}
    for engine, nthread in ENGINES:
        env = make_env(len(snaps), seed=0, condition=condition, physics=engine, nthread=nthread)
        for slot, snap in enumerate(snaps):
            env.restore(slot, snap, verify=False)  # stale body_subtreemass: the restore check would refuse it
        expert = ScriptedExpert(env.num_envs, noise_std=0.3, noise_correlation=0.8)
        expert.reset(np.arange(env.num_envs), np.arange(env.num_envs))
        runs[(engine, nthread)] = _drive(env, expert, 150, trace=False)
    reference = runs[("loop", 1)]
    assert "unstable" in set(reference[-1]["termination"]), reference[-1]["termination"]
    for key, records in runs.items():
        _assert_same(reference, records, str(key))


def _shipped_campaign_states(count: int) -> pd.DataFrame:
    """``count`` states of the shipped campaign whose first five trials hold both successes and failures."""
    shipped = pd.read_parquet(DATA / "branch_outcomes.parquet", columns=["state_id", "trial_index", "success"])
    first = shipped[shipped["trial_index"] < 5].groupby("state_id")["success"].mean()
    mixed = sorted(first[(first > 0) & (first < 1)].index)[:count]
    snapshots = pd.read_parquet(DATA / "snapshots.parquet")
    episodes = pd.read_parquet(DATA / "source_episodes.parquet")
    states = branch_states(snapshots, episodes)
    return states[states["state_id"].isin(mixed)].reset_index(drop=True)


# the shipped data/branch_outcomes.parquet campaign's settings (data/README.md), first ladder stage only
SHIPPED = CampaignConfig(budgets=(5,), tau=0.2, rule="batch", campaign_seed=0, noise_std=0.3, noise_correlation=0.8,
                         num_envs=4, unit_trials=8)
COMPARED = ["state_id", "trial_index", "branch_seed", "horizon", "success", "warmup_success", "steps_to_success",
            "policy_steps", "termination"]


def test_branch_campaign_tables_are_identical_and_reproduce_the_shipped_rows():
    states = _shipped_campaign_states(3)
    assert len(states) == 3
    loop = measure_recoverability(states, SHIPPED, progress=False).outcomes
    with SerialExecutor(physics_threads=2) as threads:
        batch = measure_recoverability(states, SHIPPED, executor=threads, progress=False).outcomes
    pd.testing.assert_frame_equal(batch, loop)
    shipped = pd.read_parquet(DATA / "branch_outcomes.parquet")
    shipped = shipped[shipped["state_id"].isin(states["state_id"]) & (shipped["trial_index"] < 5)]
    key = ["state_id", "trial_index"]
    ours = batch[COMPARED].sort_values(key).reset_index(drop=True)
    theirs = shipped[COMPARED].sort_values(key).reset_index(drop=True)
    pd.testing.assert_frame_equal(ours, theirs, check_dtype=False)
    assert ours["success"].any() and not ours["success"].all()  # both kinds of outcome are compared


def test_source_rollouts_give_identical_tables():
    import functools

    from kintsugi_sim.experts.degraded import degraded_expert_factory
    from kintsugi_sim.rollout_settings import RolloutSettings
    from kintsugi_sim.rollouts import run_source_rollouts

    factory = functools.partial(degraded_expert_factory, mode_probabilities={"drop": 0.5, "stall": 0.5})
    tables = {}
    for engine, nthread in ENGINES:
        with use_physics(engine, nthread):
            tables[(engine, nthread)] = run_source_rollouts(factory, RolloutSettings(
                num_batches=1, num_envs=4, campaign_seed=9, checkpoint_every=60, keep="all"))
    reference = tables[("loop", 1)]
    assert len(reference.traces) > 500 and reference.traces["grasped"].any()
    for key, result in tables.items():
        for name in ("episodes", "traces", "snapshots"):
            pd.testing.assert_frame_equal(getattr(result, name), getattr(reference, name), obj=f"{key} {name}")


def test_process_pool_with_physics_threads_gives_the_same_table():
    states = _shipped_campaign_states(2)
    config = SHIPPED.replace(budgets=(2,), num_envs=2, unit_trials=2)
    serial = measure_recoverability(states, config, progress=False).outcomes
    with LocalPoolExecutor(num_workers=2, physics_threads=1) as pool:
        assert "physics_threads=1" in pool.describe()
        pooled = measure_recoverability(states, config, executor=pool, progress=False).outcomes
    pd.testing.assert_frame_equal(pooled, serial)


def test_executor_physics_threads_are_checked():
    with pytest.raises(ValueError, match="physics_threads must be >= 0"):
        make_executor("serial", physics_threads=-1)
    assert make_executor("serial", physics_threads=2).physics_threads == 2
