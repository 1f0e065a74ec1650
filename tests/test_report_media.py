"""Rollout media on the report pages: the display helper embeds exactly the shipped files within a stated
budget; the shipped manifest matches its files, its selection rules and the evaluation rows it shows; the
built pages 02, 09, 10 and 11 embed each clip byte for byte within their stated budgets; ``kintsugi report
media`` refuses to overwrite and renders a clip again with the manifest's outcome.

Runs on the core install except the decode check (PyAV) and the render test (MuJoCo, torch, offscreen GL).
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from kintsugi_sim.cli import app
from kintsugi_stats.display.media import (
    MANIFEST_NAME,
    MANIFEST_SCHEMA,
    MediaBudgetError,
    MediaPage,
    encoded_size,
    read_media_manifest,
)

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
MEDIA = DATA / "media"
ANALYSES = REPO / "analyses"
PAGES = {"02": "02_historical_structure", "09": "09_visuomotor_v0", "10": "10_protocol_g",
         "11": "11_downstream_comparison"}
SHIPPED_LIMIT_BYTES = 6_000_000  # all shipped media together
runner = CliRunner()

needs_media = pytest.mark.skipif(not (MEDIA / MANIFEST_NAME).is_file(), reason="no data/media/manifest.json")


def _manifest() -> dict:
    return json.loads((MEDIA / MANIFEST_NAME).read_text())


# -- the display helper on a toy media folder ---------------------------------------------------------------

def _toy(tmp_path: Path, payloads: dict[str, bytes], pages: dict[str, str] | None = None) -> Path:
    data = tmp_path / "data"
    (data / "media").mkdir(parents=True)
    items = []
    for name, payload in payloads.items():
        (data / "media" / name).write_bytes(payload)
        items.append({"id": Path(name).stem, "page": (pages or {}).get(name, "09"),
                      "media": "video" if name.endswith(".mp4") else "image", "file": name,
                      "title": f"toy {name}", "bytes": len(payload), "sha256": hashlib.sha256(payload).hexdigest(),
                      "width": 192, "height": 112,
                      "outcome": {"success": False, "termination": "timeout", "failure_mode": "slipped", "steps": 250}})
    (data / "media" / MANIFEST_NAME).write_text(json.dumps({"schema": MANIFEST_SCHEMA, "items": items}))
    return data


def test_encoded_size_is_the_base64_length():
    for n in range(40):
        assert encoded_size(n) == len(base64.b64encode(bytes(n)))  # the standard library's encoder


def test_gallery_embeds_the_file_bytes_with_their_hash(tmp_path):
    clip, sheet = bytes(range(256)) * 3, b"\x89PNG\r\n\x1a\n" + bytes(100)
    data = _toy(tmp_path, {"a.mp4": clip, "s.png": sheet})
    page = MediaPage(data, "09", media_budget_mb=0.01, page_budget_mb=1)
    html = page.gallery(["a"])._repr_html_() + page.image("s")._repr_html_()
    assert "<video controls loop muted playsinline" in html
    uris = re.findall(r'src="data:(video/mp4|image/png);base64,([A-Za-z0-9+/=]+)"', html)
    assert [(mime, base64.b64decode(b64)) for mime, b64 in uris] == [("video/mp4", clip), ("image/png", sheet)]
    assert f'data-sha256="{hashlib.sha256(clip).hexdigest()}"' in html
    assert "slipped, 250 steps" in html  # the outcome in the caption
    assert page.embedded == ["a", "s"]
    note = page.budget_note()._repr_html_()
    assert f'data-media-bytes="{encoded_size(len(clip)) + encoded_size(len(sheet))}"' in note
    assert "page ≤ 1 MB, of which media ≤ 0.01 MB" in note


def test_altered_or_missing_file_and_budget_overrun_are_refused(tmp_path):
    data = _toy(tmp_path, {"a.mp4": b"x" * 3000})
    (data / "media" / "a.mp4").write_bytes(b"y" * 3000)  # same size, other bytes
    with pytest.raises(ValueError, match=r"a\.mp4.*sha256"):
        MediaPage(data, "09", media_budget_mb=1, page_budget_mb=1).gallery(["a"])
    (data / "media" / "a.mp4").unlink()
    with pytest.raises(FileNotFoundError, match="a.mp4"):
        MediaPage(data, "09", media_budget_mb=1, page_budget_mb=1).gallery(["a"])
    with pytest.raises(MediaBudgetError, match="over its stated media budget of 0.001 MB"):
        MediaPage(data, "09", media_budget_mb=0.001, page_budget_mb=1)  # 4000 base64 bytes > 1000
    with pytest.raises(KeyError, match="no media item 'b'"):
        MediaPage(data, "09", media_budget_mb=1, page_budget_mb=1).item("b")
    assert MediaPage(data, "02", media_budget_mb=0.001, page_budget_mb=1).items == {}  # other pages' items


def test_manifest_errors_name_the_field(tmp_path):
    data = _toy(tmp_path, {"a.mp4": b"abc"})
    path = data / "media" / MANIFEST_NAME
    manifest = json.loads(path.read_text())
    for change, needle in ((lambda m: m.update(schema="other/9"), "field 'schema'"),
                           (lambda m: m["items"][0].pop("sha256"), r"no field\(s\) \['sha256'\]"),
                           (lambda m: m["items"][0].update(media="gif"), "field 'media'"),
                           (lambda m: m["items"][0].update(file="../a.mp4"), "field 'file'"),
                           (lambda m: m["items"].append(dict(m["items"][0])), "duplicate id 'a'")):
        broken = json.loads(json.dumps(manifest))
        change(broken)
        path.write_text(json.dumps(broken))
        with pytest.raises(ValueError, match=needle):
            read_media_manifest(data)
    path.unlink()
    page = MediaPage(data, "09", media_budget_mb=1, page_budget_mb=1)
    assert not page.available and page.items == {}
    assert "no rollout clips" in page.budget_note()._repr_html_()


# -- the shipped media ----------------------------------------------------------------------------------------

@needs_media
def test_shipped_files_match_the_manifest_and_stay_small():
    items = read_media_manifest(DATA)
    assert {item.page for item in items} == set(PAGES)
    total = 0
    for item in items:
        payload = (MEDIA / item.file).read_bytes()
        assert (len(payload), hashlib.sha256(payload).hexdigest()) == (item.size_bytes, item.sha256), item.item_id
        total += len(payload)
        assert item.record["command"].endswith(f"--only {item.record.get('derived_from', item.item_id)} --force")
        assert item.record["table_sha256"] == hashlib.sha256((DATA / item.record["table"]).read_bytes()).hexdigest()
    assert total <= SHIPPED_LIMIT_BYTES
    listed = {item.file for item in items} | {MANIFEST_NAME}
    assert {p.name for p in MEDIA.iterdir()} == listed  # no stray file in data/media/
    assert sum(item.media == "video" for item in items) >= 4


@needs_media
def test_each_clip_shows_the_outcome_of_its_row_in_the_shipped_table():
    """The outcome in the manifest is the row of the table the clip names (read here, independently)."""
    for item in read_media_manifest(DATA):
        if item.media != "video":
            continue
        r, outcome = item.record, item.outcome
        table = pd.read_parquet(DATA / r["table"])
        if r["kind"] == "policy_eval":
            row = table[(table["start_id"] == r["start_id"]) & (table["attempt_index"] == 0)]
            assert len(row) == 1, item.item_id
            row = row.iloc[0]
            assert (bool(row["success"]), int(row["steps"]), row["termination"], row["failure_mode"]) == (
                outcome["success"], outcome["steps"], outcome["termination"], outcome["failure_mode"]), item.item_id
            assert int(row["eval_seed"]) == r["attempt_seed"] and row["condition_id"] == r["condition_id"]
            policy = DATA / r["policy"] / "pretrained_model"
            digest = hashlib.sha256()
            for name in ("config.json", "model.safetensors"):  # the policy hash of eval_info.json
                digest.update(name.encode() + b"\0" + (policy / name).read_bytes())
            assert digest.hexdigest() == r["policy_sha256"], item.item_id
        elif r["kind"] == "continuation":
            row = table[(table["state_id"] == r["start_id"]) & (table["trial_index"] == r["trial_index"])].iloc[0]
            assert (bool(row["success"]), row["termination"], int(row["policy_steps"]), int(row["branch_seed"])) == (
                outcome["success"], outcome["termination"], outcome["steps"], r["branch_seed"]), item.item_id
        else:
            row = table[table["episode_id"] == r["start_id"]].iloc[0]
            assert (bool(row["success"]), row["termination"], int(row["length_steps"])) == (
                outcome["success"], outcome["termination"], outcome["steps"])
            snapshots = pd.read_parquet(DATA / r["spec"]["states"], columns=["episode_id"])
            assert item.record["frames"] == int((snapshots["episode_id"] == r["start_id"]).sum())


@needs_media
def test_shipped_choice_follows_the_selection_rules():
    from kintsugi_sim.policy.media import select_clips, specs_from_manifest

    shipped = [s.to_dict() for s in specs_from_manifest(MEDIA / MANIFEST_NAME)]
    assert [s.to_dict() for s in select_clips(DATA)] == shipped


@needs_media
def test_shipped_clips_decode_to_the_manifest_frames():
    av = pytest.importorskip("av")
    for item in read_media_manifest(DATA):
        if item.media != "video":
            continue
        with av.open(str(MEDIA / item.file)) as container:
            stream = container.streams.video[0]
            frames = sum(1 for _ in container.decode(stream))
            assert (frames, stream.codec_context.width, stream.codec_context.height, stream.codec_context.name) == (
                item.record["frames"], item.width, item.height, "h264"), item.item_id
            assert float(stream.average_rate) == item.record["fps"]


# -- the built pages --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def built_pages(tmp_path_factory):
    from kintsugi_stats.reporting import build_reports

    out = tmp_path_factory.mktemp("media_pages")
    result = build_reports(DATA, out, ANALYSES, only=list(PAGES), jobs=2)
    assert {p.notebook.name for p in result.pages if p.status == "built"} >= set(PAGES.values())
    return out


def _embedded(page: str) -> list[tuple[str, str, bytes]]:
    """(item id, data-sha256, decoded bytes) of every embedded media element of a page."""
    found = []
    for tag in re.findall(r"<(?:video|img)\b[^>]*data-kintsugi-media=[^>]*>(?:<source [^>]*>)?", page):
        item = re.search(r'data-kintsugi-media="([^"]+)"', tag).group(1)
        sha = re.search(r'data-sha256="([0-9a-f]{64})"', tag).group(1)
        b64 = re.search(r'src="data:[a-z/0-9]+;base64,([A-Za-z0-9+/=]+)"', tag).group(1)
        found.append((item, sha, base64.b64decode(b64)))
    return found


@needs_media
@pytest.mark.slow
def test_built_pages_embed_the_shipped_files_within_their_stated_budgets(built_pages):
    items = {item.item_id: item for item in read_media_manifest(DATA)}
    with_video = 0
    for number, name in PAGES.items():
        path = built_pages / f"{name}.html"
        page = path.read_text(encoding="utf-8")
        budget = re.search(r'<p class="kintsugi-media-budget"[^>]*>', page).group(0)
        media_budget = int(re.search(r'data-media-budget-bytes="(\d+)"', budget).group(1))
        page_budget = int(re.search(r'data-page-budget-bytes="(\d+)"', budget).group(1))
        # the budget the page's own text states is the one it checks
        stated = re.findall(r"page ≤ ([0-9.]+) MB, of which media ≤ ([0-9.]+) MB", re.sub(r"\s+", " ", page))
        assert len(stated) >= 2, name  # in the section's prose and in the note the code writes
        assert {(float(p), float(m)) for p, m in stated} == {(page_budget / 1e6, media_budget / 1e6)}, name
        assert path.stat().st_size <= page_budget, (name, path.stat().st_size)
        embedded = _embedded(page)
        assert sorted(i for i, _, _ in embedded) == sorted(i for i, it in items.items() if it.page == number), name
        assert sum(encoded_size(len(payload)) for _, _, payload in embedded) <= media_budget, name
        for item_id, sha, payload in embedded:
            shipped = (MEDIA / items[item_id].file).read_bytes()
            assert payload == shipped and sha == items[item_id].sha256 == hashlib.sha256(shipped).hexdigest()
        assert not re.findall(r'<(?:video|img|source)\b[^>]*\bsrc="(?!data:)', page), name  # nothing fetched
        videos = re.findall(r"<video\b[^>]*>", page)
        # the page builder rewrites the tag (attributes sorted, controls=""), so look for each attribute
        assert all(re.search(rf"\b{a}\b", tag) for tag in videos for a in ("controls", "loop", "muted", "playsinline"))
        with_video += bool(videos)
    assert with_video >= 4


# -- the command ------------------------------------------------------------------------------------------------

@needs_media
def test_media_command_refuses_to_overwrite_without_force(tmp_path, monkeypatch):
    monkeypatch.setattr("kintsugi_sim.commands.report.require_extra", lambda *a, **k: None)
    out = tmp_path / "media"
    out.mkdir()
    target = out / "p02-continuation-frontier.mp4"
    target.write_bytes(b"old")
    result = runner.invoke(app, ["report", "media", "--data", str(DATA), "--out", str(out),
                                 "--only", "p02-continuation-frontier"])
    assert result.exit_code == 2, result.output
    assert "already exists; pass --force" in result.output and str(target) in result.output
    assert target.read_bytes() == b"old" and sorted(p.name for p in out.iterdir()) == [target.name]
    result = runner.invoke(app, ["report", "media", "--data", str(DATA), "--out", str(tmp_path / "x"),
                                 "--only", "nope"])
    assert result.exit_code == 2 and "--only: no clip or image ['nope']" in result.output
    assert "--out" in runner.invoke(app, ["report", "media", "--data", str(DATA)]).output  # --out has no default


@needs_media
@pytest.mark.slow
@pytest.mark.render
def test_a_clip_renders_again_with_the_manifest_outcome(tmp_path):
    """The cheapest clip (a ~100-step scripted continuation) rendered again from the manifest."""
    pytest.importorskip("mujoco")
    av = pytest.importorskip("av")
    import numpy as np

    clip = "p02-continuation-frontier"
    result = runner.invoke(app, ["report", "media", "--data", str(DATA), "--out", str(tmp_path), "--only", clip])
    assert result.exit_code == 0, result.output
    shipped = {e["id"]: e for e in _manifest()["items"]}[clip]
    again = json.loads((tmp_path / MANIFEST_NAME).read_text())["items"]
    assert [e["id"] for e in again] == [clip]
    for key in ("outcome", "frames", "width", "height", "start_id", "branch_seed", "expert_id"):
        assert again[0][key] == shipped[key], key

    def frames(path):
        with av.open(str(path)) as container:
            return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)]).astype(int)

    # same states and views; only the renderer (Mesa build) could differ across machines
    assert np.abs(frames(tmp_path / shipped["file"]) - frames(MEDIA / shipped["file"])).mean() < 2.0


# -- kintsugi demos qa: a summary a reader can scan -------------------------------------------------------------

def test_demos_qa_prints_an_aligned_summary_with_units():
    pytest.importorskip("lerobot")
    example = DATA / "vla" / "example_demos"
    if not example.is_dir():
        pytest.skip("no data/vla/example_demos")
    result = runner.invoke(app, ["demos", "qa", str(example)])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    info = json.loads((example / "meta" / "info.json").read_text())
    frames = next(line for line in lines if line.startswith("frames "))
    assert f"{info['total_frames']} at {info['fps']} fps = {info['total_frames'] / info['fps']:.1f} s" in frames
    table = lines[lines.index(next(line for line in lines if line.startswith("check "))):]
    rows = [line for line in table[1:] if line.split()[:1] and line.split()[0] in (
        "no_privileged_keys", "views_distinct", "views_synchronized", "ends_at_success", "actions_valid",
        "manifest_consistent")]
    assert len(rows) == 6
    # the counts share one right edge and each names its unit; no pandas None / NaN cells
    edges = {re.search(r"\d+(?=  [a-z])", row).end() for row in rows}
    assert len(edges) == 1
    assert re.search(r"\b3  episodes\b", rows[-1]) and re.search(rf"\b{info['total_frames']}  frames\b", rows[1])
    assert "None" not in result.output and "NaN" not in result.output
    assert lines[-1] == "all 6 checks passed"
