"""One table cell as text: percentages with intervals, counts, fixed decimals, a dash when missing.

Every page writes a percentage with its 95 % interval the same way, ``52.2 % [30.7, 73.8]`` (estimate,
then the bounds in brackets, all in percent with the same decimals), and a count as ``k/n``.  A missing
value is never ``nan``: it is :data:`DASH`, and :func:`kintsugi_stats.display.table` adds the footnote
that says why.
"""

from __future__ import annotations

import math
import numbers

import pandas as pd

from kintsugi_stats.intervals import wilson_interval

DASH = "—"
"""What a missing value shows (the table's footnote says why it is missing)."""


def is_missing(value) -> bool:
    """True for ``None``, NaN, ``pd.NA`` / ``pd.NaT`` and the empty string.

    Parameters
    ----------
    value : object

    Returns
    -------
    bool
    """
    if value is None:
        return True
    if isinstance(value, str):
        return value.strip() == ""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return math.isnan(float(value))
    return value is pd.NA or value is pd.NaT


def _finite(value, name: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be a number, got {value!r}") from err
    return number


def fixed(value, decimals: int = 2) -> str:
    """A number with exactly ``decimals`` decimals (``0.6`` → ``"0.60"``); :data:`DASH` when missing.

    Parameters
    ----------
    value : float or None
    decimals : int
        Number of decimals, >= 0.

    Returns
    -------
    str
        ``"∞"`` / ``"−∞"`` for infinities.
    """
    if decimals < 0:
        raise ValueError(f"decimals must be >= 0, got {decimals}")
    if is_missing(value):
        return DASH
    number = _finite(value, "value")
    if math.isinf(number):
        return "∞" if number > 0 else "−∞"
    return f"{number:.{decimals}f}"


def integer(value) -> str:
    """A whole number with thousands separators (``4643048.0`` → ``"4,643,048"``); :data:`DASH` when missing.

    Parameters
    ----------
    value : int or float
        Must be integral (a float such as 2.5 is refused rather than rounded silently).

    Returns
    -------
    str
    """
    if is_missing(value):
        return DASH
    number = _finite(value, "value")
    if math.isinf(number):
        return "∞" if number > 0 else "−∞"
    if number != round(number):
        raise ValueError(f"integer() needs a whole number, got {value!r}; use fixed() for decimals")
    return f"{int(round(number)):,}"


def percent(fraction, decimals: int = 1) -> str:
    """A fraction in [0, 1] as a percentage, ``0.522`` → ``"52.2 %"``; :data:`DASH` when missing.

    Parameters
    ----------
    fraction : float
    decimals : int

    Returns
    -------
    str
    """
    if is_missing(fraction):
        return DASH
    return f"{fixed(100 * _finite(fraction, 'fraction'), decimals)} %"


def percent_interval(estimate, lower, upper, decimals: int = 1) -> str:
    """A fraction and its interval in the pages' one style: ``"52.2 % [30.7, 73.8]"``.

    Parameters
    ----------
    estimate, lower, upper : float
        Fractions in [0, 1] (not percentages).
    decimals : int
        Decimals of all three numbers.

    Returns
    -------
    str
        :data:`DASH` when the estimate is missing; a missing or infinite bound shows as ``—`` / ``∞``
        inside the brackets.

    Raises
    ------
    ValueError
        A finite value outside [0, 1] (a percentage passed where a fraction is expected), or
        ``lower > upper``.
    """
    if is_missing(estimate):
        return DASH
    values = {"estimate": estimate, "lower": lower, "upper": upper}
    for name, value in values.items():
        if not is_missing(value):
            number = _finite(value, name)
            if math.isfinite(number) and not -1e-12 <= number <= 1 + 1e-12:
                raise ValueError(f"{name} = {value!r} is not a fraction in [0, 1]; pass fractions, not percent")
    if not (is_missing(lower) or is_missing(upper)) and float(lower) > float(upper):
        raise ValueError(f"lower = {lower!r} exceeds upper = {upper!r}")

    def pct(value):
        return DASH if is_missing(value) else fixed(100 * float(value), decimals)

    return f"{pct(estimate)} % [{pct(lower)}, {pct(upper)}]"


def wilson_percent(successes, n, decimals: int = 1) -> str:
    """``successes / n`` as a percentage with its Wilson 95 % interval, ``"52.2 % [30.7, 73.8]"``.

    Parameters
    ----------
    successes, n : int
        Counts, ``0 <= successes <= n``.
    decimals : int

    Returns
    -------
    str
        :data:`DASH` when either count is missing or ``n`` is 0.
    """
    if is_missing(successes) or is_missing(n) or int(n) == 0:
        return DASH
    k, total = int(successes), int(n)
    if not 0 <= k <= total:
        raise ValueError(f"successes must lie in [0, n], got {k} of {total}")
    band = wilson_interval(k, total)
    return percent_interval(k / total, float(band.lower), float(band.upper), decimals)


def count(successes, n) -> str:
    """A count out of a total, ``"12/42"``; :data:`DASH` when either is missing.

    Parameters
    ----------
    successes, n : int

    Returns
    -------
    str
    """
    if is_missing(successes) or is_missing(n):
        return DASH
    k, total = _finite(successes, "successes"), _finite(n, "n")
    if k != round(k) or total != round(total):
        raise ValueError(f"count() needs whole numbers, got {successes!r}/{n!r}")
    return f"{int(k)}/{int(total)}"


DERIVED_MARK = " †"
"""Appended to a cell whose value the page computed from a source's own counts (the table's note says so)."""


def _mark(text: str, derived: bool) -> str:
    return text + (DERIVED_MARK if derived else "")


def wilson_share(successes, n, derived: bool = False, decimals: int = 1) -> str | None:
    """:func:`wilson_percent` for a count that may not be given: ``"60.6 % [52.0, 68.7]"``, ``None`` if not.

    Parameters
    ----------
    successes, n : int or None
        Counts, ``0 <= successes <= n``; ``successes`` missing (``None``, NaN) means "not given".
    derived : bool
        Append :data:`DERIVED_MARK` (the value was computed from the source's counts).
    decimals : int

    Returns
    -------
    str or None
        ``None`` when ``successes`` is missing, so that :func:`~kintsugi_stats.display.table` footnotes
        the cell; :data:`DASH` (marked if derived) when ``n`` is 0.
    """
    if is_missing(successes):
        return None
    return _mark(wilson_percent(successes, n, decimals), derived)


def count_share(successes, n, decimals: int = 1) -> str | None:
    """A count and its percentage with the Wilson 95 % interval: ``"12/42: 28.6 % [17.2, 43.6]"``.

    Parameters
    ----------
    successes, n : int
        Counts, ``0 <= successes <= n``.
    decimals : int

    Returns
    -------
    str or None
        ``None`` when ``n`` is missing or 0 (no share to give).
    """
    if is_missing(n) or int(n) == 0:
        return None
    return f"{count(successes, n)}: {wilson_percent(successes, n, decimals)}"


def number(value, decimals: int = 3, derived: bool = False) -> str | None:
    """A count as it is (``"12"``), a float (a fraction, a mean) with ``decimals`` decimals (``"0.412"``).

    Parameters
    ----------
    value : int, float or None
        A Python or numpy float (``float`` subclass, e.g. ``numpy.float64``) is shown with
        :func:`fixed`; anything else (an integer count) with ``str``.
    decimals : int
    derived : bool
        Append :data:`DERIVED_MARK`.

    Returns
    -------
    str or None
        ``None`` when the value is missing (``None``, NaN).
    """
    if is_missing(value):
        return None
    return _mark(fixed(value, decimals) if isinstance(value, float) else str(value), derived)


def quantity(value) -> str | None:
    """A count or an amount with thousands separators: whole numbers as ``"4,643,048"``, others ``"12.5"``.

    For tables that mix counts and per-unit costs in one column (steps, frames, seconds per item).

    Parameters
    ----------
    value : int or float

    Returns
    -------
    str or None
        No decimals for a whole number, one decimal otherwise; ``None`` when the value is missing or not
        finite (so that :func:`~kintsugi_stats.display.table` footnotes the cell).
    """
    if is_missing(value):
        return None
    amount = _finite(value, "value")
    if not math.isfinite(amount):
        return None
    return f"{amount:,.0f}" if amount.is_integer() else f"{amount:,.1f}"


def median_range(median, low, high, n=None, decimals: int = 2, unit: str = "") -> str | None:
    """A median with two quantiles and the count it is over: ``"0.52 (0.10, 0.90) over 12 frontiers"``.

    Parameters
    ----------
    median, low, high : float
        The median and the lower / upper quantile (e.g. p5 and p95), in the same unit.
    n : int, optional
        How many values the quantiles are over; omitted from the text when ``None``.
    decimals : int
        Decimals of the three numbers.
    unit : str
        What ``n`` counts (``"frontiers"``), written after it.

    Returns
    -------
    str or None
        ``None`` when the median is missing or not finite (no values to summarize).
    """
    if is_missing(median) or not math.isfinite(_finite(median, "median")):
        return None
    text = f"{fixed(median, decimals)} ({fixed(low, decimals)}, {fixed(high, decimals)})"
    if n is not None:
        text += f" over {int(n)}" + (f" {unit}" if unit else "")
    return text


def value_range(low, high, decimals: int = 3) -> str:
    """A range of values, ``"0.812–1.204"`` (en dash, both ends with ``decimals`` decimals).

    Parameters
    ----------
    low, high : float
        The smallest and largest value, e.g. ``series.min()`` and ``series.max()``.
    decimals : int

    Returns
    -------
    str
        A missing end shows as :data:`DASH`.

    Raises
    ------
    ValueError
        ``low > high``.
    """
    if not (is_missing(low) or is_missing(high)) and float(low) > float(high):
        raise ValueError(f"low = {low!r} exceeds high = {high!r}")
    return f"{fixed(low, decimals)}–{fixed(high, decimals)}"


def percent_or_interval(estimate, lower, upper, decimals: int = 1) -> str:
    """:func:`percent_interval` when both bounds are given, else the percentage alone (``"52.2 %"``).

    For estimates whose interval may not exist (e.g. a t interval over fewer than two seeds).

    Parameters
    ----------
    estimate, lower, upper : float
        Fractions in [0, 1]; a missing bound (NaN, ``None``) means "no interval".
    decimals : int

    Returns
    -------
    str
    """
    if is_missing(lower) or is_missing(upper):
        return percent(estimate, decimals)
    return percent_interval(estimate, lower, upper, decimals)


def pp_interval(lower, upper, decimals: int = 1) -> str | None:
    """An interval on a difference of fractions, in signed percentage points: ``"[-3.1, +4.7]"``.

    Parameters
    ----------
    lower, upper : float
        Bounds as differences of fractions (``0.047`` is +4.7 pp), ``lower <= upper``.
    decimals : int

    Returns
    -------
    str or None
        ``None`` when a bound is missing or infinite (an unbounded interval; the table footnotes it).

    Raises
    ------
    ValueError
        ``lower > upper``.
    """
    if is_missing(lower) or is_missing(upper):
        return None
    low, high = _finite(lower, "lower"), _finite(upper, "upper")
    if not (math.isfinite(low) and math.isfinite(high)):
        return None
    if low > high:
        raise ValueError(f"lower = {lower!r} exceeds upper = {upper!r}")
    return f"[{100 * low:+.{decimals}f}, {100 * high:+.{decimals}f}]"
