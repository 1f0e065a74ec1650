"""Scaled cube physics: derived constants follow the drawn mass, no divergence, slot-independent outcomes.

The heavy-object Protocol G profile multiplies the target's mass by 1.55-1.70.  Writing a new
``body_mass`` without :func:`mujoco.mj_setConst` left ``body_subtreemass`` at the compiled mass, which put
the cube's subtree centre of mass (the origin of its com-based dynamics) tens of centimetres away from the
cube and made robot-cube contacts diverge (cube speeds of 10^2-10^4 m/s).  The states used here are the
superseded v1 calibration states whose continuations diverged under that bug.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

mujoco = pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

from kintsugi_sim.experts.scripted import ScriptedExpert  # noqa: E402
from kintsugi_sim.task.conditions import NOMINAL, condition_by_id  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402
from kintsugi_sim.task.failure_modes import FailureTracker  # noqa: E402
from kintsugi_sim.task.scene import build_model  # noqa: E402
from kintsugi_sim.task.snapshot import Snapshot  # noqa: E402
from kintsugi_sim.task.terminations import is_unstable  # noqa: E402

SUPERSEDED = Path(__file__).resolve().parents[1] / "data" / "protocol_g" / "superseded_v1"
TEACHER = Path(__file__).resolve().parents[1] / "data" / "teachers" / "teacher_s42.pt"
V0_POLICY = Path(__file__).resolve().parents[1] / "data" / "vla" / "v0_s42"


def _diverged_heavy_states(count: int) -> pd.DataFrame:
    """Heavy-object pool states whose v1 calibration continuations diverged most often.

    Columns: the pool's state columns (snapshot bytes included) and ``unstable_rate`` (v1 calibration).
    """
    outcomes = pd.read_parquet(SUPERSEDED / "calibration_outcomes.parquet",
                               columns=["state_id", "condition_id", "termination"])
    heavy = outcomes[outcomes["condition_id"].str.endswith("heavy_object")]
    rate = (heavy["termination"] == "unstable").groupby(heavy["state_id"]).mean().rename("unstable_rate")
    worst = rate.sort_values(ascending=False, kind="stable").head(count).reset_index()
    pool = pd.read_parquet(SUPERSEDED / "pool.parquet")
    blobs = pd.read_parquet(SUPERSEDED / "pool_snapshots.parquet")
    return worst.merge(pool, on="state_id", validate="one_to_one").merge(blobs, on="state_id",
                                                                        validate="one_to_one")


@pytest.fixture(scope="module")
def heavy_states():
    return _diverged_heavy_states(8)


def _restored(states: pd.DataFrame, condition_id: str):
    group = states[states["condition_id"] == condition_id]
    env = make_env(len(group), seed=0, condition=condition_by_id(condition_id))
    for slot, blob in enumerate(group["snapshot_bytes"]):
        env.restore(slot, Snapshot.from_bytes(blob))
    return env


def test_the_chosen_states_diverged_under_the_old_physics(heavy_states):
    # The regression set is meaningful only if these continuations really blew up before the fix.
    assert len(heavy_states) == 8 and (heavy_states["unstable_rate"] >= 0.4).all()


def test_a_restored_heavy_cube_has_the_constants_mj_setconst_gives(heavy_states):
    condition_id = heavy_states["condition_id"].iloc[0]
    env = _restored(heavy_states, condition_id)
    model = env.models[0]
    reference = copy.deepcopy(model)
    mujoco.mj_setConst(reference, mujoco.MjData(reference))
    cube = env.index.cube_body
    assert model.body_mass[cube] > 1.5 * build_model(condition_by_id(condition_id)).body_mass[cube]
    assert model.body_subtreemass[cube] == model.body_mass[cube]
    for name in ("body_subtreemass", "body_invweight0", "dof_invweight0", "dof_M0"):
        np.testing.assert_array_equal(getattr(model, name), getattr(reference, name), err_msg=name)
    # the cube's subtree centre of mass is the cube's own centre of mass (it was xipos * new/old mass)
    mujoco.mj_forward(model, env.datas[0])
    np.testing.assert_allclose(env.datas[0].subtree_com[cube], env.datas[0].xipos[cube], atol=1e-12)


@pytest.mark.parametrize("condition", [NOMINAL, condition_by_id("G-20261706-high_friction")])
def test_unchanged_masses_leave_the_compiled_constants_bit_for_bit(condition):
    # Nominal physics (Protocols A and B) draws mass multiplier 1.0: the recomputation must be a no-op.
    env = make_env(2, seed=3, condition=condition)
    env.reset(seeds=[5, 6])
    compiled = build_model(condition)
    if condition is NOMINAL:
        for name in ("body_mass", "body_subtreemass", "body_invweight0", "dof_invweight0", "dof_M0"):
            np.testing.assert_array_equal(getattr(env.models[0], name), getattr(compiled, name), err_msg=name)
    else:  # a drawn multiplier: the constants are those of mj_setConst on the drawn masses
        reference = copy.deepcopy(env.models[1])
        mujoco.mj_setConst(reference, mujoco.MjData(reference))
        np.testing.assert_array_equal(env.models[1].body_subtreemass, reference.body_subtreemass)


def _run_expert(env, expert, steps: int) -> FailureTracker:
    slots = np.arange(env.num_envs)
    expert.reset(slots, 1000 + slots)
    env.warm_up(slots, 5)
    tracker = FailureTracker.empty(env.num_envs)
    obs = env.privileged_obs()
    for _ in range(steps):
        live = env.active_slots()
        if not live.size:
            break
        obs = env.step(expert.act(obs), slots=live).obs
        tracker.observe(env, live)
    return tracker


@pytest.mark.slow
def test_heavy_states_driven_through_contact_never_diverge(heavy_states):
    # Scripted expert (the primary branch expert, AR(1) noise) and the PPO teacher (the Protocol G
    # calibration expert) from every state, 150 control steps: through approach, grasp and lift.
    experts = {"scripted": lambda n: ScriptedExpert(n, noise_std=0.3, noise_correlation=0.8)}
    if TEACHER.is_file() and pytest.importorskip("torch", reason="the teacher needs torch"):
        from kintsugi_sim.experts.ppo import PPOExpert

        experts["teacher"] = lambda n: PPOExpert.from_checkpoint(TEACHER, n, noise_std=0.1)
    for name, factory in experts.items():
        touched = 0
        for condition_id in heavy_states["condition_id"].unique():
            env = _restored(heavy_states, condition_id)
            tracker = _run_expert(env, factory(env.num_envs), steps=150)
            codes = env.termination.tolist()
            assert "unstable" not in codes, (name, condition_id, codes)
            assert not env.diverged.any()
            assert np.max(np.abs(env.privileged_obs()[:, 18:21])) < 2.0  # every cube is still near the table
            touched += int(tracker.ever_touched.sum())
        # the runs went through finger-cube contact (measured: scripted 8 of 8, teacher 3 of 8 in 150 steps)
        assert touched >= (len(heavy_states) * 3 // 4 if name == "scripted" else 2), (name, touched)


def test_a_divergence_that_mujoco_resets_is_still_reported_as_unstable():
    env = make_env(2, seed=1)
    env.reset(seeds=[3, 4])
    dof = env.index.cube_dof
    env.datas[1].qvel[dof] = 1e12  # beyond mjMAXVAL: MuJoCo warns and resets the data to qpos0
    result = env.step(np.zeros((2, 7)))
    assert result.termination.tolist() == ["none", "unstable"]
    assert env.datas[1].warning[mujoco.mjtWarning.mjWARN_BADQVEL].number >= 1
    # after the reset the observation itself looks sane; only the warning betrays the divergence
    assert not is_unstable(result.obs[1:2])[0]
    env.reset(slots=[1], seeds=[4])
    assert not env.diverged[1]


@pytest.mark.slow
def test_teacher_rows_do_not_depend_on_batch_slot_or_neighbours(heavy_states):
    torch = pytest.importorskip("torch", reason="the teacher needs torch")
    from functools import partial

    from kintsugi_sim.experts.ppo import ppo_expert_factory
    from kintsugi_sim.protocol_g.measure import evaluate_frozen

    del torch
    table = heavy_states
    factory = partial(ppo_expert_factory, checkpoint=str(TEACHER), noise_std=0.1)
    target = table["state_id"].iloc[0]

    def rows(states: pd.DataFrame, num_envs: int) -> pd.DataFrame:
        campaign = evaluate_frozen(states, factory, attempts=2, num_envs=num_envs, progress=False)
        out = campaign.outcomes
        keep = [c for c in out.columns if c not in ("slot",)]
        return out.loc[out["state_id"] == target, keep].sort_values("trial_index").reset_index(drop=True)

    alone = rows(table[table["state_id"] == target], num_envs=1)
    crowded = rows(table, num_envs=4)
    reversed_order = rows(table.iloc[::-1], num_envs=3)
    pd.testing.assert_frame_equal(alone, crowded)
    pd.testing.assert_frame_equal(alone, reversed_order)


@pytest.mark.slow
@pytest.mark.render
def test_policy_rows_do_not_depend_on_batch_slot_or_neighbours(heavy_states):
    pytest.importorskip("torch", reason="the visuomotor policy needs torch")
    pytest.importorskip("lerobot", reason="the visuomotor policy needs the 'vla' extra")
    import os

    if not os.environ.get("MUJOCO_GL"):
        pytest.skip("rendering needs MUJOCO_GL=egl or osmesa")
    from kintsugi_sim.policy.eval_settings import EvalSettings
    from kintsugi_sim.policy.frozen_eval import evaluate_frozen_states
    from kintsugi_sim.policy.load import load_any_policy

    policy = load_any_policy(V0_POLICY)
    # two states of each of two heavy conditions plus one high-friction state: a batch mixes conditions
    states = heavy_states.groupby("condition_id").head(2).head(4)
    target = states["state_id"].iloc[0]
    def rows(subset: pd.DataFrame, num_envs: int) -> pd.DataFrame:
        settings = EvalSettings(image_size=96, num_envs=num_envs, eval_seed=11, horizon=60)
        out = evaluate_frozen_states(policy, subset, settings).outcomes
        return out[out["start_id"] == target].reset_index(drop=True)

    alone = rows(states[states["state_id"] == target], num_envs=1)
    together = rows(states, num_envs=4)
    reordered = rows(states.iloc[::-1], num_envs=2)
    assert alone["termination"].iloc[0] != "unstable"
    pd.testing.assert_frame_equal(alone, together)
    pd.testing.assert_frame_equal(alone, reordered)


@pytest.mark.slow
@pytest.mark.render
def test_a_shipped_policy_through_contact_on_the_heavy_states_never_diverges(heavy_states):
    # The heavy states whose v1 continuations diverged most often, driven by the shipped V0 (s42) for
    # 150 policy steps, each restored in its own condition: no attempt diverges, and the policy reaches the
    # cube (contact-based failure modes) in some of them, so the contact phase is exercised.
    pytest.importorskip("torch", reason="the visuomotor policy needs torch")
    pytest.importorskip("lerobot", reason="the visuomotor policy needs the 'vla' extra")
    import os

    if not os.environ.get("MUJOCO_GL"):
        pytest.skip("rendering needs MUJOCO_GL=egl or osmesa")
    from kintsugi_sim.policy.eval_settings import EvalSettings
    from kintsugi_sim.policy.frozen_eval import evaluate_frozen_states
    from kintsugi_sim.policy.load import load_any_policy

    rows = evaluate_frozen_states(load_any_policy(V0_POLICY), heavy_states,
                                  EvalSettings(image_size=96, num_envs=8, eval_seed=11, horizon=150)).outcomes
    assert len(rows) == len(heavy_states)
    assert not (rows["termination"] == "unstable").any(), rows["termination"].tolist()
    assert (rows["failure_mode"] != "never_reached_cube").any(), rows["failure_mode"].tolist()
