"""The page cells moved out of the notebooks: shares with Wilson intervals, counts, ranges, pp intervals."""

import math

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.proportion import proportion_confint

from kintsugi_stats.display.cells import (
    DASH,
    count_share,
    median_range,
    number,
    percent_or_interval,
    pp_interval,
    value_range,
    wilson_share,
)
from kintsugi_stats.intervals import WILSON_Z


def statsmodels_wilson_text(k: int, n: int) -> str:
    # independent reference: statsmodels' Wilson score interval at the package's critical value
    lower, upper = proportion_confint(k, n, alpha=2 * (1 - stats.norm.cdf(WILSON_Z)), method="wilson")
    return f"{100 * k / n:.1f} % [{100 * lower:.1f}, {100 * upper:.1f}]"


@pytest.mark.parametrize("k, n", [(0, 5), (3, 30), (63, 104), (96, 127), (14, 14)])
def test_wilson_share_matches_statsmodels(k, n):
    assert wilson_share(k, n) == statsmodels_wilson_text(k, n)
    assert wilson_share(np.int64(k), float(n)) == statsmodels_wilson_text(k, n)  # numpy / float counts as given


def test_wilson_share_hand_value_mark_and_missing():
    # 96 of 127 (the paper's non-monotone count): 75.6 %, Wilson 95 % [67.4, 82.2] by hand,
    # (p + z²/2n ± z √(p(1−p)/n + z²/4n²)) / (1 + z²/n) with p = 96/127, z = 1.96
    assert wilson_share(96, 127) == "75.6 % [67.4, 82.2]"
    assert wilson_share(96, 127, derived=True) == "75.6 % [67.4, 82.2] †"
    assert wilson_share(None, 127) is None and wilson_share(float("nan"), 127) is None
    assert wilson_share(0, 0) == DASH
    with pytest.raises(ValueError, match="successes must lie in"):
        wilson_share(5, 4)


def test_count_share_is_the_count_then_the_wilson_share():
    assert count_share(12, 42) == "12/42: " + statsmodels_wilson_text(12, 42)
    assert count_share(0, 0) is None and count_share(3, None) is None


def test_number_keeps_counts_and_rounds_floats():
    assert number(12) == "12" and number(np.int64(12)) == "12"
    assert number(0.41264) == "0.413" and number(np.float64(2.0)) == "2.000"
    assert number(0.41264, decimals=1, derived=True) == "0.4 †"
    assert number(None) is None and number(float("nan")) is None and number(np.float64("nan")) is None


def test_median_range():
    assert median_range(0.5234, 0.1, 0.9049, 12) == "0.52 (0.10, 0.90) over 12"
    assert median_range(0.5234, 0.1, 0.9049, 12.0, unit="frontiers") == "0.52 (0.10, 0.90) over 12 frontiers"
    assert median_range(0.5234, 0.1, 0.9049, decimals=3) == "0.523 (0.100, 0.905)"
    assert median_range(float("nan"), float("nan"), float("nan"), 0) is None
    assert median_range(None, None, None, None) is None
    assert median_range(math.inf, 0.1, 0.2, 3) is None


def test_value_range():
    assert value_range(0.8123, 1.2041) == "0.812–1.204"
    assert value_range(np.float64(1), 2, decimals=2) == "1.00–2.00"
    assert value_range(float("nan"), 2) == f"{DASH}–2.000"
    with pytest.raises(ValueError, match="exceeds"):
        value_range(2, 1)


def test_percent_or_interval():
    assert percent_or_interval(0.522, 0.307, 0.738) == "52.2 % [30.7, 73.8]"
    assert percent_or_interval(0.522, float("nan"), float("nan")) == "52.2 %"
    assert percent_or_interval(0.522, None, 0.738) == "52.2 %"
    with pytest.raises(ValueError, match="not a fraction"):
        percent_or_interval(52.2, 30.7, 73.8)


def test_pp_interval_signed_percentage_points():
    assert pp_interval(-0.031, 0.047) == "[-3.1, +4.7]"
    assert pp_interval(0.0, 0.12345, decimals=2) == "[+0.00, +12.35]"
    assert pp_interval(-math.inf, 0.1) is None and pp_interval(float("nan"), 0.1) is None
    assert pp_interval(None, 0.1) is None
    with pytest.raises(ValueError, match="exceeds"):
        pp_interval(0.2, 0.1)
