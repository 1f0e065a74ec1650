"""Tests for kintsugi_stats.downstream (Table IV, attempt agreement, paired differences, acquisition cost,
budget curves, times).

Every expected value is computed by hand from the small synthetic tables below, or by scipy where an
interval is involved (the source is named next to each comparison).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kintsugi_stats import Resampling, efficiency_ratio
from kintsugi_stats.downstream import (
    COMPARISONS,
    DownstreamConfig,
    acquisition_cost,
    attempt_agreement,
    budget_curves,
    campaign_projection,
    campaign_times,
    clean_non_inferiority,
    load_downstream_evals,
    measurement_steps,
    overlap_level,
    paired_comparisons,
    parse_eval_name,
    per_bin_rates,
    planned_units,
    table_iv,
    unit_progress,
)
from kintsugi_stats.efficiency import SeedIntervalFallbackWarning

KINDS = {"A_recovery": ("A", "recovery"), "B_clean": ("B", "clean"), "B_disturbed": ("B", "disturbed"),
         "G_recovery": ("G", "recovery")}
BINS = ("hard", "medium", "easy", "hard")  # bin of start 0..3


def eval_rows(variant, matching, budget, seed, kind, successes, n_states=4, attempts=2, with_budget=True):
    """One eval file's rows: the first ``successes`` rows (state-major, then attempt) succeed."""
    protocol, track = KINDS[kind]
    rows = []
    for j in range(n_states):
        for a in range(attempts):
            ok = len(rows) < successes
            row = {"protocol": protocol, "track": track, "variant": variant, "matching": matching,
                   "training_seed": seed, "start_id": f"{protocol}-s{j}", "attempt_index": a,
                   "eval_seed": 100 * j + a, "condition_id": "nominal", "success": ok, "steps": 50 if ok else 240,
                   "termination": "success" if ok else "timeout", "warmup_success": False,
                   "recovery_time_s": 1.0 if ok else np.nan, "failure_mode": "success" if ok else "timeout"}
            if protocol in ("A", "G"):
                row["bin"] = BINS[j % len(BINS)]
            if with_budget:
                row["budget"] = float(budget)
            rows.append(row)
    return pd.DataFrame(rows)


def write_eval(folder: Path, variant, matching, budget, seed, kind, successes, **kw):
    path = folder / "downstream" / "eval" / f"{variant}_{matching}_b{budget:g}_s{seed}__{kind}.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    eval_rows(variant, matching, budget, seed, kind, successes, **kw).to_parquet(path, index=False)
    return path


# successes of 8 attempts per seed (42, 1234, 2026), protocol A difficulty main runs
A_DIFF = {"V0": (1, 1, 2), "V1": (2, 3, 3), "V2": (3, 4, 3), "V3": (4, 5, 6), "V4": (6, 5, 7)}
SEEDS = (42, 1234, 2026)


@pytest.fixture()
def data(tmp_path):
    for variant, counts in A_DIFF.items():
        for seed, k in zip(SEEDS, counts):
            if variant == "V0":
                write_eval(tmp_path, "V0", "none", 0, seed, "A_recovery", k)
                write_eval(tmp_path, "V0", "none", 0, seed, "G_recovery", k)
                continue
            write_eval(tmp_path, variant, "difficulty", 1, seed, "A_recovery", k)
            write_eval(tmp_path, variant, "difficulty", 1, seed, "B_clean", 6)
            write_eval(tmp_path, variant, "frame_budget", 1, seed, "A_recovery", min(8, k + 1))
    # V3's clean track per seed: 7, 6, 7 of 8; V0's clean track (issue 11 files): 7, 7, 6 of 8
    for seed, k in zip(SEEDS, (7, 6, 7)):
        write_eval(tmp_path, "V3", "difficulty", 1, seed, "B_clean", k)
    vla = tmp_path / "vla"
    vla.mkdir()
    for seed, k in zip(SEEDS, (7, 7, 6)):
        eval_rows("V0", "none", 0, seed, "B_clean", k, with_budget=False).to_parquet(
            vla / f"v0_s{seed}_eval_clean_nominal.parquet", index=False)
    # data-efficiency runs of V2 / V3 at 0.5 and 1.5 (difficulty)
    for variant, (low, high) in {"V2": ((1, 2, 1), (5, 6, 5)), "V3": ((3, 2, 3), (7, 6, 7))}.items():
        for seed, kl, kh in zip(SEEDS, low, high):
            write_eval(tmp_path, variant, "difficulty", 0.5, seed, "A_recovery", kl)
            write_eval(tmp_path, variant, "difficulty", 1.5, seed, "A_recovery", kh)
    return tmp_path


def test_parse_eval_name_reads_every_field_and_rejects_bad_names():
    assert parse_eval_name("V2_difficulty_b0.5_s1234__A_recovery.parquet") == {
        "run_id": "V2_difficulty_b0.5_s1234", "variant": "V2", "matching": "difficulty", "budget": 0.5,
        "training_seed": 1234, "kind": "A_recovery"}
    assert parse_eval_name("V3_frame_budget_b1_s2026__A_recovery.parquet")["matching"] == "frame_budget"
    assert parse_eval_name("V0_none_b0_s42__G_recovery.parquet")["budget"] == 0.0
    with pytest.raises(ValueError, match="unknown eval kind 'C_recovery'"):
        parse_eval_name("V3_difficulty_b1_s42__C_recovery.parquet")
    with pytest.raises(ValueError, match="expected '<variant>_<matching>"):
        parse_eval_name("V3_difficulty_s42__A_recovery.parquet")


def test_load_labels_columns_and_takes_v0_b_from_the_vla_files(data):
    evals = load_downstream_evals(data)
    labelled = evals[evals["column"].notna()]
    # V0's protocol A rows count in both A columns (the paper lists V0 in both)
    v0_a = labelled[(labelled["variant"] == "V0") & (labelled["protocol"] == "A")]
    assert sorted(v0_a["column"].unique()) == ["A_difficulty", "A_frames"] and len(v0_a) == 2 * 3 * 8
    # budgets other than 1.0 are outside the Table IV view
    assert evals.loc[evals["budget"].isin([0.5, 1.5]), "column"].isna().all()
    assert len(evals[evals["budget"].isin([0.5, 1.5])]) == 2 * 2 * 3 * 8
    v0_b = labelled[(labelled["variant"] == "V0") & (labelled["column"] == "B_clean")]
    assert len(v0_b) == 24 and set(v0_b["source_file"]) == {f"v0_s{s}_eval_clean_nominal.parquet" for s in SEEDS}
    assert (v0_b["budget"] == 0.0).all()
    # frame-budget runs only in A_frames; B/G of difficulty main runs in their columns
    assert set(labelled.loc[labelled["matching"] == "frame_budget", "column"]) == {"A_frames"}
    assert set(labelled.loc[labelled["kind"] == "G_recovery", "variant"]) == {"V0"}


def test_load_empty_folder_and_contradicting_file(tmp_path):
    assert load_downstream_evals(tmp_path).empty
    path = write_eval(tmp_path, "V3", "difficulty", 1, 42, "A_recovery", 3)
    table = pd.read_parquet(path)
    table["training_seed"] = 7
    table.to_parquet(path, index=False)
    with pytest.raises(ValueError, match="column 'training_seed' holds \\['7'\\]; the file name says 42"):
        load_downstream_evals(tmp_path)


def test_evals_are_keyed_by_their_columns_and_each_file_holds_one_key(tmp_path):
    """The loader reads the key from the rows: a file mixing two keys, a key its name does not spell, a
    table without a budget, and a V0 Protocol B table whose rows are not V0's are refused, naming file and
    column."""
    path = write_eval(tmp_path, "V3", "difficulty", 1, 42, "A_recovery", 3)
    evals = load_downstream_evals(tmp_path)
    assert set(evals["run_id"]) == {"V3_difficulty_b1_s42"} and set(evals["kind"]) == {"A_recovery"}
    mixed = pd.concat([eval_rows("V3", "difficulty", 1, 42, "A_recovery", 3),
                       eval_rows("V3", "difficulty", 1, 1234, "A_recovery", 3)], ignore_index=True)
    mixed.to_parquet(path, index=False)
    with pytest.raises(ValueError, match=f"{path.name}: column 'training_seed' holds \\['1234', '42'\\]; an eval "
                                         "table holds the rows of one policy"):
        load_downstream_evals(tmp_path)
    eval_rows("V3", "difficulty", 1.5, 42, "A_recovery", 3).to_parquet(path, index=False)
    with pytest.raises(ValueError, match="column 'budget' holds \\[1.5\\]; the file name says 1"):
        load_downstream_evals(tmp_path)
    eval_rows("V3", "difficulty", 1, 42, "B_clean", 3).to_parquet(path, index=False)
    with pytest.raises(ValueError, match="column 'protocol' holds \\['B'\\]; the file name says 'A'"):
        load_downstream_evals(tmp_path)
    eval_rows("V3", "difficulty", 1, 42, "A_recovery", 3, with_budget=False).to_parquet(path, index=False)
    with pytest.raises(ValueError, match="no column 'budget'"):
        load_downstream_evals(tmp_path)
    path.unlink()
    vla = tmp_path / "vla"
    vla.mkdir()
    v0 = vla / "v0_s42_eval_disturbed_nominal.parquet"
    eval_rows("V0", "none", 0, 42, "B_clean", 3, with_budget=False).to_parquet(v0, index=False)
    with pytest.raises(ValueError, match=f"{v0.name}: column 'track' holds \\['clean'\\]; the file name says "
                                         "'disturbed'"):
        load_downstream_evals(tmp_path)
    eval_rows("V0", "none", 0, 42, "B_disturbed", 3, with_budget=False).to_parquet(v0, index=False)
    rows = load_downstream_evals(tmp_path)
    assert len(rows) == 8 and set(rows["column"]) == {"B_disturbed"} and (rows["budget"] == 0.0).all()


def test_table_iv_cell_against_hand_values_and_scipy_t(data):
    table = table_iv(load_downstream_evals(data)).set_index(["column", "variant"])
    cell = table.loc[("A_difficulty", "V3")]
    rates = np.array([4, 5, 6]) / 8  # 0.5, 0.625, 0.75
    assert cell["n_seeds"] == 3 and cell["seeds"] == "42, 1234, 2026"
    assert cell["mean_rate"] == pytest.approx(0.625)
    assert cell["sd_between_seeds"] == pytest.approx(0.125)
    # scipy: t interval on n - 1 = 2 df around the mean of the seed-level rates
    low, high = stats.t.interval(0.95, 2, loc=rates.mean(), scale=stats.sem(rates))
    assert cell["lower"] == pytest.approx(low) and cell["upper"] == pytest.approx(high)
    assert cell["df"] == 2
    assert (cell["successes"], cell["attempts"]) == (15, 24) and cell["pooled_rate"] == pytest.approx(15 / 24)
    assert cell["paper_pct"] == 34.6
    assert np.isnan(table.loc[("A_difficulty", "V4"), "paper_pct"])
    # V0 in both A columns, the same numbers
    assert table.loc[("A_frames", "V0"), "mean_rate"] == pytest.approx(4 / 24)
    # a clipped lower bound: V0's A rates 1/8, 1/8, 2/8 give mean - half-width < 0
    assert table.loc[("A_difficulty", "V0"), "lower"] == 0.0
    # cells without data are listed, empty
    empty = table.loc[("B_disturbed", "V3")]
    assert empty["n_seeds"] == 0 and np.isnan(empty["mean_rate"]) and empty["paper_pct"] == 63.4
    assert len(table) == 25


def test_table_iv_with_one_seed_has_no_interval(tmp_path):
    write_eval(tmp_path, "V3", "difficulty", 1, 42, "A_recovery", 3)
    cell = table_iv(load_downstream_evals(tmp_path)).set_index(["column", "variant"]).loc[("A_difficulty", "V3")]
    assert cell["n_seeds"] == 1 and cell["mean_rate"] == pytest.approx(3 / 8) and np.isnan(cell["lower"])


def test_table_iv_rejects_unknown_column_label(data):
    evals = load_downstream_evals(data)
    evals.loc[evals.index[0], "column"] = "A_typo"
    with pytest.raises(ValueError, match="unknown label\\(s\\) \\['A_typo'\\]"):
        table_iv(evals)


def test_per_bin_rates_counts_by_hand(data):
    bins = per_bin_rates(load_downstream_evals(data)).set_index(["column", "variant", "bin"])
    # V3 seed 42: 4 successes = start 0 (hard) x2, start 1 (medium) x2; seed 1234: + start 2 (easy) x1;
    # seed 2026: starts 0, 1, 2 all -> hard = starts 0 and 3: 2+2+2 successes of 3 x 4 attempts
    hard = bins.loc[("A_difficulty", "V3", "hard")]
    assert (hard["successes"], hard["attempts"]) == (6, 12)
    easy = bins.loc[("A_difficulty", "V3", "easy")]
    assert (easy["successes"], easy["attempts"]) == (0 + 1 + 2, 6)
    assert easy["mean_rate"] == pytest.approx(np.mean([0, 0.5, 1.0]))


def agreement_rows():
    """Attempts by hand (one row each), with the answer per Table IV cell.

    A_difficulty / V3, 2 seeds x 3 states x 5 attempts: seed 42 gives 5/5, 0/5 and 2/5 (the one mixed
    pair), seed 1234 gives 5/5, 5/5, 0/5: 17 of 30 attempts. A_difficulty / V0, 1 seed, unbalanced: state
    s0 2/2, state s1 0/4 (pooled 2/6, state mean 1/2). G / V1 (listed first here, last in the result): one
    seed, 2 states x 2 attempts, all fail. Rows with a null column (a budget run) that would add mixed
    pairs if counted.
    """
    rows = []

    def add(column, variant, seed, state, outcomes):
        for a, ok in enumerate(outcomes):
            rows.append({"column": column, "variant": variant, "training_seed": seed, "start_id": state,
                         "attempt_index": a, "success": bool(ok), "protocol": "A" if column != "G" else "G"})

    add("G", "V1", 42, "G-s0", [0, 0])
    add("G", "V1", 42, "G-s1", [0, 0])
    for seed, counts in {42: (5, 0, 2), 1234: (5, 5, 0)}.items():
        for j, k in enumerate(counts):
            add("A_difficulty", "V3", seed, f"A-s{j}", [1] * k + [0] * (5 - k))
    add("A_difficulty", "V0", 2026, "A-s0", [1, 1])
    add("A_difficulty", "V0", 2026, "A-s1", [0, 0, 0, 0])
    add(None, "V3", 42, "A-s0", [1, 0, 1, 0, 1])
    return pd.DataFrame(rows)


def test_attempt_agreement_every_field_by_hand():
    table = attempt_agreement(agreement_rows())
    assert list(table.columns) == ["column", "variant", "policies", "states", "pairs", "attempts_per_pair",
                                   "mixed_pairs", "mixed_share", "pooled_attempt_rate", "state_rate"]
    # Table IV column order, then variant order; the null-column rows are not a cell
    assert list(zip(table["column"], table["variant"])) == [("A_difficulty", "V0"), ("A_difficulty", "V3"),
                                                            ("G", "V1")]
    cells = table.set_index(["column", "variant"])
    v3 = cells.loc[("A_difficulty", "V3")]
    assert (v3["policies"], v3["states"], v3["pairs"], v3["mixed_pairs"]) == (2, 3, 6, 1)
    assert v3["attempts_per_pair"] == 5.0 and v3["mixed_share"] == pytest.approx(1 / 6)
    assert v3["pooled_attempt_rate"] == pytest.approx(17 / 30)
    assert v3["state_rate"] == pytest.approx(np.mean([1, 0, 0.4, 1, 1, 0]))
    v0 = cells.loc[("A_difficulty", "V0")]
    assert (v0["policies"], v0["states"], v0["pairs"], v0["mixed_pairs"]) == (1, 2, 2, 0)
    assert v0["attempts_per_pair"] == 3.0 and v0["mixed_share"] == 0.0
    assert v0["pooled_attempt_rate"] == pytest.approx(2 / 6) and v0["state_rate"] == pytest.approx(0.5)
    g = cells.loc[("G", "V1")]
    assert (g["policies"], g["states"], g["pairs"], g["mixed_pairs"], g["attempts_per_pair"]) == (1, 2, 2, 0, 2.0)
    assert g["pooled_attempt_rate"] == 0.0 and g["state_rate"] == 0.0
    # nothing in Table IV: an empty table with the same columns
    empty = attempt_agreement(agreement_rows().assign(column=None))
    assert empty.empty and list(empty.columns) == list(table.columns)


def test_attempt_agreement_on_loaded_evals(data):
    # eval_rows: successes fill state-major, 2 attempts per state; V3 A_difficulty seeds 4, 5, 6 of 8 ->
    # only seed 1234's third state (1 of 2) is mixed; V0 appears in both A columns
    cells = attempt_agreement(load_downstream_evals(data)).set_index(["column", "variant"])
    v3 = cells.loc[("A_difficulty", "V3")]
    assert (v3["policies"], v3["states"], v3["pairs"], v3["mixed_pairs"]) == (3, 4, 12, 1)
    assert v3["pooled_attempt_rate"] == pytest.approx(15 / 24) and v3["state_rate"] == pytest.approx(15 / 24)
    assert cells.loc[("A_frames", "V0"), "pairs"] == cells.loc[("A_difficulty", "V0"), "pairs"] == 12


def test_attempt_agreement_names_missing_columns_and_repeated_attempts():
    rows = agreement_rows()
    with pytest.raises(KeyError, match="downstream evals is missing column\\(s\\) \\['start_id'\\]"):
        attempt_agreement(rows.drop(columns=["start_id"]))
    with pytest.raises(KeyError, match="missing column\\(s\\) \\['attempt_index'\\]"):
        attempt_agreement(rows.drop(columns=["attempt_index"]))
    with pytest.raises(ValueError, match="repeat an attempt"):
        attempt_agreement(pd.concat([rows, rows.iloc[[0]]], ignore_index=True))


def test_paired_comparisons_against_scipy_welch(data):
    evals = load_downstream_evals(data)
    result = paired_comparisons(evals).set_index(["column", "comparison"])
    row = result.loc[("A_difficulty", "V3 − V2")]
    v2, v3 = np.array([3, 4, 3]) / 8, np.array([4, 5, 6]) / 8
    welch = stats.ttest_ind(v3, v2, equal_var=False)  # scipy Welch t on seed-level rates
    ci = welch.confidence_interval(0.95)
    assert row["status"] == "ok" and row["method"] == "welch_t"
    assert row["difference"] == pytest.approx(v3.mean() - v2.mean())
    assert row["lower"] == pytest.approx(ci.low) and row["upper"] == pytest.approx(ci.high)
    assert row["df"] == pytest.approx(welch.df) and row["p_value"] == pytest.approx(welch.pvalue)
    assert row["n_states"] == 4 and row["n_rows_dropped"] == 0
    assert len(result) == 4 * 5
    assert set(result.index.get_level_values(1)) == {f"{b} − {a}" for a, b in COMPARISONS}
    # G has V0 only: every comparison there is empty with the reason
    assert "V3 has 0 training seed(s)" in result.loc[("G", "V3 − V0"), "status"]


def test_clean_non_inferiority_against_scipy_one_sided_welch(data):
    result = clean_non_inferiority(load_downstream_evals(data))
    v0, v3 = np.array([7, 7, 6]) / 8, np.array([7, 6, 7]) / 8
    # scipy: one-sided Welch interval of v3 - v0 (alternative "greater" gives the lower bound)
    low = stats.ttest_ind(v3, v0, equal_var=False, alternative="greater").confidence_interval(0.95).low
    assert result["status"] == "ok" and result["margin"] == 0.05
    assert result["difference"] == pytest.approx(0.0)
    assert result["lower_bound"] == pytest.approx(low)
    assert result["non_inferior"] == bool(low > -0.05)


def test_clean_non_inferiority_says_which_arm_is_missing(tmp_path):
    write_eval(tmp_path, "V3", "difficulty", 1, 42, "B_clean", 3)
    result = clean_non_inferiority(load_downstream_evals(tmp_path))
    assert "V0 has 0 training seed(s)" in result["status"] and "V3 has 1 training seed(s)" in result["status"]


def acquisition_tables():
    v1 = pd.DataFrame({"variant": "V1", "start_id": ["a", "a", "b", "c"], "success": [False, True, True, False],
                       "kept": [False, True, True, False], "sim_steps": [240, 100, 80, 240],
                       "n_frames": [0, 120, 100, 0], "wall_time_s": [2.0, 1.0, 1.0, 2.0]})
    v3 = pd.DataFrame({"variant": "V3", "start_id": ["x", "y", "y"], "success": [True, False, True],
                       "kept": [True, False, True], "sim_steps": [60, 240, 90], "n_frames": [80, 0, 110],
                       "wall_time_s": [1.0, 3.0, 1.0]})
    return {"V1": v1, "V3": v3}


def test_acquisition_cost_by_hand():
    branch = pd.DataFrame({"state_id": ["s1", "s1", "s2"], "policy_steps": [100, 200, 700]})
    assert measurement_steps(branch) == {"trials": 3, "states": 2, "sim_steps": 1000.0}
    cost = acquisition_cost(acquisition_tables(), branch).set_index("variant")
    v1, v3 = cost.loc["V1"], cost.loc["V3"]
    assert (v1["starts"], v1["attempts"], v1["kept_demos"], v1["failed_attempts"]) == (3, 4, 2, 2)
    assert v1["sim_steps_attempts"] == 660 and v1["sim_steps_failed"] == 480 and v1["frames_kept"] == 220
    assert v1["sim_steps_per_demo"] == 330 and v1["wall_time_per_demo_s"] == 3.0
    assert v1["measurement_sim_steps"] == 0 and v1["total_sim_steps"] == 660  # V1 needs no measurement
    assert v3["measurement_sim_steps"] == 1000 and v3["total_sim_steps"] == 1390
    assert v3["total_sim_steps_per_demo"] == 695 and v3["sim_steps_failed"] == 240
    no_branch = acquisition_cost(acquisition_tables()).set_index("variant")
    assert np.isnan(no_branch.loc["V3", "measurement_sim_steps"]) and no_branch.loc["V1", "total_sim_steps"] == 660


def test_acquisition_cost_names_bad_input():
    tables = acquisition_tables()
    with pytest.raises(KeyError, match="sim_steps"):
        acquisition_cost({"V1": tables["V1"].drop(columns="sim_steps")})
    with pytest.raises(ValueError, match="column 'variant' holds \\['V3'\\], expected \\['V2'\\]"):
        acquisition_cost({"V2": tables["V3"]})
    with pytest.raises(KeyError, match="policy_steps"):
        measurement_steps(pd.DataFrame({"state_id": ["s"]}))


def manifest_rows():
    """Training manifest rows: demos per run = 10 x budget (V2) / 10 x budget (V3); frames per demo 100 / 80."""
    rows = []
    for variant, frames_per_demo in (("V2", 100), ("V3", 80)):
        for budget in (0.5, 1.0, 1.5):
            n = int(10 * budget)
            for seed in SEEDS:
                for d in range(n):
                    rows.append({"matching": "difficulty", "budget": budget, "variant": variant, "training_seed": seed,
                                 "demo_id": f"{variant}-{d}", "run_demos": n, "run_frames": n * frames_per_demo})
    return pd.DataFrame(rows)


def test_budget_curves_axes_by_hand_and_r_q(data):
    evals = load_downstream_evals(data)
    acquisition = pd.DataFrame({"variant": ["V2", "V3"], "sim_steps_per_demo": [300.0, 200.0]})
    curves = budget_curves(evals, manifest_rows(), acquisition, measurement_sim_steps=5000.0)
    points = curves.points.set_index(["variant", "budget"])
    # frames: one shared reference = mean of V2's and V3's frames at budget 1.0 = (1000 + 800) / 2 = 900
    assert curves.reference_frames == 900
    assert points.loc[("V3", 1.5), "frames"] == pytest.approx(15 * 80 / 900)
    assert points.loc[("V2", 0.5), "frames"] == pytest.approx(5 * 100 / 900)
    assert points.loc[("V3", 0.5), "demonstrations"] == 0.5
    # cost: measurement 5000 + 200 per demo x 15 demos
    assert points.loc[("V3", 1.5), "cost_sim_steps"] == 5000 + 200 * 15
    assert points.loc[("V2", 1.0), "mean_rate"] == pytest.approx(np.mean([3, 4, 3]) / 8)
    assert points.loc[("V3", 0.5), "n_seeds"] == 3
    budgets, tables = curves.curve("V3", "frames")
    np.testing.assert_allclose(budgets, [400 / 900, 800 / 900, 1200 / 900])
    assert [len(t) for t in tables] == [24, 24, 24]
    # the curves feed efficiency_ratio; with no seed variance issues the point R_q is the hand value
    b_u, t_u = curves.curve("V2", "demonstrations")
    b_t, t_t = curves.curve("V3", "demonstrations")
    s_u = [np.mean(t.groupby("training_seed")["success"].mean()) for t in t_u]
    s_t = [np.mean(t.groupby("training_seed")["success"].mean()) for t in t_t]
    q = 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = efficiency_ratio(b_u, None, b_t, None, q, outcomes_uniform=t_u, outcomes_targeted=t_t,
                             resampling=Resampling(n_resamples=200, rng=1))
    # hand interpolation: V2 curve 4/24, 10/24, 16/24 at 0.5 / 1 / 1.5; V3 8/24, 15/24, 20/24
    b_uniform = 1.0 + (q - 10 / 24) * 0.5 / (16 / 24 - 10 / 24)
    b_targeted = 0.5 + (q - 8 / 24) * 0.5 / (15 / 24 - 8 / 24)
    np.testing.assert_allclose(s_u, [4 / 24, 10 / 24, 16 / 24])
    np.testing.assert_allclose(s_t, [8 / 24, 15 / 24, 20 / 24])
    assert r.ratio == pytest.approx(b_uniform / b_targeted)
    assert r.n_seeds == 3 and np.isfinite(r.lower)
    assert overlap_level(curves) == pytest.approx((8 / 24 + 16 / 24) / 2)


def test_budget_curves_names_missing_manifest_run_and_axis(data):
    evals = load_downstream_evals(data)
    manifest = manifest_rows()
    with pytest.raises(ValueError, match="no rows for evaluated run\\(s\\) \\['V3 budget 1.5 seed 42'\\]"):
        budget_curves(evals, manifest[~((manifest["variant"] == "V3") & (manifest["budget"] == 1.5)
                                       & (manifest["training_seed"] == 42))])
    curves = budget_curves(evals, manifest)
    assert any("total-cost axis is undefined" in n for n in curves.notes)
    with pytest.raises(ValueError, match="axis 'cost_sim_steps' is undefined"):
        curves.curve("V2", "cost_sim_steps")
    with pytest.raises(ValueError, match="frames_reference"):
        budget_curves(evals, manifest, frames_reference="mine")


@pytest.mark.filterwarnings("ignore:.*bootstrap resamples")
def test_budget_curves_fall_back_when_seeds_differ(data):
    # a missing seed at one budget: efficiency_ratio names its fallback (seeds not labelled across budgets)
    (data / "downstream" / "eval" / "V3_difficulty_b0.5_s2026__A_recovery.parquet").unlink()
    curves = budget_curves(load_downstream_evals(data), manifest_rows())
    assert curves.points.set_index(["variant", "budget"]).loc[("V3", 0.5), "n_seeds"] == 2
    b_u, t_u = curves.curve("V2", "demonstrations")
    b_t, t_t = curves.curve("V3", "demonstrations")
    with pytest.warns(SeedIntervalFallbackWarning):
        efficiency_ratio(b_u, None, b_t, None, 0.5, outcomes_uniform=t_u, outcomes_targeted=t_t,
                         resampling=Resampling(n_resamples=100, rng=1))


def unit_log():
    return pd.DataFrame({
        "unit_id": ["record/V1", "record/V3", "train/V3_difficulty_b1_s42", "train/V3_difficulty_b1_s42",
                    "eval/V3_difficulty_b1_s42__A_recovery", "match"],
        "stage": ["record", "record", "train", "train", "eval", "match"],
        "status": ["done", "done", "done", "done", "done", "skipped"],
        "wall_time_s": [100.0, 300.0, 50.0, 70.0, 20.0, 0.0],
        "finished_utc": "2026-12-17T00:00:00+00:00", "host": "h", "executor": "local", "config": "c", "detail": "{}",
    })


def test_campaign_times_by_hand():
    times = campaign_times(unit_log()).set_index("stage")
    assert times.loc["record", "units_done"] == 2 and times.loc["record", "total_wall_time_s"] == 400
    assert times.loc["record", "mean_wall_time_s"] == 200
    # the same unit logged twice: the last done row counts
    assert times.loc["train", "units_done"] == 1 and times.loc["train", "total_wall_time_s"] == 70
    assert times.loc["match", "units_done"] == 0 and np.isnan(times.loc["match", "mean_wall_time_s"])
    assert times.loc["total", "total_wall_time_s"] == 490 and times.loc["total", "units_done"] == 4
    bad = unit_log()
    bad.loc[0, "stage"] = "recrod"
    with pytest.raises(ValueError, match="unknown value\\(s\\) \\['recrod'\\]"):
        campaign_times(bad)
    with pytest.raises(KeyError, match="wall_time_s"):
        campaign_times(unit_log().drop(columns="wall_time_s"))


def test_planned_units_counts_and_progress():
    planned = planned_units()
    train = planned[planned["stage"] == "train"]
    assert len(train) == 4 * 2 * 3 + 2 * 2 * 3  # main runs + data-efficiency runs
    evals = planned[planned["stage"] == "eval"]
    # main difficulty: 4 kinds x 12 runs; main frame_budget: A only x 12; budget runs: A x 12; V0: 2 kinds x 3
    assert len(evals) == 4 * 12 + 12 + 12 + 2 * 3
    progress = unit_progress(planned, unit_log(), present_outputs=["eval/V0_none_b0_s42__A_recovery"])
    done = set(progress.loc[progress["done"], "unit_id"])
    assert done == {"record/V1", "record/V3", "train/V3_difficulty_b1_s42", "eval/V3_difficulty_b1_s42__A_recovery",
                    "match", "eval/V0_none_b0_s42__A_recovery"}
    assert progress.set_index("unit_id").loc["train/V3_difficulty_b1_s42", "wall_time_s"] == 70


def test_planned_units_of_a_config_are_its_plan():
    # hand-listed: 1 nominal, 2 records, match, 2 runs (V2/V3 difficulty b1 s7), their A evals, V0's 3 A evals
    config = DownstreamConfig.from_dict(dict(variants=("V2", "V3"), matchings=("difficulty",), budgets=(1.0,), budget_variants=(),
                              training_seeds=(7,), nominal_datasets={"nominal_a": 5}, evals_main=("A_recovery",),
                              evals_v0=("A_recovery",), evals_main_matchings={}))
    planned = planned_units(config)
    assert planned["unit_id"].tolist() == [
        "nominal/nominal_a", "record/V2", "record/V3", "match", "train/V2_difficulty_b1_s7",
        "train/V3_difficulty_b1_s7", "eval/V2_difficulty_b1_s7__A_recovery", "eval/V3_difficulty_b1_s7__A_recovery",
        "eval/V0_none_b0_s42__A_recovery", "eval/V0_none_b0_s1234__A_recovery", "eval/V0_none_b0_s2026__A_recovery"]
    rows = planned.set_index("unit_id")
    # the nominal dataset's recording seed (5) is not a training seed
    assert np.isnan(rows.loc["nominal/nominal_a", "training_seed"]) and rows.loc["record/V3", "variant"] == "V3"
    assert rows.loc["train/V3_difficulty_b1_s7", ["run_id", "budget", "training_seed", "main"]].tolist() == [
        "V3_difficulty_b1_s7", 1.0, 7, True]
    assert rows.loc["eval/V0_none_b0_s1234__A_recovery", ["variant", "matching", "budget", "kind"]].tolist() == [
        "V0", "none", 0.0, "A_recovery"]


def test_functions_accept_a_campaign_with_nothing_evaluated(tmp_path):
    evals = load_downstream_evals(tmp_path)
    table = table_iv(evals)
    assert len(table) == 25 and (table["n_seeds"] == 0).all()
    assert per_bin_rates(evals).empty
    assert (paired_comparisons(evals)["status"] != "ok").all()
    assert "V0 has 0 training seed(s)" in clean_non_inferiority(evals)["status"]
    curves = budget_curves(evals, manifest_rows())
    assert curves.points.empty and np.isnan(overlap_level(curves))
    with pytest.raises(ValueError, match="variant 'V2' has no budget points"):
        curves.curve("V2", "demonstrations")
    assert acquisition_cost({}).empty


def test_campaign_projection_scales_measured_means_by_planned_units():
    # hand-computed: train mean (600 + 500) / 2 = 550 s × 4 planned = 2 200 core-s, 2 left → 1 100;
    # eval A mean 300 s × 3 = 900, 1 left → 300; eval B never timed → unmeasured, left out of the total.
    progress = pd.DataFrame({
        "unit_id": ["train/a", "train/b", "train/c", "train/d", "eval/a__A", "eval/b__A", "eval/c__A", "eval/a__B",
                    "match"],
        "stage": ["train"] * 4 + ["eval"] * 4 + ["match"],
        "kind": [None] * 4 + ["A_recovery"] * 3 + ["B_clean", None],
        "done": [True, True, False, False, True, True, False, False, True],
        "wall_time_s": [600.0, 500.0, np.nan, np.nan, 280.0, 320.0, np.nan, np.nan, 2.0],
    })
    out = campaign_projection(progress, workers=2).set_index("group")
    assert list(out.index) == ["match", "train", "eval A_recovery", "eval B_clean", "total"]
    assert out.loc["train", "projected_core_s"] == 2200.0 and out.loc["train", "remaining_core_s"] == 1100.0
    assert out.loc["eval A_recovery", "mean_wall_time_s"] == 300.0
    assert out.loc["eval A_recovery", "remaining_core_s"] == 300.0
    assert np.isnan(out.loc["eval B_clean", "mean_wall_time_s"]) and out.loc["eval B_clean", "timed"] == 0
    assert out.loc["total", "projected_core_s"] == 2.0 + 2200.0 + 900.0
    assert out.loc["total", "remaining_wall_s"] == (1100.0 + 300.0) / 2
    assert out.loc["total", "unmeasured"] == "eval B_clean" and out.loc["total", "planned"] == 9
    with pytest.raises(ValueError, match="workers"):
        campaign_projection(progress, workers=0)
    with pytest.raises(KeyError, match="kind"):
        campaign_projection(progress.drop(columns="kind"))


def test_floored_comparisons_give_the_welch_row_and_its_floor(data):
    # The same Welch difference as paired_comparisons, plus the floor of each arm's seed-level SD,
    # sqrt(MS_int / k) of its seeds x starts cells (statsmodels two-way OLS residual mean square).
    import statsmodels.formula.api as smf

    from kintsugi_stats.downstream.comparisons import floored_comparisons

    evals = load_downstream_evals(data)
    floors = floored_comparisons(evals).set_index(["column", "comparison"])
    welch = paired_comparisons(evals).set_index(["column", "comparison"])
    row = floors.loc[("A_difficulty", "V3 − V2")]
    assert row["status"] == "ok"
    for column in ("difference", "se", "lower", "upper", "df"):
        assert row[column] == pytest.approx(welch.loc[("A_difficulty", "V3 − V2"), column])
    rows = evals[(evals["column"] == "A_difficulty") & (evals["variant"] == "V2")]
    cells = rows.groupby(["training_seed", "start_id"])["success"].mean().rename("y").reset_index()
    ms_int = smf.ols("y ~ C(training_seed) + C(start_id)", data=cells).fit().mse_resid
    assert row["sd_floor_a"] == pytest.approx(np.sqrt(ms_int / cells["start_id"].nunique()))
    assert row["se_floored"] >= row["se"] and row["floor_binds"] == (row["se_floored"] > row["se"] + 1e-15)
    assert "V3 has 0 training seed(s)" in floors.loc[("G", "V3 − V0"), "status"]
    assert len(floors) == len(welch)
