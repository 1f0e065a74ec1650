"""Short display labels for expert and policy ids, and the paper's teacher order.

Expert ids are long and exact on purpose (``"ppo-v1(s42-bf85bd3ac983,noise=0.1)"``,
``"scripted-v1(noise=0.1,drop=0,offset=0)"``); figures and tables need a few characters per expert.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

import pandas as pd

from kintsugi_stats.protocol import TRAINING_SEEDS

PAPER_TEACHER_SEEDS = TRAINING_SEEDS
"""Training seeds of the paper's three PPO teachers, in the order the paper lists them."""

_PPO_SEED = re.compile(r"^ppo[^(]*\((?:s|seed)?(\d+)\b|^ppo-seed(\d+)$")


def teacher_seed(expert_id: str) -> int | None:
    """Training seed of a PPO teacher id (``"ppo-v1(s42-…)"`` or ``"ppo-seed42"``), else ``None``.

    Parameters
    ----------
    expert_id : str

    Returns
    -------
    int or None
    """
    match = _PPO_SEED.match(str(expert_id))
    if match is None:
        return None
    return int(match.group(1) or match.group(2))


def expert_label(expert_id: str) -> str:
    """A short label: ``"PPO s42"`` for a teacher, ``"scripted"`` for the scripted expert, else the id.

    Parameters
    ----------
    expert_id : str

    Returns
    -------
    str
    """
    seed = teacher_seed(expert_id)
    if seed is not None:
        return f"PPO s{seed}"
    if str(expert_id).startswith("scripted"):
        return "scripted"
    return str(expert_id)


def paper_order(expert_ids: Iterable[str]) -> list[str]:
    """The distinct ids sorted as the paper lists teachers: seeds 42, 1234, 2026, other seeds, then the rest.

    Parameters
    ----------
    expert_ids : iterable of str

    Returns
    -------
    list of str
        Distinct ids; ties (non-teachers) keep alphabetical order.
    """

    def key(expert_id: str) -> tuple:
        seed = teacher_seed(expert_id)
        if seed in PAPER_TEACHER_SEEDS:
            return (0, PAPER_TEACHER_SEEDS.index(seed), expert_id)
        if seed is not None:
            return (1, seed, expert_id)
        return (2, 0, expert_id)

    return sorted(set(map(str, expert_ids)), key=key)


def label_table(ids: Iterable[str]) -> pd.DataFrame:
    """Ids in :func:`paper_order` with their short label, e.g. for a figure's legend or a footnote.

    Parameters
    ----------
    ids : iterable of str

    Returns
    -------
    pandas.DataFrame
        Columns ``label`` and ``expert_id``; raises ``ValueError`` when two ids share a label.
    """
    ordered = paper_order(ids)
    table = pd.DataFrame({"label": [expert_label(i) for i in ordered], "expert_id": ordered})
    clash = table[table["label"].duplicated(keep=False)]
    if len(clash):
        raise ValueError(f"expert ids share a short label: {dict(zip(clash['expert_id'], clash['label']))}")
    return table
