"""Settings of the downstream campaign: one JSON file, every unit derived from it.

The campaign turns the selected recovery starts into recorded datasets, matched training manifests,
trained policies and evaluation rows.  Everything it needs to know is a :class:`DownstreamConfig`; the
shipped one is ``data/downstream/campaign.json``.  Paths are relative to the repository root (where the
``kintsugi`` command runs).  ``work_dir`` holds what is large and regenerable (LeRobot datasets, the
recording units): it is not committed; ``out_dir`` holds what is small and shipped (acquisition tables,
demo manifests, training manifests, policy checkpoints, eval tables, the unit log).  The units a config
plans, and the files each writes, are :mod:`kintsugi_stats.downstream.plan`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from kintsugi_stats.downstream.evals import EVAL_KINDS
from kintsugi_stats.layout import CampaignLayout, DataLayout
from kintsugi_stats.protocol import (
    HORIZON,
    IMAGE_SIZE,
    PROTOCOL_A_ATTEMPTS,
    PROTOCOL_G_ATTEMPTS,
    RECORD_ATTEMPTS,
    TRAINING_SEEDS,
)
from kintsugi_stats.setting_fields import setting
from kintsugi_stats.validation import check_int_at_least

__all__ = ["DownstreamConfig", "RecordingSettings", "TrainingRunSettings", "EvaluationSettings", "FILE_KEYS", "GROUPS",
           "LeakageAuditInputs", "load_config", "V0_POLICIES", "V0_MODEL", "OPTIONAL_SETTINGS"]

#: The shipped data folder, relative to the repository root: the defaults below name its tables.
_DATA = DataLayout()
#: The nominal-only V0 policies (training seed → folder), evaluated beside the recovery variants.
V0_POLICIES = {seed: str(_DATA.v0_policy(seed)) for seed in (42, 1234, 2026)}
#: The V0 model settings (data/vla/v0_campaign.sh): 64 px views, the scene crop around the workspace.
V0_MODEL = {"scene_size": 64, "wrist_size": 64, "scene_crop": [0.0833333, 0.1666667, 0.6666667, 0.6666667]}


#: Settings added after the first campaign; left out of :meth:`DownstreamConfig.digest` while unset.
OPTIONAL_SETTINGS = ("ema_decay", "design", "design_sha256", "parent_manifest")


def _at_least_one(owner: str, values: dict) -> None:
    for name, value in values.items():
        check_int_at_least(value, f"{owner}.{name}", 1)


@dataclass(frozen=True)
class RecordingSettings:
    """How the record stage records a variant's recovery demonstrations (:mod:`kintsugi_sim.recovery.record`).

    The same defaults serve ``kintsugi recovery record`` and the campaign, so the two record alike.
    """

    expert: str = setting("scripted", "Recording expert: scripted (it measured the p̂ the starts were "
                           "selected by) or ppo (the PPO teacher).")
    noise_std: float = setting(0.2, "Executed continuation noise (action units); labels are noise-free.")
    attempts: int = setting(RECORD_ATTEMPTS, "Tries per start until one succeeds.")
    seed: int = setting(0, "Root of the per-(start, attempt) noise seeds.")
    hold_steps: int = setting(20, "Control steps recorded after the first success (as the V0 demos).")
    horizon: int = setting(HORIZON, "Policy-step limit per attempt (the native 250-step budget applies too).")

    def __post_init__(self) -> None:
        if self.expert not in ("scripted", "ppo"):
            raise ValueError(f"record.expert must be 'scripted' or 'ppo', got {self.expert!r}")
        if not float(self.noise_std) >= 0.0:
            raise ValueError(f"record.noise_std must be >= 0 (action units), got {self.noise_std!r}")
        check_int_at_least(self.seed, "record.seed", 0)
        check_int_at_least(self.hold_steps, "record.hold_steps", 0)
        _at_least_one("record", {"attempts": self.attempts, "horizon": self.horizon})


@dataclass(frozen=True)
class TrainingRunSettings:
    """How the train stage trains each run's policy (:class:`kintsugi_sim.policy.training_settings.TrainingSettings`)."""

    steps: int = setting(7000, "Optimizer steps per run.")
    batch_size: int = setting(32, "Frames per optimizer step.")
    model: dict = setting(lambda: dict(V0_MODEL), "Model overrides (V0's: 64 px views, the scene crop).",
                           factory=True)
    threads: int = setting(1, "torch threads per training run.")
    ema_decay: float | None = setting(None, "Decay of the weight average the saved policy takes; null trains "
                                       "without one.")

    def __post_init__(self) -> None:
        _at_least_one("train", {"steps": self.steps, "batch_size": self.batch_size, "threads": self.threads})
        if self.ema_decay is not None and not 0.0 < float(self.ema_decay) < 1.0:
            raise ValueError(f"train.ema_decay must lie in (0, 1) or be null, got {self.ema_decay!r}")


@dataclass(frozen=True)
class EvaluationSettings:
    """Which evaluations the eval stage runs and on what (Protocols A, B and G; kintsugi_sim.policy.evaluate)."""

    main: tuple = setting(("A_recovery", "B_clean", "B_disturbed", "G_recovery"),
                           "Eval kinds of the main-budget runs.")
    budget: tuple = setting(("A_recovery",), "Eval kinds of the other-budget runs.")
    v0: tuple = setting(("A_recovery", "G_recovery"), "Eval kinds of the nominal-only V0 policies.")
    main_matchings: dict = setting(
        lambda: {"B_clean": ("difficulty",), "B_disturbed": ("difficulty",), "G_recovery": ("difficulty",)},
        "Per eval kind, the matchings of the main runs that get it (absent: every matching).", factory=True)
    protocol_a: str = setting(str(_DATA.protocol_a.path), "Frozen Protocol A set (kintsugi recovery protocol-a).")
    protocol_a_snapshots: str = setting(str(_DATA.protocol_a.snapshots), "Snapshots of the Protocol A set.")
    protocol_g: str = setting(str(_DATA.protocol_g.frozen_set), "Frozen Protocol G set (its rows carry the "
                               "snapshot bytes).")
    attempts_a: int = setting(PROTOCOL_A_ATTEMPTS, "Attempts per frozen Protocol A state.")
    attempts_g: int = setting(PROTOCOL_G_ATTEMPTS, "Attempts per frozen Protocol G state.")
    seed_a: int = setting(2027, "Evaluation seed of Protocol A.")
    seed_b: int = setting(2026, "Evaluation seed of Protocol B (it draws the nominal starts).")
    seed_g: int = setting(20261708, "Evaluation seed of Protocol G.")
    disturbance_seed: int = setting(0, "Seed of Protocol B's disturbance schedule (disturbed track).")
    nominal_episodes: int = setting(64, "Protocol B starts per track.")
    envs: int = setting(16, "Slots evaluated together.")

    def __post_init__(self) -> None:
        for name in ("main", "budget", "v0"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
            bad = [e for e in getattr(self, name) if e not in EVAL_KINDS]
            if bad:
                raise ValueError(f"eval.{name}: unknown eval kind(s) {bad}; known: {sorted(EVAL_KINDS)}")
        object.__setattr__(self, "main_matchings", {k: tuple(v) for k, v in dict(self.main_matchings).items()})
        _at_least_one("eval", {"attempts_a": self.attempts_a, "attempts_g": self.attempts_g,
                               "nominal_episodes": self.nominal_episodes, "envs": self.envs})


#: Each group's settings by their name in a campaign file (the flat JSON the shipped campaigns use):
#: file key → (group, field).  Settings not listed here are :class:`DownstreamConfig`'s own fields.
FILE_KEYS = {
    "expert": ("record", "expert"), "noise_std": ("record", "noise_std"), "record_attempts": ("record", "attempts"),
    "record_seed": ("record", "seed"), "hold_steps": ("record", "hold_steps"), "horizon": ("record", "horizon"),
    "steps": ("train", "steps"), "batch_size": ("train", "batch_size"), "model": ("train", "model"),
    "threads": ("train", "threads"), "ema_decay": ("train", "ema_decay"),
    "evals_main": ("eval", "main"), "evals_budget": ("eval", "budget"), "evals_v0": ("eval", "v0"),
    "evals_main_matchings": ("eval", "main_matchings"), "protocol_a": ("eval", "protocol_a"),
    "protocol_a_snapshots": ("eval", "protocol_a_snapshots"), "protocol_g": ("eval", "protocol_g"),
    "attempts_a": ("eval", "attempts_a"), "attempts_g": ("eval", "attempts_g"), "eval_seed_a": ("eval", "seed_a"),
    "eval_seed_b": ("eval", "seed_b"), "eval_seed_g": ("eval", "seed_g"),
    "disturbance_seed": ("eval", "disturbance_seed"), "nominal_episodes": ("eval", "nominal_episodes"),
    "eval_envs": ("eval", "envs"),
}
#: The settings groups of :class:`DownstreamConfig` and their classes.
GROUPS = {"record": RecordingSettings, "train": TrainingRunSettings, "eval": EvaluationSettings}


@dataclass(frozen=True)
class DownstreamConfig:
    """Every setting of the downstream campaign: its own fields plus three groups.

    A campaign file spells every setting flat (``record_attempts``, ``steps``, ``eval_seed_a``, …:
    :data:`FILE_KEYS` maps them onto the groups); :meth:`from_dict` reads that form (or the nested one),
    :meth:`to_dict` writes it, and :meth:`digest` hashes it, so the shipped campaigns keep their digests.

    Attributes
    ----------
    variants : tuple of str
        Recovery variants recorded and trained (V1 random perturbation, V2 uniform window, V3 targeted,
        V4 island-aware).
    matchings : tuple of str
        ``difficulty`` and ``frame_budget`` (kintsugi_stats.training_manifest).
    budgets, main_budget, budget_variants :
        Normalized demonstration budgets: the main comparison runs every variant and matching at
        ``main_budget``; the data-efficiency curves add the other budgets for ``budget_variants`` under
        difficulty matching.
    training_seeds : tuple of int
    starts, snapshots, source_episodes : str
        The ``recovery_starts`` table, the snapshots (with bytes) it refers to, and the source episodes
        table they come from (the match stage writes the training runs' source episodes for the audit).
    nominal_datasets : dict str → int
        Nominal demonstration datasets (folder under ``work_dir``) and the ``kintsugi demos record`` seed
        that regenerates each (100 demos, PPO teacher s42, as V0's).
    nominal_demos, nominal_envs : int
        Demos per nominal dataset and slots per recording batch (``kintsugi demos record --envs``).
    image_size : int
        Height = width of both camera views (px) in every recorded dataset and evaluation.
    record : RecordingSettings
    train : TrainingRunSettings
    eval : EvaluationSettings
    out_dir, work_dir : str
    design, design_sha256 : str or None
        A pre-registered design file (``kintsugi_stats.design``) and the :func:`design_hash` it must
        have: every unit refuses to run when the file's hash differs
        (``kintsugi_sim.downstream.units.check_design``), records the hash in the unit log and in
        ``run.json``, and eval rows carry it in a ``design_hash`` column.
    parent_manifest : str or None
        The match stage derives this campaign's training manifest from another campaign's instead of
        matching afresh: each run gets the parent's rows of its (matching, budget, variant), which the
        parent repeats identically for every training seed (matching does not depend on the seed).
    """

    variants: tuple = setting(("V1", "V2", "V3", "V4"), "Recovery variants recorded and trained.")
    matchings: tuple = setting(("difficulty", "frame_budget"), "Training-data matchings.")
    budgets: tuple = setting((0.5, 1.0, 1.5), "Normalized demonstration budgets.")
    main_budget: float = setting(1.0, "Budget of the main comparison (every variant and matching).")
    budget_variants: tuple = setting(("V2", "V3"), "Variants of the data-efficiency curves (other budgets).")
    training_seeds: tuple = setting(TRAINING_SEEDS, "Training seed labels of every run.")
    starts: str = setting(str(_DATA.recovery_starts), "The recovery_starts table (kintsugi recovery select).")
    snapshots: str = setting(str(_DATA.source_corpus.snapshots), "Snapshots (with bytes) the starts refer to.")
    source_episodes: str = setting(str(_DATA.source_corpus.episodes), "Source episodes of the starts.")
    nominal_datasets: dict = setting(lambda: {"demos_v0": 0, "demos_v0_part2": 1},
                                      "Nominal datasets (folder under work_dir) → their recording seed.",
                                      factory=True)
    nominal_demos: int = setting(100, "Demos per nominal dataset.")
    nominal_envs: int = setting(16, "Slots per nominal recording batch.")
    image_size: int = setting(IMAGE_SIZE, "Height = width of both camera views (px), recorded and evaluated.")
    record: RecordingSettings = field(default_factory=RecordingSettings)
    train: TrainingRunSettings = field(default_factory=TrainingRunSettings)
    eval: EvaluationSettings = field(default_factory=EvaluationSettings)
    out_dir: str = setting(str(_DATA.downstream.out), "Shipped outputs (tables, policies, unit log).")
    work_dir: str = setting(str(_DATA.downstream.work), "Large regenerable outputs (datasets, recording units).")
    design: str | None = setting(None, "Pre-registered design file the units check.")
    design_sha256: str | None = setting(None, "SHA-256 the design file must have.")
    parent_manifest: str | None = setting(None, "Another campaign's training manifest to derive this one's from.")

    def __post_init__(self) -> None:
        for name in ("variants", "matchings", "budgets", "budget_variants", "training_seeds"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        for name, group in GROUPS.items():
            if not isinstance(getattr(self, name), group):
                raise TypeError(f"{name} must be a {group.__name__}, got {type(getattr(self, name)).__name__}")
        unknown = [m for m in self.matchings if m not in ("difficulty", "frame_budget")]
        if unknown:
            raise ValueError(f"matchings: unknown value(s) {unknown}; use 'difficulty' and/or 'frame_budget'")
        if float(self.main_budget) not in [float(b) for b in self.budgets]:
            raise ValueError(f"main_budget {self.main_budget} is not among budgets {self.budgets}")
        missing = sorted(set(self.budget_variants) - set(self.variants))
        if missing:
            raise ValueError(f"budget_variants {missing} are not among variants {self.variants}")
        _at_least_one("campaign", {"nominal_demos": self.nominal_demos, "nominal_envs": self.nominal_envs})
        if (self.design is None) != (self.design_sha256 is None):
            raise ValueError("design and design_sha256 go together: name the design file and the hash it must have")

    @classmethod
    def from_dict(cls, values: dict) -> DownstreamConfig:
        """A config from a campaign file's settings: flat keys (:data:`FILE_KEYS`) or nested groups.

        Raises
        ------
        ValueError
            A key that is not a setting (named).
        """
        own = {f.name for f in fields(cls)} - set(GROUPS)
        groups: dict[str, dict] = {name: {} for name in GROUPS}
        kwargs, unknown = {}, []
        for key, value in values.items():
            if key in FILE_KEYS:
                group, name = FILE_KEYS[key]
                groups[group][name] = value
            elif key in GROUPS and isinstance(value, dict):
                known = {f.name for f in fields(GROUPS[key])}
                unknown += [f"{key}.{k}" for k in sorted(set(value) - known)]
                groups[key].update(value)
            elif key in own:
                kwargs[key] = value
            else:
                unknown.append(key)
        if unknown:
            raise ValueError(f"unknown campaign setting(s) {sorted(unknown)}")
        return cls(**kwargs, **{name: GROUPS[name](**groups[name]) for name in GROUPS})

    def with_settings(self, **changes) -> DownstreamConfig:
        """A copy with some settings replaced, each named as in a campaign file (e.g. ``steps=5``)."""
        return DownstreamConfig.from_dict({**self.to_dict(), **changes})

    @property
    def out(self) -> Path:
        return Path(self.out_dir)

    @property
    def work(self) -> Path:
        return Path(self.work_dir)

    @property
    def layout(self) -> CampaignLayout:
        """Named paths of this campaign's folders (``out_dir`` and ``work_dir``)."""
        return CampaignLayout(self.out, self.work)

    def to_dict(self) -> dict:
        """The settings as a campaign file spells them: flat keys, JSON types, in the historical key order."""
        nested = json.loads(json.dumps(asdict(self)))
        flat = {}
        for key in _FILE_ORDER:
            if key in FILE_KEYS:
                group, name = FILE_KEYS[key]
                flat[key] = nested[group][name]
            else:
                flat[key] = nested[key]
        return flat

    def digest(self) -> str:
        """SHA-256 (16 hex) of the settings that decide the results, recorded with every unit.

        Computed from the flat file form (:meth:`to_dict`), so it does not depend on the grouping.
        ``work_dir`` is left out: where the regenerable datasets sit on one machine changes no row; so are
        the optional settings left unset (:data:`OPTIONAL_SETTINGS`), so older campaigns keep their digest.
        """
        settings = {k: v for k, v in self.to_dict().items()
                    if k != "work_dir" and not (k in OPTIONAL_SETTINGS and v is None)}
        text = json.dumps(settings, sort_keys=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]

    def dataset_dir(self, variant: str) -> Path:
        """Recorded LeRobot dataset of a recovery variant (under ``work_dir``)."""
        return self.layout.dataset(variant).root

    def nominal_dirs(self) -> list[Path]:
        """The nominal datasets' folders (under ``work_dir``), in :attr:`nominal_datasets` order."""
        return [self.layout.dataset(name).root for name in self.nominal_datasets]

    def leakage_audit_inputs(self) -> LeakageAuditInputs:
        """What ``kintsugi audit leakage --campaign`` checks: every training input against every eval set.

        Training inputs: the recovery starts and, once the match unit has run, the training manifest and its
        source episodes (with their reset seeds).  Evaluation sets: Protocol B's nominal starts
        (``nominal:eval_seed_b:nominal_episodes``), Protocol A's frozen set and its snapshots, and Protocol G's
        frozen set when it exists.

        Raises
        ------
        FileNotFoundError
            The recovery starts or the Protocol A set is missing (named).
        """
        files = {"starts": self.starts, "protocol_a": self.eval.protocol_a,
                 "protocol_a_snapshots": self.eval.protocol_a_snapshots}
        for name, path in files.items():
            if not Path(path).is_file():
                raise FileNotFoundError(f"campaign setting {name}: no file at {path}")
        train = [Path(self.starts)]
        matched = [self.layout.training_manifest, self.layout.training_sources]
        if all(path.is_file() for path in matched):
            train += matched
        evals = [f"nominal:{self.eval.seed_b}:{self.eval.nominal_episodes}", self.eval.protocol_a,
                 self.eval.protocol_a_snapshots]
        if Path(self.eval.protocol_g).is_file():
            evals.append(self.eval.protocol_g)
        return LeakageAuditInputs(train=tuple(train), eval_specs=tuple(evals))


#: Key order of a campaign file (the order the first campaign's file was written in; digests sort keys).
_FILE_ORDER = (
    "variants", "matchings", "budgets", "main_budget", "budget_variants", "training_seeds", "starts", "snapshots",
    "source_episodes", "nominal_datasets", "nominal_demos", "nominal_envs", "expert", "noise_std",
    "record_attempts", "record_seed", "image_size", "hold_steps", "horizon", "steps", "batch_size", "model",
    "threads", "evals_main", "evals_budget", "evals_v0", "evals_main_matchings", "protocol_a",
    "protocol_a_snapshots", "protocol_g", "attempts_a", "attempts_g", "eval_seed_a", "eval_seed_b", "eval_seed_g",
    "disturbance_seed", "nominal_episodes", "eval_envs", "out_dir", "work_dir", "ema_decay", "design",
    "design_sha256", "parent_manifest",
)


@dataclass(frozen=True)
class LeakageAuditInputs:
    """Inputs of one leakage audit (:func:`kintsugi_sim.audit.leakage.audit_leakage`).

    Attributes
    ----------
    train : tuple of Path
        Training manifests (demo manifests, episodes or snapshots tables).
    eval_specs : tuple of str
        Evaluation start sets: ``nominal:EVAL_SEED:COUNT`` or a table path.
    """

    train: tuple
    eval_specs: tuple


def load_config(path: str | Path, **overrides) -> DownstreamConfig:
    """Read a campaign JSON file; ``overrides`` (settings named as in the file, e.g. ``work_dir``) replace its
    values.

    Raises
    ------
    ValueError
        A key that is not a setting (named, with the file), or a bad value.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"campaign config: no file at {path}")
    values = json.loads(path.read_text())
    values.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return DownstreamConfig.from_dict(values)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error
