"""Scene composition, conditions (clutter, physics profiles)."""

import itertools

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

import mujoco  # noqa: E402

from kintsugi_sim.task import conditions as C  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402
from kintsugi_sim.task.scene import (  # noqa: E402
    ARM_JOINTS,
    HOME_ARM_QPOS,
    TCP_SITE,
    build_model,
    franka_asset_dir,
    solve_home_configuration,
)


def test_franka_comes_from_installed_package():
    path = franka_asset_dir()
    assert "site-packages" in str(path) or "dist-packages" in str(path)
    assert (path / "meshes" / "visual" / "link0.stl").is_file()


def test_scene_has_robot_cube_goal_and_cameras():
    model = build_model(C.NOMINAL)
    for name in ("robot/panda0_link7", "cube", "goal"):
        assert model.body(name).id >= 0
    assert {model.camera(i).name for i in range(model.ncam)} == {"scene_cam", "robot/wrist_cam"}
    assert model.nu == 9 and model.opt.timestep == pytest.approx(0.002)


def test_home_pose_puts_tcp_above_table_pointing_down():
    model = build_model(C.NOMINAL)
    data = mujoco.MjData(model)
    for joint, q in zip(ARM_JOINTS, HOME_ARM_QPOS):
        data.qpos[model.jnt_qposadr[model.joint(joint).id]] = q
    mujoco.mj_kinematics(model, data)
    site = model.site(TCP_SITE).id
    np.testing.assert_allclose(data.site_xpos[site], [0.45, 0.0, 0.30], atol=2e-3)
    np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3)[:, 2], [0, 0, -1], atol=2e-3)
    # The offline solver reproduces the stored constant.
    np.testing.assert_allclose(solve_home_configuration(model, iterations=500), HOME_ARM_QPOS, atol=2e-3)


def test_protocol_g_conditions_cross_seeds_and_profiles():
    conds = C.protocol_g_conditions()
    assert len(conds) == 8  # paper: 4 clutter seeds x 2 profiles = 8 conditions
    assert {c.clutter_seed for c in conds} == set(range(20261706, 20261710))
    assert all(c.target_scale == 1.23 and c.num_distractors == 4 for c in conds)
    assert C.HIGH_FRICTION.static_friction == (1.25, 1.35)  # paper Table I
    assert C.HEAVY_OBJECT.mass_multiplier == (1.55, 1.70)  # paper Table I


@pytest.mark.parametrize("seed", C.PROTOCOL_G_CLUTTER_SEEDS)
def test_clutter_is_deterministic_and_without_overlap(seed):
    cond = C.Condition("c", clutter_seed=seed, num_distractors=4)
    layout = cond.distractor_layout()
    np.testing.assert_array_equal(layout, cond.distractor_layout())
    for a, b in itertools.combinations(layout, 2):
        assert np.linalg.norm(a[:2] - b[:2]) >= C.MIN_OBJECT_SEPARATION_M


def test_target_never_overlaps_clutter_and_physics_in_profile_ranges():
    cond = C.protocol_g_conditions()[1]  # heavy object profile
    env = make_env(4, seed=0, condition=cond)
    nominal_mass = C.NOMINAL_CUBE_MASS_KG * 1.23 ** 3
    for trial in range(5):
        env.reset(seeds=np.arange(4) + 10 * trial)
        for slot in range(4):
            cube = env.privileged_obs()[slot, 18:20]
            for x, y, _ in cond.distractor_layout():
                assert np.hypot(*(cube - [x, y])) >= C.MIN_OBJECT_SEPARATION_M
            static, dynamic, mult = env.episode_physics[slot]
            assert 0.70 <= static <= 0.90 and 0.55 <= dynamic <= 0.75 and 1.55 <= mult <= 1.70
            model, idx = env.models[slot], env.index
            assert model.geom_friction[idx.cube_geom, 0] == static
            assert model.body_mass[idx.cube_body] == pytest.approx(nominal_mass * mult)
            # The cube outranks every other geom, so its friction is the one used in its contacts.
            assert model.geom_priority[idx.cube_geom] > np.delete(model.geom_priority, idx.cube_geom).max()
    assert len({tuple(p) for p in env.episode_physics}) == 4  # draws differ between seeds


def test_bad_condition_and_profile_values_are_rejected():
    with pytest.raises(ValueError, match="static_friction"):
        C.PhysicsProfile("bad", (1.2, 1.1), (1.0, 1.0), (1.0, 1.0))
    with pytest.raises(ValueError, match="target_scale"):
        C.Condition("x", target_scale=3.0)
    with pytest.raises(KeyError, match="nope"):
        C.condition_by_id("nope")
