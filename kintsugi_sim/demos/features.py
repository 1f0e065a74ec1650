"""The LeRobot feature layout of Kintsugi demonstration datasets (one place, shared by export, QA, policy).

Keys (LeRobotDataset v3 conventions):

* ``observation.images.scene``, ``observation.images.wrist`` — RGB uint8, (H, W, 3), stored as PNG images;
* ``observation.state`` — float32 (8,): end-effector position (m, world), quaternion wxyz, previous gripper
  action (+1 open / -1 closed), :meth:`kintsugi_sim.task.env.LiftEnv.vla_state`;
* ``action`` — float32 (7,) in [-1, 1] (TCP delta position, rotation vector, gripper);
* ``next.success`` / ``next.done`` — bool (1,): the task succeeded / the episode ended after this frame's
  action (LeRobot's ``next.*`` convention);
* the ``task`` string (the instruction) of every frame.

The privileged 45-D observation never enters a dataset; :data:`ALLOWED_KEYS` is what QA accepts.
"""

from __future__ import annotations

SCENE_KEY = "observation.images.scene"
WRIST_KEY = "observation.images.wrist"
IMAGE_KEYS = (SCENE_KEY, WRIST_KEY)
STATE_KEY = "observation.state"
ACTION_KEY = "action"
SUCCESS_KEY = "next.success"
DONE_KEY = "next.done"
STATE_DIM = 8
ACTION_DIM = 7
FPS = 50
#: Instruction given to the policy (the paper's single-task prompt).
TASK_INSTRUCTION = "pick up the red cube and move it to the green goal"
#: LeRobot's bookkeeping columns, present in every dataset.
LEROBOT_DEFAULT_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
ALLOWED_KEYS = frozenset(IMAGE_KEYS + (STATE_KEY, ACTION_KEY, SUCCESS_KEY, DONE_KEY) + LEROBOT_DEFAULT_KEYS)
STATE_NAMES = ["ee_x", "ee_y", "ee_z", "ee_qw", "ee_qx", "ee_qy", "ee_qz", "prev_gripper"]
ACTION_NAMES = ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]


def dataset_features(image_size: int) -> dict:
    """The ``features`` argument of :meth:`lerobot.datasets.lerobot_dataset.LeRobotDataset.create`.

    Parameters
    ----------
    image_size : int
        Height = width of both views (pixels).
    """
    if int(image_size) < 16:
        raise ValueError(f"image_size must be >= 16 pixels, got {image_size}")
    image = {"dtype": "image", "shape": (int(image_size), int(image_size), 3),
             "names": ["height", "width", "channels"]}
    return {
        SCENE_KEY: dict(image),
        WRIST_KEY: dict(image),
        STATE_KEY: {"dtype": "float32", "shape": (STATE_DIM,), "names": list(STATE_NAMES)},
        ACTION_KEY: {"dtype": "float32", "shape": (ACTION_DIM,), "names": list(ACTION_NAMES)},
        SUCCESS_KEY: {"dtype": "bool", "shape": (1,), "names": None},
        DONE_KEY: {"dtype": "bool", "shape": (1,), "names": None},
    }
