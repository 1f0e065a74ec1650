"""The design module: variance components against planted simulations and statsmodels' ANOVA, power against
statsmodels' t-test power, group-sequential boundaries against published tables, the design file, the
shipped campaign's figures, and common random numbers in training (a seed label fixes initialisation and
batch draws for every variant)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kintsugi_stats import design as dz

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
DESIGN_FILE = DATA / "downstream" / "design.json"


# --------------------------------------------------------------------------- variance components


def _gaussian_table(sds: dict, a=3, b=4, c=5, n=2, rng=0) -> pd.DataFrame:
    """A balanced variant × label × state × attempt table with planted Gaussian components."""
    g = np.random.default_rng(rng)
    y = (np.arange(a)[:, None, None, None] * 0.1
         + g.normal(0, sds["label"], (1, b, 1, 1)) + g.normal(0, sds["variant_label"], (a, b, 1, 1))
         + g.normal(0, sds["state"], (1, 1, c, 1)) + g.normal(0, sds["variant_state"], (a, 1, c, 1))
         + g.normal(0, sds["label_state"], (1, b, c, 1)) + g.normal(0, sds["variant_label_state"], (a, b, c, 1))
         + g.normal(0, sds["attempt"], (a, b, c, n)))
    v, s, j, k = np.meshgrid(np.arange(a), np.arange(b), np.arange(c), np.arange(n), indexing="ij")
    return pd.DataFrame({"variant": np.array([f"V{i}" for i in range(a)])[v.ravel()], "training_seed": s.ravel(),
                         "start_id": np.char.add("s", j.ravel().astype(str)), "attempt_index": k.ravel(),
                         "success": y.ravel()})


PLANTED = {"label": 0.8, "variant_label": 0.5, "state": 1.0, "variant_state": 0.4, "label_state": 0.6,
           "variant_label_state": 0.7, "attempt": 0.5}


def test_mean_squares_equal_statsmodels_full_factorial_anova():
    import statsmodels.api as sm
    import statsmodels.formula.api as smf

    table = _gaussian_table(PLANTED, a=3, b=4, c=5, n=2, rng=1)
    ours = dz.variance_components(table).table.set_index("component")
    fit = smf.ols("success ~ C(variant) * C(training_seed) * C(start_id)", table).fit()
    reference = sm.stats.anova_lm(fit, typ=1)  # balanced: sequential sums of squares are the ANOVA's
    names = {"variant": "C(variant)", "label": "C(training_seed)", "state": "C(start_id)",
             "variant_label": "C(variant):C(training_seed)", "variant_state": "C(variant):C(start_id)",
             "label_state": "C(training_seed):C(start_id)",
             "variant_label_state": "C(variant):C(training_seed):C(start_id)", "attempt": "Residual"}
    for ours_name, ref_name in names.items():
        assert ours.loc[ours_name, "sum_sq"] == pytest.approx(reference.loc[ref_name, "sum_sq"], rel=1e-9)
        assert ours.loc[ours_name, "df"] == reference.loc[ref_name, "df"]


def test_method_of_moments_is_unbiased_for_planted_components():
    # Moment estimators are unbiased: the mean over replicates lies within 4 Monte Carlo SEs of the truth.
    estimates = {name: [] for name in dz.COMPONENTS}
    for rep in range(60):
        table = _gaussian_table(PLANTED, a=3, b=6, c=8, n=2, rng=100 + rep)
        vc = dz.variance_components(table)
        for name in dz.COMPONENTS:
            estimates[name].append(vc.variance(name, raw=True))
    for name, values in estimates.items():
        values = np.asarray(values)
        se = values.std(ddof=1) / np.sqrt(values.size)
        assert abs(values.mean() - PLANTED[name] ** 2) < 4 * se + 1e-12, (name, values.mean(), PLANTED[name] ** 2)


def test_rate_level_identity_with_seed_rate_anova_and_statsmodels():
    import statsmodels.api as sm
    import statsmodels.formula.api as smf

    table = _gaussian_table(dict(PLANTED, label=2.0), a=4, b=6, c=6, n=3, rng=3)
    vc = dz.variance_components(table)
    sd = dz.seed_design_sd(vc, raw=True)
    anova = dz.seed_rate_anova(table)
    assert anova.label_variance > 0  # the identity holds before truncation; here nothing is truncated
    assert sd.label_icc == pytest.approx(anova.label_icc, rel=1e-9)
    assert sd.sd_rate == pytest.approx(anova.sd_rate, rel=1e-9)
    assert sd.sd_difference == pytest.approx(anova.sd_difference, rel=1e-9)
    rates = table.groupby(["variant", "training_seed"])["success"].mean().rename("rate").reset_index()
    reference = sm.stats.anova_lm(smf.ols("rate ~ C(variant) + C(training_seed)", rates).fit())
    ours = anova.table.set_index("term")
    assert ours.loc["label", "F"] == pytest.approx(reference.loc["C(training_seed)", "F"], rel=1e-9)
    assert ours.loc["label", "p_value"] == pytest.approx(reference.loc["C(training_seed)", "PR(>F)"], rel=1e-9)


def test_binary_attempts_of_a_deterministic_policy_have_zero_attempt_variance():
    model = dz.LogitModel({"V2": -0.2, "V3": 0.2}, sd_label=0.8, sd_state=1.5, sd_variant_label=0.3)
    table = dz.simulate_eval_table(model, n_labels=4, n_states=20, n_attempts=3, rng=5)
    vc = dz.variance_components(table)
    assert vc.variance("attempt") == 0.0 and vc.mixed_outcome_fraction == 0.0
    random_attempts = dz.simulate_eval_table(
        dz.LogitModel({"V2": -0.2, "V3": 0.2}, sd_state=1.0, deterministic_attempts=False), 4, 20, 3, rng=5)
    assert dz.variance_components(random_attempts).mixed_outcome_fraction > 0.2


def test_components_reject_unbalanced_or_bad_tables():
    table = _gaussian_table(PLANTED, a=2, b=3, c=4, n=1)
    with pytest.raises(ValueError, match="not balanced"):
        dz.variance_components(table.iloc[1:])
    with pytest.raises(ValueError, match="duplicate"):
        dz.variance_components(pd.concat([table, table.iloc[:1]]))
    with pytest.raises(KeyError, match="start_id"):
        dz.variance_components(table.drop(columns="start_id"))
    with pytest.raises(ValueError, match="V9"):
        dz.variance_components(table, variants=["V0", "V9"])
    with pytest.raises(ValueError, match="at least two"):
        dz.variance_components(table[table["training_seed"] == 0])
    with pytest.raises(ValueError, match="'success'"):
        dz.variance_components(table.assign(success="yes"))


def test_logit_mixed_model_recovers_large_planted_components():
    # Mean-field variational Bayes shrinks small interaction SDs (see the docstring); the large label and
    # state SDs and the variant contrast are recovered within 35 % / 0.35 logit on 2 × 12 labels × 100 states.
    model = dz.LogitModel({"V2": -0.3, "V3": 0.3}, sd_label=1.0, sd_variant_label=0.3, sd_state=1.5,
                          sd_variant_state=0.3, sd_label_state=0.3)
    fit = dz.logit_variance_components(dz.simulate_eval_table(model, 12, 100, 1, rng=0))
    assert fit.sd("label") == pytest.approx(1.0, rel=0.35)
    assert fit.sd("state") == pytest.approx(1.5, rel=0.35)
    contrast = fit.variant_logits["V3"] - fit.variant_logits["V2"]
    assert contrast == pytest.approx(0.6, abs=0.35)
    assert fit.sd("variant_label") < fit.sd("label") and 0 <= fit.label_icc <= 1


# --------------------------------------------------------------------------- power


@pytest.mark.parametrize("effect,sd,n", [(0.058, 0.0897, 3), (0.058, 0.0897, 21), (0.1, 0.05, 6), (-0.03, 0.04, 10)])
def test_paired_power_equals_statsmodels_ttestpower(effect, sd, n):
    from statsmodels.stats.power import TTestPower

    expected = TTestPower().power(effect_size=abs(effect) / sd, nobs=n, alpha=0.05, alternative="two-sided")
    assert dz.paired_power(effect, sd, n) == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("effect,sd,n", [(0.058, 0.125, 3), (0.058, 0.125, 74), (0.15, 0.125, 3), (0.2, 0.1, 5)])
def test_unpaired_power_equals_statsmodels_ttestindpower(effect, sd, n):
    from statsmodels.stats.power import TTestIndPower

    expected = TTestIndPower().power(effect_size=effect / sd, nobs1=n, alpha=0.05, ratio=1.0)
    assert dz.unpaired_power(effect, sd, n) == pytest.approx(expected, rel=1e-6)


def test_sample_size_is_the_ceiling_of_statsmodels_solve_power():
    from statsmodels.stats.power import TTestIndPower, TTestPower

    for effect, sd in ((0.058, 0.0897), (0.1, 0.2), (0.02, 0.05)):
        exact = TTestPower().solve_power(effect_size=effect / sd, power=0.8, alpha=0.05)
        assert dz.sample_size(effect, sd, "paired") == int(np.ceil(exact))
        exact = TTestIndPower().solve_power(effect_size=effect / sd, power=0.8, alpha=0.05)
        assert dz.sample_size(effect, sd, "unpaired") == int(np.ceil(exact))
    with pytest.raises(ValueError, match="non-zero"):
        dz.sample_size(0.0, 0.1)
    with pytest.raises(ValueError, match="design"):
        dz.sample_size(0.1, 0.1, design="crossover")


def test_with_effect_sets_the_marginal_difference():
    model = dz.LogitModel({"V2": -0.4, "V3": 0.0}, sd_label=0.9, sd_state=2.5)
    moved = dz.with_effect(model, "V2", "V3", 0.058)
    sd = moved.total_sd
    assert dz.marginal_rate(moved.variant_logits["V3"], sd) - dz.marginal_rate(moved.variant_logits["V2"], sd) \
        == pytest.approx(0.058, abs=1e-9)
    # Gauss–Hermite mean of expit(N(m, s²)) against a fine quadrature of the same integral
    grid = np.linspace(-12, 12, 200_001)
    reference = np.trapezoid(stats.norm.pdf(grid) / (1 + np.exp(-(0.3 + 1.7 * grid))), grid)
    assert dz.marginal_rate(0.3, 1.7) == pytest.approx(reference, abs=1e-7)


def test_simulated_power_matches_analytic_power_from_the_simulated_components():
    # Whole chain on one fixed state set: plant a logit model, estimate its probability-scale components on a
    # 600-label pilot, and compare the noncentral-t power with the rejection rate of the paired t / Welch in
    # 3 000 tables. Tolerance 0.04: Monte Carlo SE ≤ 0.009 plus the pilot's SD error (~3 % → ≤ 0.025 here).
    model = dz.with_effect(dz.LogitModel({"V2": -0.2, "V3": 0.0}, sd_label=0.9, sd_variant_label=0.35,
                                         sd_state=2.0, sd_variant_state=0.3, sd_label_state=0.25), "V2", "V3", 0.06)
    for design, n, seed in (("paired", 8, 12), ("paired", 16, 14), ("unpaired", 8, 13), ("unpaired", 30, 15)):
        sim = dz.simulated_power(model, "V2", "V3", n, 60, design=design, n_sims=3000, pilot_labels=600, rng=seed)
        assert sim.power == pytest.approx(sim.analytic_power, abs=0.04), (design, n, sim)
        expected = (dz.paired_power if design == "paired" else dz.unpaired_power)(sim.effect, sim.pilot_sd, n)
        assert sim.analytic_power == pytest.approx(expected)
    paired = dz.simulated_power(model, "V2", "V3", 8, 60, design="paired", n_sims=2000, pilot_labels=0, rng=1)
    unpaired = dz.simulated_power(model, "V2", "V3", 8, 60, design="unpaired", n_sims=2000, pilot_labels=0, rng=1)
    assert paired.power > unpaired.power + 0.1  # the label's shared effect cancels in the paired difference
    assert np.isnan(paired.analytic_power)


def test_tradeoff_spends_the_budget_and_more_states_shrink_the_run_variance():
    vc = dz.variance_components(_gaussian_table(PLANTED, a=2, b=4, c=6, n=2, rng=3))
    costs = dz.UnitCosts(train_s=500.0, eval_s_per_attempt={"A_recovery": 0.7}, table=pd.DataFrame())
    grid = dz.design_tradeoff(vc, costs, budget_core_hours=10.0, n_states=[30, 90, 300], n_attempts=[1, 5],
                              effect=0.5)
    row = grid[(grid["n_states"] == 90) & (grid["n_attempts"] == 1)].iloc[0]
    assert row["core_s_per_pair"] == pytest.approx(2 * (500 + 90 * 0.7))
    assert row["n_pairs"] == int(36000 // row["core_s_per_pair"])
    assert row["se"] == pytest.approx(row["sd_difference"] / np.sqrt(row["n_pairs"]))
    k1 = grid[grid["n_attempts"] == 1].set_index("n_states")["sd_difference"]
    assert k1[30] > k1[90] > k1[300]
    with pytest.raises(ValueError, match="eval_kind"):
        dz.design_tradeoff(vc, costs, 10.0, [90], [1], 0.5, eval_kind="G_recovery")


# --------------------------------------------------------------------------- sequential


# Jennison & Turnbull (2000), Group Sequential Methods, Table 2.1 (Pocock C_P) and Table 2.3
# (O'Brien–Fleming C_B), two-sided α = 0.05, K equally spaced looks.
POCOCK = {2: 2.178, 3: 2.289, 4: 2.361, 5: 2.413}
OBRIEN_FLEMING = {2: 1.977, 3: 2.004, 4: 2.024, 5: 2.040}


@pytest.mark.parametrize("K", [2, 3, 4, 5])
def test_classic_boundaries_match_jennison_turnbull_tables(K):
    pocock = dz.group_sequential_boundaries(K, spending="pocock")
    assert np.allclose(pocock.z, POCOCK[K], atol=1.5e-3)
    obf = dz.group_sequential_boundaries(K, spending="obrien_fleming_classic")
    assert obf.z[-1] == pytest.approx(OBRIEN_FLEMING[K], abs=1.5e-3)
    assert np.allclose(obf.z, OBRIEN_FLEMING[K] * np.sqrt(K / np.arange(1, K + 1)), atol=5e-3)


def test_lan_demets_obrien_fleming_matches_rpact_and_published_values():
    # rpact getDesignGroupSequential(kMax = 3, alpha = 0.025, sided = 1, typeOfDesign = "asOF"):
    # 3.7103, 2.5114, 1.9930; the symmetric two-sided design at α = 0.05 spends α/2 per side.
    three = dz.group_sequential_boundaries(3)
    assert np.allclose(three.z, [3.7103, 2.5114, 1.9930], atol=2e-4)
    # K = 5, the same design (gsDesign sfLDOF / rpact asOF, one-sided 0.025): 4.877 3.357 2.680 2.290 2.031
    five = dz.group_sequential_boundaries(5)
    assert np.allclose(five.z, [4.877, 3.357, 2.680, 2.290, 2.031], atol=1e-3)
    assert five.table["alpha_spent"].iloc[-1] == pytest.approx(0.05, abs=1e-6)
    assert np.allclose(five.table["alpha_spent"], dz.obrien_fleming_spending(five.table["information_fraction"]),
                       atol=1e-6)


def test_unequal_looks_and_bad_arguments():
    b = dz.group_sequential_boundaries(information_fractions=[0.3, 0.7, 1.0])
    assert b.table["alpha_spent"].iloc[-1] == pytest.approx(0.05, abs=1e-6)
    with pytest.raises(ValueError, match="exactly one"):
        dz.group_sequential_boundaries()
    with pytest.raises(ValueError, match="end at 1"):
        dz.group_sequential_boundaries(information_fractions=[0.5, 0.8])
    with pytest.raises(ValueError, match="equally spaced"):
        dz.group_sequential_boundaries(information_fractions=[0.3, 1.0], spending="pocock")


def test_sequential_paired_t_holds_its_level_and_has_power():
    # 20 000 simulated campaigns of 5 blocks of 6 normal label differences: the group-sequential paired t
    # (t boundaries by nominal-p matching) rejects a true null in 5 % ± 0.6 % (4 Monte Carlo SEs ≈ 0.6 %).
    b = dz.group_sequential_boundaries(5)
    crit = b.t_critical([6, 12, 18, 24, 30])
    g = np.random.default_rng(7)
    for mean, low, high in ((0.0, 0.044, 0.056), (0.058, 0.80, 0.93)):
        d = g.normal(mean, 0.0897, (20_000, 30))
        rejected = np.zeros(len(d), bool)
        for k, n in enumerate((6, 12, 18, 24, 30)):
            x = d[:, :n]
            t = x.mean(1) / (x.std(1, ddof=1) / np.sqrt(n))
            rejected |= np.abs(t) >= crit[k]
        assert low <= rejected.mean() <= high, (mean, rejected.mean())


def test_conditional_power_matches_brownian_continuation():
    g = np.random.default_rng(3)
    z, t, drift, final = 1.2, 0.4, 2.5, 2.031
    b_final = z * np.sqrt(t) + g.normal(drift * (1 - t), np.sqrt(1 - t), 400_000)
    assert dz.conditional_power(z, t, drift, final) == pytest.approx(np.mean(b_final >= final), abs=3e-3)


def test_sequential_decision_stops_as_the_rule_says():
    b = dz.group_sequential_boundaries(5)
    g = np.random.default_rng(1)
    strong = g.normal(0.25, 0.05, 30)
    decision = dz.sequential_decision(strong, 6, 30, b, planning_effect=0.058)
    assert decision.decision == "stop_efficacy" and decision.stopped_at == decision.looks["look"].iloc[-1]
    assert decision.looks["crossed"].iloc[-1]
    harmful = -np.abs(g.normal(0.06, 0.02, 30))
    futile = dz.sequential_decision(harmful, 6, 30, b, planning_effect=0.058)
    assert futile.decision in ("stop_futility", "stop_efficacy") and futile.stopped_at <= 2
    assert dz.sequential_decision(strong[:5], 6, 30, b, 0.058).decision == "too_few_labels"
    assert dz.sequential_decision(strong[:7], 6, 30, b, 0.058).decision in ("continue", "stop_efficacy")
    with pytest.raises(ValueError, match="block_size"):
        dz.sequential_decision(strong, 5, 30, b, 0.058)


# --------------------------------------------------------------------------- the design file


@pytest.fixture(scope="module")
def registered():
    return json.loads(DESIGN_FILE.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def first_registration(registered):
    """The shipped design with every open field reset to null: the design as first registered."""
    import copy

    design = copy.deepcopy(registered)
    for dotted in design["freezable"]:
        *parents, leaf = dotted.split(".")
        node = design
        for part in parents:
            node = node[part]
        node[leaf] = None
    return design


def test_shipped_design_file_is_valid_and_says_what_was_registered(registered):
    design = dz.load_design(DESIGN_FILE)
    assert design["primary"]["a"] == "V2" and design["primary"]["b"] == "V3"
    assert design["primary"]["analysis"] == "paired_t" and design["primary"]["alpha"] == 0.05
    assert design["secondary"]["correction"] == "holm"
    assert {h["column"] for h in design["secondary"]["family"]} == {"B_clean", "B_disturbed", "G"}
    assert design["sequential"]["max_labels"] == 30 and design["sequential"]["block_size"] == 6
    assert set(design["labels"]["campaign"]).isdisjoint({42, 1234, 2026})
    assert design["evaluation"]["attempts"] == {"A": 1, "B": 1, "G": 1}
    assert design["recipe"]["start_set"] == "validation"
    adopted = design["recipe"]["adopted"]
    assert adopted is None or adopted["recipe"] in ("baseline", "candidate")
    # the test start set named in the file is the shipped Protocol A frozen set
    frozen = pd.read_parquet(DATA / "recovery" / "protocol_a_frozen.parquet")
    assert dz.start_set_digest(frozen["state_id"]) == design["start_sets"]["test"]["A"]["start_ids_sha256"]


def test_design_hash_is_canonical(tmp_path, registered):
    reordered = tmp_path / "design.json"
    reordered.write_text(json.dumps(dict(reversed(list(registered.items()))), indent=4), encoding="utf-8")
    assert dz.design_hash(reordered) == dz.design_hash(DESIGN_FILE)
    import hashlib

    canonical = json.dumps(registered, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    assert dz.design_hash(DESIGN_FILE) == hashlib.sha256(canonical).hexdigest()
    changed = dict(registered, title=registered["title"] + " ")
    reordered.write_text(json.dumps(changed), encoding="utf-8")
    assert dz.design_hash(reordered) != dz.design_hash(DESIGN_FILE)


@pytest.mark.parametrize("path,value,match", [
    ("primary.analysis", "welch", "paired_t"),
    ("primary.alpha", 1.5, "primary.alpha"),
    ("labels.campaign", list(range(1, 30)) + [42], "reuses"),
    ("labels.recipe", [1, 2, 3], "at least 6"),
    ("sequential.boundaries_z", [4.0, 3.0, 2.5, 2.2, 2.0], "differs from the computed"),
    ("sequential.futility.binding", True, "binding"),
    ("start_sets.validation.A.eval_seed", 2027, "validation and test"),
    ("recipe.start_set", "test", "validation"),
    ("secondary.correction", "bonferroni", "holm"),
])
def test_validate_design_names_the_bad_field(registered, path, value, match):
    import copy

    bad = copy.deepcopy(registered)
    node = bad
    *parents, last = path.split(".")
    for part in parents:
        node = node[part]
    node[last] = value
    with pytest.raises(dz.DesignValidationError, match=match):
        dz.validate_design(bad)
    del bad["primary"]
    with pytest.raises(dz.DesignValidationError, match="primary"):
        dz.validate_design(bad)


def test_amendment_may_only_fill_open_fields(first_registration, registered):
    import copy

    # the shipped file is an amendment of its first registration
    assert set(dz.check_amendment(first_registration, registered)) <= set(registered["freezable"])
    registered = first_registration
    amended = copy.deepcopy(registered)
    amended["recipe"]["candidate"] = {"weight_ema": 0.999}
    amended["start_sets"]["validation"]["A"]["sha256"] = "ab" * 32
    assert sorted(dz.check_amendment(registered, amended)) == ["recipe.candidate", "start_sets.validation.A.sha256"]
    moved = copy.deepcopy(amended)
    moved["primary"]["planning_effect"] = 0.03
    with pytest.raises(dz.DesignValidationError, match="primary.planning_effect"):
        dz.check_amendment(registered, moved)
    again = copy.deepcopy(amended)
    again["recipe"]["candidate"] = {"weight_ema": 0.99}
    with pytest.raises(dz.DesignValidationError, match="recipe.candidate"):
        dz.check_amendment(amended, again)


def test_design_paths_resolve_under_any_data_folder_and_name_the_field(tmp_path, registered):
    import shutil

    from kintsugi_stats.frozen_set import read_frozen_set

    tables = tmp_path / "shipped_tables"  # a data folder not called "data", outside the working directory
    (tables / "recovery").mkdir(parents=True)
    for name in ("protocol_a_frozen.parquet", "protocol_a_frozen.parquet.sha256.json"):
        shutil.copy(DATA / "recovery" / name, tables / "recovery" / name)
    field = "start_sets.test.A.frozen_set"
    resolved = dz.resolve_design_path(registered, field, tables)
    assert resolved == tables / "recovery" / "protocol_a_frozen.parquet"
    frozen, _ = read_frozen_set(resolved)  # the copy is the registered test set, by its recorded digest
    assert dz.start_set_digest(frozen["state_id"]) == registered["start_sets"]["test"]["A"]["start_ids_sha256"]
    assert dz.resolve_design_path(registered, field, DATA) == DATA / "recovery" / "protocol_a_frozen.parquet"

    # the Protocol G set was not copied: the error names the field, the design's path and the path tried
    with pytest.raises(FileNotFoundError) as missing:
        dz.resolve_design_path(registered, "start_sets.test.G.frozen_set", tables)
    message = str(missing.value)
    assert "'start_sets.test.G.frozen_set'" in message and "'data/protocol_g/frozen_set.parquet'" in message
    assert f"no file at {tables / 'protocol_g' / 'frozen_set.parquet'}" in message

    import copy

    for value, needle in (("recovery/protocol_a_frozen.parquet", "is not a repository path data/"),
                          ("data/../recovery/protocol_a_frozen.parquet", "is not a repository path data/"),
                          ("data", "is not a repository path data/"), (None, "must be a path data/")):
        bad = copy.deepcopy(registered)
        bad["start_sets"]["test"]["A"]["frozen_set"] = value
        with pytest.raises(dz.DesignValidationError, match=rf"field '{field}'.*{needle}"):
            dz.resolve_design_path(bad, field, tables)
    with pytest.raises(dz.DesignValidationError, match="field 'start_sets.test.H.frozen_set' is missing"):
        dz.resolve_design_path(registered, "start_sets.test.H.frozen_set", tables)


def _primary_rows(labels, digest_states, hash_value):
    rows = []
    for label in labels:
        for variant in ("V2", "V3"):
            for state in digest_states:
                rows.append({"protocol": "A", "variant": variant, "matching": "difficulty", "budget": 1.0,
                             "training_seed": label, "start_id": state, "success": True, "design_hash": hash_value})
    return pd.DataFrame(rows)


def test_primary_status_refuses_units_run_under_another_design(registered):
    h = dz.design_hash(DESIGN_FILE)
    states = ["a", "b", "c"]
    labels = registered["labels"]["campaign"][:6]
    good = _primary_rows(labels, states, h)
    status = dz.primary_status(good, registered, h, dz.start_set_digest(states))
    assert status.primary and status.labels == sorted(labels) and status.hashes == [h]
    mixed = good.copy()
    mixed.loc[(mixed["variant"] == "V3") & (mixed["training_seed"] == labels[0]), "design_hash"] = "0" * 64
    status = dz.primary_status(mixed, registered, h)
    assert not status.primary and "another design" in status.reasons[0] and f"V3 s{labels[0]}" in status.reasons[0]
    assert not dz.primary_status(good.drop(columns="design_hash"), registered, h).primary
    assert not dz.primary_status(good[good["variant"] == "V2"], registered, h).primary
    assert not dz.primary_status(good, registered, h, dz.start_set_digest(["a", "b"])).primary
    legacy = _primary_rows([42], states, None)  # shipped labels are outside the design and ignored
    assert dz.primary_status(pd.concat([good, legacy]), registered, h).primary
    assert not dz.primary_status(legacy, registered, h).primary


def test_recipe_decision_rule():
    labels = range(7101, 7107)
    baseline = dict(zip(labels, [0.30, 0.50, 0.45, 0.60, 0.40, 0.55]))
    tighter = dict(zip(labels, [0.46, 0.50, 0.48, 0.53, 0.47, 0.52]))
    decision = dz.recipe_decision(baseline, tighter, sd_ratio_max=0.8, mean_difference_min=-0.02)
    assert decision.adopt and decision.sd_ratio == pytest.approx(np.std(list(tighter.values()), ddof=1)
                                                                 / np.std(list(baseline.values()), ddof=1))
    lower = {k: v - 0.1 for k, v in tighter.items()}
    assert not dz.recipe_decision(baseline, lower, 0.8, -0.02).adopt
    assert not dz.recipe_decision(baseline, baseline, 0.8, -0.02).adopt  # no SD reduction
    with pytest.raises(ValueError, match="≥ 6"):
        dz.recipe_decision(dict(list(baseline.items())[:5]), tighter, 0.8, -0.02)


# --------------------------------------------------------------------------- the shipped campaign


@pytest.fixture(scope="module")
def a_difficulty():
    from kintsugi_stats.downstream import load_downstream_evals

    evals = load_downstream_evals(DATA)
    return evals[evals["column"] == "A_difficulty"]


def test_shipped_campaign_figures(a_difficulty):
    """The design's planning numbers, reproduced from the shipped A_difficulty table (V1–V4 × 3 labels).

    Exact quantities (ANOVA F, p, ICC, sample sizes) are compared to 3 significant figures; the simulated
    Welch power is a Monte Carlo estimate (4 000 replicates, SE ≈ 0.004), compared within 0.02.
    """
    variants = ["V1", "V2", "V3", "V4"]
    anova = dz.seed_rate_anova(a_difficulty, variants)
    label = anova.table.set_index("term").loc["label"]
    assert (label["df"], anova.table.set_index("term").loc["residual", "df"]) == (2, 6)
    assert label["F"] == pytest.approx(12.6, abs=0.05) and label["p_value"] == pytest.approx(0.0072, abs=5e-4)
    assert anova.label_icc == pytest.approx(0.743, abs=1e-3)
    vc = dz.variance_components(a_difficulty, variants)
    sds = dz.seed_design_sd(vc, n_attempts=1)
    assert sds.sd_rate == pytest.approx(0.125, abs=1e-3) and sds.sd_difference == pytest.approx(0.0897, abs=1e-3)
    assert vc.variance("attempt") == 0.0  # 5 attempts per state repeat each other here
    assert dz.sample_size(0.058, sds.sd_rate, "unpaired") == 74
    assert dz.sample_size(0.058, sds.sd_difference, "paired") == 21
    assert dz.unpaired_power(0.058, sds.sd_rate, 3) == pytest.approx(0.073, abs=1e-3)  # pooled-t analytic
    # Welch itself, in tables simulated from a logit model with the calibration (label SD ≈ 1.1 logit
    # spread as label 0.9 + run 0.6): about 6 % power at +5.8 pp with 3 seeds per arm
    model = dz.LogitModel({"V2": -0.2, "V3": 0.0}, sd_label=0.9, sd_variant_label=0.6, sd_state=2.8,
                          sd_variant_state=0.3, sd_label_state=0.2)
    welch = dz.simulated_power(model, "V2", "V3", 3, 90, design="unpaired", effect=0.058, n_sims=4000, rng=2026)
    assert welch.power == pytest.approx(0.06, abs=0.02)
    # the label's share of between-seed variance on the other Protocol A column
    from kintsugi_stats.downstream import load_downstream_evals

    evals = load_downstream_evals(DATA)
    frames = dz.seed_rate_anova(evals[evals["column"] == "A_frames"], variants)
    assert frames.label_icc == pytest.approx(0.353, abs=1e-3)
    # the shipped design file plans with these numbers
    design = json.loads(DESIGN_FILE.read_text(encoding="utf-8"))
    assert design["primary"]["planning_sd_difference"] == pytest.approx(sds.sd_difference, abs=5e-4)


# --------------------------------------------------------------------------- common random numbers


def test_a_seed_label_fixes_initialisation_and_batch_draws_across_variants(tmp_path):
    """Two tiny trainings of different variants' data under one label: identical initial weights (except the
    data-derived normalisation buffers), identical augmentation stream, and batch indices drawn from the same
    uniform stream (identical indices when the datasets have the same number of frames)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("lerobot")
    from kintsugi_sim.policy.data import TrainingData
    from kintsugi_sim.policy.train import train_policy
    from kintsugi_sim.policy.training_settings import TrainingSettings

    tiny = {"scene_size": 16, "wrist_size": 16, "channels": [4, 8], "keypoints": 4, "hidden_dim": 16,
            "chunk_size": 4, "n_action_steps": 2, "lr": 1e-3}

    class Recording(TrainingData):
        def batch(self, index):
            self.draws.append((index.clone(), torch.get_rng_state().clone()))
            return super().batch(index)

    def data(n, variant):
        g = torch.Generator().manual_seed(variant)
        state, action = torch.randn(n, 8, generator=g), torch.randn(n, 7, generator=g)
        chunk = torch.clamp(torch.arange(n)[:, None] + torch.arange(4)[None, :], max=n - 1)
        stats_ = {"observation.state": {"mean": state.mean(0).numpy(), "std": state.std(0).numpy()},
                  "action": {"mean": action.mean(0).numpy(), "std": action.std(0).numpy()}}
        d = Recording(scene=torch.randint(0, 256, (n, 3, 16, 16), dtype=torch.uint8, generator=g),
                      wrist=torch.randint(0, 256, (n, 3, 16, 16), dtype=torch.uint8, generator=g),
                      state=state, action=action, chunk_index=chunk, chunk_is_pad=torch.zeros(n, 4, dtype=torch.bool),
                      stats=stats_, episodes=2)
        d.draws = []
        return d

    def run(label, dataset, name, steps):
        root = tmp_path / f"ds_{name}"
        (root / "meta").mkdir(parents=True, exist_ok=True)
        views = {key: {"shape": [16, 16, 3]} for key in ("observation.images.scene", "observation.images.wrist")}
        (root / "meta" / "info.json").write_text(json.dumps({"name": name, "features": views}))
        (root / "data").mkdir(exist_ok=True)
        settings = TrainingSettings(steps=steps, batch_size=8, seed=label, checkpoint_every=1000, log_every=1000,
                                    threads=1, cosine_decay=False)
        return train_policy(root, tmp_path / f"run_{name}_{label}_{steps}", settings, overrides=tiny, data=dataset)

    def weights(result):
        return dict(result.policy.state_dict())

    buffers = ("state_mean", "state_std", "action_mean", "action_std")  # normalisation statistics: data

    v2, v3, v3_other = data(60, 2), data(60, 3), data(75, 3)
    init_v2, init_v3 = weights(run(7001, v2, "v2", 0)), weights(run(7001, v3, "v3", 0))
    assert init_v2.keys() == init_v3.keys() and len(init_v2) > 8
    differing = {k for k in init_v2 if not torch.equal(init_v2[k], init_v3[k])}
    assert differing and all(k.rsplit(".", 1)[-1] in buffers for k in differing)
    other_label = weights(run(7002, v2, "v2", 0))
    assert any(not torch.equal(init_v2[k], other_label[k]) for k in init_v2 if k.rsplit(".", 1)[-1] not in buffers)

    for dataset, name in ((v2, "v2"), (v3, "v3"), (v3_other, "v3_other")):
        run(7001, dataset, name, 5)
    for (i2, rng2), (i3, rng3) in zip(v2.draws, v3.draws):  # same frame count: the same frames, same augmentation
        assert torch.equal(i2, i3) and torch.equal(rng2, rng3)
    for (i2, _), (i3, _) in zip(v2.draws, v3_other.draws):  # other size: the same uniform draws, rescaled
        assert np.all(np.abs(i2.numpy() / 60 - i3.numpy() / 75) < 1 / 60)
    assert len(v2.draws) == 5
