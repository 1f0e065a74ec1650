"""Load any saved Kintsugi policy folder: ``kintsugi_cnn``, ``act`` or ``smolvla`` (by its ``config.json`` type)."""

from __future__ import annotations

import json
from pathlib import Path

from kintsugi_sim.policy.checkpoint import load_policy
from kintsugi_sim.policy.smolvla import load_smolvla_policy
from kintsugi_stats.layout import PolicyFolder

__all__ = ["load_any_policy", "policy_type"]


def _folder(folder: str | Path) -> Path:
    return PolicyFolder(Path(folder)).model.folder


def policy_type(folder: str | Path) -> str | None:
    """The ``type`` field of the folder's ``config.json`` (None when missing or unreadable)."""
    path = PolicyFolder(Path(folder)).model.config
    try:
        return json.loads(path.read_text()).get("type")
    except (OSError, ValueError, AttributeError):
        return None


def load_any_policy(folder: str | Path):
    """A saved policy in eval mode on CPU: SmolVLA through :mod:`kintsugi_sim.policy.smolvla`, the others
    through :func:`kintsugi_sim.policy.checkpoint.load_policy` (which checks type and feature layout)."""
    if policy_type(folder) == "smolvla":
        return load_smolvla_policy(_folder(folder))

    return load_policy(folder)
