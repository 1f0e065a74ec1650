"""Append-only trial store: atomic parts, duplicate / missing detection, manifest guard."""

import shutil

import pandas as pd
import pytest

from kintsugi_sim.store import StoreIntegrityError, TrialStore


def _rows(state_id, indices, campaign="c1"):
    return pd.DataFrame({
        "campaign_id": campaign, "expert_id": "e", "state_id": state_id,
        "trial_index": list(indices), "success": [i % 2 == 0 for i in indices],
    })


def test_append_read_roundtrip_sorted_by_key(tmp_path):
    store = TrialStore(tmp_path, {"seed": 1})
    store.append(_rows("b", [1, 0]))
    store.append(_rows("a", [0]))
    rows = store.read()
    assert rows[["state_id", "trial_index"]].values.tolist() == [["a", 0], ["b", 0], ["b", 1]]
    assert len(store.parts()) == 2


def test_unfinished_temporary_part_is_ignored_and_removed(tmp_path):
    store = TrialStore(tmp_path, {"seed": 1})
    store.append(_rows("a", [0, 1]))
    # What a writer killed before its rename leaves behind:
    (tmp_path / ".tmp-part-deadbeef.parquet.123").write_bytes(b"PAR1 half written")
    reopened = TrialStore(tmp_path, {"seed": 1})
    assert len(reopened.read()) == 2
    assert not list(tmp_path.glob(".tmp-*"))


def test_duplicate_trial_across_parts_is_detected(tmp_path):
    store = TrialStore(tmp_path, {"seed": 1})
    part = store.append(_rows("a", [0, 1]))
    shutil.copy(part, tmp_path / "part-copy.parquet")
    with pytest.raises(StoreIntegrityError, match="more than once"):
        store.read()
    report = store.check(pd.DataFrame({"state_id": ["a", "a"], "trial_index": [0, 1]}))
    assert not report.ok and len(report.duplicates) == 2
    assert "duplicate" in report.describe()


def test_duplicate_inside_one_unit_is_refused(tmp_path):
    store = TrialStore(tmp_path, {"seed": 1})
    with pytest.raises(StoreIntegrityError, match="repeats"):
        store.append(_rows("a", [0, 0]))


def test_check_reports_missing_and_unexpected(tmp_path):
    store = TrialStore(tmp_path, {"seed": 1})
    store.append(_rows("a", [0, 1, 2]))
    expected = pd.DataFrame({"state_id": ["a"] * 2 + ["b"], "trial_index": [0, 1, 0]})
    report = store.check(expected)
    assert report.missing.values.tolist() == [["b", 0]]
    assert report.unexpected.values.tolist() == [["a", 2]]
    assert report.duplicates.empty and not report.ok


def test_manifest_mismatch_names_the_field(tmp_path):
    TrialStore(tmp_path, {"seed": 1, "tau": 0.2})
    with pytest.raises(StoreIntegrityError, match="tau"):
        TrialStore(tmp_path, {"seed": 1, "tau": 0.5})
