"""The pre-registered design file: its schema, its hash, amendments, and whether a result may be called primary.

Tables read
-----------
``downstream/design.json``
    The design, written before any unit it governs runs (prose: ``docs/design.md``).  Every new unit
    records :func:`design_hash` of it; eval rows carry it in a ``design_hash`` column.

Schema (``"schema": "kintsugi.design/1"``; :func:`validate_design` checks every item)
-------------------------------------------------------------------------------------
``title, question`` (str); ``estimand`` (object with ``contrast, quantity, scale, states, seeds``);
``primary`` — ``a, b`` (variants; the contrast is b − a), ``protocol`` (``"A"``), ``column``
(``"A_difficulty"``), ``matching``, ``budget``, ``analysis`` (``"paired_t"``), ``alternative``
(``"two-sided"``), ``alpha``, ``planning_effect`` and ``planning_sd_difference`` (probability units),
``target_power``; ``secondary`` — ``correction`` (``"holm"``), ``alpha``, ``when``, ``family`` (list of
objects with ``name, a, b, column, analysis`` (``"paired_t"`` or ``"non_inferiority_welch"``), and
``margin`` for a non-inferiority test; optional ``labels``); ``sequential`` — ``method``
(``"group_sequential"``), ``spending`` (:data:`~kintsugi_stats.design.sequential.SPENDING`), ``alpha``,
``block_size``, ``max_labels``, ``boundaries_z`` (must equal :func:`group_sequential_boundaries` to
1e-3), ``futility`` (``rule`` ``"conditional_power"``, ``threshold``, ``from_look``, ``binding`` false);
``labels`` — ``campaign`` (``max_labels`` distinct new ints, in run order), ``recipe`` (≥ 6 distinct
ints), ``excluded`` (labels that already have data; none may be reused); ``evaluation`` — ``attempts``
(per protocol, 1 for a deterministic policy), ``protocols``; ``start_sets`` — ``test`` and ``validation``
(per protocol: ``eval_seed`` and a frozen set or an episode count; validation and test seeds differ);
``recipe`` — ``labels_from``, ``variant``, ``start_set`` (``"validation"``), ``baseline``, ``candidate``
(null until frozen), ``decision_rule`` (``sd_ratio_max``, ``mean_difference_min``), ``adopted`` (null
until decided); ``freezable`` — the dotted paths an amendment may fill in once (:func:`check_amendment`).
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_stats.design.sequential import SPENDING, group_sequential_boundaries
from kintsugi_stats.validation import require_columns

__all__ = [
    "DESIGN_SCHEMA",
    "DesignValidationError",
    "canonical_json",
    "design_hash",
    "start_set_digest",
    "validate_design",
    "load_design",
    "check_amendment",
    "PrimaryStatus",
    "primary_status",
    "RecipeDecision",
    "recipe_decision",
]

#: Schema identifier of the design file.
DESIGN_SCHEMA = "kintsugi.design/1"

_TOP = ("schema", "title", "question", "estimand", "primary", "secondary", "sequential", "labels", "evaluation",
        "start_sets", "recipe", "freezable")


class DesignValidationError(ValueError):
    """The design file breaks its schema; the message names the field."""


def canonical_json(obj) -> bytes:
    """UTF-8 JSON with sorted keys and no whitespace: the bytes :func:`design_hash` digests."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode("utf-8")


def design_hash(path: str | Path) -> str:
    """SHA-256 (hex) of the canonical JSON of a design file: indentation and key order do not change it.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    str
        64 hex digits.
    """
    return hashlib.sha256(canonical_json(json.loads(Path(path).read_text(encoding="utf-8")))).hexdigest()


def start_set_digest(start_ids: Iterable[str]) -> str:
    """SHA-256 (hex) of the sorted, distinct start IDs joined by newlines: a start set's identity."""
    ids = sorted({str(s) for s in start_ids})
    if not ids:
        raise ValueError("start_set_digest: no start IDs")
    return hashlib.sha256("\n".join(ids).encode("utf-8")).hexdigest()


def _get(design: Mapping, dotted: str):
    node = design
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise DesignValidationError(f"design: field {dotted!r} is missing")
        node = node[part]
    return node


def _require(design, dotted, kind, check=None, hint=""):
    value = _get(design, dotted)
    if kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise DesignValidationError(f"design: field {dotted!r} must be {getattr(kind, '__name__', kind)}, got {value!r}")
    if check is not None and not check(value):
        raise DesignValidationError(f"design: field {dotted!r} = {value!r} {hint}")
    return value


def _labels(design, dotted, minimum):
    values = _require(design, dotted, list)
    if len(values) < minimum or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in values):
        raise DesignValidationError(f"design: field {dotted!r} must list at least {minimum} non-negative integer "
                                    f"labels, got {values!r}")
    if len(set(values)) != len(values):
        raise DesignValidationError(f"design: field {dotted!r} repeats labels {sorted({v for v in values if values.count(v) > 1})}")
    return values


def validate_design(design: Mapping, check_boundaries: bool = True) -> dict:
    """Check a design against the schema of this module's docstring.

    Parameters
    ----------
    design : mapping
        Parsed design JSON.
    check_boundaries : bool
        Recompute the stopping boundaries and compare them with ``sequential.boundaries_z`` (about a second).

    Returns
    -------
    dict
        A deep copy of ``design``.

    Raises
    ------
    DesignValidationError
        Naming the first field that is missing, of the wrong type or inconsistent.
    """
    if not isinstance(design, Mapping):
        raise DesignValidationError(f"design must be a JSON object, got {type(design).__name__}")
    missing = [k for k in _TOP if k not in design]
    if missing:
        raise DesignValidationError(f"design: top-level field(s) {missing} missing")
    _require(design, "schema", str, lambda s: s == DESIGN_SCHEMA, f"is not {DESIGN_SCHEMA!r}")
    unit = lambda x: 0 < x < 1  # noqa: E731
    for field in ("title", "question", "estimand.contrast", "estimand.quantity", "estimand.scale",
                  "estimand.states", "estimand.seeds"):
        _require(design, field, str, lambda s: bool(s.strip()), "must not be empty")
    a = _require(design, "primary.a", str)
    _require(design, "primary.b", str, lambda s: s != a, "must differ from primary.a")
    _require(design, "primary.analysis", str, lambda s: s == "paired_t", "must be 'paired_t'")
    _require(design, "primary.alternative", str, lambda s: s == "two-sided", "must be 'two-sided'")
    for field in ("primary.protocol", "primary.column", "primary.matching"):
        _require(design, field, str)
    _require(design, "primary.budget", float, lambda x: x > 0, "must be positive")
    alpha = _require(design, "primary.alpha", float, unit, "must lie in (0, 1)")
    _require(design, "primary.planning_effect", float, lambda x: x != 0, "must be non-zero")
    _require(design, "primary.planning_sd_difference", float, lambda x: x > 0, "must be positive")
    _require(design, "primary.target_power", float, unit, "must lie in (0, 1)")
    _require(design, "secondary.correction", str, lambda s: s == "holm", "must be 'holm'")
    _require(design, "secondary.alpha", float, unit, "must lie in (0, 1)")
    _require(design, "secondary.when", str)
    family = _require(design, "secondary.family", list, lambda f: len(f) >= 1, "must name at least one hypothesis")
    names = set()
    for i, hyp in enumerate(family):
        for field in ("name", "a", "b", "column", "analysis"):
            if not isinstance(hyp, Mapping) or not isinstance(hyp.get(field), str):
                raise DesignValidationError(f"design: field 'secondary.family[{i}].{field}' must be a string")
        if hyp["name"] in names:
            raise DesignValidationError(f"design: 'secondary.family' repeats the name {hyp['name']!r}")
        names.add(hyp["name"])
        if hyp["analysis"] not in ("paired_t", "non_inferiority_welch"):
            raise DesignValidationError(f"design: 'secondary.family[{i}].analysis' must be 'paired_t' or "
                                        f"'non_inferiority_welch', got {hyp['analysis']!r}")
        if hyp["analysis"] == "non_inferiority_welch":
            margin = hyp.get("margin")
            if not isinstance(margin, (int, float)) or not 0 < margin < 1:
                raise DesignValidationError(f"design: 'secondary.family[{i}].margin' must lie in (0, 1), got {margin!r}")
    _require(design, "sequential.method", str, lambda s: s == "group_sequential", "must be 'group_sequential'")
    spending = _require(design, "sequential.spending", str, lambda s: s in SPENDING, f"must be one of {SPENDING}")
    seq_alpha = _require(design, "sequential.alpha", float, lambda x: x == alpha, "must equal primary.alpha")
    block = _require(design, "sequential.block_size", int, lambda x: x >= 2, "must be ≥ 2")
    max_labels = _require(design, "sequential.max_labels", int, lambda x: x % block == 0,
                          "must be a multiple of sequential.block_size")
    z = _require(design, "sequential.boundaries_z", list, lambda v: len(v) == max_labels // block,
                 "must hold one boundary per look (max_labels / block_size)")
    _require(design, "sequential.futility.rule", str, lambda s: s == "conditional_power", "must be 'conditional_power'")
    _require(design, "sequential.futility.threshold", float, unit, "must lie in (0, 1)")
    _require(design, "sequential.futility.from_look", int, lambda x: x >= 1, "must be ≥ 1")
    _require(design, "sequential.futility.binding", bool, lambda x: x is False,
             "must be false (the efficacy boundaries ignore futility)")
    if check_boundaries:
        computed = group_sequential_boundaries(max_labels // block, alpha=seq_alpha, spending=spending).z
        if not np.allclose(np.asarray(z, dtype=float), computed, atol=1e-3):
            raise DesignValidationError(f"design: field 'sequential.boundaries_z' = {z} differs from the computed "
                                        f"{np.round(computed, 4).tolist()}")
    campaign = _labels(design, "labels.campaign", max_labels)
    if len(campaign) != max_labels:
        raise DesignValidationError(f"design: field 'labels.campaign' must list exactly sequential.max_labels = "
                                    f"{max_labels} labels, got {len(campaign)}")
    recipe_labels = _labels(design, "labels.recipe", 6)
    excluded = set(_require(design, "labels.excluded", list))
    for name, values in (("campaign", campaign), ("recipe", recipe_labels)):
        reused = sorted(set(values) & excluded)
        if reused:
            raise DesignValidationError(f"design: field 'labels.{name}' reuses label(s) {reused} that already have "
                                        "data (labels.excluded)")
    overlap = sorted(set(campaign) & set(recipe_labels))
    if overlap:
        raise DesignValidationError(f"design: labels {overlap} are in both 'labels.campaign' and 'labels.recipe'")
    attempts = _require(design, "evaluation.attempts", Mapping)
    for protocol, value in attempts.items():
        if not isinstance(value, int) or value < 1:
            raise DesignValidationError(f"design: field 'evaluation.attempts.{protocol}' must be an integer ≥ 1, "
                                        f"got {value!r}")
    for role in ("test", "validation"):
        sets = _require(design, f"start_sets.{role}", Mapping, lambda m: len(m) > 0, "must name a start set")
        for protocol in sets:
            _require(design, f"start_sets.{role}.{protocol}.eval_seed", int)
    for protocol, entry in design["start_sets"]["validation"].items():
        test = design["start_sets"]["test"].get(protocol)
        if test is not None and test["eval_seed"] == entry["eval_seed"]:
            raise DesignValidationError(f"design: 'start_sets.validation.{protocol}.eval_seed' equals the test "
                                        f"seed {entry['eval_seed']}; validation and test starts must differ")
    if _require(design, "recipe.start_set", str) != "validation":
        raise DesignValidationError("design: field 'recipe.start_set' must be 'validation' (recipe choices never "
                                    "see the test starts)")
    _require(design, "recipe.variant", str)
    _require(design, "recipe.baseline", Mapping)
    _require(design, "recipe.decision_rule.sd_ratio_max", float, lambda x: 0 < x <= 1, "must lie in (0, 1]")
    _require(design, "recipe.decision_rule.mean_difference_min", float)
    freezable = _require(design, "freezable", list)
    for path in freezable:
        _get(design, path)
    return copy.deepcopy(dict(design))


def load_design(path: str | Path, check_boundaries: bool = True) -> dict:
    """Read and validate a design file (:func:`validate_design`)."""
    path = Path(path)
    try:
        design = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise DesignValidationError(f"{path}: not valid JSON ({error})") from None
    try:
        return validate_design(design, check_boundaries=check_boundaries)
    except DesignValidationError as error:
        raise DesignValidationError(f"{path}: {error}") from None


def _flatten(node, prefix=""):
    if isinstance(node, Mapping):
        out = {}
        for key, value in node.items():
            out.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
        return out or {prefix: {}}
    return {prefix: node}


def check_amendment(registered: Mapping, amended: Mapping) -> list[str]:
    """Check that an amended design only fills in fields the registered one left open.

    A field listed in ``registered["freezable"]`` may go from ``null`` to a value (once); every other field,
    and a freezable field that already had a value, must be unchanged.

    Parameters
    ----------
    registered, amended : mapping
        Parsed design files (the registered one first).

    Returns
    -------
    list of str
        The dotted paths filled in.

    Raises
    ------
    DesignValidationError
        Naming the first field changed that may not change.
    """
    validate_design(amended, check_boundaries=False)
    freezable = list(registered.get("freezable", []))
    flat_old, flat_new = _flatten(registered), _flatten(amended)
    filled = []
    for path in sorted(set(flat_old) | set(flat_new)):
        root = next((f for f in freezable if path == f or path.startswith(f + ".")), None)
        old, new = flat_old.get(path, None), flat_new.get(path, None)
        if old == new:
            continue
        if root is not None and _get(registered, root) is None:
            if root not in filled:
                filled.append(root)
            continue
        raise DesignValidationError(f"design amendment changes field {path!r} ({old!r} → {new!r}); only the "
                                    f"open fields {freezable} may be filled in, once")
    return filled


@dataclass(frozen=True)
class PrimaryStatus:
    """Whether eval rows may be reported as the pre-registered primary result.

    Attributes
    ----------
    primary : bool
    reasons : list of str
        Why not (empty when ``primary``).
    n_rows : int
        Rows of the primary contrast considered.
    labels : list of int
        Design labels with both variants evaluated.
    hashes : list of str
        Distinct ``design_hash`` values among those rows.
    """

    primary: bool
    reasons: list
    n_rows: int
    labels: list
    hashes: list


def primary_status(evals: pd.DataFrame, design: Mapping, expected_hash: str,
                   test_start_digest: str | None = None) -> PrimaryStatus:
    """May these eval rows be called the primary result of ``design``?

    The rows of the primary contrast are those of ``design["primary"]``'s protocol, matching and budget,
    variants a and b, and a label of ``labels.campaign``.  They are primary only if there is at least one
    such row, every one carries ``design_hash == expected_hash`` (a unit run under another design, or
    before the design, disqualifies the result), every label has both variants, and — when
    ``test_start_digest`` is given — the rows' start IDs are exactly the registered test start set.

    Parameters
    ----------
    evals : pandas.DataFrame
        Eval rows with ``protocol, variant, matching, budget, training_seed, start_id`` and ``design_hash``.
    design : mapping
        The validated design.
    expected_hash : str
        :func:`design_hash` of the design file.
    test_start_digest : str, optional
        :func:`start_set_digest` of the registered test start set of the primary protocol.

    Returns
    -------
    PrimaryStatus
    """
    require_columns(evals, ["protocol", "variant", "matching", "budget", "training_seed", "start_id"], "eval rows")
    p = design["primary"]
    labels = set(design["labels"]["campaign"])
    rows = evals[(evals["protocol"] == p["protocol"]) & (evals["matching"] == p["matching"])
                 & np.isclose(evals["budget"].astype(float), float(p["budget"]))
                 & evals["variant"].isin([p["a"], p["b"]]) & evals["training_seed"].isin(labels)]
    reasons = []
    if "design_hash" not in evals.columns:
        reasons.append("the eval rows have no 'design_hash' column: their units did not record a design")
        hashes = []
    else:
        hashes = sorted(map(str, rows["design_hash"].dropna().unique()))
        if rows["design_hash"].isna().any():
            reasons.append(f"{int(rows['design_hash'].isna().sum())} row(s) of the primary contrast have no design_hash")
        other = [h for h in hashes if h != expected_hash]
        if other:
            units = rows.loc[rows["design_hash"].isin(other), ["variant", "training_seed"]].drop_duplicates()
            reasons.append(f"units {[f'{v} s{s}' for v, s in units.itertuples(index=False)][:5]} ran under another "
                           f"design (hash {other[0][:12]}…), not {expected_hash[:12]}…")
    if rows.empty:
        reasons.append(f"no rows of the primary contrast ({p['b']} − {p['a']}, protocol {p['protocol']}, "
                       f"{p['matching']}, budget {p['budget']}) on the design's labels")
    per_label = rows.groupby("training_seed")["variant"].nunique()
    complete = sorted(int(s) for s in per_label.index[per_label == 2])
    incomplete = sorted(int(s) for s in per_label.index[per_label < 2])
    if incomplete:
        reasons.append(f"label(s) {incomplete} have only one of {p['a']}, {p['b']}")
    if test_start_digest is not None and not rows.empty:
        for (variant, label), group in rows.groupby(["variant", "training_seed"]):
            if start_set_digest(group["start_id"]) != test_start_digest:
                reasons.append(f"{variant} s{label} was not evaluated on exactly the registered test start set")
                break
    return PrimaryStatus(primary=not reasons, reasons=reasons, n_rows=int(len(rows)), labels=complete, hashes=hashes)


@dataclass(frozen=True)
class RecipeDecision:
    """The recipe stage's decision: adopt the candidate training recipe or keep the baseline.

    Attributes
    ----------
    adopt : bool
    sd_baseline, sd_candidate : float
        Seed SD (ddof 1) of the variant's validation rate under each recipe (probability units).
    sd_ratio : float
        sd_candidate / sd_baseline.
    mean_difference : float
        Mean over the shared labels of candidate − baseline (probability units).
    n_labels : int
    reasons : list of str
        The rule's conditions that failed (empty when ``adopt``).
    """

    adopt: bool
    sd_baseline: float
    sd_candidate: float
    sd_ratio: float
    mean_difference: float
    n_labels: int
    reasons: list


def recipe_decision(baseline: Mapping[int, float], candidate: Mapping[int, float], sd_ratio_max: float,
                    mean_difference_min: float, min_labels: int = 6) -> RecipeDecision:
    """Apply the design's recipe rule to per-label validation rates of the two recipes.

    Adopt the candidate only if its seed SD is at most ``sd_ratio_max`` times the baseline's **and** the
    mean over shared labels of candidate − baseline is at least ``mean_difference_min``.

    Parameters
    ----------
    baseline, candidate : mapping label → rate
        The variant's validation success rate per seed label under each recipe (probability).
    sd_ratio_max, mean_difference_min : float
        ``recipe.decision_rule`` of the design.
    min_labels : int
        Shared labels required.

    Returns
    -------
    RecipeDecision

    Raises
    ------
    ValueError
        Fewer than ``min_labels`` shared labels, a rate outside [0, 1], or a baseline SD of 0.
    """
    shared = sorted(set(baseline) & set(candidate))
    if len(shared) < int(min_labels):
        raise ValueError(f"recipe decision needs ≥ {min_labels} labels run under both recipes, got {len(shared)} "
                         f"({shared})")
    base = np.array([baseline[s] for s in shared], dtype=float)
    cand = np.array([candidate[s] for s in shared], dtype=float)
    if np.any((base < 0) | (base > 1) | (cand < 0) | (cand > 1)) or not np.all(np.isfinite(np.r_[base, cand])):
        raise ValueError("recipe decision: rates must lie in [0, 1]")
    sd_b, sd_c = float(base.std(ddof=1)), float(cand.std(ddof=1))
    if sd_b == 0:
        raise ValueError("recipe decision: the baseline's seed SD is 0; an SD ratio is undefined")
    ratio, diff = sd_c / sd_b, float(np.mean(cand - base))
    reasons = []
    if ratio > sd_ratio_max:
        reasons.append(f"SD ratio {ratio:.3f} > {sd_ratio_max}")
    if diff < mean_difference_min:
        reasons.append(f"mean difference {diff:+.4f} < {mean_difference_min:+.4f}")
    return RecipeDecision(adopt=not reasons, sd_baseline=sd_b, sd_candidate=sd_c, sd_ratio=float(ratio),
                          mean_difference=diff, n_labels=len(shared), reasons=reasons)
