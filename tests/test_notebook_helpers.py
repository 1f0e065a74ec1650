"""Helpers moved out of the report notebooks (pages 08-13): success rates, divergence counts, page cells.

Every expected value is computed by hand from a small table, and Wilson bounds against statsmodels'
``proportion_confint(method="wilson")`` at the package's critical value.
"""

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.proportion import proportion_confint

from kintsugi_stats.display.cells import DASH, quantity
from kintsugi_stats.display.coverage import panel_labels
from kintsugi_stats.display.horizon import episode_class_tables, starts_in_episodes
from kintsugi_stats.display.rates import RATE_LABEL, count_cells, count_column, rate_table
from kintsugi_stats.display.records import FIELD_COLUMNS, record_fields, record_table
from kintsugi_stats.divergence import PROFILES, divergence_by_profile, divergence_counts
from kintsugi_stats.horizon import decomposition_by_group
from kintsugi_stats.intervals import WILSON_Z
from kintsugi_stats.success_rates import RATE_COLUMNS, mean_of_seed_rates, success_rates, wilson_rates

# independent reference: statsmodels' Wilson score interval at the package's two-sided critical value
ALPHA = 2 * (1 - stats.norm.cdf(WILSON_Z))


def wilson_reference(k: int, n: int) -> tuple[float, float]:
    return proportion_confint(k, n, alpha=ALPHA, method="wilson")


def wilson_text(k: int, n: int) -> str:
    lower, upper = wilson_reference(k, n)
    return f"{100 * k / n:.1f} % [{100 * lower:.1f}, {100 * upper:.1f}]"


@pytest.fixture
def attempts() -> pd.DataFrame:
    # seed 1: 2 of 3 clean, 1 of 2 disturbed; seed 2: 0 of 2 clean, 3 of 4 disturbed
    rows = [(1, "clean", True), (1, "clean", True), (1, "clean", False), (1, "disturbed", True),
            (1, "disturbed", False), (2, "clean", False), (2, "clean", False), (2, "disturbed", True),
            (2, "disturbed", True), (2, "disturbed", False), (2, "disturbed", True)]
    return pd.DataFrame(rows, columns=["training_seed", "track", "success"])


# ---------------------------------------------------------------------------------------- success rates


def test_success_rates_counts_and_wilson_bounds(attempts):
    rates = success_rates(attempts, ["training_seed", "track"])
    assert list(rates.columns) == ["training_seed", "track", "successes", "attempts", *RATE_COLUMNS]
    assert rates[["training_seed", "track"]].values.tolist() == [[1, "clean"], [1, "disturbed"], [2, "clean"],
                                                                 [2, "disturbed"]]
    assert rates["successes"].tolist() == [2, 1, 0, 3] and rates["attempts"].tolist() == [3, 2, 2, 4]
    assert rates["rate"].tolist() == [2 / 3, 1 / 2, 0.0, 3 / 4]
    for row in rates.itertuples():
        lower, upper = wilson_reference(row.successes, row.attempts)
        assert row.wilson_lower == pytest.approx(lower, abs=1e-12)
        assert row.wilson_upper == pytest.approx(upper, abs=1e-12)
    # by hand, 2 of 3: (p + z²/2n ± z √(p(1−p)/n + z²/4n²)) / (1 + z²/n) = [0.2077, 0.9385]
    assert rates.loc[0, "wilson_lower"] == pytest.approx(0.2077, abs=1e-4)
    assert rates.loc[0, "wilson_upper"] == pytest.approx(0.9385, abs=1e-4)


def test_success_rates_one_column_and_input_checks(attempts):
    per_seed = success_rates(attempts, "training_seed")
    assert per_seed["training_seed"].tolist() == [1, 2]
    assert per_seed["successes"].tolist() == [3, 3] and per_seed["attempts"].tolist() == [5, 6]
    zero_one = success_rates(attempts.assign(success=attempts["success"].astype(int)), "training_seed")
    pd.testing.assert_frame_equal(zero_one, per_seed)
    with pytest.raises(KeyError, match="'variant'"):
        success_rates(attempts, "variant")
    with pytest.raises(KeyError, match="'won'"):
        success_rates(attempts, "training_seed", outcome="won")
    with pytest.raises(ValueError, match="'success' must hold only booleans or 0/1"):
        success_rates(attempts.assign(success=2), "training_seed")
    with pytest.raises(ValueError, match="at least one grouping column"):
        success_rates(attempts, [])


def test_wilson_rates_keeps_rows_and_checks_counts():
    counts = pd.DataFrame({"run": ["A", "B"], "successes": [1, 0], "attempts": [1, 2]}, index=[7, 3])
    rates = wilson_rates(counts)
    assert list(rates.index) == [7, 3] and rates["run"].tolist() == ["A", "B"]
    assert rates["rate"].tolist() == [1.0, 0.0]
    assert rates.loc[7, "wilson_upper"] == pytest.approx(1.0) and rates.loc[3, "wilson_lower"] == pytest.approx(0.0)
    assert rates.loc[7, "wilson_lower"] == pytest.approx(wilson_reference(1, 1)[0], abs=1e-12)
    assert "rate" not in counts.columns  # a copy, the input is left alone
    with pytest.raises(KeyError, match="'attempts'"):
        wilson_rates(counts.drop(columns="attempts"))
    with pytest.raises(ValueError):
        wilson_rates(counts.assign(successes=[3, 0]))


def test_mean_of_seed_rates_weighs_every_seed_the_same():
    # V1: seed 1 1 of 2, seed 2 3 of 3 → mean (0.5 + 1) / 2 = 0.75 (pooled would be 4/5 = 0.8);
    # V2: seed 1 0 of 1, seed 2 1 of 4 → (0 + 0.25) / 2 = 0.125
    rows = [("V1", 1, 1), ("V1", 1, 0), ("V1", 2, 1), ("V1", 2, 1), ("V1", 2, 1),
            ("V2", 1, 0), ("V2", 2, 0), ("V2", 2, 1), ("V2", 2, 0), ("V2", 2, 0)]
    outcomes = pd.DataFrame(rows, columns=["variant", "training_seed", "success"])
    means = mean_of_seed_rates(outcomes)
    assert means.index.tolist() == ["V1", "V2"] and means.index.name == "variant"
    assert means.tolist() == [0.75, 0.125]
    by_two = mean_of_seed_rates(outcomes.assign(column="G"), by=["column", "variant"])
    assert by_two.loc[("G", "V1")] == 0.75
    with pytest.raises(KeyError, match="'training_seed'"):
        mean_of_seed_rates(outcomes.drop(columns="training_seed"))


# ---------------------------------------------------------------------------------------- divergence


def test_divergence_counts_whole_table_and_per_group():
    table = pd.DataFrame({"variant": ["V1", "V1", "V2", "V2", "V2"],
                          "termination": ["unstable", "success", "unstable", "unstable", "timeout"]})
    whole = divergence_counts(table)
    assert whole.to_dict("records") == [{"diverged": 3, "rows": 5}]
    per_variant = divergence_counts(table, "variant")
    assert per_variant.to_dict("index") == {"V1": {"diverged": 1, "rows": 2}, "V2": {"diverged": 2, "rows": 3}}
    with pytest.raises(KeyError, match="'termination'"):
        divergence_counts(table.drop(columns="termination"))


def test_divergence_by_profile_hand_counts():
    hf, ho = "G-1-high_friction", "G-2-heavy_object"
    calibration = pd.DataFrame({"condition_id": [hf, hf, ho, ho, ho],
                                "termination": ["success", "timeout", "unstable", "unstable", "success"]})
    evaluation = pd.DataFrame({
        "track": ["recovery", "recovery", "recovery", "recovery", "nominal_start", "nominal_start"],
        "condition_id": [hf, hf, ho, ho, hf, ho],
        "termination": ["success", "timeout", "unstable", "success", "unstable", "success"],
        "success": [True, False, False, True, False, True],
    })
    result = divergence_by_profile(calibration, evaluation)
    assert PROFILES == ("high_friction", "heavy_object")
    assert result.to_dict("records") == [
        {"profile": "high_friction", "calibration_continuations": 2, "calibration_diverged": 0, "attempts": 2,
         "attempts_diverged": 0, "successes": 1, "recovery_rate": 0.5},
        {"profile": "heavy_object", "calibration_continuations": 3, "calibration_diverged": 2, "attempts": 2,
         "attempts_diverged": 1, "successes": 1, "recovery_rate": 0.5},
    ]  # the nominal-start rows (one diverged) do not count
    only_heavy = divergence_by_profile(calibration, evaluation, profiles=("heavy_object", "cold"))
    assert only_heavy["profile"].tolist() == ["heavy_object", "cold"]
    assert only_heavy.loc[1, ["calibration_continuations", "attempts", "successes"]].tolist() == [0, 0, 0]
    assert math.isnan(only_heavy.loc[1, "recovery_rate"])
    with pytest.raises(KeyError, match="'track'"):
        divergence_by_profile(calibration, evaluation.drop(columns="track"))


# ---------------------------------------------------------------------------------------- rate cells


def test_rate_table_and_count_cells(attempts):
    rates = success_rates(attempts, ["training_seed", "track"])
    shown = rate_table(rates, ["training_seed", "track"])
    assert list(shown.columns) == ["training_seed", "track", "successes", RATE_LABEL]
    assert shown["successes"].tolist() == ["2/3", "1/2", "0/2", "3/4"]
    assert shown[RATE_LABEL].tolist() == [wilson_text(2, 3), wilson_text(1, 2), wilson_text(0, 2), wilson_text(3, 4)]
    assert shown.loc[0, RATE_LABEL] == "66.7 % [20.8, 93.9]"
    assert rate_table(rates, [], decimals=2).loc[3, RATE_LABEL] == "75.00 % [30.06, 95.44]"
    with pytest.raises(KeyError, match="'wilson_lower'"):
        rate_table(rates.drop(columns="wilson_lower"), ["track"])

    cells = count_cells(attempts, ["training_seed", "track"])
    assert cells.to_dict() == {(1, "clean"): "2/3", (1, "disturbed"): "1/2", (2, "clean"): "0/2",
                               (2, "disturbed"): "3/4"}
    assert count_cells(attempts, "track").to_dict() == {"clean": "2/5", "disturbed": "4/6"}
    with pytest.raises(KeyError, match="'condition_id'"):
        count_cells(attempts, "condition_id")


def test_count_column_keeps_the_index():
    counts = pd.DataFrame({"diverged": [0, 12], "rows": [450, 450]}, index=pd.Index(["V1", "V2"], name="variant"))
    column = count_column(counts, "diverged", "rows")
    assert column.to_dict() == {"V1": "0/450", "V2": "12/450"} and column.index.name == "variant"
    with pytest.raises(KeyError, match="'successes'"):
        count_column(counts)


def test_quantity():
    assert quantity(4643048.0) == "4,643,048" and quantity(12) == "12" and quantity(np.int64(3000)) == "3,000"
    assert quantity(1234.56) == "1,234.6" and quantity(0.25) == "0.2"  # format()'s exact tie rounds half to even
    assert quantity(float("nan")) is None and quantity(math.inf) is None and quantity(None) is None
    with pytest.raises(TypeError, match="must be a number"):
        quantity("many")


# ---------------------------------------------------------------------------------------- records


def test_record_fields_walks_dicts_and_lists_in_order():
    record = {"primary": {"contrast": ["V3", "V2"], "effect": 0.058, "note": "Δ ≥ 0"},
              "stages": [{"name": "recipe", "labels": [7101, 7102]}, {"name": "campaign", "seeds": []}],
              "frozen": True, "open": None, "empty": {}}
    assert record_fields(record) == [
        ("primary.contrast", '"V3", "V2"'), ("primary.effect", "0.058"), ("primary.note", '"Δ ≥ 0"'),
        ("stages[0].name", '"recipe"'), ("stages[0].labels", "7101, 7102"),
        ("stages[1].name", '"campaign"'), ("stages[1].seeds", "[]"),
        ("frozen", "true"), ("open", "null"), ("empty", "{}"),
    ]
    frame = record_table(json.loads(json.dumps(record)))
    assert list(frame.columns) == list(FIELD_COLUMNS) and len(frame) == 10
    assert record_fields(3) == [("", "3")]


def test_record_fields_refuses_what_json_cannot_hold():
    with pytest.raises(TypeError, match="'a' has a non-string key 1"):
        record_fields({"a": {1: "x"}})
    with pytest.raises(TypeError, match=r"'a\.b' holds set"):
        record_fields({"a": {"b": {1, 2}}})


# ---------------------------------------------------------------------------------------- coverage panels


def test_panel_labels_move_shared_parts_into_the_title():
    rows = pd.DataFrame({"check": ["c", "c"], "method": ["welch", "welch"],
                         "setting": ["n_seeds=3, sd=0.05, effect=0", "n_seeds=3, sd=0.10, effect=0"]})
    assert panel_labels(rows) == ("c — welch — n_seeds=3, effect=0", ["sd=0.05", "sd=0.10"])
    mixed = rows.assign(method=["welch", "bootstrap"])
    assert panel_labels(mixed) == ("c — n_seeds=3, effect=0", ["welch · sd=0.05", "bootstrap · sd=0.10"])
    same = rows.assign(setting="n=3")
    assert panel_labels(same.assign(method=["welch", "bootstrap"])) == ("c — n=3", ["welch", "bootstrap"])
    assert panel_labels(rows.iloc[:1]) == ("c — welch", ["n_seeds=3, sd=0.05, effect=0"])


def test_panel_labels_wrap_without_cutting_and_check_input():
    long = ", ".join(f"part{k}=value{k}" for k in range(6))
    rows = pd.DataFrame({"check": ["c"], "method": ["m"], "setting": [long]})
    _, (label,) = panel_labels(rows)
    assert "\n" in label and max(len(line) for line in label.split("\n")) <= 46
    assert label.replace("\n", " ") == long
    with pytest.raises(KeyError, match="'setting'"):
        panel_labels(rows.drop(columns="setting"))
    with pytest.raises(ValueError, match="2 checks"):
        panel_labels(pd.concat([rows, rows.assign(check="d")]))
    with pytest.raises(ValueError, match="empty"):
        panel_labels(rows.iloc[:0])


# ---------------------------------------------------------------------------------------- horizon tables


def test_episode_class_tables_from_a_hand_decomposition():
    # e1: both below-τ checkpoints need more time → clock-only; e2: one not recoverable → not recoverable;
    # e3: no checkpoint below τ.  Groups: v0 = {e1, e2}, teacher = {e3}.
    decomposition = pd.DataFrame({
        "source_episode_id": ["e1", "e1", "e1", "e2", "e2", "e3"],
        "class": ["needs_more_time", "needs_more_time", "not_below", "not_recoverable", "unresolved", "not_below"],
    })
    episodes = pd.DataFrame({"episode_id": ["e1", "e2", "e3"], "source_group": ["v0", "v0", "teacher"]})
    groups = decomposition_by_group(decomposition, episodes, by=("source_group",))
    episode_table, checkpoint_table = episode_class_tables(groups)

    shown = episode_table.to_frame()
    assert list(shown.columns) == ["group", "episodes", "with a checkpoint below τ", "clock-only",
                                   "not recoverable", "unresolved"]
    assert shown["group"].tolist() == ["all", "source group: teacher", "source group: v0"]
    assert shown["episodes"].tolist() == ["3", "1", "2"]
    assert shown["with a checkpoint below τ"].tolist() == ["2", "0", "2"]
    assert shown.loc[0, "clock-only"] == "1/2: " + wilson_text(1, 2)
    assert shown.loc[2, "not recoverable"] == "1/2: " + wilson_text(1, 2)
    assert shown.loc[2, "unresolved"] == "0/2: " + wilson_text(0, 2)
    assert shown.loc[1, "clock-only"].startswith(DASH)  # no below-τ episode in the teacher group: footnoted
    assert any("no episode of this group has a checkpoint below τ" in line for line in episode_table.footnotes)

    checkpoints = checkpoint_table.to_frame()
    assert list(checkpoints.columns) == ["group", "checkpoints below τ", "… need more time", "… not recoverable",
                                         "… unresolved"]
    assert checkpoints.values.tolist() == [["all", "4", "2", "1", "1"], ["source group: teacher", "0", "0", "0", "0"],
                                           ["source group: v0", "4", "2", "1", "1"]]
    with pytest.raises(KeyError, match="'with_below'"):
        episode_class_tables(groups.drop(columns="with_below"))


def test_starts_in_episodes():
    starts = pd.DataFrame({"source_episode_id": ["e1", "e1", "e2", "e3", "e3"],
                           "variant": ["V3", "V2", "V3", "V4", "V3"]})
    assert starts_in_episodes(starts, ["e1", "e3"]) == "4 of 5 (V2 1, V3 2, V4 1)"
    assert starts_in_episodes(starts, pd.Series(["e2"])) == "1 of 5 (V3 1)"
    assert starts_in_episodes(starts, []) == "0 of 5 (none)"
    assert starts_in_episodes(None, ["e1"], absent="recovery_starts.parquet absent") == "recovery_starts.parquet absent"
    with pytest.raises(KeyError, match="'variant'"):
        starts_in_episodes(starts.drop(columns="variant"), ["e1"])
