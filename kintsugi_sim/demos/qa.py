"""Quality checks of a demonstration dataset (``kintsugi demos qa``).

Each check returns one :class:`CheckResult`; a failure names the first offending episode and frame.

* ``no_privileged_keys`` — every feature key is in :data:`~kintsugi_sim.demos.features.ALLOWED_KEYS`;
* ``views_distinct`` — the scene and wrist images of a frame differ (not one camera written twice);
* ``views_synchronized`` — per episode both views are present at every frame, frame indices run 0..T−1
  and timestamps are ``frame_index / fps``; no view is frozen (a view identical to its previous frame while
  the other view changed means a dropped or stale camera frame);
* ``ends_at_success`` — ``next.success`` and ``next.done`` are true on the last frame of each episode,
  ``next.done`` nowhere else, and the first success comes exactly ``hold_frames`` frames before the end
  (the manifest's count of hold frames recorded after the first success; 0 when the column is absent);
* ``actions_valid`` — actions and states are finite, actions in [−1, 1];
* ``manifest_consistent`` — the demo manifest lists exactly the dataset's episodes, with matching frame counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_sim.demos.export import load_dataset
from kintsugi_sim.demos.features import ACTION_KEY, ALLOWED_KEYS, DONE_KEY, SCENE_KEY, STATE_KEY, SUCCESS_KEY, WRIST_KEY
from kintsugi_stats.layout import DatasetLayout
from kintsugi_stats.tables import read_table

__all__ = ["CheckResult", "QAReport", "run_qa", "CHECKS"]

CHECKS = ("no_privileged_keys", "views_distinct", "views_synchronized", "ends_at_success", "actions_valid",
          "manifest_consistent")
#: Two images count as the same picture only when every pixel is equal: a rendered view of a moving scene
#: changes some pixels, while a duplicated or stale camera frame is an exact copy.
_CHUNK_FRAMES = 512


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one check: ``passed``, rows examined, and the first failure (episode, frame, detail)."""

    check: str
    passed: bool
    examined: int
    episode: int | None = None
    frame: int | None = None
    detail: str = ""


@dataclass
class QAReport:
    """All checks of one dataset; ``table`` has one row per check."""

    results: list[CheckResult]

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.results)

    @property
    def table(self) -> pd.DataFrame:
        return pd.DataFrame([{"check": r.check, "status": "pass" if r.passed else "FAIL", "examined": r.examined,
                              "episode": r.episode, "frame": r.frame, "detail": r.detail} for r in self.results])

    def failures(self) -> list[str]:
        """One line per failed check naming episode and frame."""
        return [f"{r.check}: episode {r.episode}, frame {r.frame}: {r.detail}" for r in self.results if not r.passed]


def _fail(check: str, examined: int, episode, frame, detail: str) -> CheckResult:
    return CheckResult(check, False, examined, None if episode is None else int(episode),
                       None if frame is None else int(frame), detail)


def run_qa(dataset_root: str | Path, manifest_path: str | Path | None = None) -> QAReport:
    """Run every check on the dataset at ``dataset_root`` against its demo manifest.

    Raises
    ------
    FileNotFoundError, ValueError
        If the folder is not a readable LeRobot dataset or the manifest is not a valid ``demo_manifest``.
    """
    root = Path(dataset_root)
    dataset = load_dataset(root)
    manifest = read_table(manifest_path or DatasetLayout(root).demo_manifest, "demo_manifest")
    features = dict(dataset.meta.features)
    results = [_check_keys(features)]
    columns = [k for k in (ACTION_KEY, STATE_KEY, SUCCESS_KEY, DONE_KEY, "timestamp", "frame_index",
                           "episode_index") if k in features]
    table = dataset.hf_dataset.with_format("numpy", columns=columns)[:]
    distinct, frozen = _check_images(dataset)
    columns_sync = _check_sync_columns(table, float(dataset.fps))
    results += [distinct, columns_sync if not columns_sync.passed else frozen,
                _check_success(table, _hold_frames(manifest)),
                _check_actions(table), _check_manifest(table, manifest)]
    return QAReport(results)


def _check_keys(features: dict) -> CheckResult:
    extra = sorted(set(features) - ALLOWED_KEYS)
    if extra:
        return _fail("no_privileged_keys", len(features), None, None, f"feature keys not allowed: {extra}")
    missing = sorted({SCENE_KEY, WRIST_KEY, STATE_KEY, ACTION_KEY} - set(features))
    if missing:
        return _fail("no_privileged_keys", len(features), None, None, f"required feature keys missing: {missing}")
    return CheckResult("no_privileged_keys", True, len(features))


def _check_images(dataset) -> CheckResult:
    """views_distinct and the frozen-view part of views_synchronized, in one streaming pass over the images."""
    hf = dataset.hf_dataset.with_format("numpy", columns=[SCENE_KEY, WRIST_KEY, "episode_index", "frame_index"])
    n = len(hf)
    distinct: CheckResult | None = None
    frozen: CheckResult | None = None
    prev = None
    for start in range(0, n, _CHUNK_FRAMES):
        chunk = hf[start:start + _CHUNK_FRAMES]
        scene, wrist = chunk[SCENE_KEY].astype(np.int16), chunk[WRIST_KEY].astype(np.int16)
        if scene.shape != wrist.shape:
            return _fail("views_synchronized", n, chunk["episode_index"][0], chunk["frame_index"][0],
                         f"scene images {scene.shape[1:]} and wrist images {wrist.shape[1:]} differ in shape")
        same = np.abs(scene - wrist).max(axis=(1, 2, 3)) == 0
        if distinct is None and same.any():
            k = int(np.argmax(same))
            distinct = _fail("views_distinct", n, chunk["episode_index"][k], chunk["frame_index"][k],
                             "scene and wrist images are identical")
        if prev is not None:
            scene = np.concatenate([prev[0], scene])
            wrist = np.concatenate([prev[1], wrist])
            episode = np.concatenate([prev[2], chunk["episode_index"]])
            frame = np.concatenate([prev[3], chunk["frame_index"]])
        else:
            episode, frame = chunk["episode_index"], chunk["frame_index"]
        if frozen is None and len(scene) > 1:
            same_ep = episode[1:] == episode[:-1]
            scene_still = np.abs(scene[1:] - scene[:-1]).max(axis=(1, 2, 3)) == 0
            wrist_still = np.abs(wrist[1:] - wrist[:-1]).max(axis=(1, 2, 3)) == 0
            stale = same_ep & (scene_still != wrist_still)
            if stale.any():
                k = int(np.argmax(stale)) + 1
                view = "scene" if scene_still[k - 1] else "wrist"
                frozen = _fail("views_synchronized", n, episode[k], frame[k],
                               f"{view} view repeats the previous frame while the other view changed (stale frame)")
            prev = (scene[-1:], wrist[-1:], episode[-1:], frame[-1:])
    return (distinct or CheckResult("views_distinct", True, n),
            frozen or CheckResult("views_synchronized", True, n))


def _check_sync_columns(table: dict, fps: float) -> CheckResult:
    episode, frame, stamp = table["episode_index"], table["frame_index"], table["timestamp"]
    n = len(episode)
    for ep in np.unique(episode):
        rows = np.flatnonzero(episode == ep)
        expected = np.arange(len(rows))
        bad = np.flatnonzero(frame[rows] != expected)
        if bad.size:
            k = rows[bad[0]]
            return _fail("views_synchronized", n, ep, frame[k], f"frame_index {frame[k]} at position {bad[0]}")
        bad = np.flatnonzero(np.abs(stamp[rows] - expected / fps) > 0.5 / fps)
        if bad.size:
            k = rows[bad[0]]
            return _fail("views_synchronized", n, ep, frame[k],
                         f"timestamp {float(stamp[k]):.4f} s, expected {bad[0] / fps:.4f} s at {fps:g} fps")
    return CheckResult("views_synchronized", True, n)


def _hold_frames(manifest: pd.DataFrame) -> dict[int, int]:
    """Hold frames per dataset episode index (empty when the manifest predates hold frames)."""
    if "hold_frames" not in manifest.columns or "dataset_episode_index" not in manifest.columns:
        return {}
    return {int(k): int(v) for k, v in zip(manifest["dataset_episode_index"], manifest["hold_frames"])}


def _check_success(table: dict, hold_frames: dict[int, int]) -> CheckResult:
    episode, frame = table["episode_index"], table["frame_index"]
    success = np.asarray(table[SUCCESS_KEY]).reshape(-1).astype(bool)
    done = np.asarray(table[DONE_KEY]).reshape(-1).astype(bool)
    for ep in np.unique(episode):
        rows = np.flatnonzero(episode == ep)
        last = rows[-1]
        if not success[last]:
            return _fail("ends_at_success", len(episode), ep, frame[last], "last frame is not a success")
        early_done = rows[:-1][done[rows[:-1]]]
        if early_done.size:
            return _fail("ends_at_success", len(episode), ep, frame[early_done[0]],
                         "episode is done before its last frame")
        hold = hold_frames.get(int(ep), 0)
        first_success = rows[np.argmax(success[rows])]
        if first_success != last - hold:
            return _fail("ends_at_success", len(episode), ep, frame[first_success],
                         f"first success {int(last - first_success)} frames before the end, but the manifest "
                         f"lists hold_frames={hold}")
        if not done[last]:
            return _fail("ends_at_success", len(episode), ep, frame[last], "last frame is not marked done")
    return CheckResult("ends_at_success", True, len(episode))


def _check_actions(table: dict) -> CheckResult:
    action, state = np.asarray(table[ACTION_KEY], dtype=np.float64), np.asarray(table[STATE_KEY], dtype=np.float64)
    episode, frame = table["episode_index"], table["frame_index"]
    for name, values, bound in (("action", action, 1.0), ("observation.state", state, None)):
        bad = ~np.all(np.isfinite(values), axis=1)
        if bound is not None:
            bad |= np.any(np.abs(np.nan_to_num(values)) > bound + 1e-6, axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            return _fail("actions_valid", len(episode), episode[k], frame[k],
                         f"{name} {np.round(values[k], 4).tolist()} is not finite"
                         + (" or outside [-1, 1]" if bound is not None else ""))
    return CheckResult("actions_valid", True, len(episode))


def _check_manifest(table: dict, manifest: pd.DataFrame) -> CheckResult:
    if "dataset_episode_index" not in manifest.columns:
        return _fail("manifest_consistent", len(manifest), None, None, "manifest has no dataset_episode_index column")
    episodes, counts = np.unique(table["episode_index"], return_counts=True)
    lengths = dict(zip(episodes.tolist(), counts.tolist()))
    listed = manifest.set_index("dataset_episode_index")["n_frames"].to_dict()
    missing = sorted(set(lengths) - set(listed))
    if missing:
        return _fail("manifest_consistent", len(manifest), missing[0], None, "dataset episode not in the manifest")
    unknown = sorted(set(listed) - set(lengths))
    if unknown:
        return _fail("manifest_consistent", len(manifest), unknown[0], None, "manifest episode not in the dataset")
    for ep, n_frames in sorted(listed.items()):
        if int(n_frames) != lengths[ep]:
            return _fail("manifest_consistent", len(manifest), ep, lengths[ep] - 1,
                         f"manifest n_frames {int(n_frames)} != dataset frames {lengths[ep]}")
    return CheckResult("manifest_consistent", True, len(manifest))
