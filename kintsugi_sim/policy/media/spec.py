"""What a rollout clip is: the spec of one clip and its images, and a rollout once rendered.

Every path in a spec is relative to the data folder; a spec is what ``data/media/manifest.json`` records
for its clip (``spec``), so the same clip can be rendered again from the manifest.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["KINDS", "ClipSpec", "ImageSpec", "Rendered"]

KINDS = ("policy_eval", "source_checkpoints", "continuation")


@dataclass(frozen=True)
class ImageSpec:
    """An image drawn from a rollout's frames: ``layout`` ``"sheet"`` (frame sheet) or ``"frontier_strip"``."""

    image_id: str
    file: str
    layout: str
    title: str


@dataclass(frozen=True)
class ClipSpec:
    """What to render for one clip; every path is relative to the data folder.

    Attributes
    ----------
    clip_id, page, kind, title : str
        ID (file stem), report page (``"09"``), one of :data:`KINDS`, what the clip shows.
    table : str
        The shipped table whose row the rollout must reproduce (eval outcomes, source episodes or branch
        outcomes).
    start_id : str
        ``start_id`` of the eval row, ``episode_id`` of the source episode, or ``state_id`` of the branched
        checkpoint.
    policy : str or None
        Policy folder (``policy_eval``); None otherwise (a continuation runs the campaign's expert; a source
        episode's policy is named by its row).
    states : str or None
        Table with the snapshot bytes (frozen states, corpus checkpoints); None for nominal starts.
    eval_seed : int
        The evaluation's ``--eval-seed`` (``policy_eval``; attempt seeds derive from it).
    disturbance_seed : int or None
        Protocol B's disturbance schedule seed for a disturbed track / source rollout, else None.
    trial_index : int
        Branch trial (``continuation``).
    campaigns : str or None
        Campaign record with the continuation clock (``continuation``).
    branch : str or None
        Branch outcomes of the source episode's checkpoints, for the p̂ in its banner and frontier strip
        (``source_checkpoints``).
    compare_failure_mode : bool
        Whether a ``policy_eval`` rerun's failure mode must equal the row's.  False for tables labelled by an
        earlier failure-mode rule (the Protocol A evaluations: a distance rule, since replaced by finger–cube
        contacts); the clip then shows the row's label and the manifest keeps the rerun's beside it.
    image_size : int
        Render size of both views (pixels) where no policy sets it (source checkpoints, continuations).
    fps : int
        Frames per second of the clip (50: one frame per control step; 5 for checkpoints 10 steps apart).
    images : tuple of ImageSpec
        Images drawn from this rollout's frames.
    """

    clip_id: str
    page: str
    kind: str
    title: str
    table: str
    start_id: str
    policy: str | None = None
    states: str | None = None
    eval_seed: int = 0
    disturbance_seed: int | None = None
    trial_index: int = 0
    campaigns: str | None = None
    branch: str | None = None
    compare_failure_mode: bool = True
    image_size: int = 96
    fps: int = 50
    images: tuple[ImageSpec, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"clip {self.clip_id!r}: kind {self.kind!r} is not one of {KINDS}")
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", self.clip_id):
            raise ValueError(f"clip id {self.clip_id!r}: use letters, digits, '.', '_' and '-' only")
        if self.kind == "policy_eval" and not self.policy:
            raise ValueError(f"clip {self.clip_id!r}: a policy_eval clip needs a policy folder")
        object.__setattr__(self, "images", tuple(i if isinstance(i, ImageSpec) else ImageSpec(**i)
                                                 for i in self.images))

    @property
    def file(self) -> str:
        return f"{self.clip_id}.mp4"

    def to_dict(self) -> dict:
        out = asdict(self)
        out["images"] = [asdict(i) for i in self.images]
        return out


@dataclass
class Rendered:
    """A rendered rollout: composed frames, raw views and clocks, the reproduced outcome and what was checked."""

    spec: ClipSpec
    frames: list
    scene: np.ndarray
    wrist: np.ndarray
    clock: np.ndarray
    outcome: dict
    checked: list[str]
    record: dict = field(default_factory=dict)

