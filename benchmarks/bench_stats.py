"""Benchmark the vectorized bootstraps of kintsugi_stats against reference implementations.

Run: ``python benchmarks/bench_stats.py [--repeats 5]``. Prints, from one run:

1. ``state_bootstrap_ci`` (10 000 resamples, 90 states x 5 attempts) vs ``scipy.stats.bootstrap``
   on the same data (cluster-level: per-state success sums and attempt counts, ``paired=True``,
   vectorized statistic) — same estimator, so the intervals should agree up to Monte Carlo error.
2. ``hierarchical_bootstrap`` (10 000 resamples, 5 training seeds x 90 states x 5 attempts) vs a
   plain Python loop over resamples (numpy inside each iteration). Goal: ≥ 10x faster.

Times are the best of ``--repeats`` runs (seconds, wall clock, ``time.perf_counter``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd
from scipy import stats

from kintsugi_stats import Resampling, hierarchical_bootstrap, state_bootstrap_ci

from _results import write_results

N_RESAMPLES = 10_000


def protocol_g_like(rng: np.random.Generator) -> pd.DataFrame:
    """90 states x 5 attempts; per-state rates from the paper's three Protocol G bins."""
    p_state = np.repeat([60 / 150, 103 / 150, 147 / 150], 30)
    successes = rng.binomial(5, p_state)
    return pd.DataFrame(
        {
            "state_id": np.repeat(np.arange(90), 5),
            "success": (np.tile(np.arange(5), 90) < np.repeat(successes, 5)),
        }
    )


def crossed(rng: np.random.Generator, n_seeds: int = 5) -> pd.DataFrame:
    p_state = np.repeat([0.4, 0.69, 0.98], 30)
    frames = []
    for seed in range(n_seeds):
        p = np.clip(p_state + rng.normal(0, 0.05), 0, 1)
        frames.append(
            pd.DataFrame(
                {
                    "training_seed": seed,
                    "start_id": np.repeat(np.arange(90), 5),
                    "success": rng.random(450) < np.repeat(p, 5),
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def loop_hierarchical(table: pd.DataFrame, n_resamples: int, rng: np.random.Generator) -> tuple[float, float]:
    """Reference: one Python iteration per resample, seeds and states drawn independently."""
    cells = table.pivot_table(index="training_seed", columns="start_id", values="success", aggfunc=["sum", "size"])
    successes = cells["sum"].to_numpy(float)
    attempts = cells["size"].to_numpy(float)
    n_seeds, n_states = successes.shape
    draws = np.empty(n_resamples)
    for r in range(n_resamples):
        seeds = rng.integers(0, n_seeds, n_seeds)
        states = rng.integers(0, n_states, n_states)
        per_seed = [successes[s, states].sum() / attempts[s, states].sum() for s in seeds]
        draws[r] = np.mean(per_seed)
    lower, upper = np.quantile(draws, [0.025, 0.975])
    return float(lower), float(upper)


def best_time(function, repeats: int):
    best, value = np.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        value = function()
        best = min(best, time.perf_counter() - start)
    return best, value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(20261706)

    table = protocol_g_like(rng)
    sums = table.groupby("state_id")["success"].agg(["sum", "size"])
    successes, attempts = sums["sum"].to_numpy(float), sums["size"].to_numpy(float)

    def pooled(x, n, axis=-1):
        return x.sum(axis=axis) / n.sum(axis=axis)

    ours_time, ours = best_time(
        lambda: state_bootstrap_ci(table, resampling=Resampling(n_resamples=N_RESAMPLES, rng=1)), args.repeats
    )
    scipy_time, reference = best_time(
        lambda: stats.bootstrap(
            (successes, attempts), pooled, paired=True, vectorized=True, n_resamples=N_RESAMPLES,
            method="percentile", random_state=np.random.default_rng(2),
        ),
        args.repeats,
    )
    print(f"state bootstrap, {N_RESAMPLES} resamples, 90 states x 5 attempts (best of {args.repeats})")
    print(f"  kintsugi state_bootstrap_ci : {ours_time * 1e3:8.2f} ms  CI {ours.lower:.4f}-{ours.upper:.4f}")
    print(
        f"  scipy.stats.bootstrap       : {scipy_time * 1e3:8.2f} ms  CI "
        f"{reference.confidence_interval.low:.4f}-{reference.confidence_interval.high:.4f}"
    )
    print(f"  speed ratio scipy / kintsugi: {scipy_time / ours_time:6.2f}x")

    crossed_table = crossed(rng)
    hier_time, hier = best_time(
        lambda: hierarchical_bootstrap(crossed_table, resampling=Resampling(n_resamples=N_RESAMPLES, rng=3)),
        args.repeats,
    )
    loop_time, loop = best_time(
        lambda: loop_hierarchical(crossed_table, N_RESAMPLES, np.random.default_rng(4)), max(1, args.repeats // 2)
    )
    print(f"hierarchical bootstrap, {N_RESAMPLES} resamples, 5 seeds x 90 states x 5 attempts")
    print(f"  kintsugi hierarchical_bootstrap: {hier_time * 1e3:8.2f} ms  CI {hier.lower:.4f}-{hier.upper:.4f}")
    print(f"  Python-loop reference          : {loop_time * 1e3:8.2f} ms  CI {loop[0]:.4f}-{loop[1]:.4f}")
    ratio = loop_time / hier_time
    print(f"  speed ratio loop / kintsugi    : {ratio:6.1f}x  (goal >= 10x: {'met' if ratio >= 10 else 'NOT met'})")
    write_results("bench_stats", {
        "state_bootstrap_ms": ours_time * 1e3, "scipy_bootstrap_ms": scipy_time * 1e3,
        "speedup_scipy_over_state_bootstrap": scipy_time / ours_time,
        "state_bootstrap_ci": [ours.lower, ours.upper],
        "scipy_bootstrap_ci": [reference.confidence_interval.low, reference.confidence_interval.high],
        "hierarchical_bootstrap_ms": hier_time * 1e3, "python_loop_ms": loop_time * 1e3,
        "speedup_loop_over_hierarchical": ratio, "hierarchical_goal_10x_met": ratio >= 10,
    }, settings={**vars(args), "n_resamples": N_RESAMPLES})


if __name__ == "__main__":
    main()
