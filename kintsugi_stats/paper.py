"""Numbers the Kintsugi-VLA paper reports, in one place.

Reference values only: notebooks print them beside our own estimates and tests check arithmetic that the
paper's own counts allow (e.g. 310/450 = 68.89 %). Nothing in this package returns them as a result.
Sources are the paper's sections and tables (``docs/method.md`` lists them); the paper ran Isaac Lab on a
GPU, so none of these numbers is expected to be reproduced exactly by the MuJoCo task.
"""

from __future__ import annotations

import pandas as pd

__all__ = [
    "TEACHER_NOMINAL",
    "TEACHER_AUDIT",
    "TEACHER_AGREEMENT",
    "HISTORICAL_STRUCTURE",
    "HISTORICAL_FRONTIER_COUNTS",
    "HISTORICAL_CAMPAIGN",
    "PHYSICS_PROFILES",
    "PROTOCOL_G_TEACHER",
    "PROTOCOL_G_BINS",
    "PROTOCOL_G_CONDITIONS",
    "PROTOCOL_G_POOL",
    "VARIANT_SUCCESS_PCT",
    "EFFICIENCY_RQ",
]

#: Teacher nominal acceptance (paper Sec. V: 223/224 for the canonical evaluation of teacher s42).
TEACHER_NOMINAL = {"successes": 223, "episodes": 224, "teacher": "42"}

#: Table II: recovery probe, 256 shared states x 5 attempts per teacher.
TEACHER_AUDIT = pd.DataFrame(
    {
        "teacher": ["42", "1234", "2026"],
        "nominal_successes": [200, 201, 201],
        "nominal_episodes": [200, 201, 201],
        "recoveries": [630, 701, 689],
        "attempts": [1280, 1280, 1280],
    }
)

#: Sec. V-C: agreement between teacher pairs on the 256 probe states.
TEACHER_AGREEMENT = pd.DataFrame(
    {
        "expert_a": ["42", "42", "1234"],
        "expert_b": ["1234", "2026", "2026"],
        "spearman": [0.693, 0.210, 0.103],
        "agreement": [0.863, 0.789, 0.793],
        "mad": [0.205, 0.366, 0.388],
    }
)

#: Sec. V-B: historical structure over 127 failed episodes at tau = 0.2.
HISTORICAL_STRUCTURE = {
    "episodes": 127,
    "frontier_count": 77,
    "frontier_pct": 60.6,
    "non_monotone_pct": 75.6,
    "island_count": 90,
    "island_pct": 70.9,
    "frontier_position_median": 0.856,
    "frontier_position_p5": 0.752,
    "frontier_position_p95": 0.960,
    "mean_crossings": 3.37,
}

#: Sec. V-B: stable-frontier counts (of 127) at tau = 0.1 / 0.2 / 0.5.
HISTORICAL_FRONTIER_COUNTS = {0.1: 0, 0.2: 77, 0.5: 126}

#: Sec. V-B: cost of the historical measurement (vectorized Isaac Lab launches on a GPU).
HISTORICAL_CAMPAIGN = {"launches": 2825, "branching_seconds": 17779, "snapshots": 100, "reached_30": 93}

#: Table I: Protocol G physics profiles (ranges drawn uniformly per condition).
PHYSICS_PROFILES = pd.DataFrame(
    {
        "profile": ["high_friction", "heavy_object"],
        "static_friction_low": [1.25, 0.70],
        "static_friction_high": [1.35, 0.90],
        "dynamic_friction_low": [1.05, 0.55],
        "dynamic_friction_high": [1.15, 0.75],
        "mass_scale_low": [1.00, 1.55],
        "mass_scale_high": [1.20, 1.70],
    }
)

#: Sec. V-D: Protocol G teacher recovery, state bootstrap (10 000 resamples, attempts kept per state).
PROTOCOL_G_TEACHER = {"successes": 310, "attempts": 450, "pct": 68.89, "ci_low_pct": 62.22, "ci_high_pct": 75.33}

#: Sec. V-D: Protocol G teacher recovery per difficulty bin (30 states x 5 attempts each).
PROTOCOL_G_BINS = pd.DataFrame(
    {"bin": ["hard", "medium", "easy"], "successes": [60, 103, 147], "attempts": [150, 150, 150]}
)

#: Table III: Protocol G per condition (clutter seed, profile HF/HO, frozen states, nominal k/n, recovery k/n).
PROTOCOL_G_CONDITIONS = pd.DataFrame(
    {
        "clutter_seed": [20261706, 20261706, 20261707, 20261707, 20261708, 20261708, 20261709, 20261709],
        "profile": ["high_friction", "heavy_object"] * 4,
        "states": [12, 12, 12, 12, 12, 12, 9, 9],
        "nominal_successes": [4, 4, 4, 3, 4, 4, 4, 4],
        "nominal_episodes": [4] * 8,
        "recovery_successes": [46, 40, 50, 43, 38, 40, 27, 26],
        "recovery_attempts": [60, 60, 60, 60, 60, 60, 45, 45],
    }
)

#: Sec. IV-D / V-D: Protocol G candidate pool, calibration and frozen set; mean recovery time over the
#: 310 successful teacher attempts (seconds of policy actions, warm-up excluded).
PROTOCOL_G_POOL = {"states": 3016, "calibration_trials_per_state": 15, "attempts": 45240, "below_0_2": 450,
                   "frozen_states": 90, "per_bin": 30, "nominal_successes": 31, "nominal_episodes": 32,
                   "mean_recovery_time_s": 1.321}

#: Table IV: VLA success (%) per variant; point values only (the paper gives no intervals).
VARIANT_SUCCESS_PCT = pd.DataFrame(
    {
        "variant": ["V0", "V1", "V2", "V3"],
        "A_difficulty": [12.5, 25.9, 28.8, 34.6],
        "A_frames": [12.5, 28.8, 31.7, 38.4],
        "B_disturbed": [55.7, 58.6, 59.5, 63.4],
        "B_clean": [76.8, 75.8, 75.8, 74.7],
        "G": [9.6, 22.1, 25.0, 28.8],
    }
)

#: Table V: budget-to-reach (normalised budget) and R_q = uniform / targeted.
EFFICIENCY_RQ = pd.DataFrame(
    {
        "axis": ["demonstrations", "frames"],
        "q_pct": [34, 37],
        "uniform": [1.333, 1.333],
        "targeted": [0.925, 0.884],
        "r_q": [1.44, 1.51],
    }
)
