"""Append-only, crash-safe store of finished branch trials.

Layout of a store directory::

    manifest.json            campaign settings; a rerun with different settings is refused
    part-<digest>.parquet    one file per finished work unit (rows of the branch-outcome table)
    record-<stamp>.json      small run records (e.g. one run's wall time on one ladder stage)

A part is written to a hidden temporary name in the same directory, flushed to disk and renamed
(``os.replace`` is atomic on POSIX), then the directory itself is fsynced so the rename survives a power
loss; a kill at any instant leaves either the whole part or nothing.  The manifest's ``"execution"``
entry (slots per env, trials per unit) is recorded but not compared on reopening: it batches the work
and cannot change an outcome.
Leftover temporary files of a killed writer are removed when the store is opened.  Reading concatenates
the parts and checks the trial key: a trial recorded twice is an error, a trial missing from an expected
plan is reported by :meth:`TrialStore.check`.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from kintsugi_stats.atomic_io import atomic_write_bytes

#: Key of the branch-outcome table (docs/method.md §3).
TRIAL_KEY = ("campaign_id", "expert_id", "state_id", "trial_index")

_MANIFEST = "manifest.json"
_PART_PREFIX = "part-"
_RECORD_PREFIX = "record-"
_TMP_PREFIX = ".tmp-"
#: Manifest entry holding execution-only settings (not compared when a store is reopened).
EXECUTION_KEY = "execution"


class StoreIntegrityError(RuntimeError):
    """The stored trials contradict the campaign: duplicates, unknown trials or a changed manifest."""


@dataclass(frozen=True)
class IntegrityReport:
    """Comparison of stored trials with the trials a plan expects.

    Attributes
    ----------
    missing : pandas.DataFrame
        Expected ``(state_id, trial_index)`` pairs with no stored row.
    unexpected : pandas.DataFrame
        Stored ``(state_id, trial_index)`` pairs the plan does not contain.
    duplicates : pandas.DataFrame
        Stored trial keys occurring more than once, with the part files holding them.
    """

    missing: pd.DataFrame
    unexpected: pd.DataFrame
    duplicates: pd.DataFrame

    @property
    def ok(self) -> bool:
        """True when nothing is missing, unexpected or duplicated."""
        return self.missing.empty and self.unexpected.empty and self.duplicates.empty

    def describe(self, limit: int = 5) -> str:
        """One-paragraph human summary naming the first ``limit`` offending keys of each kind."""
        parts = []
        for name, frame in (("duplicate", self.duplicates), ("missing", self.missing),
                            ("unexpected", self.unexpected)):
            if not frame.empty:
                head = frame.head(limit).to_dict("records")
                parts.append(f"{len(frame)} {name} trial(s), e.g. {head}")
        return "; ".join(parts) if parts else "all expected trials present exactly once"


class TrialStore:
    """Directory of atomically appended parquet parts holding finished trials.

    Parameters
    ----------
    root : path-like
        Store directory (created if absent).
    manifest : dict
        JSON-serialisable campaign settings.  Written on first use; on reopening, it must equal the
        stored manifest, else :class:`StoreIntegrityError` names the differing fields.
    """

    def __init__(self, root: str | os.PathLike, manifest: dict):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        for stale in self.root.glob(_TMP_PREFIX + "*"):
            stale.unlink(missing_ok=True)  # a killed writer's unfinished part: never counted
        self.manifest = json.loads(json.dumps(manifest, sort_keys=True))
        # Parts are immutable once renamed; cache their frames by (name, mtime, size).
        self._frames: dict[tuple, pd.DataFrame] = {}
        path = self.root / _MANIFEST
        if path.exists():
            stored = json.loads(path.read_text())
            stored.pop(EXECUTION_KEY, None)
            requested = {k: v for k, v in self.manifest.items() if k != EXECUTION_KEY}
            if stored != requested:
                keys = sorted(set(stored) | set(requested))
                diff = {k: (stored.get(k), requested.get(k)) for k in keys
                        if stored.get(k) != requested.get(k)}
                raise StoreIntegrityError(
                    f"store {self.root} belongs to another campaign; differing manifest fields "
                    f"(stored, requested): {diff}. Use a fresh store directory."
                )
        else:
            self._atomic_write(path, json.dumps(self.manifest, indent=2, sort_keys=True).encode())

    # -- writing -----------------------------------------------------------------------------------
    def append(self, rows: pd.DataFrame) -> Path | None:
        """Atomically add one finished work unit; returns the part path (None for an empty frame)."""
        if rows.empty:
            return None
        missing = [c for c in TRIAL_KEY if c not in rows.columns]
        if missing:
            raise ValueError(f"rows lack trial-key column(s) {missing}")
        dup = rows.duplicated(list(TRIAL_KEY), keep=False)
        if dup.any():
            raise StoreIntegrityError(
                f"work unit repeats trial key(s): {rows.loc[dup, list(TRIAL_KEY)].head(5).to_dict('records')}"
            )
        keys = rows[list(TRIAL_KEY)].astype(str).agg("|".join, axis=1).sort_values()
        digest = hashlib.sha256("\n".join(keys).encode()).hexdigest()[:20]
        path = self.root / f"{_PART_PREFIX}{digest}.parquet"
        table = pa.Table.from_pandas(rows.reset_index(drop=True), preserve_index=False)
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        self._atomic_write(path, sink.getvalue().to_pybytes())
        self._frames[self._key(path)] = table.to_pandas()
        return path

    @staticmethod
    def _key(path: Path) -> tuple:
        stat = path.stat()
        return path.name, stat.st_mtime_ns, stat.st_size

    def _atomic_write(self, path: Path, payload: bytes) -> None:
        atomic_write_bytes(path, payload, tmp_prefix=_TMP_PREFIX)

    def append_record(self, record: dict) -> Path:
        """Atomically add a small JSON run record (e.g. one run's timing of one ladder stage)."""
        stamp = f"{time.time_ns():020d}-{os.getpid()}"
        path = self.root / f"{_RECORD_PREFIX}{stamp}.json"
        self._atomic_write(path, json.dumps(record, sort_keys=True).encode())
        return path

    def records(self) -> list[dict]:
        """Every run record, oldest first."""
        return [json.loads(p.read_text()) for p in sorted(self.root.glob(f"{_RECORD_PREFIX}*.json"))]

    # -- reading -----------------------------------------------------------------------------------
    def parts(self) -> list[Path]:
        """Finished part files, sorted by name."""
        return sorted(self.root.glob(f"{_PART_PREFIX}*.parquet"))

    def read(self, *, allow_duplicates: bool = False) -> pd.DataFrame:
        """All stored rows, sorted by the trial key, with a ``_part`` column naming their file.

        Raises
        ------
        StoreIntegrityError
            If a part cannot be read, or (unless ``allow_duplicates``) a trial key occurs twice.
        """
        frames = []
        keys = {self._key(part): part for part in self.parts()}
        for key in set(self._frames) - set(keys):
            del self._frames[key]  # removed or rewritten on disk since it was cached
        for key, part in keys.items():
            frame = self._frames.get(key)
            if frame is None:
                try:
                    frame = pq.read_table(part).to_pandas()
                except Exception as exc:  # pragma: no cover - needs a corrupted file system
                    raise StoreIntegrityError(f"unreadable part file {part}: {exc}") from exc
                self._frames[key] = frame
            frames.append(frame.assign(_part=part.name))
        if not frames:
            return pd.DataFrame(columns=[*TRIAL_KEY, "_part"])
        rows = pd.concat(frames, ignore_index=True)
        if not allow_duplicates:
            dups = _duplicates(rows)
            if not dups.empty:
                raise StoreIntegrityError(
                    f"store {self.root}: {len(dups)} trial key(s) recorded more than once, e.g. "
                    f"{dups.head(5).to_dict('records')}"
                )
        return rows.sort_values(list(TRIAL_KEY), kind="stable").reset_index(drop=True)

    def check(self, expected: pd.DataFrame) -> IntegrityReport:
        """Compare stored trials with ``expected`` (columns ``state_id``, ``trial_index``)."""
        rows = self.read(allow_duplicates=True)
        pair = ["state_id", "trial_index"]
        stored = rows[pair].drop_duplicates() if not rows.empty else pd.DataFrame(columns=pair)
        stored = stored.astype({"state_id": str, "trial_index": "int64"})
        want = expected[pair].drop_duplicates().astype({"state_id": str, "trial_index": "int64"})
        merged = want.merge(stored, on=pair, how="outer", indicator=True)
        missing = merged.loc[merged["_merge"] == "left_only", pair].reset_index(drop=True)
        unexpected = merged.loc[merged["_merge"] == "right_only", pair].reset_index(drop=True)
        return IntegrityReport(missing=missing, unexpected=unexpected, duplicates=_duplicates(rows))


def _duplicates(rows: pd.DataFrame) -> pd.DataFrame:
    if rows.empty:
        return pd.DataFrame(columns=[*TRIAL_KEY, "parts"])
    mask = rows.duplicated(list(TRIAL_KEY), keep=False)
    if not mask.any():
        return pd.DataFrame(columns=[*TRIAL_KEY, "parts"])
    return (rows.loc[mask].groupby(list(TRIAL_KEY), sort=True)["_part"]
            .agg(lambda p: sorted(p)).rename("parts").reset_index())

