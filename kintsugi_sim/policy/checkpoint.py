"""Load a saved visuomotor policy folder, checking its type and feature layout first (clear errors)."""

from __future__ import annotations

import json
from pathlib import Path

from kintsugi_sim.demos.features import ACTION_DIM, ACTION_KEY, SCENE_KEY, STATE_DIM, STATE_KEY, WRIST_KEY
from kintsugi_stats.layout import DatasetLayout, PolicyFolder, SavedPolicy

__all__ = ["checkpoint_image_size", "dataset_image_size", "load_policy", "read_policy_config",
           "record_image_size"]

_KNOWN_TYPES = ("kintsugi_cnn", "act")


def read_policy_config(folder: str | Path) -> dict:
    """The ``config.json`` of a ``save_pretrained`` folder, validated against the Kintsugi layout.

    Raises
    ------
    FileNotFoundError
        If the folder or its ``config.json`` / ``model.safetensors`` is missing.
    ValueError
        Naming the file and field: unknown policy ``type``, or ``input_features`` / ``output_features`` that
        do not match the dataset layout (two views, 8-D state, 7-D action).
    """
    saved = PolicyFolder(Path(folder)).model
    folder, config_path = saved.folder, saved.config
    if not config_path.is_file():
        raise FileNotFoundError(f"{folder}: no {config_path.name} (not a saved policy folder)")
    if not saved.weights.is_file():
        raise FileNotFoundError(f"{folder}: no {saved.weights.name}")
    try:
        config = json.loads(config_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{config_path}: malformed JSON ({err.msg})") from None
    kind = config.get("type")
    if kind not in _KNOWN_TYPES:
        raise ValueError(f"{config_path}: field 'type' is {kind!r}, expected one of {list(_KNOWN_TYPES)}")
    inputs, outputs = config.get("input_features") or {}, config.get("output_features") or {}
    expected_in = {SCENE_KEY: None, WRIST_KEY: None, STATE_KEY: [STATE_DIM]}
    for key, shape in expected_in.items():
        if key not in inputs:
            raise ValueError(f"{config_path}: field 'input_features' has no {key!r} (keys {sorted(inputs)})")
        if shape is not None and list(inputs[key].get("shape", [])) != shape:
            raise ValueError(f"{config_path}: field 'input_features.{key}.shape' is {inputs[key].get('shape')}, "
                             f"expected {shape}")
    if ACTION_KEY not in outputs or list(outputs[ACTION_KEY].get("shape", [])) != [ACTION_DIM]:
        raise ValueError(f"{config_path}: field 'output_features.{ACTION_KEY}' must have shape [{ACTION_DIM}], "
                         f"got {outputs.get(ACTION_KEY)}")
    config["_folder"] = str(folder)
    return config


def load_policy(folder: str | Path):
    """``from_pretrained`` of a checked folder (``kintsugi_cnn`` or ``act``; CPU, eval mode, strict weights)."""
    config = read_policy_config(folder)
    if config["type"] == "act":
        from kintsugi_sim.policy.act import KintsugiACTPolicy as policy_class
    else:
        from kintsugi_sim.policy.modeling import KintsugiCNNPolicy as policy_class

    from draccus.utils import DecodingError

    try:
        policy = policy_class.from_pretrained(config["_folder"], strict=True)
    except DecodingError as err:  # config.json fields that the declared type does not have
        raise ValueError(f"{SavedPolicy(Path(config['_folder'])).config}: fields do not fit type {config['type']!r}: "
                         f"{str(err).splitlines()[0]}") from None
    except RuntimeError as err:  # safetensors keys / shapes that do not match the config
        raise ValueError(f"{SavedPolicy(Path(config['_folder'])).weights}: weights do not match its config: "
                         f"{str(err).splitlines()[0]}") from None
    policy.eval()
    return policy


def _config_path(folder: str | Path) -> Path:
    return PolicyFolder(Path(folder)).model.config


def checkpoint_image_size(folder: str | Path) -> int:
    """The camera-view size (pixels, height = width) a saved policy was trained on, from its ``config.json``.

    Every policy type keeps it where LeRobot keeps input shapes: ``input_features`` of the scene and wrist
    views, shape ``[3, H, W]`` — the size the demonstrations were rendered at, which evaluation renders at
    too (the policy crops and resizes to its own encoder size, e.g. ``scene_size``, itself).

    Parameters
    ----------
    folder : path-like
        A ``save_pretrained`` folder or a training ``--out`` folder holding ``pretrained_model/``.

    Returns
    -------
    int
        H (= W) of both views.

    Raises
    ------
    FileNotFoundError
        No ``config.json``.
    ValueError
        Naming the file and field: malformed JSON, a view missing, a shape that is not ``[3, S, S]``, or
        scene and wrist views of different sizes.
    """
    path = _config_path(folder)
    if not path.is_file():
        raise FileNotFoundError(f"{Path(folder)}: no {path.name} (not a saved policy folder)")
    try:
        inputs = json.loads(path.read_text()).get("input_features") or {}
    except (json.JSONDecodeError, AttributeError) as err:
        raise ValueError(f"{path}: malformed JSON ({getattr(err, 'msg', err)})") from None
    sizes = {}
    for key in (SCENE_KEY, WRIST_KEY):
        shape = list((inputs.get(key) or {}).get("shape") or [])
        if len(shape) != 3 or shape[0] != 3 or shape[1] != shape[2] or not int(shape[1]) > 0:
            raise ValueError(f"{path}: field 'input_features.{key}.shape' is {shape or None}, expected [3, S, S]")
        sizes[key] = int(shape[1])
    if sizes[SCENE_KEY] != sizes[WRIST_KEY]:
        raise ValueError(f"{path}: field 'input_features' gives views of different sizes {sizes}")
    return sizes[SCENE_KEY]


def dataset_image_size(roots: str | Path | list) -> int:
    """The camera-view size (pixels) of LeRobot demonstration datasets, from ``meta/info.json``.

    Raises
    ------
    FileNotFoundError
        A dataset without ``meta/info.json``.
    ValueError
        A view that is not square or absent, or datasets of different sizes (naming them).
    """
    roots = [Path(r) for r in roots] if isinstance(roots, (list, tuple)) else [Path(roots)]
    sizes = {}
    for root in roots:
        info_path = DatasetLayout(root).info
        if not info_path.is_file():
            raise FileNotFoundError(f"{root}: no {DatasetLayout.INFO_PATH} (not a LeRobot dataset)")
        features = json.loads(info_path.read_text()).get("features") or {}
        for key in (SCENE_KEY, WRIST_KEY):
            shape = list((features.get(key) or {}).get("shape") or [])  # (H, W, C) in LeRobot's info.json
            if len(shape) != 3 or shape[0] != shape[1]:
                raise ValueError(f"{info_path}: field 'features.{key}.shape' is {shape or None}, expected [S, S, 3]")
            sizes[(str(root), key)] = int(shape[0])
    if len(set(sizes.values())) != 1:
        raise ValueError(f"datasets of different image sizes: {sizes}")
    return next(iter(sizes.values()))


def record_image_size(config, size: int) -> None:
    """Write ``size`` into ``config.input_features`` (both views, ``[3, size, size]``), so that the saved
    ``config.json`` carries the size the policy is trained on (:func:`checkpoint_image_size`)."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    for key in (SCENE_KEY, WRIST_KEY):
        config.input_features[key] = PolicyFeature(type=FeatureType.VISUAL, shape=(3, int(size), int(size)))
