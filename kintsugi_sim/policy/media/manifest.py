"""The media manifest (``manifest.json``): one entry per written file, with its spec, outcome and sha256s."""

from __future__ import annotations

import hashlib
import json
import os
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from kintsugi_sim.policy.eval_info import policy_hash
from kintsugi_sim.policy.media.spec import ClipSpec, Rendered
from kintsugi_stats.display.media import MANIFEST_SCHEMA
from kintsugi_stats.layout import DATA_DIR, DataLayout

__all__ = ["manifest_entry", "merged_entries", "specs_from_manifest", "write_manifest"]


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _command(spec: ClipSpec) -> str:
    return (f"MUJOCO_GL=egl kintsugi report media --data {DATA_DIR} --out {DataLayout().media} --only {spec.clip_id} "
            "--force")


def manifest_entry(spec: ClipSpec, rendered: Rendered, data: Path, path: Path, media: str, item_id: str,
                   title: str, frames: int, fps: int | None, width: int, height: int) -> dict:
    """The manifest entry of one written file of ``rendered``.

    Parameters
    ----------
    spec : ClipSpec
        The clip the file shows (or is drawn from).
    rendered : Rendered
        The checked rollout: its outcome, checked fields and record go into the entry.
    data : Path
        The data folder (the table and policy named by ``spec`` are hashed there).
    path : Path
        The file written.
    media : str
        ``"video"`` or ``"image"`` (an image's entry names its clip in ``derived_from``).
    item_id, title : str
        The item's ID and caption.
    frames : int
        Frames of a video; tiles of an image.
    fps : int or None
        Frames per second of a video; None for an image.
    width, height : int
        Size of the video frame or image (pixels).

    Returns
    -------
    dict
        The entry (its key order is the manifest's).
    """
    entry = {"id": item_id, "page": spec.page, "media": media, "file": path.name, "title": title,
             "kind": spec.kind if media == "video" else f"{spec.kind} image", "start_id": spec.start_id,
             "policy": spec.policy, "policy_sha256": None, "table": spec.table,
             "table_sha256": _sha256(data / spec.table),
             "eval_seed": spec.eval_seed if spec.kind == "policy_eval" else None,
             "outcome": rendered.outcome, "checked_against_table": rendered.checked,
             "frames": int(frames), "fps": fps, "width": int(width), "height": int(height),
             "bytes": path.stat().st_size, "sha256": _sha256(path), "command": _command(spec),
             **{k: v for k, v in rendered.record.items() if k != "curve"}}
    if spec.policy:
        entry["policy_sha256"] = policy_hash(data / spec.policy)
    if media == "image":
        entry["derived_from"] = spec.clip_id
    entry["spec"] = spec.to_dict()
    return entry


def write_manifest(entries: list[dict], path: str | Path, extra: dict | None = None) -> Path:
    """``manifest.json``: ``schema``, the software that rendered, and one entry per item (written atomically)."""
    def _version(dist: str):
        try:
            return version(dist)
        except PackageNotFoundError:
            return None

    manifest = {"schema": MANIFEST_SCHEMA, "writer": "kintsugi_sim.policy.media",
                "rendered_with": {"mujoco": _version("mujoco"), "av": _version("av"), "torch": _version("torch"),
                                  "kintsugi": _version("kintsugi"), "mujoco_gl": os.environ.get("MUJOCO_GL")},
                **(extra or {}), "items": entries}
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=False) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def specs_from_manifest(path: str | Path) -> list[ClipSpec]:
    """The clip specs a manifest records (one per clip, in manifest order)."""
    manifest = json.loads(Path(path).read_text(encoding="utf-8"))
    if manifest.get("schema") != MANIFEST_SCHEMA:
        raise ValueError(f"{path}: field 'schema' is {manifest.get('schema')!r}, expected {MANIFEST_SCHEMA!r}")
    return [ClipSpec(**entry["spec"]) for entry in manifest.get("items", []) if entry.get("media") == "video"]


def merged_entries(specs, done: dict[str, list[dict]], kept: list[dict]) -> list[dict]:
    """Manifest entries in ``specs`` order: those rendered now (``done``) or else those ``kept``."""
    entries: list[dict] = []
    for spec in specs:
        if spec.clip_id in done:
            entries += done[spec.clip_id]
        else:
            entries += [e for e in kept if (e.get("derived_from") or e["id"]) == spec.clip_id]
    return entries
