"""lerobot's SmolVLA on the Kintsugi layout, built from a local copy of ``lerobot/smolvla_base`` (offline).

``kintsugi policy train --policy smolvla --pretrained DIR`` builds lerobot 0.4.4's ``SmolVLAPolicy``
(:mod:`lerobot.policies.smolvla`) with this project's features — the two views
``observation.images.scene`` / ``observation.images.wrist``, the 8-D ``observation.state``, the 7-D
``action`` and the task string — starts it from the ``smolvla_base`` weights and trains it with the same
loop as ``kintsugi_cnn``.  Nothing is downloaded:

* ``DIR`` is a folder holding ``smolvla_base``'s ``config.json`` and ``model.safetensors`` (a local copy,
  e.g. ``hf download lerobot/smolvla_base --local-dir DIR``), or a Hugging Face cache (``~/.cache/huggingface``
  or its ``hub/`` folder) holding ``models--lerobot--smolvla_base``;
* the VLM that SmolVLA's config names (``vlm_model_name``, ``HuggingFaceTB/SmolVLM2-500M-Video-Instruct``)
  must be present too, for its ``config.json``, tokenizer and processor files only (its weights are part of
  ``smolvla_base``'s ``model.safetensors``): a folder of that name's last part inside ``DIR`` or beside it,
  or a snapshot in the cache given by ``DIR`` or in the default Hugging Face cache (:func:`find_vlm`).

As for ACT (:mod:`kintsugi_sim.policy.act`), normalization lives in the model
(:class:`~kintsugi_sim.policy.smolvla_model.KintsugiSmolVLAPolicy` keeps the state / action mean and std
as buffers) and the instruction is tokenized inside it, so the training loop, the evaluation harness and
``save_pretrained`` / ``from_pretrained`` work unchanged.  The saved ``config.json`` names the VLM by its local folder.

SmolVLA's flow-matching sampler starts from Gaussian noise; at inference the noise of each sample is drawn
from a generator seeded by a hash of that sample's state, so an action chunk depends only on the
observation (as for the deterministic policies): evaluation tables do not depend on slot count, batch
order or worker split.  The extra ``pip install -e ".[smolvla]"`` (``lerobot[smolvla]``: transformers,
num2words, accelerate) is needed; it is not part of ``.[all]``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from kintsugi_sim.demos.features import ACTION_DIM, ACTION_KEY, SCENE_KEY, STATE_DIM, STATE_KEY, WRIST_KEY
from kintsugi_stats.layout import SavedPolicy

__all__ = ["SMOLVLA_REPO", "SMOLVLA_MODULES", "resolve_pretrained", "find_vlm", "build_smolvla_policy",
           "load_smolvla_policy"]

SMOLVLA_REPO = "lerobot/smolvla_base"
#: Modules the ``smolvla`` extra provides (checked before anything is imported).
SMOLVLA_MODULES = ("transformers", "num2words")
_TOKENIZER_FILES = ("tokenizer.json", "tokenizer_config.json")
_PROCESSOR_FILES = ("processor_config.json", "preprocessor_config.json")


def _cache_snapshot(cache: Path, repo: str) -> Path | None:
    """The snapshot folder of ``repo`` in a Hugging Face cache (``refs/main`` first, else the newest)."""
    for root in (cache, cache / "hub"):
        repo_dir = root / ("models--" + repo.replace("/", "--"))
        if not (repo_dir / "snapshots").is_dir():
            continue
        ref = repo_dir / "refs" / "main"
        if ref.is_file() and (repo_dir / "snapshots" / ref.read_text().strip()).is_dir():
            return repo_dir / "snapshots" / ref.read_text().strip()
        snapshots = sorted((p for p in (repo_dir / "snapshots").iterdir() if p.is_dir()),
                           key=lambda p: p.stat().st_mtime)
        if snapshots:
            return snapshots[-1]
    return None


def resolve_pretrained(path: str | Path) -> tuple[Path, dict]:
    """The ``smolvla_base`` folder given by ``path`` and its parsed ``config.json``; nothing is imported.

    ``path`` is the model folder itself, or a Hugging Face cache holding ``models--lerobot--smolvla_base``.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist, or holds neither a ``config.json`` nor a cached ``smolvla_base``, or the
        folder has no ``model.safetensors``.
    ValueError
        If ``config.json`` is not JSON or its ``type`` is not ``smolvla``.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"--pretrained: folder {path} does not exist")
    folder = path if SavedPolicy(path).config.is_file() else _cache_snapshot(path, SMOLVLA_REPO)
    if folder is None:
        raise FileNotFoundError(f"--pretrained: {path} holds no {SavedPolicy.CONFIG_NAME} and no cached "
                                f"{SMOLVLA_REPO} "
                                f"(models--lerobot--smolvla_base/snapshots/...); expected a local copy of "
                                f"{SMOLVLA_REPO} or a Hugging Face cache")
    config_path, weights_path = SavedPolicy(folder).files
    if not config_path.is_file():
        raise FileNotFoundError(f"--pretrained: {config_path} does not exist")
    if not weights_path.is_file():
        raise FileNotFoundError(f"--pretrained: {weights_path} does not exist "
                                f"(the {SMOLVLA_REPO} weights)")
    try:
        config = json.loads(config_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"--pretrained: {config_path}: malformed JSON ({err.msg})") from None
    if config.get("type") != "smolvla":
        raise ValueError(f"--pretrained: {config_path}: field 'type' is {config.get('type')!r}, expected 'smolvla'")
    return folder, config


def _is_vlm_folder(folder: Path) -> bool:
    return (SavedPolicy(folder).config.is_file() and any((folder / f).is_file() for f in _TOKENIZER_FILES)
            and any((folder / f).is_file() for f in _PROCESSOR_FILES))


def find_vlm(name: str, near: Path | None = None) -> Path:
    """A local folder with the VLM ``name``'s config, tokenizer and processor files (never downloaded).

    Looked for, in order: ``name`` itself as a folder; ``near/<last part of name>`` and
    ``near/../<last part>``; the snapshot of ``name`` in the cache ``near`` (and its ancestors that are
    caches), then in ``$HF_HUB_CACHE`` / the default Hugging Face cache.

    Raises
    ------
    FileNotFoundError
        Naming every place looked at.
    """
    looked: list[Path] = []
    candidates = [Path(name)]
    if near is not None:
        near = Path(near)
        short = name.rstrip("/").split("/")[-1]
        candidates += [near / short, near.parent / short]
    caches = []
    if near is not None:
        caches += [near, *list(near.parents)[:4]]
    hub_cache = os.environ.get("HF_HUB_CACHE") or os.environ.get("HUGGINGFACE_HUB_CACHE")
    hf_home = os.environ.get("HF_HOME") or str(Path.home() / ".cache" / "huggingface")
    caches += [Path(hub_cache)] if hub_cache else []
    caches += [Path(hf_home)]
    for folder in candidates:
        looked.append(folder)
        if folder.is_dir() and _is_vlm_folder(folder):
            return folder.resolve()
    if "/" in name and not Path(name).is_absolute():
        for cache in caches:
            snapshot = _cache_snapshot(cache, name)
            looked.append(cache / ("models--" + name.replace("/", "--")))
            if snapshot is not None and _is_vlm_folder(snapshot):
                return snapshot.resolve()
    shown = ", ".join(str(p) for p in dict.fromkeys(looked))
    raise FileNotFoundError(f"--pretrained: SmolVLA's VLM {name!r} ({SavedPolicy.CONFIG_NAME}, tokenizer and "
                            "processor files) "
                            f"is not in a local folder or cache; looked in {shown}")


def _policy_class():
    from kintsugi_sim.policy.smolvla_model import KintsugiSmolVLAPolicy

    return KintsugiSmolVLAPolicy


def _features(size: int):
    from kintsugi_sim.policy.config import default_features

    return default_features(size)


def build_smolvla_policy(data, overrides: dict | None = None):
    """A ``KintsugiSmolVLAPolicy`` (:mod:`~kintsugi_sim.policy.smolvla_model`) from the ``smolvla_base`` weights.

    Parameters
    ----------
    data : TrainingData or None
        Normalization statistics (None: identity, for probes).
    overrides : dict
        ``pretrained`` (required): the ``--pretrained`` folder (:func:`resolve_pretrained`);
        ``image_size`` (default 96): the views' size recorded in ``input_features``; any other key is a
        ``SmolVLAConfig`` field (e.g. ``chunk_size``, ``n_action_steps``, ``num_steps``).

    Raises
    ------
    FileNotFoundError, ValueError
        Missing files (naming them), an unknown config field, or weights that do not fit the model.
    """
    overrides = dict(overrides or {})
    if "pretrained" not in overrides:
        raise ValueError("--policy smolvla needs --pretrained DIR (a local copy of lerobot/smolvla_base)")
    folder, base = resolve_pretrained(overrides.pop("pretrained"))
    vlm = find_vlm(str(base.get("vlm_model_name", "")), near=folder)
    size = int(overrides.pop("image_size", 96))
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

    config = PreTrainedConfig.from_pretrained(str(folder), local_files_only=True)
    if not isinstance(config, SmolVLAConfig):
        raise ValueError(f"--pretrained: {SavedPolicy(folder).config}: not a SmolVLA config "
                         f"({type(config).__name__})")
    config.input_features, config.output_features = _features(size)
    config.vlm_model_name = str(vlm)
    config.load_vlm_weights = False  # smolvla_base's model.safetensors holds the VLM weights too
    config.device = "cpu"
    for key, value in overrides.items():
        if key not in SmolVLAConfig.__dataclass_fields__:
            raise ValueError(f"--config: SmolVLAConfig has no field {key!r}")
        setattr(config, key, tuple(value) if isinstance(value, list) else value)
    if not 1 <= config.n_action_steps <= config.chunk_size:
        raise ValueError(f"--config: n_action_steps must be in [1, chunk_size={config.chunk_size}], "
                         f"got {config.n_action_steps}")
    policy = _policy_class()(config, dataset_stats=None if data is None else data.stats)
    from safetensors.torch import load_file

    weights = load_file(str(SavedPolicy(folder).weights), device="cpu")
    ours = {"state_mean", "state_std", "action_mean", "action_std"}
    # lerobot < 0.4 checkpoints carried normalization buffers in the model; they are replaced by ours
    weights = {k: v for k, v in weights.items() if not k.startswith(("normalize_", "unnormalize_"))}
    missing, unexpected = policy.load_state_dict(weights, strict=False)
    missing = [k for k in missing if k not in ours]
    if missing or unexpected:
        raise ValueError(f"--pretrained: {SavedPolicy(folder).weights}: weights do not fit SmolVLA with this "
                         f"config ({len(missing)} missing, e.g. {missing[:2]}; {len(unexpected)} unexpected, "
                         f"e.g. {unexpected[:2]})")
    return policy


def load_smolvla_policy(folder: str | Path):
    """``from_pretrained`` of a saved Kintsugi SmolVLA folder (CPU, eval mode, strict weights).

    Raises
    ------
    FileNotFoundError
        If the VLM folder its ``config.json`` names (``vlm_model_name``) is gone.
    ValueError
        If the saved features do not match the Kintsugi layout, or the weights do not match the config.
    """
    folder = Path(folder)
    config_path, weights_path = SavedPolicy(folder).files
    if not weights_path.is_file():
        raise FileNotFoundError(f"{folder}: no {weights_path.name}")
    try:
        config = json.loads(config_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{config_path}: malformed JSON ({err.msg})") from None
    inputs, outputs = config.get("input_features") or {}, config.get("output_features") or {}
    for key in (SCENE_KEY, WRIST_KEY, STATE_KEY):
        if key not in inputs:
            raise ValueError(f"{config_path}: field 'input_features' has no {key!r} (keys {sorted(inputs)})")
    if list(inputs[STATE_KEY].get("shape", [])) != [STATE_DIM]:
        raise ValueError(f"{config_path}: field 'input_features.{STATE_KEY}.shape' is "
                         f"{inputs[STATE_KEY].get('shape')}, expected [{STATE_DIM}]")
    if ACTION_KEY not in outputs or list(outputs[ACTION_KEY].get("shape", [])) != [ACTION_DIM]:
        raise ValueError(f"{config_path}: field 'output_features.{ACTION_KEY}' must have shape [{ACTION_DIM}], "
                         f"got {outputs.get(ACTION_KEY)}")
    vlm = Path(str(config.get("vlm_model_name", "")))
    if not (vlm.is_dir() and _is_vlm_folder(vlm)):
        raise FileNotFoundError(f"{config_path}: field 'vlm_model_name' is {str(vlm)!r}, not a local VLM folder "
                                f"({SavedPolicy.CONFIG_NAME}, tokenizer and processor files)")
    try:
        policy = _policy_class().from_pretrained(str(folder), strict=True, local_files_only=True)
    except RuntimeError as err:
        raise ValueError(f"{weights_path}: weights do not match {config_path.name}: "
                         f"{str(err).splitlines()[0]}") from None
    policy.eval()
    return policy
