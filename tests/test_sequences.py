"""Time-uniform confidence sequences and the adaptive-ladder coverage simulation."""

import numpy as np
import pandas as pd
import pytest
from scipy import integrate, stats

from kintsugi_stats import (
    adaptive_coverage_simulation,
    beta_binomial_cs,
    betting_cs,
    running_beta_binomial_cs,
    wilson_interval,
)
from kintsugi_stats.intervals import WILSON_Z
from kintsugi_stats.sequences import hedged_log_capital


@pytest.mark.parametrize("n", [1, 5, 15, 30, 100])
@pytest.mark.parametrize("alpha", [0.05, 0.1])
def test_zero_successes_closed_form(n, alpha):
    cs = beta_binomial_cs(0, n, alpha=alpha)
    # Closed form for k = 0, a = b = 1: M_n(p) = 1 / ((n + 1)(1 − p)^n) → U = 1 − (α/(n+1))^(1/n).
    assert float(cs.upper) == pytest.approx(1 - (alpha / (n + 1)) ** (1 / n), rel=1e-10)
    assert float(cs.lower) == 0.0
    # symmetric case k = n: L = (α/(n+1))^(1/n)
    full = beta_binomial_cs(n, n, alpha=alpha)
    assert float(full.lower) == pytest.approx((alpha / (n + 1)) ** (1 / n), rel=1e-10)
    assert float(full.upper) == 1.0


def test_zero_of_thirty_is_about_0193():
    assert float(beta_binomial_cs(0, 30).upper) == pytest.approx(0.19291, abs=1e-5)  # 1 − (0.05/31)^(1/30)


def _mixture_by_quadrature(k, n, p, a, b):
    """M_n(p) = ∫ (q/p)^k ((1−q)/(1−p))^(n−k) Beta(q; a, b) dq, by numerical integration."""
    integrand = lambda q: np.exp(  # noqa: E731
        k * (np.log(q) - np.log(p)) + (n - k) * (np.log1p(-q) - np.log1p(-p))
    ) * stats.beta.pdf(q, a, b)
    value, _ = integrate.quad(integrand, 0, 1, points=[k / n], limit=200, epsabs=0, epsrel=1e-10)
    return value


@pytest.mark.parametrize("k, n, a, b", [(3, 10, 1, 1), (7, 30, 1, 1), (12, 15, 2, 3), (1, 40, 0.5, 0.5)])
def test_endpoints_solve_mixture_equation_by_quadrature(k, n, a, b):
    alpha = 0.05
    cs = beta_binomial_cs(k, n, alpha=alpha, a=a, b=b)
    for endpoint in (float(cs.lower), float(cs.upper)):
        # Independent check: the mixture integral equals 1/α at each endpoint (Ville boundary).
        assert _mixture_by_quadrature(k, n, endpoint, a, b) == pytest.approx(1 / alpha, rel=1e-6)
    assert float(cs.lower) < k / n < float(cs.upper)


def test_beta_binomial_vectorized_and_wider_than_wilson():
    k = np.array([[0, 3], [15, 30]])
    n = np.array([[30, 30], [30, 30]])
    cs = beta_binomial_cs(k, n)
    assert cs.lower.shape == (2, 2) and cs.n.tolist() == n.tolist()
    w_lower, w_upper = wilson_interval(k, n)
    assert np.all(cs.lower <= w_lower + 1e-12) and np.all(cs.upper >= w_upper - 1e-12)


def test_running_intersection_is_monotone_and_tighter():
    rng = np.random.default_rng(1)
    x = (rng.random((4, 50)) < 0.3).astype(int)
    running = running_beta_binomial_cs(x)
    pointwise = beta_binomial_cs(np.cumsum(x, axis=1), np.arange(1, 51))
    assert running.lower.shape == (4, 50)
    assert np.all(np.diff(running.lower, axis=1) >= 0) and np.all(np.diff(running.upper, axis=1) <= 0)
    assert np.all(running.lower >= pointwise.lower) and np.all(running.upper <= pointwise.upper)
    assert np.all(running.lower <= running.upper)


def test_empty_running_intersection_holds_last_bounds():
    # 40 successes then 400 failures: no constant p fits, the running intersection empties.
    x = np.r_[np.ones(40), np.zeros(400)]
    with pytest.warns(UserWarning, match="running intersection is empty"):
        sequences = (running_beta_binomial_cs(x), betting_cs(x))
    for cs in sequences:
        assert np.all(cs.lower <= cs.upper) and not np.isnan(cs.lower).any()
        assert np.all(np.diff(cs.lower) >= 0) and np.all(np.diff(cs.upper) <= 0)


def _hedged_capital_loop(x, m, alpha, c=0.5, theta=0.5):
    """Reference: WSR (2023) hedged capital with predictable plug-in bets, written as a plain loop."""
    k_up = k_down = 1.0
    mu_sum, var_sum = 0.5, 0.25  # prior pseudo-observation μ̂_0 = 1/2, σ̂²_0 = 1/4
    sigma2_prev = 0.25
    out = []
    for t, xt in enumerate(x, start=1):
        lam = np.sqrt(2 * np.log(2 / alpha) / (sigma2_prev * t * np.log(1 + t)))
        k_up *= 1 + min(lam, c / m) * (xt - m)
        k_down *= 1 - min(lam, c / (1 - m)) * (xt - m)
        out.append(max(theta * k_up, (1 - theta) * k_down))
        mu_sum += xt
        mu_t = mu_sum / (t + 1)
        var_sum += (xt - mu_t) ** 2
        sigma2_prev = var_sum / (t + 1)
    return np.log(out)


@pytest.mark.parametrize("m", [0.1, 0.35, 0.8])
def test_hedged_capital_matches_loop_reference(m):
    rng = np.random.default_rng(7)
    x = (rng.random(40) < 0.4).astype(float)
    np.testing.assert_allclose(hedged_log_capital(x, [m])[:, 0], _hedged_capital_loop(x, m, 0.05), rtol=1e-12)


def test_betting_cs_bounds_and_running_intersection():
    rng = np.random.default_rng(3)
    x = (rng.random(200) < 0.25).astype(float)
    cs = betting_cs(x)
    assert cs.lower.shape == (200,) and cs.n[-1] == 200
    assert np.all(np.diff(cs.lower) >= 0) and np.all(np.diff(cs.upper) <= 0)
    assert cs.lower[-1] < 0.25 < cs.upper[-1]
    assert cs.upper[-1] - cs.lower[-1] < 0.3  # it does shrink
    # Conservative grid reporting: a point just inside the bounds is not rejected by the capital.
    log_k = hedged_log_capital(x, [cs.lower[-1] + 2e-3, cs.upper[-1] - 2e-3])
    assert np.all(log_k.max(axis=0) < np.log(20))


def test_betting_cs_on_all_failures_shrinks_and_truncation_matters():
    half = betting_cs(np.zeros(60), truncation=0.5)
    three_quarters = betting_cs(np.zeros(60), truncation=0.75)
    assert half.lower[-1] == 0.0 and half.upper[0] == 1.0  # one observation excludes nothing at α = 0.05
    assert half.upper[29] > 0.2 > half.upper[59]  # c = 1/2 bets too timidly to certify 0/30 below 0.2
    assert three_quarters.upper[29] < 0.2  # c = 3/4 bets harder against large m
    # the mixture CS, tailored to Bernoulli data, is tighter at 0/30 (0.193)
    assert float(beta_binomial_cs(0, 30).upper) < half.upper[29]


def test_bad_outcomes_raise():
    with pytest.raises(ValueError, match="outcomes contain NaN"):
        betting_cs([0, 1, np.nan])
    with pytest.raises(ValueError, match="outcomes must be 0/1, got 0.5"):
        running_beta_binomial_cs([0, 0.5])
    with pytest.raises(ValueError, match="alpha must lie strictly between 0 and 1"):
        beta_binomial_cs(1, 3, alpha=1.5)


def _exact_wilson_ladder_coverage(p, budgets=(5, 15, 30), tau=0.2):
    """Exact coverage at stopping of the Wilson ladder, by enumerating the binomial paths."""
    dist = {0: 1.0}  # successes so far → probability of reaching this stage unresolved
    covered = 0.0
    previous = 0
    for stage, n in enumerate(budgets):
        add = n - previous
        new = {}
        for k, prob in dist.items():
            for extra in range(add + 1):
                new[k + extra] = new.get(k + extra, 0.0) + prob * stats.binom.pmf(extra, add, p)
        dist = {}
        for k, prob in new.items():
            lower, upper = wilson_interval(k, n)
            last = stage == len(budgets) - 1
            if upper < tau or lower >= tau or last:
                covered += prob * (lower <= p <= upper)
            else:
                dist[k] = prob
        previous = n
    return covered


def test_coverage_simulation_wilson_undercovers_sequences_hold():
    sim = adaptive_coverage_simulation(n_replicates=3000, seed=11)
    assert set(sim["method"]) == {"wilson_ladder", "beta_binomial_cs", "betting_cs"}
    wilson = sim[sim["method"] == "wilson_ladder"].set_index("p")
    # Wilson peeked at 5/15/30 with stopping under-covers for some p (paper Sec. III-B caveat) ...
    assert wilson["coverage_at_stop"].min() < 0.95
    assert wilson["uniform_coverage"].min() < 0.92
    # ... while both time-uniform sequences keep ≥ 95 % at every p, under stopping and uniformly.
    for method in ("beta_binomial_cs", "betting_cs"):
        rows = sim[sim["method"] == method]
        assert rows["coverage_at_stop"].min() >= 0.95, method
        assert rows["uniform_coverage"].min() >= 0.95, method
    # The simulated Wilson coverage agrees with the exact path enumeration within 4 binomial SEs.
    for p in (0.2, 0.3, 0.9):
        exact = _exact_wilson_ladder_coverage(p)
        se = np.sqrt(exact * (1 - exact) / 3000)
        assert abs(wilson.loc[p, "coverage_at_stop"] - exact) < 4 * se, p
    assert _exact_wilson_ladder_coverage(0.2) < 0.95  # exact under-coverage, no Monte Carlo error


def test_coverage_simulation_is_seeded():
    a = adaptive_coverage_simulation(p_values=(0.1, 0.5), n_replicates=500, seed=5)
    b = adaptive_coverage_simulation(p_values=(0.1, 0.5), n_replicates=500, seed=5)
    c = adaptive_coverage_simulation(p_values=(0.1, 0.5), n_replicates=500, seed=6)
    pd.testing.assert_frame_equal(a, b)
    assert not a.equals(c)
    assert (a["seed"] == 5).all() and (a["n_replicates"] == 500).all()


def test_coverage_simulation_rejects_bad_budgets():
    with pytest.raises(ValueError, match="strictly increasing"):
        adaptive_coverage_simulation(budgets=(15, 5))
    assert WILSON_Z == 1.95996


def test_empty_running_intersection_is_flagged_and_warned():
    from kintsugi_stats.sequences import EmptyIntersectionWarning, running_beta_binomial_cs

    # 40 successes then 400 failures cannot come from one constant p: after 40 trials the mixture CS
    # excludes every p below ~0.85, after 440 every p above ~0.2, so the running intersection empties.
    outcomes = np.r_[np.ones(40), np.zeros(400)]
    with pytest.warns(EmptyIntersectionWarning, match="contradict a constant success probability"):
        cs = running_beta_binomial_cs(outcomes)
    assert cs.any_contradicted and not cs.contradicted[:40].any() and cs.contradicted[-1]
    first = int(np.argmax(cs.contradicted))
    # Independent check at the first flagged trial: the un-intersected bound at that n (closed form via
    # beta_binomial_cs at the running counts) lies entirely below the running maximum of earlier lower bounds.
    k = np.cumsum(outcomes).astype(int)
    pointwise = beta_binomial_cs(k[: first + 1], np.arange(1, first + 2))
    assert pointwise.upper[first] < pointwise.lower[:first].max()
    # The held bounds stay those of the last non-empty intersection.
    assert cs.lower[-1] == cs.lower[first - 1] and cs.upper[-1] == cs.upper[first - 1]
    with pytest.warns(EmptyIntersectionWarning):
        bet = betting_cs(outcomes)
    assert bet.any_contradicted
    # i.i.d. data at a fixed seed: no contradiction, no warning, flags all False.
    iid = (np.random.default_rng(0).random(300) < 0.3).astype(float)
    assert not running_beta_binomial_cs(iid).any_contradicted
