"""``eval_outcomes`` rows → an ``eval_info.json`` in lerobot-eval's shape, with an interval and provenance.

lerobot 0.4.4 has two shapes, both written here so that a tool reading either finds its keys:

* ``lerobot.scripts.lerobot_eval.eval_policy`` (one env; also what ``lerobot-train`` logs):
  ``per_episode`` — ``episode_ix``, ``sum_reward``, ``max_reward``, ``success``, ``seed`` — and
  ``aggregated`` — ``avg_sum_reward``, ``avg_max_reward``, ``pc_success`` (%), ``eval_s``, ``eval_ep_s``;
* ``lerobot-eval``'s file (``eval_policy_all``): ``per_task`` (``task_group``, ``task_id``, ``metrics`` with
  per-episode lists), ``per_group`` and ``overall`` (``pc_success``, ``n_episodes``, ``eval_s``, ...).

A task group is a scene condition (``condition_id``: ``nominal``, or a Protocol G condition), one task each.
Kintsugi's evaluation records no reward (success is the task metric), so the reward fields are ``null``;
``seed`` is the nominal start's reset seed (what ``lerobot-eval --seed`` sets) and ``null`` for a frozen-state
start.  Kintsugi adds, per episode, the start, attempt seed, steps, termination and failure mode; in
``aggregated`` / ``overall`` a Wilson interval of the success rate (``kintsugi_stats.intervals``); and a
``provenance`` block: policy hash, simulator and library versions, seeds, start set and source table.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_sim.policy.evaluate import _attempt_seed, nominal_starts
from kintsugi_sim.policy.load import policy_type
from kintsugi_stats.intervals import WILSON_Z, wilson_interval
from kintsugi_stats.layout import PARQUET, PolicyFolder
from kintsugi_stats.tables import validate_table

__all__ = ["EVAL_INFO_SUFFIX", "VIDEOS_SUFFIX", "eval_info", "eval_info_path", "policy_hash", "side_path",
           "simulator_versions", "start_set_record", "write_eval_info"]

EVAL_INFO_SUFFIX = "_eval_info.json"
VIDEOS_SUFFIX = "_videos"  # folder of the --videos MP4s beside the table
_REQUIRED = ("protocol", "track", "variant", "matching", "training_seed", "start_id", "attempt_index", "eval_seed",
             "condition_id", "success", "steps", "termination")
_OPTIONAL = ("failure_mode", "warmup_success")
_NOMINAL_ID = re.compile(r"^nominal-(\d+)$")


def side_path(table_path: str | Path, suffix: str) -> Path:
    """A file beside an eval table: ``X.parquet`` (or ``X.parquet.tmp``) → ``X<suffix>``."""
    path = Path(table_path)
    return path.with_name(path.name.removesuffix(".tmp").removesuffix(PARQUET) + suffix)


def eval_info_path(table_path: str | Path) -> Path:
    """The ``eval_info.json`` beside an eval table: ``X.parquet`` → ``X_eval_info.json``."""
    return side_path(table_path, EVAL_INFO_SUFFIX)


def policy_hash(folder: str | Path) -> str:
    """SHA-256 (hex) of a saved policy: its ``config.json`` and ``model.safetensors`` bytes, each prefixed by
    its name (a ``pretrained_model/`` subfolder is used when present)."""
    saved = PolicyFolder(Path(folder)).model
    digest = hashlib.sha256()
    for path in saved.files:
        if not path.is_file():
            raise FileNotFoundError(f"{saved.folder}: no {path.name} (not a saved policy folder)")
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def simulator_versions() -> dict:
    """Versions of the simulator and the libraries of this install, and the offscreen GL backend."""
    return {"scope": "the install that wrote this file", "engine": "mujoco", "mujoco": _version("mujoco"),
            "kintsugi": _version("kintsugi"), "lerobot": _version("lerobot"), "torch": _version("torch"),
            "mujoco_gl": os.environ.get("MUJOCO_GL")}


def _reset_seed(start_id: str) -> int | None:
    match = _NOMINAL_ID.match(start_id)
    return int(match.group(1)) if match else None


def _start_ids(outcomes: pd.DataFrame) -> list[str]:
    return list(dict.fromkeys(outcomes["start_id"].astype(str)))


def start_set_record(outcomes: pd.DataFrame, eval_seed: int | None = None, source: str | None = None) -> dict:
    """The start set of an evaluation table, checked against ``eval_seed`` where it determines it.

    Nominal starts (``start_id = nominal-<reset seed>``) are ``nominal_starts(n, eval_seed)``: with
    ``eval_seed`` given they must be exactly those, in order, and every attempt's ``eval_seed`` column the
    attempt seed of (eval_seed, start_id, attempt_index); a mismatch raises naming the first difference.

    Returns
    -------
    dict
        ``kind`` (nominal | snapshots | mixed), ``n_starts``, ``attempts_per_start``, ``start_ids_sha256``
        (of the newline-joined start ids in evaluation order), ``eval_seed``, ``definition``, ``source``.
    """
    ids = _start_ids(outcomes)
    nominal = [_reset_seed(s) is not None for s in ids]
    kind = "nominal" if all(nominal) else "snapshots" if not any(nominal) else "mixed"
    attempts = outcomes.groupby("start_id", sort=False).size()
    definition = None
    if eval_seed is not None:
        if kind == "nominal":
            expected = list(nominal_starts(len(ids), int(eval_seed)).start_ids)
            if ids != expected:
                first = next(i for i, (a, b) in enumerate(zip(ids, expected)) if a != b)
                raise ValueError(f"eval table: start_id {ids[first]!r} (start {first}) is not nominal start {first} "
                                 f"of eval seed {eval_seed} ({expected[first]!r}): wrong --eval-seed?")
            definition = f"kintsugi_sim.policy.evaluate.nominal_starts({len(ids)}, eval_seed={int(eval_seed)})"
        expected_seeds = [_attempt_seed(int(eval_seed), str(s), int(a))
                          for s, a in zip(outcomes["start_id"], outcomes["attempt_index"])]
        bad = np.flatnonzero(outcomes["eval_seed"].to_numpy(dtype=np.int64) != np.asarray(expected_seeds, dtype=np.int64))
        if bad.size:
            row = outcomes.iloc[int(bad[0])]
            raise ValueError(f"eval table: column 'eval_seed' of start {row['start_id']!r} attempt "
                             f"{int(row['attempt_index'])} is {int(row['eval_seed'])}, not the attempt seed of eval "
                             f"seed {eval_seed} ({expected_seeds[int(bad[0])]}): wrong --eval-seed?")
    return {"kind": kind, "n_starts": len(ids), "attempts_per_start": sorted({int(a) for a in attempts}),
            "start_ids_sha256": hashlib.sha256("\n".join(ids).encode()).hexdigest(),
            "eval_seed": None if eval_seed is None else int(eval_seed), "definition": definition, "source": source}


def _check(outcomes: pd.DataFrame) -> pd.DataFrame:
    if not isinstance(outcomes, pd.DataFrame):
        raise TypeError(f"outcomes must be a DataFrame of eval_outcomes rows, got {type(outcomes).__name__}")
    missing = [c for c in _REQUIRED if c not in outcomes.columns]
    if missing:
        raise ValueError(f"eval table has no column(s) {missing} (eval_outcomes rows)")
    if outcomes.empty:
        raise ValueError("eval table has no rows")
    validate_table(outcomes, "eval_outcomes", columns=list(_REQUIRED))
    for column in ("variant", "training_seed"):
        if outcomes[column].nunique() != 1:
            raise ValueError(f"eval table: column {column!r} has several values {sorted(outcomes[column].unique())}: "
                             "an eval_info describes one policy; split the table first")
    return outcomes.reset_index(drop=True)


def _rate_block(success: np.ndarray, eval_s: float | None, confidence_z: float) -> dict:
    """Success rate (%) with its 95 % Wilson interval (the package's z), episode counts and timing."""
    n, k = int(success.size), int(success.sum())
    interval = wilson_interval(k, n, z=confidence_z)
    return {"pc_success": 100.0 * k / n, "n_episodes": n, "n_success": k,
            "pc_success_ci": {"method": "wilson", "confidence": 0.95, "z": confidence_z, "low": 100.0 * float(interval.lower),
                              "high": 100.0 * float(interval.upper), "unit": "episode"},
            "eval_s": None if eval_s is None else float(eval_s),
            "eval_ep_s": None if eval_s is None else float(eval_s) / n}


def eval_info(outcomes: pd.DataFrame, *, policy_dir: str | Path | None = None, eval_seed: int | None = None,
              eval_s: float | None = None, source_table: str | Path | None = None,
              video_paths: dict[int, str] | None = None, disturbance_seed: int | None = None) -> dict:
    """The ``eval_info`` dict of one policy's ``eval_outcomes`` rows (module docstring: the shape).

    Parameters
    ----------
    outcomes : DataFrame
        ``eval_outcomes`` rows of one policy (one ``variant`` and ``training_seed``), in evaluation order;
        ``failure_mode`` / ``warmup_success`` are carried when present.
    policy_dir : path-like, optional
        The evaluated policy folder: its hash (:func:`policy_hash`) and type go into ``provenance.policy``.
    eval_seed : int, optional
        The evaluation seed; checked against the table (:func:`start_set_record`).
    eval_s : float, optional
        Wall-clock seconds of the evaluation (``null`` when the table was written earlier without it).
    source_table : path-like, optional
        The parquet the rows come from (path and SHA-256 recorded).
    video_paths : dict of int to str, optional
        Recorded MP4 per ``episode_ix``.
    disturbance_seed : int, optional
        Seed of Protocol B's disturbance schedule (the disturbed track).

    Returns
    -------
    dict
        JSON-serializable (no NaN): ``per_episode``, ``aggregated``, ``per_task``, ``per_group``, ``overall``,
        ``video_paths``, ``provenance``.
    """
    outcomes = _check(outcomes)
    video_paths = {int(k): str(v) for k, v in (video_paths or {}).items()}
    bad_ix = [k for k in video_paths if not 0 <= k < len(outcomes)]
    if bad_ix:
        raise ValueError(f"video_paths: episode_ix {bad_ix} outside 0..{len(outcomes) - 1}")
    per_episode = []
    for ix, row in enumerate(outcomes.to_dict("records")):
        episode = {"episode_ix": ix, "sum_reward": None, "max_reward": None, "success": bool(row["success"]),
                   "seed": _reset_seed(str(row["start_id"])), "start_id": str(row["start_id"]),
                   "attempt_index": int(row["attempt_index"]), "eval_seed": int(row["eval_seed"]),
                   "condition_id": str(row["condition_id"]), "steps": int(row["steps"]),
                   "termination": str(row["termination"])}
        for column in _OPTIONAL:
            if column in row:
                episode[column] = bool(row[column]) if column == "warmup_success" else str(row[column])
        per_episode.append(episode)
    success = outcomes["success"].to_numpy(dtype=bool)
    aggregated = {"avg_sum_reward": None, "avg_max_reward": None, **_rate_block(success, eval_s, WILSON_Z)}
    per_task, per_group = [], {}
    for group, rows in outcomes.groupby("condition_id", sort=False):
        ix = rows.index.to_numpy()
        paths = [video_paths[i] for i in ix if i in video_paths]
        per_task.append({"task_group": str(group), "task_id": 0, "metrics": {
            "sum_rewards": [None] * len(ix), "max_rewards": [None] * len(ix),
            "successes": [bool(s) for s in success[ix]], "video_paths": paths}})
        block = _rate_block(success[ix], None, WILSON_Z)
        per_group[str(group)] = {"avg_sum_reward": None, "avg_max_reward": None, "pc_success": block["pc_success"],
                                 "n_episodes": block["n_episodes"], "pc_success_ci": block["pc_success_ci"],
                                 "video_paths": paths}
    all_paths = [video_paths[i] for i in sorted(video_paths)]
    overall = {"avg_sum_reward": None, "avg_max_reward": None, **_rate_block(success, eval_s, WILSON_Z),
               "video_paths": all_paths}
    labels = {c: sorted(str(v) for v in outcomes[c].unique()) for c in ("protocol", "track", "variant", "matching")}
    policy = {"training_seed": int(outcomes["training_seed"].iloc[0]), **labels}
    if policy_dir is not None:
        policy.update(path=str(policy_dir), type=policy_type(policy_dir), sha256=policy_hash(policy_dir))
    source = None
    if source_table is not None:
        source = {"path": str(source_table), "sha256": hashlib.sha256(Path(source_table).read_bytes()).hexdigest()}
    provenance = {
        "policy": policy,
        "simulator": simulator_versions(),
        "seeds": {"eval_seed": None if eval_seed is None else int(eval_seed),
                  "reset_seeds": "per_episode[].seed (nominal starts)",
                  "attempt_seeds": "per_episode[].eval_seed",
                  "disturbance_seed": None if disturbance_seed is None else int(disturbance_seed)},
        "start_set": start_set_record(outcomes, eval_seed, None if source is None else source["path"]),
        "source_table": source,
        "writer": "kintsugi_sim.policy.eval_info",
    }
    return {"per_episode": per_episode, "aggregated": aggregated, "per_task": per_task, "per_group": per_group,
            "overall": overall, "video_paths": all_paths, "provenance": provenance}


def write_eval_info(info: dict, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``info`` as indented JSON (strict: NaN refused) atomically; an existing file is refused unless
    ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists (pass overwrite=True to replace it)")
    text = json.dumps(info, indent=2, allow_nan=False)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path)
    return path
