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
from kintsugi_stats.protocol import HORIZON, PROTOCOL_A_ATTEMPTS, PROTOCOL_G_ATTEMPTS, RECORD_ATTEMPTS, TRAINING_SEEDS

__all__ = ["DownstreamConfig", "LeakageAuditInputs", "load_config", "V0_POLICIES", "V0_MODEL", "OPTIONAL_SETTINGS"]

#: The shipped data folder, relative to the repository root: the defaults below name its tables.
_DATA = DataLayout()
#: The nominal-only V0 policies (training seed → folder), evaluated beside the recovery variants.
V0_POLICIES = {seed: str(_DATA.v0_policy(seed)) for seed in (42, 1234, 2026)}
#: The V0 model settings (data/vla/v0_campaign.sh): 64 px views, the scene crop around the workspace.
V0_MODEL = {"scene_size": 64, "wrist_size": 64, "scene_crop": [0.0833333, 0.1666667, 0.6666667, 0.6666667]}


#: Settings added after the first campaign; left out of :meth:`DownstreamConfig.digest` while unset.
OPTIONAL_SETTINGS = ("ema_decay", "design", "design_sha256", "parent_manifest")


@dataclass(frozen=True)
class DownstreamConfig:
    """Every setting of the downstream campaign.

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
    expert, noise_std, record_attempts, record_seed, image_size, hold_steps, horizon :
        Recording (kintsugi_sim.recovery.record): the scripted expert measured p̂, so it records;
        executed noise (action units), tries per start, seed root, image size (px), hold frames, policy
        steps per attempt.
    steps, batch_size, model, threads :
        Training: optimizer steps, frames per step, model overrides (V0's), torch threads per run.
    evals_main, evals_budget, evals_v0 : tuple of str
        Which :data:`~kintsugi_stats.downstream.evals.EVAL_KINDS` the main-budget runs, the other-budget
        runs and V0 get.
    evals_main_matchings : dict str → tuple
        Per eval kind, the matchings of the main runs that get it (default: every matching).
    protocol_a, protocol_a_snapshots : str
        Frozen Protocol A set and its snapshots (``kintsugi recovery protocol-a``).
    protocol_g : str
        Frozen Protocol G set (``kintsugi protocol-g freeze``; its rows carry the snapshot bytes).
    attempts_a, attempts_g : int
        Attempts per frozen state.
    eval_seed_a, eval_seed_b, eval_seed_g, disturbance_seed : int
    nominal_episodes : int
        Protocol B starts per track.
    eval_envs : int
        Slots evaluated together.
    out_dir, work_dir : str
    ema_decay : float or None
        Training recipe: decay of the weight average the saved policy takes
        (:class:`kintsugi_sim.policy.train.TrainingSettings`); ``None`` trains without one.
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

    variants: tuple = ("V1", "V2", "V3", "V4")
    matchings: tuple = ("difficulty", "frame_budget")
    budgets: tuple = (0.5, 1.0, 1.5)
    main_budget: float = 1.0
    budget_variants: tuple = ("V2", "V3")
    training_seeds: tuple = TRAINING_SEEDS
    starts: str = str(_DATA.recovery_starts)
    snapshots: str = str(_DATA.source_corpus.snapshots)
    source_episodes: str = str(_DATA.source_corpus.episodes)
    nominal_datasets: dict = field(default_factory=lambda: {"demos_v0": 0, "demos_v0_part2": 1})
    nominal_demos: int = 100
    nominal_envs: int = 16
    expert: str = "scripted"
    noise_std: float = 0.2
    record_attempts: int = RECORD_ATTEMPTS
    record_seed: int = 0
    image_size: int = 96
    hold_steps: int = 20
    horizon: int = HORIZON
    steps: int = 7000
    batch_size: int = 32
    model: dict = field(default_factory=lambda: dict(V0_MODEL))
    threads: int = 1
    evals_main: tuple = ("A_recovery", "B_clean", "B_disturbed", "G_recovery")
    evals_budget: tuple = ("A_recovery",)
    evals_v0: tuple = ("A_recovery", "G_recovery")
    evals_main_matchings: dict = field(default_factory=lambda: {
        "B_clean": ("difficulty",), "B_disturbed": ("difficulty",), "G_recovery": ("difficulty",)})
    protocol_a: str = str(_DATA.protocol_a.path)
    protocol_a_snapshots: str = str(_DATA.protocol_a.snapshots)
    protocol_g: str = str(_DATA.protocol_g.frozen_set)
    attempts_a: int = PROTOCOL_A_ATTEMPTS
    attempts_g: int = PROTOCOL_G_ATTEMPTS
    eval_seed_a: int = 2027
    eval_seed_b: int = 2026
    eval_seed_g: int = 20261708
    disturbance_seed: int = 0
    nominal_episodes: int = 64
    eval_envs: int = 16
    out_dir: str = str(_DATA.downstream.out)
    work_dir: str = str(_DATA.downstream.work)
    ema_decay: float | None = None
    design: str | None = None
    design_sha256: str | None = None
    parent_manifest: str | None = None

    def __post_init__(self) -> None:
        for name in ("variants", "matchings", "budgets", "budget_variants", "training_seeds", "evals_main",
                     "evals_budget", "evals_v0"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        object.__setattr__(self, "evals_main_matchings",
                           {k: tuple(v) for k, v in dict(self.evals_main_matchings).items()})
        unknown = [m for m in self.matchings if m not in ("difficulty", "frame_budget")]
        if unknown:
            raise ValueError(f"matchings: unknown value(s) {unknown}; use 'difficulty' and/or 'frame_budget'")
        if float(self.main_budget) not in [float(b) for b in self.budgets]:
            raise ValueError(f"main_budget {self.main_budget} is not among budgets {self.budgets}")
        missing = sorted(set(self.budget_variants) - set(self.variants))
        if missing:
            raise ValueError(f"budget_variants {missing} are not among variants {self.variants}")
        for name in ("evals_main", "evals_budget", "evals_v0"):
            bad = [e for e in getattr(self, name) if e not in EVAL_KINDS]
            if bad:
                raise ValueError(f"{name}: unknown eval kind(s) {bad}; known: {sorted(EVAL_KINDS)}")
        if self.expert not in ("scripted", "ppo"):
            raise ValueError(f"expert must be 'scripted' or 'ppo', got {self.expert!r}")
        for name in ("steps", "batch_size", "threads", "attempts_a", "attempts_g", "nominal_episodes",
                     "eval_envs", "record_attempts", "nominal_demos", "nominal_envs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.ema_decay is not None and not 0.0 < float(self.ema_decay) < 1.0:
            raise ValueError(f"ema_decay must lie in (0, 1) or be null, got {self.ema_decay!r}")
        if (self.design is None) != (self.design_sha256 is None):
            raise ValueError("design and design_sha256 go together: name the design file and the hash it must have")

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
        return json.loads(json.dumps(asdict(self)))

    def digest(self) -> str:
        """SHA-256 (16 hex) of the settings that decide the results, recorded with every unit.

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
        for name in ("starts", "protocol_a", "protocol_a_snapshots"):
            if not Path(getattr(self, name)).is_file():
                raise FileNotFoundError(f"campaign setting {name}: no file at {getattr(self, name)}")
        train = [Path(self.starts)]
        matched = [self.layout.training_manifest, self.layout.training_sources]
        if all(path.is_file() for path in matched):
            train += matched
        evals = [f"nominal:{self.eval_seed_b}:{self.nominal_episodes}", self.protocol_a, self.protocol_a_snapshots]
        if Path(self.protocol_g).is_file():
            evals.append(self.protocol_g)
        return LeakageAuditInputs(train=tuple(train), eval_specs=tuple(evals))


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
    """Read a campaign JSON file; ``overrides`` (e.g. ``work_dir``) replace its values.

    Raises
    ------
    ValueError
        A key that is not a setting (named), or a bad value.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"campaign config: no file at {path}")
    values = json.loads(path.read_text())
    known = {f.name for f in fields(DownstreamConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{path}: unknown setting(s) {unknown}")
    values.update({k: v for k, v in overrides.items() if v is not None})
    return DownstreamConfig(**values)
