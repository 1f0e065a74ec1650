"""Names of the Protocol G conditions: ``G-<clutter seed>-<physics profile>``, built and parsed here only.

The task builds a condition's id from its clutter seed and physics profile
(:func:`kintsugi_sim.task.conditions.protocol_g_conditions`); the tables carry the id in their
``condition_id`` column, and readers that need the profile or the seed back parse it with
:func:`parse_protocol_g_condition_id` (one id) or :func:`condition_profiles` (a column).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the task builds ids without loading pandas
    import pandas as pd

__all__ = ["ProtocolGConditionId", "protocol_g_condition_id", "parse_protocol_g_condition_id", "condition_profiles"]

_PREFIX = "G"
_PATTERN = re.compile(rf"{_PREFIX}-(?P<clutter_seed>[0-9]+)-(?P<profile>[a-z][a-z0-9_]*)")


@dataclass(frozen=True)
class ProtocolGConditionId:
    """The parts of a Protocol G condition id.

    Attributes
    ----------
    clutter_seed : int
        Seed of the clutter layout and distractor family.
    profile : str
        Physics profile name (``"high_friction"``, ``"heavy_object"``; :data:`kintsugi_stats.paper.PHYSICS_PROFILES`).
    """

    clutter_seed: int
    profile: str

    def __str__(self) -> str:
        return protocol_g_condition_id(self.clutter_seed, self.profile)


def protocol_g_condition_id(clutter_seed: int, profile: str) -> str:
    """The id of the Protocol G condition with this clutter seed and physics profile.

    Raises
    ------
    ValueError
        A negative seed or a profile name that is not lower-case ``[a-z][a-z0-9_]*`` (named), which the id could
        not be parsed back from.
    """
    text = f"{_PREFIX}-{int(clutter_seed)}-{profile}"
    if _PATTERN.fullmatch(text) is None:
        raise ValueError(f"no Protocol G condition id from clutter_seed={clutter_seed!r}, profile={profile!r}: "
                         "the seed must be a non-negative integer and the profile lower-case [a-z][a-z0-9_]*")
    return text


def parse_protocol_g_condition_id(text: str) -> ProtocolGConditionId:
    """Split a Protocol G condition id: ``"G-20261706-heavy_object"`` → ``(20261706, "heavy_object")``.

    Raises
    ------
    ValueError
        An id not of the form ``G-<clutter seed>-<profile>`` (named).
    """
    match = _PATTERN.fullmatch(str(text))
    if match is None:
        raise ValueError(f"condition_id {text!r} is not of the form 'G-<clutter seed>-<profile>'")
    return ProtocolGConditionId(int(match["clutter_seed"]), match["profile"])


def condition_profiles(condition_ids: pd.Series) -> pd.Series:
    """The physics profile of each Protocol G condition id in a column.

    Parameters
    ----------
    condition_ids : Series of str
        ``condition_id`` values, each ``G-<clutter seed>-<profile>``.

    Returns
    -------
    Series of str
        Same index as ``condition_ids``.

    Raises
    ------
    ValueError
        The first id not of that form (named).
    """
    ids = condition_ids.astype(str)
    profile_of = {text: parse_protocol_g_condition_id(text).profile for text in ids.unique()}
    return ids.map(profile_of)
