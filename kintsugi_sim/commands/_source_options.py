"""Options and checks shared by the commands that write source rollouts (``sim rollouts``, ``sim corpus``,
``policy rollouts``) or run a saved policy (``policy eval``, ``sim rollouts --policy-checkpoint``).

They live here rather than in one command group so that ``commands.sim`` and ``commands.policy`` do not
import each other.
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import check_output, fail, one_line_errors
from kintsugi_sim.commands._setting_options import checked_settings, setting_default, setting_help, setting_option
from kintsugi_sim.disturbances import DisturbanceSchedule
from kintsugi_sim.rollout_settings import RolloutSettings
from kintsugi_stats.layout import SavedPolicy, SourceTables

__all__ = ["BATCHES", "CHECKPOINT_EVERY", "DISTURBANCE_SEED", "ENVS", "KEEP", "KeepSnapshots", "SEED",
           "SOURCE_TABLE_FILES", "check_source_folder", "checked_image_size", "disturbance_schedule",
           "rollout_settings"]

#: The files ``sim rollouts`` / ``policy rollouts`` / ``sim corpus`` write into their ``--out-dir``.
SOURCE_TABLE_FILES = tuple(path.name for path in SourceTables(Path()).all())


class KeepSnapshots(str, Enum):
    """Which source snapshots a rollout command keeps."""

    failed = "failed"
    all = "all"
    none = "none"


#: The options of :class:`RolloutSettings`, shared by ``sim rollouts`` and ``policy rollouts``.
BATCHES = setting_option(RolloutSettings, "num_batches", "--batches")
ENVS = setting_option(RolloutSettings, "num_envs", "--envs")
SEED = setting_option(RolloutSettings, "campaign_seed", "--seed")
CHECKPOINT_EVERY = setting_option(RolloutSettings, "checkpoint_every")
KEEP = typer.Option(KeepSnapshots(setting_default(RolloutSettings, "keep")), help=setting_help(RolloutSettings, "keep"))
_FLAGS = {"num_batches": "--batches", "num_envs": "--envs", "campaign_seed": "--seed"}
#: Protocol B's disturbance schedule seed (``sim rollouts``, ``policy rollouts``, ``policy eval``).
DISTURBANCE_SEED = setting_option(DisturbanceSchedule, "seed", "--disturbance-seed")


def disturbance_schedule(seed: int) -> DisturbanceSchedule:
    """Protocol B's disturbance schedule of ``--disturbance-seed``; a bad seed is a one-line error naming it."""
    return checked_settings(DisturbanceSchedule, {"seed": "--disturbance-seed"}, seed=seed)


def rollout_settings(batches: int, envs: int, seed: int, checkpoint_every: int, keep: KeepSnapshots
                     ) -> RolloutSettings:
    """The :class:`RolloutSettings` of a rollout command's options; a bad value is a one-line error naming
    its flag."""
    return checked_settings(RolloutSettings, _FLAGS, num_batches=batches, num_envs=envs, campaign_seed=seed,
                            checkpoint_every=checkpoint_every, keep=KeepSnapshots(keep).value)


def check_source_folder(out_dir: Path, force: bool, option: str = "--out-dir") -> None:
    """Refuse an ``--out-dir`` that is a file or already holds source tables (unless ``force``)."""
    if out_dir.exists() and not out_dir.is_dir():
        fail(f"{option}: {out_dir} is a file, expected a folder")
    for name in SOURCE_TABLE_FILES:
        check_output(out_dir / name, option, force)


def checked_image_size(checkpoint: Path, image_size: int | None) -> int:
    """The checkpoint's own input size in pixels (its ``config.json``).

    A ``--image-size`` different from it is refused, naming both sizes; ``None`` takes the checkpoint's.
    """
    from kintsugi_sim.policy.checkpoint import checkpoint_image_size

    with one_line_errors(f"{checkpoint}"):
        trained = checkpoint_image_size(checkpoint)
    if image_size is not None and image_size != trained:
        fail(f"--image-size {image_size} differs from the {trained} px views {checkpoint} was trained on "
             f"({SavedPolicy.CONFIG_NAME} input_features); the policy only sees its training size: "
             "leave --image-size out")
    return trained
