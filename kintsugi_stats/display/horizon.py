"""Page tables of the clock-versus-physics decomposition (:mod:`kintsugi_stats.horizon`).

:func:`episode_class_tables` shows :func:`~kintsugi_stats.horizon.decomposition_by_group` as two tables,
episodes per class (the unit, with Wilson intervals) and checkpoints below τ per class (descriptive);
:func:`starts_in_episodes` says how many recovery starts lie in a set of episodes, e.g. those whose
terminal frontier moves under another expert or clock.
"""

from __future__ import annotations

from collections.abc import Iterable

import pandas as pd

from kintsugi_stats.display.cells import count_share
from kintsugi_stats.display.tables import ReportTable, table
from kintsugi_stats.validation import require_columns

__all__ = ["CHECKPOINT_COLUMNS", "EPISODE_COLUMNS", "episode_class_tables", "starts_in_episodes"]

_GROUP_COLUMNS = ["grouping", "group", "category", "count", "episodes", "with_below", "checkpoints_below",
                  "checkpoints_needs_more_time", "checkpoints_not_recoverable", "checkpoints_unresolved"]

#: Headers of the episode table (after ``group``), by the column of the decomposition they show.
EPISODE_COLUMNS = {"episodes": "episodes", "with_below": "with a checkpoint below τ", "clock_only": "clock-only",
                   "not_recoverable": "not recoverable", "unresolved": "unresolved"}
#: The footnote of the episode table.
EPISODE_NOTE = ("Episodes per class: count of the episodes with a checkpoint below τ, then the share with its "
                "Wilson 95 % interval.")
#: Headers of the checkpoint table (after ``group``), by the column of the decomposition they show.
CHECKPOINT_COLUMNS = {"checkpoints_below": "checkpoints below τ", "checkpoints_needs_more_time": "… need more time",
                      "checkpoints_not_recoverable": "… not recoverable", "checkpoints_unresolved": "… unresolved"}


def episode_class_tables(groups: pd.DataFrame) -> tuple[ReportTable, ReportTable]:
    """The decomposition by group as two page tables, one row per group each.

    Parameters
    ----------
    groups : DataFrame
        Output of :func:`kintsugi_stats.horizon.decomposition_by_group`: per ``grouping`` / ``group`` and
        episode ``category`` (``clock_only``, ``not_recoverable``, ``unresolved``), the episode ``count``
        out of ``with_below``, and the group's ``episodes`` and checkpoint counts.

    Returns
    -------
    episodes : ReportTable
        ``group`` (``"all"``, else ``"<grouping>: <group>"`` with underscores as spaces), the episodes,
        those with a checkpoint below τ, and per class ``"k/n: p % [Wilson 95 %]"`` of the episodes with
        a checkpoint below τ (a dash with a footnote for a group with none).
    checkpoints : ReportTable
        ``group`` and the group's checkpoints below τ, in all and per checkpoint class.

    Raises
    ------
    KeyError
        A column of the decomposition is missing (named).
    """
    require_columns(groups, _GROUP_COLUMNS, "decomposition by group")
    cells = groups.assign(cell=[count_share(c, n) for c, n in zip(groups["count"], groups["with_below"])])
    wide = cells.pivot_table(index=["grouping", "group"], columns="category", values="cell", aggfunc="first",
                             sort=False, dropna=False)
    counts = groups.groupby(["grouping", "group"], sort=False)[
        ["episodes", "with_below", *CHECKPOINT_COLUMNS]].first()
    shown = counts.join(wide[["clock_only", "not_recoverable", "unresolved"]]).reset_index()
    labels = [g if grouping == "all" else f"{grouping.replace('_', ' ')}: {g}"
              for grouping, g in zip(shown.pop("grouping"), shown.pop("group"))]
    shown.insert(0, "group", labels)
    episodes = table(shown[["group", *EPISODE_COLUMNS]].rename(columns=EPISODE_COLUMNS),
                     missing="no episode of this group has a checkpoint below τ",
                     notes=[EPISODE_NOTE])
    checkpoints = table(shown[["group", *CHECKPOINT_COLUMNS]].rename(columns=CHECKPOINT_COLUMNS))
    return episodes, checkpoints


def starts_in_episodes(starts: pd.DataFrame | None, episode_ids: Iterable, absent: str = "no recovery starts") -> str:
    """How many recovery starts lie in the given episodes, in all and per variant: ``"7 of 120 (V2 3, V3 4)"``.

    Parameters
    ----------
    starts : DataFrame or None
        Recovery starts (``recovery_starts`` spec), with ``source_episode_id`` and ``variant``; ``None``
        when the table is absent.
    episode_ids : iterable
        Source episode ids (``source_episode_id`` values).
    absent : str
        What to say when ``starts`` is None.

    Returns
    -------
    str
        Variants in sorted order; ``"0 of 120 (none)"`` when no start lies in the episodes.

    Raises
    ------
    KeyError
        ``source_episode_id`` or ``variant`` is missing (named).
    """
    if starts is None:
        return absent
    require_columns(starts, ["source_episode_id", "variant"], "recovery starts")
    moved = starts[starts["source_episode_id"].isin(set(episode_ids))]
    per_variant = moved.groupby("variant").size()
    return f"{len(moved)} of {len(starts)} ({', '.join(f'{v} {n}' for v, n in per_variant.items()) or 'none'})"
