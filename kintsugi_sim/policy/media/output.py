"""The files a media run writes: which ones (for the overwrite check), each clip with its images, the run."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from kintsugi_sim.policy.media.images import SHEET_FRAMES, frame_sheet, frontier_strip
from kintsugi_sim.policy.media.manifest import manifest_entry, merged_entries, write_manifest
from kintsugi_sim.policy.media.render import render_clip
from kintsugi_sim.policy.media.spec import ClipSpec, Rendered
from kintsugi_sim.policy.video import probe_video, write_mp4
from kintsugi_stats.display.media import MANIFEST_NAME

__all__ = ["media_outputs", "render_media", "write_clip"]


def media_outputs(specs, only=None) -> list[str]:
    """File names (inside the output folder) that rendering ``specs`` (those named by ``only``) writes."""
    names = []
    for spec in _chosen(specs, only):
        names.append(spec.file)
        names += [image.file for image in spec.images]
    return names + [MANIFEST_NAME]


def _chosen(specs, only) -> list[ClipSpec]:
    specs = list(specs)
    if not only:
        return specs
    by_item = {spec.clip_id: spec for spec in specs}
    by_item.update({image.image_id: spec for spec in specs for image in spec.images})
    unknown = [name for name in only if name not in by_item]
    if unknown:
        raise ValueError(f"--only: no clip or image {unknown}; known: {sorted(by_item)}")
    wanted = {by_item[name].clip_id for name in only}
    return [spec for spec in specs if spec.clip_id in wanted]


def write_clip(rendered: Rendered, data: Path, out: Path) -> list[dict]:
    """Write ``rendered``'s MP4 and images into ``out``, the clip decoded again to count its frames.

    Parameters
    ----------
    rendered : Rendered
        The checked rollout.
    data : Path
        The data folder (for the tables' and policy's hashes).
    out : Path
        The output folder.

    Returns
    -------
    list of dict
        The manifest entries of the files written, the clip first.
    """
    spec = rendered.spec
    path = write_mp4(out / spec.file, rendered.frames, fps=spec.fps)
    info = probe_video(path)
    if info.frames != len(rendered.frames):
        raise RuntimeError(f"{path}: decoded {info.frames} frames, wrote {len(rendered.frames)}")
    entries = [manifest_entry(spec, rendered, data, path, "video", spec.clip_id, spec.title, info.frames,
                              spec.fps, info.width, info.height)]
    for image in spec.images:
        if image.layout == "sheet":
            picture, tiles = frame_sheet(rendered, image.title), SHEET_FRAMES
        elif image.layout == "frontier_strip":
            picture, tiles = frontier_strip(rendered, image.title)
        else:
            raise ValueError(f"image {image.image_id!r}: layout {image.layout!r} is not 'sheet' or 'frontier_strip'")
        target = out / image.file
        tmp = target.with_name(target.name + ".tmp")
        picture.save(tmp, format="PNG", optimize=True)
        tmp.replace(target)
        entries.append(manifest_entry(spec, rendered, data, target, "image", image.image_id, image.title,
                                      tiles, None, picture.size[0], picture.size[1]))
    return entries


def render_media(specs, data_dir: str | Path, out_dir: str | Path, *, only=None,
                 log: Callable[[str], None] = print) -> Path:
    """Render ``specs`` (those named by ``only``: clip or image IDs), check each, write files and manifest.

    Entries of an existing ``out_dir/manifest.json`` whose clips were not rendered this time are kept, so
    ``--only`` replaces single items.  Every rollout is checked before any of its files is written, and
    the manifest is rewritten after every clip.

    Returns
    -------
    Path
        The manifest written.
    """
    data, out = Path(data_dir), Path(out_dir)
    chosen = _chosen(specs, only)
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / MANIFEST_NAME
    kept = json.loads(manifest.read_text())["items"] if manifest.is_file() else []
    done: dict[str, list[dict]] = {}
    for spec in chosen:
        started = time.perf_counter()
        rendered = render_clip(spec, data)
        done[spec.clip_id] = write_clip(rendered, data, out)
        # after every clip: a stopped run keeps what it made
        write_manifest(merged_entries(specs, done, kept), manifest)
        sizes = ", ".join(f"{e['file']} {e['bytes'] / 1000:.0f} kB" for e in done[spec.clip_id])
        log(f"{spec.clip_id}: {rendered.outcome['failure_mode'] if not rendered.outcome['success'] else 'success'} "
            f"after {rendered.outcome['steps']} steps, {len(rendered.frames)} frames, checked "
            f"{len(rendered.checked)} fields; {sizes} ({time.perf_counter() - started:.0f} s)")
    return manifest
