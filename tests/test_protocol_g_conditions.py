"""Protocol G conditions: determinism per clutter seed, object families, no overlap, perturbation validity."""

import itertools

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

import mujoco  # noqa: E402

from kintsugi_sim.protocol_g.perturb import MAX_PENETRATION_M, OFFSET_XY_M, OFFSET_YAW_RAD, perturb_cube  # noqa: E402
from kintsugi_sim.protocol_g.schedule import perturbation_rng  # noqa: E402
from kintsugi_sim.protocol_g.tables import conditions_table  # noqa: E402
from kintsugi_sim.task import conditions as C  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402
from kintsugi_sim.task.scene import build_model  # noqa: E402
from kintsugi_sim.task.snapshot import Snapshot  # noqa: E402
from kintsugi_stats.paper import PHYSICS_PROFILES  # noqa: E402


def test_conditions_are_deterministic_and_record_family_and_profile_ranges():
    first, second = conditions_table(), conditions_table()
    assert first.equals(second)
    assert len(first) == 8 and first["condition_id"].is_unique
    assert set(first["distractor_family"]) == set(C.OBJECT_FAMILIES)  # both families occur
    assert (first["target_family"] == "cube").all() and (first["target_scale"] == 1.23).all()
    # Table I of the paper, through kintsugi_stats.paper.
    ranges = first.drop_duplicates("profile").set_index("profile")
    paper = PHYSICS_PROFILES.set_index("profile")
    for col in paper.columns:
        assert ranges.loc[paper.index, col].tolist() == pytest.approx(paper[col].tolist())
    # The family is a function of the clutter seed only (both profiles of a seed share it).
    assert first.groupby("clutter_seed")["distractor_family"].nunique().eq(1).all()
    assert C.distractor_family_for_seed(20261707) == C.distractor_family_for_seed(20261707)


@pytest.mark.parametrize("family", C.OBJECT_FAMILIES)
def test_scene_builds_each_family_at_the_condition_scale(family):
    cond = C.Condition("x", clutter_seed=20261706, num_distractors=4, target_scale=1.23, distractor_family=family)
    model = build_model(cond)
    geom = model.geom("distractor0_geom")
    expected = mujoco.mjtGeom.mjGEOM_BOX if family == "cube" else mujoco.mjtGeom.mjGEOM_CYLINDER
    assert geom.type[0] == expected
    assert geom.size[0] == pytest.approx(0.024 * 1.23)
    with pytest.raises(ValueError, match="distractor_family"):
        C.Condition("y", distractor_family="sphere")


@pytest.mark.parametrize("condition", C.protocol_g_conditions()[::3], ids=lambda c: c.condition_id)
def test_distractors_never_overlap_target_or_each_other(condition):
    env = make_env(8, seed=0, condition=condition)
    env.reset(seeds=np.arange(8) + 1000)
    idx = env.index
    radius = condition.distractor_footprint_radius
    cube_radius = condition.target_half_size * np.sqrt(2)
    for slot in range(8):
        model, data = env.models[slot], env.datas[slot]
        mujoco.mj_forward(model, data)
        centres = [data.qpos[a:a + 3].copy() for a in idx.distractor_qpos]
        for a, b in itertools.combinations(centres, 2):
            assert np.linalg.norm(a[:2] - b[:2]) > 2 * radius
        cube = data.qpos[idx.cube_qpos:idx.cube_qpos + 3]
        for c in centres:
            assert np.linalg.norm(cube[:2] - c[:2]) > radius + cube_radius
            assert c[2] == pytest.approx(condition.distractor_half_size)  # resting on the table, not in it
        # MuJoCo agrees: no penetrating contact between any two objects after reset.
        objects = {idx.cube_geom} | {model.geom(f"distractor{k}_geom").id for k in range(4)}
        for k in range(data.ncon):
            g1, g2 = (int(g) for g in data.contact[k].geom)
            if g1 in objects and g2 in objects:
                assert data.contact[k].dist > -MAX_PENETRATION_M


def test_perturbation_moves_only_the_cube_onto_the_table_and_is_seeded():
    cond = C.protocol_g_conditions()[2]
    env = make_env(1, seed=0, condition=cond)
    env.reset(seeds=[5])
    parent = env.snapshot(0)
    first = perturb_cube(env, 0, parent, perturbation_rng(1, parent.state_id, 0))
    again = perturb_cube(env, 0, parent, perturbation_rng(1, parent.state_id, 0))
    other = perturb_cube(env, 0, parent, perturbation_rng(1, parent.state_id, 1))
    assert first is not None and again is not None and other is not None
    assert first.snapshot.state_id == again.snapshot.state_id != other.snapshot.state_id != parent.state_id
    assert abs(first.dx_m) <= OFFSET_XY_M and abs(first.dy_m) <= OFFSET_XY_M and abs(first.dyaw_rad) <= OFFSET_YAW_RAD
    restored = Snapshot.from_bytes(first.snapshot.to_bytes())
    env.restore(0, restored)  # verified restore of the new state
    obs = env.privileged_obs()[0]
    np.testing.assert_allclose(obs[18:20], parent.check_obs[18:20] + [first.dx_m, first.dy_m], atol=1e-12)
    assert obs[20] == pytest.approx(cond.target_half_size)
    np.testing.assert_array_equal(obs[0:18], parent.check_obs[0:18])  # robot untouched
    np.testing.assert_array_equal(obs[35:45], parent.check_obs[35:45])  # goal and previous action untouched
    assert restored.episode_step == parent.episode_step
    np.testing.assert_array_equal(restored.model_params, parent.model_params)


def test_candidate_collection_is_identical_for_the_same_seeds():
    import functools

    pytest.importorskip("rsl_rl", reason="the PPO teacher needs the 'rl' extra")

    from kintsugi_sim.experts.ppo import ppo_expert_factory
    from kintsugi_sim.protocol_g.pool import collect_candidates

    teacher = functools.partial(ppo_expert_factory, checkpoint="data/teachers/teacher_s42.pt", noise_std=0.1)
    cond = C.protocol_g_conditions()[4]
    runs = [collect_candidates(cond, teacher, num_envs=1, steps=20, snapshot_every=20, perturbations=1)
            for _ in range(2)]
    assert runs[0].states["state_id"].tolist() == runs[1].states["state_id"].tolist()
    assert len(runs[0].states) == 1 + 1 - runs[0].missing_perturbations
    other = collect_candidates(cond, teacher, num_envs=1, steps=20, snapshot_every=20, perturbations=0, root_seed=7)
    assert other.states["state_id"].iloc[0] != runs[0].states["state_id"].iloc[0]  # the root seed matters
