"""Leakage audit: no training manifest may share a start with an evaluation start set.

Every training input is reduced to *keys* of four kinds, each row naming the record it came from:

==================  ==========================================================================================
key kind            where it comes from
==================  ==========================================================================================
``episode_id``      demo manifest ``source_episode_id``; episodes table ``episode_id``; snapshots table
                    ``episode_id`` / ``source_episode_id`` (the episode a state was saved from)
``seed``            demo manifest ``seed``; episodes table ``seed`` (the reset seed); snapshots: the
                    ``reset_seed`` stored in each serialized snapshot; nominal starts: their reset seeds
                    ``kintsugi_sim.seeds.reset_seeds(eval_seed, 0, n)``
``state_id``        demo manifest ``start_state_id``; snapshots ``state_id`` (a content hash of the state)
``snapshot_hash``   SHA-256 of the serialized snapshot bytes (``bytes`` / ``snapshot_bytes`` / ``path``
                    column), and a demo manifest's optional ``start_snapshot_hash`` column; it catches one
                    saved state stored under two different state IDs
==================  ==========================================================================================

Training inputs (``kind`` detected from the columns): ``demo_manifest`` tables (docs/method.md §3), episodes
tables (e.g. ``data/source_corpus/source_episodes.parquet``, the episodes a recovery dataset is built from)
and snapshots tables (the states recovery demonstrations start from).  Evaluation inputs: nominal start sets
(eval seed + count, as :func:`kintsugi_sim.policy.evaluate.nominal_starts` draws them), snapshots tables and
the Protocol G frozen set (read with its hash check).

Any key shared by a training input and an evaluation set is an overlap; :func:`audit_leakage` returns all
of them as a tidy table, with a per (manifest, eval set, key kind) summary.
"""

from __future__ import annotations

import hashlib
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_sim.seeds import reset_seeds
from kintsugi_stats.frozen_set import HASH_SUFFIX, read_frozen_set
from kintsugi_stats.validation import check_int_at_least

__all__ = [
    "KEY_KINDS", "KeySet", "LeakageAudit", "audit_leakage", "demo_manifest_keys", "episodes_keys", "find_overlaps",
    "load_eval_set", "load_training_manifest", "nominal_keys", "overlap_lines", "parse_nominal_spec",
    "snapshots_keys", "table_keys",
]

#: Key kinds, in report order.
KEY_KINDS = ("episode_id", "seed", "state_id", "snapshot_hash")
#: Overlapping records printed per (manifest, eval set, key kind) before the rest is only counted.
MAX_LISTED = 10
_BYTES_COLUMNS = ("bytes", "snapshot_bytes")
_NOMINAL_SPEC = re.compile(r"^nominal:(\d+):(\d+)$")
_KEY_COLUMNS = ["key_kind", "key", "record"]
_HEX64 = re.compile(r"^[0-9a-f]{64}$")


@dataclass(frozen=True)
class KeySet:
    """The audit keys of one training manifest or evaluation start set.

    Attributes
    ----------
    name : str
        How the set is named in the output (its path, or ``nominal(eval_seed=…, n=…)``).
    kind : str
        ``"demo_manifest"``, ``"episodes"``, ``"snapshots"``, ``"frozen_set"`` or ``"nominal"``.
    keys : pandas.DataFrame
        One row per (key_kind, key, record): ``key_kind`` (one of :data:`KEY_KINDS`), ``key`` (str; seeds in
        decimal) and ``record`` (str: the demo ID, episode ID, state ID or start ID the key belongs to).
    """

    name: str
    kind: str
    keys: pd.DataFrame

    def count(self, key_kind: str) -> int:
        """Distinct keys of one kind."""
        return int(self.keys.loc[self.keys["key_kind"] == key_kind, "key"].nunique())


@dataclass(frozen=True)
class LeakageAudit:
    """Result of :func:`audit_leakage`.

    Attributes
    ----------
    overlaps : pandas.DataFrame
        One row per overlapping (training record, evaluation record) pair: ``manifest, eval_set, key_kind,
        key, train_record, eval_record``; empty (same columns) when clean.
    summary : pandas.DataFrame
        One row per (manifest, eval_set, key_kind): ``manifest, manifest_kind, eval_set, eval_kind, key_kind,
        train_keys, eval_keys, overlapping_keys`` (distinct keys; a kind with 0 keys on one side is not
        compared for that pair).
    """

    overlaps: pd.DataFrame
    summary: pd.DataFrame

    @property
    def clean(self) -> bool:
        """True when no key is shared."""
        return self.overlaps.empty


# ------------------------------------------------------------------------------------------------ keys


def _keys(parts: Sequence[pd.DataFrame]) -> pd.DataFrame:
    frames = [p for p in parts if len(p)]
    if not frames:
        return pd.DataFrame({c: pd.Series(dtype=object) for c in _KEY_COLUMNS})
    return pd.concat(frames, ignore_index=True).drop_duplicates(ignore_index=True)


def _column_keys(table: pd.DataFrame, column: str, key_kind: str, records: pd.Series, name: str) -> pd.DataFrame:
    values = table[column]
    missing = values.isna()
    if missing.any():
        raise ValueError(f"{name}: column {column!r} has missing values at rows {list(table.index[missing][:5])}")
    if key_kind == "seed":
        numeric = pd.to_numeric(values, errors="coerce")
        bad = numeric.isna() | (numeric % 1 != 0) | (numeric < 0)
        if bad.any():
            raise ValueError(f"{name}: column {column!r} must hold non-negative integer seeds; rows "
                             f"{list(table.index[bad][:5])} hold {list(values[bad][:5])}")
        keys = [str(int(v)) for v in values]
    else:
        keys = [str(v) for v in values]
        empty = [i for i, k in zip(table.index, keys) if not k]
        if empty:
            raise ValueError(f"{name}: column {column!r} has empty values at rows {empty[:5]}")
    return pd.DataFrame({"key_kind": key_kind, "key": keys, "record": records.astype(str).to_numpy()})


def _require(table: pd.DataFrame, columns: Sequence[str], name: str, what: str) -> None:
    if not isinstance(table, pd.DataFrame):
        raise TypeError(f"{name}: expected a pandas DataFrame, got {type(table).__name__}")
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise ValueError(f"{name}: a {what} needs column(s) {missing}; it has {list(table.columns)}")


def demo_manifest_keys(manifest: pd.DataFrame, name: str = "demo_manifest") -> KeySet:
    """Keys of a ``demo_manifest`` table: source episodes, seeds, start states (records = ``demo_id``).

    Parameters
    ----------
    manifest : pandas.DataFrame
        Needs ``demo_id, source_episode_id, start_state_id, seed``; an optional ``start_snapshot_hash`` column
        adds snapshot-hash keys.
    name : str
        Name of the manifest in messages and output.

    Returns
    -------
    KeySet
    """
    _require(manifest, ("demo_id", "source_episode_id", "start_state_id", "seed"), name, "demo manifest")
    records = manifest["demo_id"]
    parts = [
        _column_keys(manifest, "source_episode_id", "episode_id", records, name),
        _column_keys(manifest, "seed", "seed", records, name),
        _column_keys(manifest, "start_state_id", "state_id", records, name),
    ]
    if "start_snapshot_hash" in manifest.columns:
        parts.append(_column_keys(manifest, "start_snapshot_hash", "snapshot_hash", records, name))
    return KeySet(name, "demo_manifest", _keys(parts))


def episodes_keys(episodes: pd.DataFrame, name: str = "episodes") -> KeySet:
    """Keys of an episodes table: episode IDs and reset seeds (records = ``episode_id``)."""
    _require(episodes, ("episode_id", "seed"), name, "episodes table")
    records = episodes["episode_id"]
    return KeySet(name, "episodes", _keys([
        _column_keys(episodes, "episode_id", "episode_id", records, name),
        _column_keys(episodes, "seed", "seed", records, name),
    ]))


def _snapshot_blobs(snapshots: pd.DataFrame, name: str, base: Path | None) -> list[bytes] | None:
    for column in _BYTES_COLUMNS:
        if column in snapshots.columns:
            blobs = snapshots[column]
            bad = [i for i, b in zip(snapshots.index, blobs) if not isinstance(b, (bytes, bytearray, memoryview))]
            if bad:
                raise ValueError(f"{name}: column {column!r} must hold snapshot bytes; rows {bad[:5]} do not")
            return [bytes(b) for b in blobs]
    if "path" in snapshots.columns:
        blobs = []
        for i, p in zip(snapshots.index, snapshots["path"]):
            path = Path(str(p))
            if not path.is_absolute() and base is not None:
                path = base / path
            if not path.is_file():
                raise FileNotFoundError(f"{name}: row {i}: snapshot file {path} (column 'path') does not exist")
            blobs.append(path.read_bytes())
        return blobs
    return None


def _reset_seed(blob: bytes, name: str, state_id: str) -> int:
    # Snapshot.to_bytes writes an .npz with a scalar ``reset_seed`` (kintsugi_sim.task.snapshot); reading only
    # that entry keeps the audit free of the simulator.
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
            return int(npz["reset_seed"])
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(f"{name}: snapshot bytes of state {state_id} hold no readable reset_seed ({err})") from None


def snapshots_keys(snapshots: pd.DataFrame, name: str = "snapshots", kind: str = "snapshots",
                   base: Path | None = None) -> KeySet:
    """Keys of a snapshots table (or the Protocol G frozen set): states, episodes, seeds, snapshot hashes.

    Parameters
    ----------
    snapshots : pandas.DataFrame
        Needs ``state_id``; ``episode_id`` or ``source_episode_id`` adds episode keys; snapshot bytes
        (``bytes`` / ``snapshot_bytes``, or files named by ``path``) add snapshot-hash keys (SHA-256 of the
        bytes) and seed keys (each snapshot's recorded ``reset_seed``).
    name : str
        Name of the table in messages and output.
    kind : str
        ``"snapshots"`` or ``"frozen_set"`` (recorded in the output).
    base : Path, optional
        Folder that relative ``path`` entries are resolved against.

    Returns
    -------
    KeySet
        Records are the ``state_id`` of each row.
    """
    _require(snapshots, ("state_id",), name, "snapshots table")
    records = snapshots["state_id"]
    parts = [_column_keys(snapshots, "state_id", "state_id", records, name)]
    for column in ("episode_id", "source_episode_id"):
        if column in snapshots.columns:
            parts.append(_column_keys(snapshots, column, "episode_id", records, name))
            break
    blobs = _snapshot_blobs(snapshots, name, base)
    if blobs is not None:
        ids = [str(s) for s in records]
        parts.append(pd.DataFrame({"key_kind": "snapshot_hash",
                                   "key": [hashlib.sha256(b).hexdigest() for b in blobs], "record": ids}))
        parts.append(pd.DataFrame({"key_kind": "seed",
                                   "key": [str(_reset_seed(b, name, s)) for b, s in zip(blobs, ids)],
                                   "record": ids}))
    return KeySet(name, kind, _keys(parts))


def nominal_keys(eval_seed: int, count: int, name: str | None = None) -> KeySet:
    """Keys of a nominal start set: the reset seeds ``reset_seeds(eval_seed, 0, count)``.

    Records are the start IDs ``nominal-<reset seed>`` of :func:`kintsugi_sim.policy.evaluate.nominal_starts`.
    """
    check_int_at_least(count, "nominal start count", 1)
    seeds = [str(int(s)) for s in reset_seeds(eval_seed, 0, int(count))]
    name = name or f"nominal(eval_seed={int(eval_seed)}, n={int(count)})"
    keys = pd.DataFrame({"key_kind": "seed", "key": seeds, "record": [f"nominal-{s}" for s in seeds]})
    return KeySet(name, "nominal", _keys([keys]))


def table_keys(table: pd.DataFrame, name: str, base: Path | None = None) -> KeySet:
    """Keys of a table whose kind is read from its columns.

    ``demo_id`` + ``start_state_id`` → demo manifest; ``state_id`` → snapshots table; ``episode_id`` + ``seed``
    → episodes table; anything else raises ``ValueError`` naming the columns.
    """
    columns = set(table.columns)
    if {"demo_id", "start_state_id"} <= columns:
        return demo_manifest_keys(table, name)
    if "state_id" in columns:
        return snapshots_keys(table, name, base=base)
    if {"episode_id", "seed"} <= columns:
        return episodes_keys(table, name)
    raise ValueError(f"{name}: not a demo manifest (demo_id, start_state_id, …), snapshots table (state_id, …) "
                     f"or episodes table (episode_id, seed); its columns are {sorted(columns)}")


def _read_parquet(path: Path) -> pd.DataFrame:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        return pd.read_parquet(path, engine="pyarrow")
    except Exception as err:  # pyarrow raises several types for a file that is not parquet
        raise ValueError(f"{path} is not a readable parquet table ({type(err).__name__}: {err})") from None


def load_training_manifest(path: str | Path) -> KeySet:
    """Keys of one training input file (demo manifest, episodes or snapshots table)."""
    path = Path(path)
    return table_keys(_read_parquet(path), str(path), base=path.parent)


def parse_nominal_spec(text: str) -> tuple[int, int] | None:
    """``"nominal:EVAL_SEED:COUNT"`` → (eval_seed, count); anything else → ``None``."""
    match = _NOMINAL_SPEC.match(text.strip())
    if match is None:
        if text.strip().startswith("nominal:"):
            raise ValueError(f"nominal start set {text!r} must read nominal:EVAL_SEED:COUNT, e.g. nominal:2026:64")
        return None
    return int(match.group(1)), int(match.group(2))


def load_eval_set(spec: str | Path) -> KeySet:
    """Keys of one evaluation start set.

    Parameters
    ----------
    spec : str or Path
        ``nominal:EVAL_SEED:COUNT`` (nominal starts), a snapshots table, or a Protocol G frozen set (a parquet
        file with a ``<name>.sha256.json`` hash record beside it, read through
        :func:`kintsugi_stats.frozen_set.read_frozen_set`, which checks the hash).

    Returns
    -------
    KeySet
    """
    nominal = parse_nominal_spec(str(spec))
    if nominal is not None:
        return nominal_keys(*nominal)
    path = Path(spec)
    if path.is_file() and path.with_name(path.name + HASH_SUFFIX).is_file():
        frozen, _ = read_frozen_set(path)
        return snapshots_keys(frozen, str(path), kind="frozen_set", base=path.parent)
    table = _read_parquet(path)
    if "state_id" not in table.columns:
        raise ValueError(f"{path}: an evaluation start set must be a snapshots table with a 'state_id' column "
                         f"(or nominal:EVAL_SEED:COUNT); its columns are {sorted(table.columns)}")
    return snapshots_keys(table, str(path), base=path.parent)


# ------------------------------------------------------------------------------------------------ audit


def find_overlaps(train_sets: Sequence[KeySet], eval_sets: Sequence[KeySet]) -> pd.DataFrame:
    """Every (training record, evaluation record) pair that shares a key.

    Returns
    -------
    pandas.DataFrame
        ``manifest, eval_set, key_kind, key, train_record, eval_record``, ordered by the input order of the
        manifests and eval sets, then key kind (:data:`KEY_KINDS` order), key and records.
    """
    columns = ["manifest", "eval_set", "key_kind", "key", "train_record", "eval_record"]
    frames = []
    for t_rank, train in enumerate(train_sets):
        for e_rank, ev in enumerate(eval_sets):
            shared = train.keys.merge(ev.keys, on=["key_kind", "key"], suffixes=("_train", "_eval"))
            if shared.empty:
                continue
            frames.append(pd.DataFrame({
                "manifest": train.name, "eval_set": ev.name, "key_kind": shared["key_kind"], "key": shared["key"],
                "train_record": shared["record_train"], "eval_record": shared["record_eval"],
                "_t": t_rank, "_e": e_rank, "_k": shared["key_kind"].map(KEY_KINDS.index),
            }))
    if not frames:
        return pd.DataFrame({c: pd.Series(dtype=object) for c in columns})
    out = pd.concat(frames, ignore_index=True)
    out = out.sort_values(["_t", "_e", "_k", "key", "train_record", "eval_record"], kind="stable")
    return out[columns].reset_index(drop=True)


def audit_leakage(train_sets: Sequence[KeySet], eval_sets: Sequence[KeySet]) -> LeakageAudit:
    """Audit every training manifest against every evaluation start set over all key kinds.

    Parameters
    ----------
    train_sets : sequence of KeySet
        From :func:`load_training_manifest` / :func:`demo_manifest_keys` / :func:`episodes_keys` / …
    eval_sets : sequence of KeySet
        From :func:`load_eval_set` / :func:`nominal_keys` / :func:`snapshots_keys`.

    Returns
    -------
    LeakageAudit
    """
    if not train_sets or not eval_sets:
        raise ValueError(f"the audit needs at least one training manifest and one evaluation set, got "
                         f"{len(train_sets)} and {len(eval_sets)}")
    for role, sets in (("training manifest", train_sets), ("evaluation set", eval_sets)):
        names = [s.name for s in sets]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"{role} given more than once: {twice}")
    overlaps = find_overlaps(train_sets, eval_sets)
    rows = []
    for train in train_sets:
        for ev in eval_sets:
            pair = overlaps[(overlaps["manifest"] == train.name) & (overlaps["eval_set"] == ev.name)]
            for kind in KEY_KINDS:
                rows.append(dict(manifest=train.name, manifest_kind=train.kind, eval_set=ev.name, eval_kind=ev.kind,
                                 key_kind=kind, train_keys=train.count(kind), eval_keys=ev.count(kind),
                                 overlapping_keys=int(pair.loc[pair["key_kind"] == kind, "key"].nunique())))
    return LeakageAudit(overlaps=overlaps, summary=pd.DataFrame(rows))


def _short(text: str) -> str:
    """A 64-hex-digit hash shortened to its first 16 digits (the overlap table keeps it whole)."""
    return f"{text[:16]}…" if _HEX64.match(text) else text


def _listed(records: pd.Series, limit: int = 3) -> str:
    unique = list(dict.fromkeys(records))
    more = f" +{len(unique) - limit}" if len(unique) > limit else ""
    return ", ".join(_short(r) for r in unique[:limit]) + more


def overlap_lines(overlaps: pd.DataFrame, max_listed: int = MAX_LISTED) -> list[str]:
    """One line per (manifest, eval set, key kind) with overlaps.

    Each line names the manifest, the eval set and the key kind, counts the overlapping keys and the records
    on each side, and lists at most ``max_listed`` keys with (up to three of) their training and evaluation
    records; the rest is counted.  64-digit hashes are shortened to 16 digits.
    """
    lines = []
    for (manifest, eval_set, kind), group in overlaps.groupby(["manifest", "eval_set", "key_kind"], sort=False):
        per_key = group.groupby("key", sort=False)
        keys = list(per_key.groups)
        shown = [f"{_short(key)} (train {_listed(per_key.get_group(key)['train_record'])}; "
                 f"eval {_listed(per_key.get_group(key)['eval_record'])})" for key in keys[:max_listed]]
        more = f"; … and {len(keys) - max_listed} more key(s)" if len(keys) > max_listed else ""
        lines.append(f"leakage: manifest {manifest} vs eval set {eval_set}: {kind}: {len(keys)} overlapping key(s) "
                     f"in {group['train_record'].nunique()} training and {group['eval_record'].nunique()} "
                     f"evaluation record(s): {'; '.join(shown)}{more}")
    return lines
