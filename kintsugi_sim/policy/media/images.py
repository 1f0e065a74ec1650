"""Images drawn from a rendered rollout: a frame sheet and a source episode's frontier strip (PIL)."""

from __future__ import annotations

import numpy as np

from kintsugi_sim.policy.media.spec import Rendered
from kintsugi_stats.curves import summarize_curves
from kintsugi_stats.protocol import TAU

__all__ = ["SHEET_COLUMNS", "SHEET_FRAMES", "STRIP_AFTER", "STRIP_BEFORE", "frame_sheet", "frontier_strip"]

SHEET_FRAMES = 8
"""Moments of a rollout on a frame sheet (first and last included, evenly spaced in between)."""
SHEET_COLUMNS = 4
STRIP_BEFORE, STRIP_AFTER = 3, 1
"""Checkpoints of a frontier strip before and after the frontier checkpoint."""
_LABEL_PX = 14
_TITLE_PX = 18
_TEXT_RGB = (235, 235, 235)
_BACKGROUND_RGB = (24, 24, 24)
_GOOD_RGB, _BAD_RGB = (60, 200, 90), (235, 70, 60)


def _font(size: int = 11):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _tile(scene: np.ndarray, wrist: np.ndarray, label: str, colour=_TEXT_RGB):
    """``scene | wrist`` above a label band; (H + 14, 2 W, 3) uint8."""
    from PIL import Image, ImageDraw

    h, w = scene.shape[:2]
    canvas = Image.new("RGB", (2 * w, h + _LABEL_PX), _BACKGROUND_RGB)
    canvas.paste(Image.fromarray(scene), (0, 0))
    canvas.paste(Image.fromarray(wrist), (w, 0))
    ImageDraw.Draw(canvas).text((3, h + 1), label, fill=colour, font=_font(10))
    return canvas


def _sheet(tiles: list, columns: int, title: str):
    from PIL import Image, ImageDraw

    tw, th = tiles[0].size
    rows = -(-len(tiles) // columns)
    gap = 4
    width = columns * tw + (columns - 1) * gap
    canvas = Image.new("RGB", (width, _TITLE_PX + rows * th + (rows - 1) * gap), _BACKGROUND_RGB)
    ImageDraw.Draw(canvas).text((3, 3), title, fill=_TEXT_RGB, font=_font(11))
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        canvas.paste(tile, (c * (tw + gap), _TITLE_PX + r * (th + gap)))
    return canvas


def frame_sheet(rendered: Rendered, title: str, frames: int = SHEET_FRAMES, columns: int = SHEET_COLUMNS):
    """PIL image: ``frames`` moments of the rollout (first and last included), ``columns`` per row."""
    picks = np.unique(np.linspace(0, len(rendered.clock) - 1, frames).round().astype(int))
    last = len(rendered.clock) - 1
    tiles = []
    for k in picks:
        label = f"step {int(rendered.clock[k])}"
        colour = _TEXT_RGB
        if k == last:
            label += f": {rendered.outcome['failure_mode'] if not rendered.outcome['success'] else 'success'}"
            colour = _GOOD_RGB if rendered.outcome["success"] else _BAD_RGB
        tiles.append(_tile(rendered.scene[k], rendered.wrist[k], label, colour))
    return _sheet(tiles, columns, title)


def frontier_strip(rendered: Rendered, title: str, tau: float = TAU):
    """(PIL image, tiles): the source episode's checkpoints around its terminal frontier, each with its p̂."""
    curve = rendered.record.get("curve")
    if curve is None or curve.empty:
        raise ValueError(f"clip {rendered.spec.clip_id}: a frontier strip needs the episode's branch outcomes")
    summary = summarize_curves(curve, tau=tau).iloc[0]
    if summary["frontier_status"] != "localized":
        raise ValueError(f"clip {rendered.spec.clip_id}: {rendered.spec.start_id} has no localized frontier at "
                         f"τ = {tau}")
    f = int(summary["frontier_index"])
    lo, hi = max(0, f - STRIP_BEFORE), min(len(curve) - 1, f + STRIP_AFTER)
    tiles = []
    for k in range(lo, hi + 1):
        step, p = int(curve.loc[k, "checkpoint_step"]), float(curve.loc[k, "p_hat"])
        at = np.flatnonzero(rendered.clock == step)
        if at.size == 0:
            raise ValueError(f"clip {rendered.spec.clip_id}: no recorded frame at checkpoint step {step}")
        counts = f"{int(curve.loc[k, 'successes'])}/{int(curve.loc[k, 'trials'])}"
        mark = " (frontier)" if k == f else ""
        tiles.append(_tile(rendered.scene[at[0]], rendered.wrist[at[0]], f"step {step}: p_rec {p:.2f} ({counts}){mark}",
                           _GOOD_RGB if p >= tau else _BAD_RGB))
    return _sheet(tiles, len(tiles), title), len(tiles)
