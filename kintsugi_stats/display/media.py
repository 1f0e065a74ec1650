"""Rollout clips and frame sheets on a report page: the shipped files of ``data/media/``, embedded at build time.

The files are rendered once, with the simulator, by ``kintsugi report media`` (``kintsugi_sim.policy.media``)
and shipped with their manifest ``data/media/manifest.json``; a page only reads them, so every page still
builds offline from the core install (no MuJoCo, no torch, no video library: standard library only).

* a clip (MP4, H.264) becomes ``<video controls loop muted playsinline>`` whose source is a base64
  ``data:video/mp4`` URI; a frame sheet (PNG) an ``<img>`` with a ``data:image/png`` URI, shown at its own
  pixel width;
* before a file is embedded its size and SHA-256 are checked against the manifest, and every embedded
  element carries ``data-kintsugi-media`` (the item ID) and ``data-sha256`` so a test can check the page;
* each page states a media budget (:class:`MediaPage`): the base64 text of every item the manifest lists
  for the page must fit in it (checked before anything is shown), and the page's own size must fit in its
  page budget (stated here, checked on the built page by ``tests/test_report_media.py``).

A data folder without ``media/manifest.json`` (a fixture, a partial checkout) shows one note instead of
the clips; a manifest that names a missing or altered file stops the build with the file named.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
from dataclasses import dataclass, field
from pathlib import Path

from kintsugi_stats.layout import DataLayout

__all__ = ["MANIFEST_NAME", "MANIFEST_SCHEMA", "MEDIA_DIR", "MEDIA_KINDS", "MediaBudgetError", "MediaItem",
           "MediaPage", "encoded_size", "read_media_manifest"]

MEDIA_DIR = DataLayout(Path()).media.name
"""Folder of the data folder that holds the shipped clips, frame sheets and the manifest."""

MANIFEST_NAME = DataLayout(Path()).media_manifest.name
"""File name of the manifest inside :data:`MEDIA_DIR`."""

MANIFEST_SCHEMA = "kintsugi-media/1"
"""Value of the manifest's ``schema`` field."""

MEDIA_KINDS = {"video": ("video/mp4", ".mp4"), "image": ("image/png", ".png")}
"""``media`` field → (MIME type, file suffix)."""

_REQUIRED = ("id", "page", "media", "file", "title", "bytes", "sha256", "width", "height")
_MB = 1_000_000


class MediaBudgetError(ValueError):
    """The media a page embeds do not fit in the budget the page states."""


@dataclass(frozen=True)
class MediaItem:
    """One shipped clip or image as the manifest describes it.

    Attributes
    ----------
    item_id, page, media, file, title : str
        ID, report page number (``"09"``), ``"video"`` or ``"image"``, file name inside ``media/``, and
        what it shows (one sentence).
    size_bytes : int
        File size (bytes).
    sha256 : str
        Hex digest of the file.
    width, height : int
        Pixel size of the frames.
    outcome : dict or None
        ``success``, ``termination``, ``failure_mode``, ``steps`` of the rollout shown (None for images).
    record : dict
        The whole manifest entry (policy, start, seeds, command, …).
    """

    item_id: str
    page: str
    media: str
    file: str
    title: str
    size_bytes: int
    sha256: str
    width: int
    height: int
    outcome: dict | None = None
    record: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def mime(self) -> str:
        return MEDIA_KINDS[self.media][0]


def encoded_size(size_bytes: int) -> int:
    """Length (characters = bytes of the page) of the base64 text of ``size_bytes`` bytes."""
    return 4 * ((int(size_bytes) + 2) // 3)


def read_media_manifest(data_dir: str | Path) -> list[MediaItem] | None:
    """The items of ``data_dir/media/manifest.json``, or None when the data folder has no manifest.

    Raises
    ------
    ValueError
        Malformed JSON, another schema, an entry without a required field, an unknown ``media`` kind, a file
        name with a folder part or the wrong suffix, or a duplicate ID (the entry and field named).
    """
    path = DataLayout(Path(data_dir)).media_manifest
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: malformed JSON ({err.msg}, line {err.lineno})") from None
    if not isinstance(manifest, dict) or manifest.get("schema") != MANIFEST_SCHEMA:
        found = manifest.get("schema") if isinstance(manifest, dict) else type(manifest).__name__
        raise ValueError(f"{path}: field 'schema' is {found!r}, expected {MANIFEST_SCHEMA!r}")
    items, seen = [], set()
    for k, entry in enumerate(manifest.get("items") or []):
        where = f"{path}: items[{k}]"
        missing = [name for name in _REQUIRED if name not in entry]
        if missing:
            raise ValueError(f"{where} has no field(s) {missing}")
        if entry["media"] not in MEDIA_KINDS:
            raise ValueError(f"{where}: field 'media' is {entry['media']!r}, expected one of {sorted(MEDIA_KINDS)}")
        name = str(entry["file"])
        if Path(name).name != name or not name.endswith(MEDIA_KINDS[entry["media"]][1]):
            raise ValueError(f"{where}: field 'file' is {name!r}: expected a plain file name ending in "
                             f"{MEDIA_KINDS[entry['media']][1]}")
        if entry["id"] in seen:
            raise ValueError(f"{where}: duplicate id {entry['id']!r}")
        seen.add(entry["id"])
        items.append(MediaItem(item_id=str(entry["id"]), page=str(entry["page"]), media=str(entry["media"]),
                               file=name, title=str(entry["title"]), size_bytes=int(entry["bytes"]),
                               sha256=str(entry["sha256"]), width=int(entry["width"]), height=int(entry["height"]),
                               outcome=entry.get("outcome"), record=dict(entry)))
    return items


def _mb(size_bytes: int) -> str:
    return f"{size_bytes / _MB:.2f} MB"


def _budget_text(budget_bytes: int) -> str:
    return f"{budget_bytes / _MB:g} MB"


class _Html:
    """An HTML display object (what ``IPython.display.HTML`` is to the notebook, without importing IPython)."""

    def __init__(self, text: str) -> None:
        self.text = text

    def _repr_html_(self) -> str:
        return self.text

    def __repr__(self) -> str:  # the text/plain fallback a notebook also stores
        return "<kintsugi media>"


class MediaPage:
    """The shipped media of one report page, within the media budget the page states.

    Parameters
    ----------
    data_dir : path-like
        The data folder (``KINTSUGI_DATA_DIR``).
    page : str
        Report page number as the manifest writes it (``"02"``, ``"09"``, …).
    media_budget_mb : float
        Most base64 text (MB = 10⁶ bytes) the page's media may add to it: every item of the page counts,
        whether or not it is shown.
    page_budget_mb : float
        Most bytes of the whole built page (stated here; checked on the built page by the tests).

    Raises
    ------
    MediaBudgetError
        The page's items do not fit in ``media_budget_mb``.
    ValueError
        A malformed manifest (:func:`read_media_manifest`) or a budget that is not positive.
    """

    def __init__(self, data_dir: str | Path, page: str, *, media_budget_mb: float, page_budget_mb: float) -> None:
        if not media_budget_mb > 0 or not page_budget_mb > 0:
            raise ValueError(f"budgets must be > 0 MB, got media {media_budget_mb}, page {page_budget_mb}")
        self.data_dir = Path(data_dir)
        self.page = str(page)
        self.media_budget_bytes = int(round(media_budget_mb * _MB))
        self.page_budget_bytes = int(round(page_budget_mb * _MB))
        items = read_media_manifest(self.data_dir)
        self.available = items is not None
        self.items = {item.item_id: item for item in (items or []) if item.page == self.page}
        self.planned_bytes = sum(encoded_size(item.size_bytes) for item in self.items.values())
        if self.planned_bytes > self.media_budget_bytes:
            raise MediaBudgetError(f"page {self.page}: its {len(self.items)} media items take "
                                   f"{_mb(self.planned_bytes)} of base64, over its stated media budget of "
                                   f"{_budget_text(self.media_budget_bytes)}")
        self.embedded: list[str] = []

    def item(self, item_id: str) -> MediaItem:
        """The manifest item ``item_id`` of this page (``KeyError`` naming the page's items otherwise)."""
        if item_id not in self.items:
            raise KeyError(f"page {self.page} has no media item {item_id!r}; its items: {sorted(self.items)}")
        return self.items[item_id]

    def ids(self, prefix: str = "", media: str | None = None) -> list[str]:
        """IDs of this page's items that start with ``prefix`` (and are of kind ``media``), manifest order."""
        return [i for i, item in self.items.items()
                if i.startswith(prefix) and (media is None or item.media == media)]

    def _payload(self, item: MediaItem) -> str:
        path = self.data_dir / MEDIA_DIR / item.file
        if not path.is_file():
            raise FileNotFoundError(f"{path}: named by media/{MANIFEST_NAME} (item {item.item_id!r}) but absent")
        data = path.read_bytes()
        if len(data) != item.size_bytes or hashlib.sha256(data).hexdigest() != item.sha256:
            raise ValueError(f"{path}: {len(data)} bytes with sha256 {hashlib.sha256(data).hexdigest()[:12]}…, "
                             f"but media/{MANIFEST_NAME} records {item.size_bytes} bytes, sha256 "
                             f"{item.sha256[:12]}… (item {item.item_id!r}): regenerate the manifest with the file")
        self.embedded.append(item.item_id)
        return base64.b64encode(data).decode("ascii")

    def caption(self, item: MediaItem) -> str:
        """``title`` plus, for a rollout, its outcome (``success after N steps`` / ``<mode> after N steps``)."""
        text = item.title
        outcome = item.outcome
        if outcome:
            ended = "success" if outcome.get("success") else (outcome.get("failure_mode") or outcome.get("termination"))
            text += f" — {ended}, {int(outcome['steps'])} steps"
        return text

    def _video(self, item: MediaItem, scale: float, caption: str | None) -> str:
        width, height = int(round(item.width * scale)), int(round(item.height * scale))
        payload = self._payload(item)
        text = html.escape(self.caption(item) if caption is None else caption)
        return (f'<figure class="kintsugi-clip" style="margin: 0; width: {width}px">'
                f'<video controls loop muted playsinline preload="metadata" width="{width}" height="{height}" '
                f'style="display: block; background: #181818; image-rendering: pixelated" '
                f'data-kintsugi-media="{html.escape(item.item_id)}" data-sha256="{item.sha256}">'
                f'<source type="{item.mime}" src="data:{item.mime};base64,{payload}"></video>'
                f'<figcaption style="font-size: 13px; line-height: 1.35; margin-top: 4px">{text}</figcaption></figure>')

    def _image(self, item: MediaItem, caption: str | None) -> str:
        payload = self._payload(item)
        text = html.escape(item.title if caption is None else caption)
        return (f'<figure class="kintsugi-frames" style="margin: 0 0 12px 0">'
                f'<img alt="{html.escape(item.title)}" width="{item.width}" height="{item.height}" '
                f'data-kintsugi-media="{html.escape(item.item_id)}" data-sha256="{item.sha256}" '
                f'src="data:{item.mime};base64,{payload}">'
                f'<figcaption style="font-size: 13px; line-height: 1.35">{text}</figcaption></figure>')

    def gallery(self, item_ids, *, scale: float = 2.0, captions: dict | None = None):
        """Clips (and images) side by side, wrapping to the page width; an HTML display object.

        Parameters
        ----------
        item_ids : sequence of str
            Items of this page, in display order.
        scale : float
            Display size of a clip relative to its pixels (2.0: a 192 × 112 clip shows 384 × 224; the
            recorded 96² views stay the pixels the policy saw).
        captions : dict, optional
            ``item_id → caption`` replacing :meth:`caption`.
        """
        captions = captions or {}
        parts = []
        for item_id in item_ids:
            item = self.item(item_id)
            parts.append(self._video(item, scale, captions.get(item_id)) if item.media == "video"
                         else self._image(item, captions.get(item_id)))
        return _Html('<div class="kintsugi-media" style="display: flex; flex-wrap: wrap; gap: 14px 18px; '
                     f'align-items: flex-start">{"".join(parts)}</div>')

    def image(self, item_id: str, caption: str | None = None):
        """One image at its own pixel size with its caption; an HTML display object."""
        return _Html(self._image(self.item(item_id), caption))

    def budget_note(self):
        """The page's stated budgets and what its media take; an HTML display object (with the budgets as
        ``data-`` attributes for the page test), or a note that the data folder has no media."""
        if not self.available:
            return _Html(f'<p class="kintsugi-media-budget" data-page="{self.page}" data-media-items="0">'
                         f"This data folder has no <code>{MEDIA_DIR}/{MANIFEST_NAME}</code>: no rollout clips "
                         "are shown (the shipped data folder has them; <code>kintsugi report media</code> "
                         "renders them).</p>")
        videos = sum(item.media == "video" for item in self.items.values())
        images = len(self.items) - videos
        kinds = " and ".join(f"{n} {word}{'' if n == 1 else 's'}" for n, word in ((videos, "clip"), (images, "image"))
                             if n) or "no media items"
        return _Html(
            f'<p class="kintsugi-media-budget" data-page="{self.page}" data-media-items="{len(self.items)}" '
            f'data-media-budget-bytes="{self.media_budget_bytes}" data-page-budget-bytes="{self.page_budget_bytes}" '
            f'data-media-bytes="{self.planned_bytes}">'
            f"Size budget of this page: page ≤ {_budget_text(self.page_budget_bytes)}, of which media ≤ "
            f"{_budget_text(self.media_budget_bytes)}. Its {kinds} take "
            f"{_mb(self.planned_bytes)} embedded (base64 of {_mb(sum(i.size_bytes for i in self.items.values()))} "
            f"of files in <code>data/{MEDIA_DIR}/</code>, each checked against the SHA-256 in "
            f"<code>{MANIFEST_NAME}</code>).</p>")
