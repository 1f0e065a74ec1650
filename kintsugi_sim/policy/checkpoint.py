"""Load a saved visuomotor policy folder, checking its type and feature layout first (clear errors)."""

from __future__ import annotations

import json
from pathlib import Path

from kintsugi_sim.demos.features import ACTION_DIM, ACTION_KEY, SCENE_KEY, STATE_DIM, STATE_KEY, WRIST_KEY

__all__ = ["load_policy", "read_policy_config"]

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
    folder = Path(folder)
    if (folder / "pretrained_model" / "config.json").is_file():
        folder = folder / "pretrained_model"
    config_path = folder / "config.json"
    if not config_path.is_file():
        raise FileNotFoundError(f"{folder}: no config.json (not a saved policy folder)")
    if not (folder / "model.safetensors").is_file():
        raise FileNotFoundError(f"{folder}: no model.safetensors")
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
        raise ValueError(f"{config['_folder']}/config.json: fields do not fit type {config['type']!r}: "
                         f"{str(err).splitlines()[0]}") from None
    except RuntimeError as err:  # safetensors keys / shapes that do not match the config
        raise ValueError(f"{config['_folder']}/model.safetensors: weights do not match config.json: "
                         f"{str(err).splitlines()[0]}") from None
    policy.eval()
    return policy
