"""Measured coverage and error rates of every interval and test the reports use.

Runs :func:`kintsugi_stats.coverage.coverage_table` — seeded simulations under stated generative models
(the ``model`` column) — prints one line per check with its Monte-Carlo standard error, and writes

* the coverage table (schema ``coverage`` in :mod:`kintsugi_stats.tables`) to ``--out``: by default
  ``benchmarks/results/coverage.parquet``, never the shipped table; report page 08 shows
  ``data/coverage.parquet``, which is replaced only when asked for by name (``--out data/coverage.parquet``),
* ``benchmarks/results/bench_coverage.json`` (the printed figures, settings and machine).

Usage::

    python benchmarks/bench_coverage.py --out data/coverage.parquet   # the shipped table, full size (a few min of one core)
    python benchmarks/bench_coverage.py --scale 0.1 --out /tmp/coverage.parquet   # quick look

The same ``--seed`` and ``--scale`` give an identical table.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from kintsugi_stats.coverage import coverage_table  # noqa: E402
from kintsugi_stats.tables import write_table  # noqa: E402

from _results import write_results  # noqa: E402  (benchmarks/ is on sys.path when the script runs)

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "coverage.parquet"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=1.0, help="multiplies every replicate count (default 1)")
    parser.add_argument("--seed", type=int, default=20260110, help="root seed (default 20260110)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="parquet to write (default benchmarks/results/coverage.parquet; pass data/coverage.parquet to "
                             "replace the shipped table)")
    args = parser.parse_args(argv)
    if not args.scale > 0:
        print(f"error: --scale must be > 0, got {args.scale}", file=sys.stderr)
        return 2

    started, cpu_started = time.perf_counter(), time.process_time()
    timings: dict = {}
    table = coverage_table(scale=args.scale, seed=args.seed, progress=True, timings=timings)
    seconds, cpu_seconds = time.perf_counter() - started, time.process_time() - cpu_started
    figures = {}
    for row in table.itertuples(index=False):
        nominal = f" (nominal {row.nominal:.3g})" if row.nominal == row.nominal else ""  # NaN: no nominal level
        print(f"{row.function:>20} | {row.method:<34} | {row.setting:<50} | {row.metric:<20} "
              f"{row.rate:6.3f} ± {row.mc_se:.3f}{nominal} n={row.n_replicates} {row.verdict}")
        figures[f"{row.function} | {row.method} | {row.setting} | {row.metric}"] = {
            "rate": row.rate, "mc_se": row.mc_se, "n_replicates": row.n_replicates, "verdict": row.verdict,
        }
    figures["wall_seconds"] = seconds
    figures["cpu_seconds"] = cpu_seconds
    figures["per_check_seconds"] = timings
    for name, spent in timings.items():
        print(f"{name:>26}: {spent['cpu_s']:6.1f} s CPU, {spent['wall_s']:6.1f} s wall")
    print(f"{len(table)} checks in {seconds:.0f} s wall, {cpu_seconds:.0f} s CPU (one process, OMP_NUM_THREADS=1)")
    path = write_table(table, args.out, "coverage")
    print(f"table written to {path}")
    write_results("bench_coverage", figures, settings={"scale": args.scale, "seed": args.seed, "out": str(args.out)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
