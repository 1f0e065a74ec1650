"""Recovery demonstrations from selected start states (paper Sec. III-D).

For every start of one variant's ``recovery_starts`` table (:mod:`kintsugi_sim.recovery.select`):

1. restore its snapshot into a one-slot environment of its condition (verified restore); a **V1** start is
   then perturbed once — the cube moved by a seeded XY / yaw offset and put at rest on the table with
   :func:`kintsugi_sim.protocol_g.perturb.perturb_cube` (generator seeded by the start's
   ``perturbation_seed``), so every attempt of the start begins in the same perturbed state;
2. run the privileged expert (the PPO teacher by default) for at most ``min(horizon, remaining native
   budget)`` policy steps, rendering scene + wrist and reading the 8-D VLA state at every control step.
   *Clean labels* as ``kintsugi demos record``: the executed action carries the expert's continuation
   noise, the recorded label is the noise-free expert's action on the same observation. The noise of
   attempt ``a`` of start ``k`` is seeded by :func:`attempt_seed` ``(seed, start_id, a)``;
3. a success is kept as a demonstration (with ``hold_steps`` hold frames, cut at the last success, as the
   V0 demos); a failure is retried, up to ``attempts`` tries per start. Every attempt — successful or not —
   is one row of the acquisition table (simulator steps, wall time, kept).

**No warm-up.** An attempt is a continuation of :class:`~kintsugi_sim.task.continuation.Continuations`
with ``warmup_steps = 0`` and the demonstration's hold steps, the executed expert (and the labeller) as the
actor. The frames of a demonstration start at the restored state itself: the first frame is the snapshot
rendered before the expert's first action. The 5 hold steps with clock compensation that evaluation and
branching take before the policy acts do not apply to recording; the episode clock runs on from the
snapshot's ``episode_step``.

**Resumable.** Each start is one unit: its attempts and (if kept) its frames are written atomically to
``<work_dir>/units/<start_id>.npz`` when the start is finished. A killed run continues with the starts
that have no unit yet; the units already written are reused, so a resumed run gives the same tables as an
uninterrupted one (except the measured ``wall_time_s``). ``<work_dir>/recording.json`` records the
settings, and a resumed run with other settings is refused. When every start has a unit, the kept
demonstrations are exported, in start order, with :class:`~kintsugi_sim.demos.export.DemoDatasetWriter`
(LeRobot v3, atomic), with ``demo_manifest.parquet`` and ``acquisition.parquet`` inside the dataset folder.
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kintsugi_sim.demos.export import DemoDatasetWriter, DemoEpisode
from kintsugi_sim.recovery.select import validate_starts
from kintsugi_sim.task.conditions import condition_by_id
from kintsugi_sim.task.continuation import NO_BUDGET, ContinuationProtocol, Continuations
from kintsugi_sim.task.snapshot import Snapshot
from kintsugi_stats.atomic_io import atomic_replace, atomic_write_bytes
from kintsugi_stats.downstream.config import DownstreamConfig
from kintsugi_stats.layout import DatasetLayout, RecordingUnits
from kintsugi_stats.tables import write_table
from kintsugi_stats.validation import check_int_at_least

__all__ = ["RecordConfig", "RecoveryRecording", "ACQUISITION_COLUMNS", "attempt_seed", "load_start_snapshots",
           "record_recovery_demos", "validate_acquisition"]

#: Columns of the acquisition table, in order (one row per attempt).
ACQUISITION_COLUMNS = ("variant", "start_id", "source_episode_id", "parent_state_id", "state_id", "start_step",
                       "attempt", "seed", "success", "termination", "policy_steps", "sim_steps", "n_frames",
                       "hold_frames", "wall_time_s", "kept")
#: Spawn-key domain of the recording's attempt seeds (apart from kintsugi_sim.seeds' 1–4, Protocol G's 11–13
#: and the selection's 21).
DOMAIN_RECORDING = 22
#: Termination code of a V1 start whose perturbation found no valid draw (no continuation was run).
NO_VALID_PERTURBATION = "no_valid_perturbation"
_UNIT_VERSION = 1


#: The campaign's recording defaults (one declaration: the campaign config, the CLI and this class share it).
_CAMPAIGN = DownstreamConfig()


@dataclass(frozen=True)
class RecordConfig:
    """Settings of :func:`record_recovery_demos` (recorded in ``recording.json``).

    Attributes
    ----------
    attempts : int
        Tries per start until one succeeds (≥ 1).
    seed : int
        Root of the attempt seeds (≥ 0).
    image_size : int
        Height = width of both views, pixels (the V0 datasets use 96).
    hold_steps : int
        Control steps the expert keeps acting after its first success (cut at the last success), as the
        V0 demos (20).
    horizon : int
        Policy-step limit of one attempt; the native 250-step budget also applies (policy steps).
    expert : str
        Free-text identity of the executed expert and its noise (e.g. ``"ppo-v1(s42-…,noise=0.2)"``), part of
        the settings a resumed run must match.
    """

    attempts: int = _CAMPAIGN.record.attempts
    seed: int = _CAMPAIGN.record.seed
    image_size: int = _CAMPAIGN.image_size
    hold_steps: int = _CAMPAIGN.record.hold_steps
    horizon: int = _CAMPAIGN.record.horizon
    expert: str = ""

    def __post_init__(self) -> None:
        for name, low in (("attempts", 1), ("seed", 0), ("image_size", 8), ("hold_steps", 0), ("horizon", 1)):
            check_int_at_least(getattr(self, name), name, low)


@dataclass
class RecoveryRecording:
    """Result of :func:`record_recovery_demos`.

    Attributes
    ----------
    acquisition : pandas.DataFrame
        One row per attempt, columns :data:`ACQUISITION_COLUMNS` (``wall_time_s`` in seconds, steps in
        control steps), in start then attempt order.
    manifest : pandas.DataFrame
        The ``demo_manifest`` table (one row per kept demonstration) plus ``dataset_episode_index``,
        ``hold_frames``, ``start_id``, ``parent_state_id``, ``difficulty``, ``attempt``.
    dataset_root : pathlib.Path or None
        The finished LeRobot dataset, None when no start gave a demonstration.
    """

    acquisition: pd.DataFrame
    manifest: pd.DataFrame
    dataset_root: Path | None


def attempt_seed(seed: int, start_id: str, attempt: int) -> int:
    """Seed of the expert noise of attempt ``attempt`` from start ``start_id`` (non-negative 63-bit int)."""
    if int(seed) < 0 or int(attempt) < 0:
        raise ValueError(f"seed and attempt must be >= 0, got {seed}, {attempt}")
    digest = hashlib.sha256(str(start_id).encode("utf-8")).digest()
    key = (DOMAIN_RECORDING, int.from_bytes(digest[:4], "little"), int.from_bytes(digest[4:8], "little"),
           int(attempt))
    words = np.random.SeedSequence(int(seed), spawn_key=key).generate_state(2, np.uint32)
    return ((int(words[1]) << 32) | int(words[0])) & ((1 << 63) - 1)


def load_start_snapshots(snapshots: str | Path | pd.DataFrame, state_ids) -> dict[str, Any]:
    """Snapshots of ``state_ids`` from a snapshots table (file with a ``bytes`` column, or a DataFrame).

    Only the requested rows are read from a file (a pyarrow filter on ``state_id``). Each snapshot is
    deserialized with :meth:`~kintsugi_sim.task.snapshot.Snapshot.from_bytes`, which verifies its content hash.

    Returns
    -------
    dict
        state_id → :class:`~kintsugi_sim.task.snapshot.Snapshot`.

    Raises
    ------
    ValueError
        A table without a ``bytes`` column, a requested state that is missing (named), or a state whose
        bytes hash to another ``state_id``.
    """
    wanted = sorted(set(map(str, state_ids)))
    where = "snapshots table"
    if isinstance(snapshots, pd.DataFrame):
        table = snapshots[snapshots["state_id"].isin(wanted)] if "state_id" in snapshots.columns else snapshots
    else:
        path = Path(snapshots)
        where = str(path)
        if not path.exists():
            raise FileNotFoundError(f"table 'snapshots': no file at {path}")
        import pyarrow.parquet as pq

        names = pq.ParquetFile(path).schema_arrow.names if path.is_file() else None
        if names is not None and ("bytes" not in names or "state_id" not in names):
            raise ValueError(f"{path}: the snapshots table needs columns 'state_id' and 'bytes', has {names}")
        table = pd.read_parquet(path, columns=["state_id", "bytes"], filters=[("state_id", "in", wanted)])
    for column in ("state_id", "bytes"):
        if column not in table.columns:
            raise ValueError(f"{where}: the snapshots table has no column {column!r}")
    blobs = dict(zip(table["state_id"], table["bytes"]))
    missing = [s for s in wanted if s not in blobs]
    if missing:
        raise ValueError(f"{where}: {len(missing)} start state(s) not in the snapshots table, e.g. {missing[0]!r}")
    out = {}
    for state_id in wanted:
        snap = Snapshot.from_bytes(bytes(blobs[state_id]))
        if snap.state_id != state_id:
            raise ValueError(f"{where}: the bytes of state_id {state_id[:16]}… hash to {snap.state_id[:16]}…")
        out[state_id] = snap
    return out


def validate_acquisition(acquisition: pd.DataFrame) -> pd.DataFrame:
    """Check an acquisition table (columns, one row per (start_id, attempt), kept ⇒ success)."""
    missing = [c for c in ACQUISITION_COLUMNS if c not in acquisition.columns]
    if missing:
        raise ValueError(f"acquisition table: missing column(s) {missing}")
    duplicated = acquisition.duplicated(["start_id", "attempt"])
    if duplicated.any():
        row = acquisition.loc[duplicated].iloc[0]
        raise ValueError(f"acquisition table: (start_id, attempt) = ({row['start_id']!r}, {row['attempt']}) repeats")
    bad = acquisition["kept"] & ~acquisition["success"]
    if bad.any():
        raise ValueError(f"acquisition table: column 'kept' is true on a failed attempt of "
                         f"{acquisition.loc[bad, 'start_id'].iloc[0]!r}")
    per_start = acquisition.groupby("start_id")["kept"].sum()
    if (per_start > 1).any():
        raise ValueError(f"acquisition table: start {per_start[per_start > 1].index[0]!r} keeps more than one demo")
    return acquisition


# ----------------------------------------------------------------------------------------------- units


def _unit_path(work_dir: Path, start_id: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in start_id)
    return RecordingUnits(work_dir).unit(safe)


def _write_unit(path: Path, rows: list[dict], episode) -> None:
    """One finished start, atomically: its attempt rows (JSON) and, if kept, its frames."""
    payload = {"version": np.int64(_UNIT_VERSION), "rows": np.str_(json.dumps(rows))}
    if episode is not None:
        payload.update(scene=episode.scene, wrist=episode.wrist, state=episode.state, action=episode.action,
                       success=episode.success)
    buf = io.BytesIO()
    np.savez_compressed(buf, **payload)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())


def _read_unit(path: Path):
    with np.load(path, allow_pickle=False) as npz:
        if int(npz["version"]) != _UNIT_VERSION:
            raise ValueError(f"{path}: unit format version {int(npz['version'])}, expected {_UNIT_VERSION}")
        rows = json.loads(str(npz["rows"]))
        episode = None
        if "scene" in npz.files:
            episode = DemoEpisode(scene=npz["scene"], wrist=npz["wrist"], state=npz["state"],
                                  action=npz["action"], success=npz["success"])
    return rows, episode


def _settings(config: RecordConfig, starts: pd.DataFrame, variant: str) -> dict:
    fingerprint = hashlib.sha256(pd.util.hash_pandas_object(
        starts[["start_id", "state_id", "start_step", "perturbation_seed"]], index=False).values.tobytes()).hexdigest()
    return {"variant": variant, "config": asdict(config), "starts_sha256": fingerprint, "n_starts": int(len(starts))}


def _check_settings(work_dir: Path, settings: dict) -> None:
    path = RecordingUnits(work_dir).recording
    if path.exists():
        previous = json.loads(path.read_text())
        if previous != settings:
            diff = sorted(k for k in settings if previous.get(k) != settings[k])
            raise ValueError(f"{path}: the units in {work_dir} were recorded with other settings ({diff} differ: "
                             f"{ {k: previous.get(k) for k in diff} }); use another work folder or the same settings")
        return
    work_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, json.dumps(settings, indent=2, sort_keys=True).encode())


# ---------------------------------------------------------------------------------------------- attempts


class _FrameRecorder:
    """The executed expert as the actor, recording before every step both views and the 8-D state, and
    after it the noise-free labeller's action on the same observation (clipped) and the success flag."""

    def __init__(self, env, expert, labeller) -> None:
        self.env, self.expert, self.labeller = env, expert, labeller
        self.frames: dict[str, list] = {}
        self._pending: tuple = ()

    def begin(self, slots: np.ndarray, seeds: np.ndarray) -> None:
        self.expert.reset(slots, seeds)
        self.labeller.reset(slots, seeds)
        self.frames = {k: [] for k in ("scene", "wrist", "state", "action", "success")}

    def act(self, obs: np.ndarray, live: np.ndarray) -> np.ndarray:
        images = self.env.render(live)
        state = self.env.vla_state()[0]
        executed = np.asarray(self.expert.act(obs), dtype=np.float64)
        label = np.clip(np.asarray(self.labeller.act(obs), dtype=np.float64), -1.0, 1.0)
        self._pending = (images["scene"][0], images["wrist"][0], state, label[0])
        return executed

    def observe(self, result, live: np.ndarray) -> None:
        for key, value in zip(("scene", "wrist", "state", "action"), self._pending):
            self.frames[key].append(value)
        self.frames["success"].append(bool(result.success[0]))


def _run_attempt(env, expert, labeller, snapshot, seed: int, config: RecordConfig):
    """One continuation from ``snapshot`` in slot 0; returns (row fields, DemoEpisode or None)."""
    start = time.perf_counter()
    recorder = _FrameRecorder(env, expert, labeller)
    protocol = ContinuationProtocol(horizon=int(config.horizon), warmup_steps=0, hold_steps=int(config.hold_steps))
    continuations = Continuations(env, recorder, protocol)
    (result,) = continuations.restore([0], [snapshot], [seed])
    if result is None:
        (result,) = continuations.run()
    fields = dict(success=result.success, termination=result.termination, policy_steps=result.policy_steps,
                  sim_steps=result.policy_steps + result.hold_steps, n_frames=0, hold_frames=0)
    fields["wall_time_s"] = time.perf_counter() - start
    if result.termination == NO_BUDGET:
        return fields, None
    frames = recorder.frames
    if not fields["success"]:
        fields["n_frames"] = len(frames["state"])
        return fields, None
    success = np.asarray(frames["success"], dtype=bool)
    keep = int(np.flatnonzero(success)[-1]) + 1
    episode = DemoEpisode(scene=np.stack(frames["scene"][:keep]), wrist=np.stack(frames["wrist"][:keep]),
                          state=np.asarray(frames["state"][:keep], dtype=np.float32),
                          action=np.asarray(frames["action"][:keep], dtype=np.float32), success=success[:keep])
    fields["n_frames"] = keep
    fields["hold_frames"] = keep - 1 - int(np.argmax(success))
    return fields, episode


def _record_start(start: dict, env, expert, labeller, snapshot, config: RecordConfig):
    """All attempts of one start: (acquisition rows, kept DemoEpisode or None)."""
    base = dict(variant=start["variant"], start_id=start["start_id"], source_episode_id=start["source_episode_id"],
                parent_state_id=start["state_id"], state_id=start["state_id"], start_step=int(start["start_step"]))
    if start["variant"] == "V1":
        from kintsugi_sim.protocol_g.perturb import perturb_cube

        began = time.perf_counter()
        perturbation = perturb_cube(env, 0, snapshot, np.random.default_rng(int(start["perturbation_seed"])))
        if perturbation is None:
            row = dict(base, attempt=0, seed=-1, success=False, termination=NO_VALID_PERTURBATION, policy_steps=0,
                       sim_steps=0, n_frames=0, hold_frames=0, wall_time_s=time.perf_counter() - began, kept=False)
            return [row], None
        snapshot = perturbation.snapshot
        base["state_id"] = snapshot.state_id
    rows = []
    for attempt in range(int(config.attempts)):
        seed = attempt_seed(config.seed, start["start_id"], attempt)
        fields, episode = _run_attempt(env, expert, labeller, snapshot, seed, config)
        rows.append(dict(base, attempt=attempt, seed=seed, **fields, kept=episode is not None))
        if episode is not None or fields["termination"] == NO_BUDGET:
            return rows, episode
    return rows, None


def record_recovery_demos(
    starts: pd.DataFrame,
    snapshots: str | Path | pd.DataFrame,
    out_root: str | Path,
    expert_factory: Callable[[int], Any],
    label_factory: Callable[[int], Any],
    *,
    variant: str | None = None,
    config: RecordConfig | None = None,
    work_dir: str | Path | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> RecoveryRecording:
    """Record recovery demonstrations for one variant's starts and export them (see module docstring).

    Parameters
    ----------
    starts : DataFrame
        A ``recovery_starts`` table (:func:`~kintsugi_sim.recovery.select.select_recovery_starts`).
    snapshots : path or DataFrame
        Snapshots table with the starts' ``state_id`` and ``bytes`` (the source corpus's
        ``snapshots.parquet``).
    out_root : path
        LeRobot dataset folder to create (must not exist unless ``overwrite``).
    expert_factory, label_factory : callable
        ``num_envs -> expert`` with ``act(obs (N, 45)) -> (N, 7)`` and ``reset(slots, seeds)``, called with
        ``num_envs = 1``: the executed expert (with continuation noise) and the noise-free labeller.
    variant : str, optional
        Which variant of ``starts`` to record; needed when the table holds several.
    config : RecordConfig, optional
        Attempts, seed, image size, hold steps, horizon.
    work_dir : path, optional
        Folder of the per-start units and ``recording.json`` (default ``<out_root>.units``); kept after
        the export so that a finished recording can be re-exported.
    overwrite : bool
        Replace an existing dataset at ``out_root`` (the units are reused).
    progress : bool
        Show a tqdm bar over starts.

    Returns
    -------
    RecoveryRecording

    Raises
    ------
    ValueError
        A malformed starts table, an unknown variant, settings that differ from the units' in
        ``work_dir``, or missing snapshots.
    FileExistsError
        ``out_root`` exists and ``overwrite`` is false.
    """
    from kintsugi_sim.task.env import make_env

    config = config or RecordConfig()
    validate_starts(starts)
    variants = sorted(starts["variant"].unique())
    if variant is None:
        if len(variants) != 1:
            raise ValueError(f"recovery_starts holds variants {variants}; choose one")
        variant = variants[0]
    if variant not in variants:
        raise ValueError(f"recovery_starts has no rows of variant {variant!r} (variants: {variants})")
    chosen = starts[starts["variant"] == variant].reset_index(drop=True)
    out_root = Path(out_root)
    if out_root.exists() and not overwrite:
        raise FileExistsError(f"dataset folder {out_root} already exists (pass overwrite to replace it)")
    work_dir = Path(work_dir) if work_dir is not None else DatasetLayout(out_root).units.folder
    _check_settings(work_dir, _settings(config, chosen, variant))

    todo = [k for k, sid in enumerate(chosen["start_id"]) if not _unit_path(work_dir, sid).exists()]
    if todo:
        snaps = load_start_snapshots(snapshots, chosen.loc[todo, "state_id"])
        envs: dict[str, Any] = {}
        expert, labeller = expert_factory(1), label_factory(1)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(chosen), initial=len(chosen) - len(todo), desc=f"recovery {variant}", unit="start")
        try:
            for k in todo:
                start = chosen.iloc[k].to_dict()
                condition_id = str(start["condition_id"])
                if condition_id not in envs:
                    envs[condition_id] = make_env(1, seed=0, condition=condition_by_id(condition_id),
                                                  render_size=int(config.image_size))
                rows, episode = _record_start(start, envs[condition_id], expert, labeller,
                                              snaps[start["state_id"]], config)
                _write_unit(_unit_path(work_dir, start["start_id"]), rows, episode)
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
            for env in envs.values():
                env.close()
    return _export(chosen, work_dir, out_root, config, overwrite)


def _export(chosen: pd.DataFrame, work_dir: Path, out_root: Path, config: RecordConfig,
            overwrite: bool) -> RecoveryRecording:
    rows, manifest = [], []
    writer = None
    for start in chosen.to_dict("records"):
        unit_rows, episode = _read_unit(_unit_path(work_dir, start["start_id"]))
        rows += unit_rows
        if episode is None:
            continue
        if writer is None:
            writer = DemoDatasetWriter(out_root, int(config.image_size), overwrite=overwrite)
        index = writer.add_episode(episode)
        kept = next(r for r in unit_rows if r["kept"])
        manifest.append(dict(
            demo_id=f"{start['variant']}-{index:04d}", variant=start["variant"],
            source_episode_id=start["source_episode_id"], start_state_id=kept["state_id"],
            start_step=int(start["start_step"]), depth=float(start["depth"]), source_tag=start["source_tag"],
            difficulty_bin=start["difficulty_bin"], n_frames=int(kept["n_frames"]), sim_steps=int(kept["sim_steps"]),
            seed=int(kept["seed"]), split="train", dataset_episode_index=index, hold_frames=int(kept["hold_frames"]),
            start_id=start["start_id"], parent_state_id=start["state_id"], difficulty=float(start["difficulty"]),
            attempt=int(kept["attempt"])))
    acquisition = pd.DataFrame(rows, columns=list(ACQUISITION_COLUMNS))
    acquisition = acquisition.astype({"attempt": np.int64, "seed": np.int64, "success": bool, "policy_steps": np.int64,
                                      "sim_steps": np.int64, "n_frames": np.int64, "hold_frames": np.int64,
                                      "wall_time_s": float, "kept": bool, "start_step": np.int64})
    validate_acquisition(acquisition)
    manifest_columns = ["demo_id", "variant", "source_episode_id", "start_state_id", "start_step", "depth",
                        "source_tag", "difficulty_bin", "n_frames", "sim_steps", "seed", "split",
                        "dataset_episode_index", "hold_frames", "start_id", "parent_state_id", "difficulty", "attempt"]
    manifest = pd.DataFrame(manifest, columns=manifest_columns)
    acquisition_path = RecordingUnits(work_dir).acquisition
    with atomic_replace(acquisition_path) as tmp:
        acquisition.to_parquet(tmp, index=False)
    if writer is None:
        return RecoveryRecording(acquisition=acquisition, manifest=manifest, dataset_root=None)
    root = writer.finalize()
    write_table(manifest, DatasetLayout(root).demo_manifest, "demo_manifest")
    with atomic_replace(DatasetLayout(root).acquisition) as tmp:
        acquisition.to_parquet(tmp, index=False)
    return RecoveryRecording(acquisition=acquisition, manifest=manifest, dataset_root=root)

