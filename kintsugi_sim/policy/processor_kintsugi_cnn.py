"""lerobot pre- / post-processor pipelines of the ``kintsugi_cnn`` policy.

lerobot's factory finds :func:`make_kintsugi_cnn_pre_post_processors` here (``make_<type>_pre_post_processors``
in the config class's module with ``configuration_`` replaced by ``processor_``); ``lerobot-train`` saves the
pipelines beside the weights and ``lerobot-eval`` loads them from there.

Normalization stays inside the model: the state and motion-action mean / std are buffers of
:class:`~kintsugi_sim.policy.modeling.KintsugiCNNPolicy`, filled from the dataset statistics that lerobot's
``make_policy`` passes to it, floored at 1e-2, and applied to the six motion channels only (the gripper is a
binary head).  lerobot's ``NormalizerProcessorStep`` would divide by ``std + eps`` and normalize all seven
action channels, and Kintsugi's own training and evaluation hand the model raw batches, so a normalizer step
here would standardize twice.  The pipelines therefore carry the steps that fit a model that normalizes
itself: rename (a no-op map that ``lerobot-eval`` overrides), batch dimension and device placement.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lerobot.configs.policies import PreTrainedConfig
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
)
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

from kintsugi_sim.policy.configuration_kintsugi_cnn import KintsugiCNNConfig
from kintsugi_stats.layout import PolicyFolder

__all__ = ["make_kintsugi_cnn_pre_post_processors", "write_processor_files"]


def make_kintsugi_cnn_pre_post_processors(
    config: KintsugiCNNConfig,
    dataset_stats: dict | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    """(preprocessor, postprocessor) for ``config``.

    Parameters
    ----------
    config : KintsugiCNNConfig
    dataset_stats : dict, optional
        Accepted for lerobot's factory signature and not used: the model holds its normalization
        statistics (see the module docstring).

    Returns
    -------
    preprocessor
        Observation dict → rename (identity map) → add a batch dimension to unbatched inputs → ``config.device``.
    postprocessor
        Action tensor (B, 7) in action units → CPU.
    """
    if not isinstance(config, KintsugiCNNConfig):
        raise TypeError(f"make_kintsugi_cnn_pre_post_processors needs a KintsugiCNNConfig, got {type(config).__name__}")
    input_steps = [
        RenameObservationsProcessorStep(rename_map={}),
        AddBatchDimensionProcessorStep(),
        DeviceProcessorStep(device=config.device),
    ]
    output_steps = [DeviceProcessorStep(device="cpu")]
    return (
        PolicyProcessorPipeline[dict[str, Any], dict[str, Any]](steps=input_steps, name=POLICY_PREPROCESSOR_DEFAULT_NAME),
        PolicyProcessorPipeline[PolicyAction, PolicyAction](
            steps=output_steps, name=POLICY_POSTPROCESSOR_DEFAULT_NAME,
            to_transition=policy_action_to_transition, to_output=transition_to_policy_action),
    )


def write_processor_files(folder: str | Path, *, overwrite: bool = False) -> list[Path]:
    """Save the processor pipelines into a ``kintsugi_cnn`` ``save_pretrained`` folder for ``lerobot-eval``.

    ``kintsugi policy train`` saves only ``config.json`` and ``model.safetensors``; ``lerobot-eval
    --policy.path=FOLDER`` also reads ``policy_preprocessor.json`` / ``policy_postprocessor.json``.

    Parameters
    ----------
    folder : path-like
        The ``pretrained_model`` folder (or a training ``--out`` folder holding one).
    overwrite : bool
        Replace processor files that already exist (default: refuse, naming them).

    Returns
    -------
    list of Path
        The files written.
    """
    saved = PolicyFolder(Path(folder)).model
    folder = saved.folder
    if not saved.config.is_file():
        raise FileNotFoundError(f"{folder}: no {saved.config.name} (not a saved policy folder)")
    names = [f"{POLICY_PREPROCESSOR_DEFAULT_NAME}.json", f"{POLICY_POSTPROCESSOR_DEFAULT_NAME}.json"]
    existing = [name for name in names if (folder / name).exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{folder}: {', '.join(existing)} already exist (pass overwrite=True to replace)")
    config = PreTrainedConfig.from_pretrained(folder)
    if not isinstance(config, KintsugiCNNConfig):
        raise ValueError(f"{saved.config}: field 'type' is {config.type!r}, expected 'kintsugi_cnn'")
    for pipeline in make_kintsugi_cnn_pre_post_processors(config):
        pipeline.save_pretrained(folder)  # stateless steps: one JSON per pipeline
    return [folder / name for name in names]
