"""MjSpec composition of the lift-and-transport scene.

The Franka Panda arm and hand come from the installed ``gymnasium-robotics`` package
(``envs/assets/kitchen_franka/franka_assets``: MJCF fragments + STL meshes, Apache-2.0 from
vikashplus/franka).  They are read at run time from the installed package and never copied into this
repository.  The fragments are assembled into one robot :class:`mujoco.MjSpec`, tuned (see below) and
attached with the prefix ``"robot/"`` to a scene spec with a table, the target cube, optional distractors,
a mocap goal marker and two cameras.

World frame = robot base frame: the table top is the plane z = 0, the robot base sits at the origin, +x
points away from the robot.  All positions are in metres.

Physics choices (measured in ``benchmarks/bench_sim.py``):

* timestep 0.002 s × 10 substeps = 0.02 s control period; ``implicitfast`` integrator, Newton solver,
  pyramidal cones.  A 0.004 s step made the grasp visibly softer for the same rate gain.
* gravity compensation on every robot body (as Isaac Lab's Franka, which disables robot gravity), so the
  joint position servos track without steady-state sag and the IK needs no gravity model.
* arm servos: kp = 2000 / 500 N·m/rad (shoulder / wrist) with implicit damping kv = 200 / 50, replacing
  the kitchen asset's soft kp with heavy joint damping; fingers: one command drives both fingers.
* the robot's own link meshes do not collide with each other (contype/conaffinity bits), only with the
  table, the cube and distractors; this keeps the contact count, hence the solver cost, small.
"""

from __future__ import annotations

import importlib.util
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np

from kintsugi_sim.task.conditions import NOMINAL_CUBE_MASS_KG, Condition

TIMESTEP_S = 0.002
SUBSTEPS = 10
CONTROL_PERIOD_S = TIMESTEP_S * SUBSTEPS

ROBOT_PREFIX = "robot/"
ARM_JOINTS = tuple(f"{ROBOT_PREFIX}robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = (f"{ROBOT_PREFIX}robot:panda0_finger_joint1", f"{ROBOT_PREFIX}robot:panda0_finger_joint2")
ARM_ACTUATORS = tuple(f"{ROBOT_PREFIX}panda0_joint{i}" for i in range(1, 8))
FINGER_ACTUATORS = (f"{ROBOT_PREFIX}r_gripper_finger_joint", f"{ROBOT_PREFIX}l_gripper_finger_joint")
HAND_BODY = f"{ROBOT_PREFIX}panda0_link7"
FINGER_BODIES = (f"{ROBOT_PREFIX}panda0_leftfinger", f"{ROBOT_PREFIX}panda0_rightfinger")
#: Tool-centre point between the finger pads, 2 cm above the fingertips (our site; the asset's
#: ``end_effector`` site is 3 cm higher).
TCP_SITE = f"{ROBOT_PREFIX}tcp"
CUBE_BODY, CUBE_GEOM, CUBE_JOINT = "cube", "cube_geom", "cube_free"
GOAL_BODY = "goal"
GOAL_MARKER_RADIUS_M = 0.05  # = TaskConfig().success_max_goal_dist_m: the marker shows the success ball
SCENE_CAMERA, WRIST_CAMERA = "scene_cam", f"{ROBOT_PREFIX}wrist_cam"
TABLE_GEOM = "table"
#: Table top extent (world x, y half-ranges around its centre), metres.
TABLE_CENTER_XY = (0.45, 0.0)
TABLE_HALF_EXTENT_XY = (0.65, 0.75)
TABLE_THICKNESS_M = 0.05

#: Home joint configuration (rad): TCP at (0.45, 0, 0.30) pointing down, fingers open (found by
#: :func:`solve_home_configuration`; ``tests/test_sim_scene.py`` checks the pose).
HOME_ARM_QPOS = np.array([0.09779, -0.29437, -0.09241, -2.38307, -0.03039, 0.51967, 0.02511])
_HOME_SEED_QPOS = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 0.33, 0.785398])  # this asset's joint 6 is offset by -pi/2
FINGER_OPEN_M, FINGER_CLOSED_M = 0.04, 0.0

_ROBOT_BITS, _OBJECT_BITS = 1 << 1, 1 << 0  # robot links collide with objects+table, not with each other

_ARM_KP = (2000.0, 2000.0, 2000.0, 2000.0, 500.0, 500.0, 500.0)
_ARM_KV = (200.0, 200.0, 200.0, 200.0, 50.0, 50.0, 50.0)


def franka_asset_dir() -> Path:
    """Directory of the Franka MJCF fragments inside the installed ``gymnasium-robotics`` package.

    Uses ``importlib.util.find_spec`` so that the package (which prints deprecation notes and is slow to
    import) is located without being imported.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError("gymnasium-robotics is not installed: pip install 'kintsugi[sim]'")
    path = Path(next(iter(spec.submodule_search_locations))) / "envs/assets/kitchen_franka/franka_assets"
    if not (path / "chain.xml").is_file():
        raise FileNotFoundError(f"Franka assets not found at {path} (gymnasium-robotics layout changed?)")
    return path


def _fragment(path: Path) -> str:
    text = re.sub(r"<!--.*?-->", "", path.read_text(), flags=re.S)
    # Actuator "user" data is unused here and would conflict with the parent spec on attach.
    text = re.sub(r"<size[^>]*/>", "", text)
    text = re.sub(r'\suser="[^"]*"', "", text)
    return text.replace("<mujocoinclude>", "").replace("</mujocoinclude>", "")


@lru_cache(maxsize=1)
def _robot_xml() -> str:
    assets = franka_asset_dir()
    header = _fragment(assets / "assets.xml").replace('meshdir="franka_assets/meshes"',
                                                       f'meshdir="{assets / "meshes"}"')
    return (f'<mujoco model="panda">{header}<worldbody>{_fragment(assets / "chain.xml")}</worldbody>'
            f'{_fragment(assets / "actuator.xml")}</mujoco>')


def robot_spec() -> mujoco.MjSpec:
    """The tuned Panda arm + hand as an un-prefixed spec (gravity-compensated, stiff servos, TCP site)."""
    spec = mujoco.MjSpec.from_string(_robot_xml())
    for body in spec.bodies:
        body.gravcomp = 1.0
    for geom in spec.geoms:
        if geom.contype or geom.conaffinity:  # collision geoms (links and finger pads)
            geom.contype, geom.conaffinity = _ROBOT_BITS, 0
    for i, (kp, kv) in enumerate(zip(_ARM_KP, _ARM_KV), start=1):
        act = spec.actuator(f"panda0_joint{i}")
        act.gainprm[0] = kp
        act.biasprm[:3] = [0.0, -kp, -kv]
        joint = spec.joint(f"robot:panda0_joint{i}")
        joint.damping, joint.armature = [0.0, 0.0, 0.0], 0.1
    for name in ("r_gripper_finger_joint", "l_gripper_finger_joint"):
        act = spec.actuator(name)
        act.gainprm[0] = 300.0
        act.biasprm[:3] = [0.0, -300.0, -20.0]
    for name in ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2"):
        joint = spec.joint(name)
        joint.damping, joint.armature = [0.0, 0.0, 0.0], 0.05
    hand = spec.body("panda0_link7")
    hand.add_site(name="tcp", pos=[0.0, 0.0, 0.2404], quat=[0.92388, 0.0, 0.0, -0.382683], size=[0.005] * 3,
                  group=5)
    for site in spec.sites:
        if site.name == "end_effector":
            site.group = 5  # the asset's EE marker is not rendered (goal marker only, as the paper's profile)
    # Wrist camera on the hand, beside the hand perpendicular to the finger axis, looking at the fingertips.
    side = np.array([0.70711, -0.70711, 0.0])  # perpendicular to the finger slide axis, in the hand frame
    eye = 0.085 * side + np.array([0.0, 0.0, 0.10])
    hand.add_camera(name="wrist_cam", pos=eye.tolist(), quat=_look_at_quat(eye, [0.0, 0.0, 0.25], up=side),
                    fovy=70.0)
    return spec


def _quat_from_euler_xyz(rx: float, ry: float, rz: float) -> list[float]:
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.array([rx, ry, rz]), "XYZ")
    return quat.tolist()


def _add_box_object(body: mujoco.MjsBody, name: str, half: float, rgba, mass: float, priority: int) -> None:
    _add_free_object(body, name, "cube", half, rgba, mass, priority)


def _add_free_object(body: mujoco.MjsBody, name: str, family: str, half: float, rgba, mass: float,
                     priority: int) -> None:
    """A free-floating object of ``family``: a cube of half edge ``half`` or an upright cylinder of
    radius and half height ``half`` (m), of total ``mass`` (kg)."""
    shapes = {"cube": (mujoco.mjtGeom.mjGEOM_BOX, [half] * 3),
              "cylinder": (mujoco.mjtGeom.mjGEOM_CYLINDER, [half, half, 0.0])}
    if family not in shapes:
        raise ValueError(f"object family {family!r} has no shape; known: {sorted(shapes)}")
    geom_type, size = shapes[family]
    body.add_freejoint(name=f"{name}_free")
    body.add_geom(name=f"{name}_geom", type=geom_type, size=size, rgba=rgba, mass=mass,
                  friction=[1.0, 0.005, 0.0001], condim=4, priority=priority,
                  contype=_OBJECT_BITS, conaffinity=_OBJECT_BITS | _ROBOT_BITS)


def build_spec(condition: Condition) -> mujoco.MjSpec:
    """Compose the full scene for ``condition``.

    Parameters
    ----------
    condition : Condition
        Supplies the target scale and the distractor layout.

    Returns
    -------
    mujoco.MjSpec
        Uncompiled scene; :func:`build_model` compiles it.
    """
    spec = mujoco.MjSpec()
    spec.modelname = f"kintsugi_lift_{condition.condition_id}"
    spec.option.timestep = TIMESTEP_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.iterations = 50
    spec.option.ls_iterations = 20
    spec.visual.quality.offsamples = 0  # offscreen MSAA off: far cheaper llvmpipe rendering
    spec.visual.quality.shadowsize = 0
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 640
    spec.stat.center = [0.45, 0.0, 0.2]
    spec.stat.extent = 1.0

    world = spec.worldbody
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.55, 0.65, 0.75], rgb2=[0.15, 0.18, 0.22], width=64, height=64)
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.55, 0.5, 0.45], rgb2=[0.5, 0.45, 0.4], width=256, height=256)
    spec.add_material(name="table_mat", textures=["", "grid"], texrepeat=[8, 8], texuniform=True)
    world.add_light(name="key", pos=[0.6, -0.8, 2.0], dir=[-0.2, 0.4, -1.0], diffuse=[0.7] * 3, castshadow=False)
    world.add_light(name="fill", pos=[0.6, 0.8, 2.0], dir=[-0.2, -0.4, -1.0], diffuse=[0.4] * 3, castshadow=False)
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, pos=[0, 0, -0.75], size=[3, 3, 0.1],
                   rgba=[0.25, 0.27, 0.3, 1], contype=_OBJECT_BITS, conaffinity=_OBJECT_BITS)
    world.add_geom(name=TABLE_GEOM, type=mujoco.mjtGeom.mjGEOM_BOX,
                   pos=[*TABLE_CENTER_XY, -TABLE_THICKNESS_M / 2],
                   size=[*TABLE_HALF_EXTENT_XY, TABLE_THICKNESS_M / 2], material="table_mat",
                   contype=_OBJECT_BITS, conaffinity=_OBJECT_BITS | _ROBOT_BITS)

    robot_frame = world.add_frame(name="robot_base", pos=[0, 0, 0])
    robot_frame.attach_body(robot_spec().body("panda0_link0"), ROBOT_PREFIX, "")

    half = condition.target_half_size
    cube = world.add_body(name=CUBE_BODY, pos=[0.5, 0.0, half])
    # Higher priority than every other geom: the cube's (drawn) friction is used in all its contacts.
    _add_box_object(cube, "cube", half, [0.85, 0.15, 0.1, 1], NOMINAL_CUBE_MASS_KG * condition.target_scale ** 3,
                    priority=2)
    palette = [[0.15, 0.45, 0.85, 1], [0.2, 0.7, 0.3, 1], [0.9, 0.75, 0.1, 1], [0.6, 0.3, 0.7, 1]]
    d_half = condition.distractor_half_size
    # Same density as the target cube: a cylinder of radius = half height = d_half has pi/4 of its volume.
    d_mass = NOMINAL_CUBE_MASS_KG * condition.target_scale ** 3 * (np.pi / 4 if condition.distractor_family ==
                                                                   "cylinder" else 1.0)
    for k, (x, y, yaw) in enumerate(condition.distractor_layout()):
        body = world.add_body(name=f"distractor{k}", pos=[x, y, d_half],
                              quat=_quat_from_euler_xyz(0.0, 0.0, float(yaw)))
        _add_free_object(body, f"distractor{k}", condition.distractor_family, d_half, palette[k % len(palette)],
                         d_mass, priority=1)

    goal = world.add_body(name=GOAL_BODY, mocap=True, pos=[0.5, 0.0, 0.35])
    # Drawn as the success ball itself (TaskConfig.success_max_goal_dist_m), translucent so the cube stays
    # visible inside it: a 2 cm marker covers only a few pixels of a 96 px scene view, too few for V0 to find.
    goal.add_geom(name="goal_marker", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[GOAL_MARKER_RADIUS_M, 0, 0],
                  rgba=[0.1, 0.9, 0.2, 0.3], contype=0, conaffinity=0)

    world.add_camera(name=SCENE_CAMERA, pos=[1.45, 0.0, 0.75], quat=_look_at_quat([1.45, 0, 0.75], [0.45, 0, 0.1]),
                     fovy=55.0)
    return spec


def _look_at_quat(eye, target, up=(0.0, 0.0, 1.0)) -> list[float]:
    """Camera quaternion (wxyz) that looks from ``eye`` to ``target`` with ``up`` towards the image top."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rot = np.column_stack([right, up, -forward])  # camera looks along its -z
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    return quat.tolist()


@dataclass(frozen=True)
class SceneIndex:
    """Addresses into ``qpos`` / ``qvel`` / ``ctrl`` and object ids of one compiled scene (shared by slots)."""

    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    finger_qpos: np.ndarray
    finger_dof: np.ndarray
    arm_ctrl: np.ndarray
    finger_ctrl: np.ndarray
    arm_ctrl_range: np.ndarray  # (7, 2) rad
    cube_qpos: int  # start of the cube free joint: 3 position + 4 quaternion (wxyz)
    cube_dof: int  # start of the cube's 6 velocity dofs: 3 linear (world) + 3 angular
    cube_body: int
    cube_geom: int
    finger_bodies: tuple[int, int]
    distractor_qpos: np.ndarray  # (n_distractors,) start addresses
    tcp_site: int
    goal_mocap: int

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> SceneIndex:
        """Resolve every name once; raises ``KeyError`` naming a missing element."""
        def jid(name: str) -> int:
            return model.joint(name).id

        arm_ctrl = np.array([model.actuator(a).id for a in ARM_ACTUATORS])
        robot_qpos = [model.jnt_qposadr[jid(j)] for j in ARM_JOINTS + FINGER_JOINTS]
        robot_dof = [model.jnt_dofadr[jid(j)] for j in ARM_JOINTS + FINGER_JOINTS]
        if robot_qpos != list(range(9)) or robot_dof != list(range(9)):
            raise ValueError(f"scene layout changed: robot joints must occupy qpos/qvel 0..8, got {robot_qpos}")
        n_distractors = sum(1 for i in range(model.nbody) if model.body(i).name.startswith("distractor"))
        return cls(
            arm_qpos=np.array([model.jnt_qposadr[jid(j)] for j in ARM_JOINTS]),
            arm_dof=np.array([model.jnt_dofadr[jid(j)] for j in ARM_JOINTS]),
            finger_qpos=np.array([model.jnt_qposadr[jid(j)] for j in FINGER_JOINTS]),
            finger_dof=np.array([model.jnt_dofadr[jid(j)] for j in FINGER_JOINTS]),
            arm_ctrl=arm_ctrl,
            finger_ctrl=np.array([model.actuator(a).id for a in FINGER_ACTUATORS]),
            arm_ctrl_range=model.actuator_ctrlrange[arm_ctrl].copy(),
            cube_qpos=int(model.jnt_qposadr[jid(CUBE_JOINT)]),
            cube_dof=int(model.jnt_dofadr[jid(CUBE_JOINT)]),
            cube_body=model.body(CUBE_BODY).id,
            cube_geom=model.geom(CUBE_GEOM).id,
            finger_bodies=(model.body(FINGER_BODIES[0]).id, model.body(FINGER_BODIES[1]).id),
            distractor_qpos=np.array([model.jnt_qposadr[jid(f"distractor{k}_free")] for k in range(n_distractors)],
                                     dtype=int),
            tcp_site=model.site(TCP_SITE).id,
            goal_mocap=int(model.body_mocapid[model.body(GOAL_BODY).id]),
        )


def build_model(condition: Condition) -> mujoco.MjModel:
    """Compile :func:`build_spec` for ``condition`` into an :class:`mujoco.MjModel`."""
    return build_spec(condition).compile()


def solve_home_configuration(model: mujoco.MjModel, tcp_target=(0.45, 0.0, 0.30), iterations: int = 200) -> np.ndarray:
    """Find arm joint angles (rad, shape (7,)) putting the TCP at ``tcp_target`` pointing straight down.

    Offline helper used to derive :data:`HOME_ARM_QPOS`; damped least squares on position + orientation.
    """
    data = mujoco.MjData(model)
    arm_qadr = np.array([model.jnt_qposadr[model.joint(j).id] for j in ARM_JOINTS])
    arm_dof = np.array([model.jnt_dofadr[model.joint(j).id] for j in ARM_JOINTS])
    site = model.site(TCP_SITE).id
    ranges = np.array([model.jnt_range[model.joint(j).id] for j in ARM_JOINTS])
    data.qpos[arm_qadr] = _HOME_SEED_QPOS
    down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # TCP z axis points to world -z
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for _ in range(iterations):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err_p = np.asarray(tcp_target) - data.site_xpos[site]
        err_r = np.zeros(3)
        quat_cur, quat_des = np.zeros(4), np.zeros(4)
        mujoco.mju_mat2Quat(quat_cur, data.site_xmat[site])
        mujoco.mju_mat2Quat(quat_des, down.flatten())
        mujoco.mju_subQuat(err_r, quat_des, quat_cur)
        err_r = data.site_xmat[site].reshape(3, 3) @ err_r  # local (TCP) frame -> world frame
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        jac = np.vstack([jacp[:, arm_dof], jacr[:, arm_dof]])
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-4 * np.eye(6))
        posture = 0.2 * (_HOME_SEED_QPOS - data.qpos[arm_qadr])  # null-space pull towards a symmetric pose
        dq = pinv @ np.concatenate([err_p, err_r]) + (np.eye(7) - pinv @ jac) @ posture
        data.qpos[arm_qadr] = np.clip(data.qpos[arm_qadr] + np.clip(dq, -0.1, 0.1), *ranges.T)
    return data.qpos[arm_qadr].copy()
