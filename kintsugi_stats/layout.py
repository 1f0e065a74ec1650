"""Where the shipped tables live: the data folder and its parts, as named paths.

Every file and folder name of the shipped data is spelled here and nowhere else in the package; commands,
the campaign and the notebooks ask a layout object for a path by its name.  The objects are pure (no file
is read or written; :attr:`PolicyFolder.model` and :attr:`DatasetLayout.data_files` look at which files
exist) and frozen; each takes the folder it describes, so the same names serve the shipped
``data/`` folder, a scratch copy and a test's temporary folder alike.

:class:`DataLayout`
    The data folder (``data/`` at the repository root, :data:`DATA_DIR`): the historical branch campaign,
    the source corpus, the recovery starts and Protocol A sets, Protocol G, the V0 policies and their
    Protocol B tables, the teachers, the media and the downstream campaign folder.
:class:`CampaignLayout`
    One downstream campaign folder (``out_dir``) and its folder of regenerable datasets (``work_dir``):
    demo manifests, training manifest, unit log, policies, eval tables.
:class:`DatasetLayout`
    One recorded LeRobot dataset folder and the Kintsugi tables beside its ``meta/``.
:class:`PolicyFolder`, :class:`SavedPolicy`
    A trained policy's folder (final policy, resumable checkpoint, loss log, training manifest, run record)
    and the ``save_pretrained`` files of one policy inside it.
:class:`SourceTables`, :class:`FrozenSetFiles`, :class:`ProtocolGLayout`, :class:`TeacherFiles`
    The three tables of a set of source rollouts, a frozen start set and its side files, the Protocol G
    folder, a folder of teacher checkpoints.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

__all__ = ["DATA_DIR", "PARQUET", "DataLayout", "CampaignLayout", "DatasetLayout", "PolicyFolder", "SavedPolicy",
           "SourceTables", "FrozenSetFiles",
           "ProtocolGLayout", "RecordingUnits", "TeacherFiles", "ScratchRun", "run_id", "eval_table_fields", "side_file",
           "branch_campaigns_beside"]

#: The repository's data folder, relative to the repository root (where ``kintsugi`` runs).
DATA_DIR = Path("data")
#: Suffix of every table file.
PARQUET = ".parquet"


def _table(folder: Path, stem: str) -> Path:
    return folder / f"{stem}{PARQUET}"


def side_file(table: str | Path, tag: str) -> Path:
    """A table written beside another one: ``X.parquet`` with ``tag`` ``snapshots`` → ``X_snapshots.parquet``.

    Parameters
    ----------
    table : path-like
        The main table (its suffix is dropped).
    tag : str

    Returns
    -------
    pathlib.Path
    """
    table = Path(table)
    return table.with_name(f"{table.stem}_{tag}{PARQUET}")


def branch_campaigns_beside(outcomes: str | Path) -> Path:
    """Where ``kintsugi sim branch`` writes its per-stage campaign record, derived from its outcome table.

    ``branch_outcomes<rest>.parquet`` → ``branch_campaigns<rest>.parquet`` beside it (the shipped pairs, e.g.
    ``branch_outcomes_corpus`` / ``branch_campaigns_corpus``); any other name → ``<stem>_campaigns.parquet``.
    """
    outcomes = Path(outcomes)
    head = "branch_outcomes"
    if outcomes.name.startswith(head):
        return outcomes.with_name("branch_campaigns" + outcomes.name[len(head):])
    return side_file(outcomes, "campaigns")


def run_id(variant: str, matching: str, budget: float, seed: int) -> str:
    """Folder name of a trained run, e.g. ``V3_difficulty_b1_s42`` (``V0_none_b0_s42`` for a V0 policy).

    Parameters
    ----------
    variant, matching : str
    budget : float
        Normalized demonstration budget (written with ``:g``: 1.0 → ``1``, 0.5 → ``0.5``).
    seed : int
        Training seed.
    """
    return f"{variant}_{matching}_b{budget:g}_s{int(seed)}"


def eval_table_fields(name: str) -> dict:
    """The fields an eval table's name (:meth:`CampaignLayout.eval_table`) spells, read back.

    Parameters
    ----------
    name : str
        ``<variant>_<matching>_b<budget>_s<seed>__<kind>.parquet`` (e.g. ``V3_difficulty_b1_s42__A_recovery``).

    Returns
    -------
    dict
        ``run_id, variant, matching, budget, training_seed, kind``.

    Raises
    ------
    ValueError
        A name :func:`run_id` and :meth:`CampaignLayout.eval_table` would not write.
    """
    stem = name[:-len(PARQUET)] if name.endswith(PARQUET) else name
    run, _, kind = stem.partition("__")
    head, _, seed = run.rpartition("_s")
    variant_matching, _, budget = head.rpartition("_b")
    variant, _, matching = variant_matching.partition("_")
    try:
        fields = {"run_id": run, "variant": variant, "matching": matching, "budget": float(budget),
                  "training_seed": int(seed), "kind": kind}
    except ValueError:
        fields = None
    if (fields is None or not (kind and variant[:1] == "V" and variant[1:].isdigit() and matching and seed.isdigit())
            or run_id(variant, matching, fields["budget"], fields["training_seed"]) != run):
        raise ValueError(f"eval file {name!r}: expected '<variant>_<matching>_b<budget>_s<seed>__<kind>{PARQUET}', "
                         f"e.g. 'V3_difficulty_b1_s42__A_recovery{PARQUET}'")
    return fields


@dataclass(frozen=True)
class SourceTables:
    """The three tables of a set of source rollouts (``kintsugi sim rollouts``, the source corpus).

    Attributes
    ----------
    folder : pathlib.Path
    """

    folder: Path

    @property
    def episodes(self) -> Path:
        """Episodes table (one row per source episode)."""
        return _table(self.folder, "source_episodes")

    @property
    def traces(self) -> Path:
        """Per-step traces of the source episodes."""
        return _table(self.folder, "source_traces")

    @property
    def snapshots(self) -> Path:
        """Checkpoint snapshots (with their bytes)."""
        return _table(self.folder, "snapshots")

    def all(self) -> tuple[Path, Path, Path]:
        """``(episodes, traces, snapshots)``."""
        return self.episodes, self.traces, self.snapshots


@dataclass(frozen=True)
class FrozenSetFiles:
    """A frozen start set (written once, with a SHA-256 record) and the tables written beside it.

    Attributes
    ----------
    path : pathlib.Path
        The frozen set itself (``<stem>.parquet``).
    """

    path: Path

    @property
    def snapshots(self) -> Path:
        """Snapshots of its states: ``<stem>_snapshots.parquet``."""
        return side_file(self.path, "snapshots")

    @property
    def pool(self) -> Path:
        """The candidate pool it was selected from: ``<stem>_pool.parquet``."""
        return side_file(self.path, "pool")


@dataclass(frozen=True)
class TeacherFiles:
    """A folder of PPO teacher checkpoints (``kintsugi teacher train`` / ``train-scratch``).

    Attributes
    ----------
    folder : pathlib.Path
    """

    folder: Path

    def checkpoint(self, seed: int) -> Path:
        """A distilled teacher checkpoint: ``teacher_s<seed>.pt``."""
        return self.folder / f"teacher_s{int(seed)}.pt"

    def history(self, seed: int) -> Path:
        """Its training history (both phases, one row per round / iteration)."""
        return self.folder / f"teacher_s{int(seed)}_history.csv"

    def scratch_run(self, seed: int) -> ScratchRun:
        """The folder of a from-scratch PPO run: ``scratch_s<seed>/``."""
        return ScratchRun(self.folder / f"scratch_s{int(seed)}", int(seed))


@dataclass(frozen=True)
class ScratchRun:
    """The files of one resumable from-scratch PPO run (``kintsugi teacher train-scratch``).

    Attributes
    ----------
    folder : pathlib.Path
    seed : int
    """

    folder: Path
    seed: int

    @property
    def state(self) -> Path:
        """The full training state the run resumes from."""
        return self.folder / "scratch_state.pt"

    @property
    def curve(self) -> Path:
        """One row per finished iteration."""
        return self.folder / "learning_curve.csv"

    @property
    def checkpoint(self) -> Path:
        """The current actor as a teacher checkpoint."""
        return self.folder / f"teacher_scratch_s{self.seed}.pt"


@dataclass(frozen=True)
class DatasetLayout:
    """A recorded LeRobot dataset folder (LeRobotDataset v3) and the Kintsugi tables beside its ``meta/``.

    Attributes
    ----------
    root : pathlib.Path
    """

    root: Path

    #: lerobot's ``INFO_PATH`` (a test checks it still agrees).
    INFO_PATH = "meta/info.json"

    @property
    def info(self) -> Path:
        """LeRobot's ``meta/info.json`` (written last by the exporter: the dataset's done marker)."""
        return self.root / self.INFO_PATH

    @property
    def data_files(self) -> list[Path]:
        """LeRobot's episode data files (``data/**/*.parquet``), path-sorted."""
        return sorted((self.root / "data").rglob(f"*{PARQUET}"))

    @property
    def demo_manifest(self) -> Path:
        """One row per recorded demonstration (``demo_manifest`` schema)."""
        return _table(self.root, "demo_manifest")

    @property
    def episodes(self) -> Path:
        """Episodes table of the recording rollouts (``kintsugi demos record``)."""
        return _table(self.root, "episodes")

    @property
    def acquisition(self) -> Path:
        """One row per recording attempt (recovery datasets)."""
        return _table(self.root, "acquisition")

    @property
    def units(self) -> RecordingUnits:
        """The recorder's per-start units folder beside the dataset: ``<root>.units``."""
        return RecordingUnits(self.root.with_name(f"{self.root.name}.units"))


@dataclass(frozen=True)
class SavedPolicy:
    """The files ``save_pretrained`` writes for one policy (lerobot's and huggingface_hub's names).

    Attributes
    ----------
    folder : pathlib.Path
    """

    folder: Path

    #: huggingface_hub's ``CONFIG_NAME`` and ``SAFETENSORS_SINGLE_FILE`` (a test checks they still agree).
    CONFIG_NAME = "config.json"
    WEIGHTS_NAME = "model.safetensors"

    @property
    def config(self) -> Path:
        """The policy's config (its ``type``, input and output features, hyper-parameters)."""
        return self.folder / self.CONFIG_NAME

    @property
    def weights(self) -> Path:
        """The policy's weights (safetensors)."""
        return self.folder / self.WEIGHTS_NAME

    @property
    def files(self) -> tuple[Path, Path]:
        """Config and weights: what identifies a saved policy (its hash covers both)."""
        return self.config, self.weights


@dataclass(frozen=True)
class PolicyFolder:
    """A policy folder as ``kintsugi policy train`` writes it, or a bare ``save_pretrained`` folder.

    A training folder holds the final policy in ``pretrained_model/`` (lerobot-train's name), a resumable
    ``checkpoint/`` until training completes, the loss log and the training manifest; a campaign's train unit
    adds the run record.  :attr:`model` is the policy to load from either kind of folder.

    Attributes
    ----------
    root : pathlib.Path
    """

    root: Path

    #: lerobot's ``PRETRAINED_MODEL_DIR`` (a test checks it still agrees).
    MODEL_DIR = "pretrained_model"
    LOSS_LOG_NAME = "loss_log.csv"
    MANIFEST_NAME = "training_manifest.json"

    @property
    def final(self) -> SavedPolicy:
        """The final policy of a training folder (written once training is complete)."""
        return SavedPolicy(self.root / self.MODEL_DIR)

    @property
    def model(self) -> SavedPolicy:
        """The policy to load: the final one of a training folder, else the folder itself."""
        return self.final if self.final.config.is_file() else SavedPolicy(self.root)

    @property
    def checkpoint(self) -> Path:
        """The last resumable checkpoint (removed once a campaign's run is done)."""
        return self.root / "checkpoint"

    @property
    def checkpoint_model(self) -> SavedPolicy:
        """The policy saved with the last checkpoint."""
        return SavedPolicy(self.checkpoint / self.MODEL_DIR)

    @property
    def training_state(self) -> Path:
        """Optimizer, RNG and loss-log state of the last checkpoint (torch pickle)."""
        return self.checkpoint / "training_state.pt"

    @property
    def loss_log(self) -> Path:
        """One row per logged step: step, loss, motion_loss, gripper_loss, elapsed_s (CSV)."""
        return self.root / self.LOSS_LOG_NAME

    @property
    def training_manifest(self) -> Path:
        """Episodes, frames, optimizer steps, seed, wall time, dataset hash and config of the run (JSON)."""
        return self.root / self.MANIFEST_NAME

    @property
    def run_record(self) -> Path:
        """A campaign run's record (variant, matching, budget, demos, frames), written last by its train unit."""
        return self.root / "run.json"


@dataclass(frozen=True)
class RecordingUnits:
    """The recovery recorder's resumable work folder (``kintsugi_sim.recovery.record``; not shipped).

    Attributes
    ----------
    folder : pathlib.Path
    """

    folder: Path

    @property
    def recording(self) -> Path:
        """The recorder's settings: a resumed run must have the same."""
        return self.folder / "recording.json"

    @property
    def acquisition(self) -> Path:
        """The acquisition table, written even when no start gave a demonstration."""
        return _table(self.folder, "acquisition")

    def unit(self, name: str) -> Path:
        """One finished start's unit (``name``: the start ID made file-safe)."""
        return self.folder / "units" / f"{name}.npz"


@dataclass(frozen=True)
class CampaignLayout:
    """One downstream campaign: its shipped folder and its folder of regenerable datasets.

    Attributes
    ----------
    out : pathlib.Path
        ``out_dir``: what is small and shipped (tables, policies, eval tables, the unit log).
    work : pathlib.Path or None
        ``work_dir``: the LeRobot datasets and recording units (regenerable, not shipped); ``None`` for a
        layout that only reads the shipped folder (:meth:`dataset` then raises).
    """

    out: Path
    work: Path | None = None

    @property
    def config(self) -> Path:
        """The campaign settings (``kintsugi_stats.downstream.config.load_config``)."""
        return self.out / "campaign.json"

    @property
    def unit_log(self) -> Path:
        """One row per finished unit run."""
        return _table(self.out, "units")

    @property
    def unit_log_lock(self) -> Path:
        """Hidden lock file beside the unit log (not data: the report provenance skips hidden files)."""
        return self.unit_log.with_name(f".{self.unit_log.name}.lock")

    @property
    def recovery(self) -> Path:
        """Folder of the variants' shipped acquisition tables and demo manifests."""
        return self.out / "recovery"

    def acquisition(self, variant: str) -> Path:
        """Shipped acquisition table of a recovery variant."""
        return _table(self.recovery, f"{variant}_acquisition")

    def demo_manifest(self, variant: str) -> Path:
        """Shipped demo manifest of a recovery variant."""
        return _table(self.recovery, f"{variant}_demo_manifest")

    @property
    def training_manifest(self) -> Path:
        """The match stage's table: the demos of every training run."""
        return _table(self.out, "training_manifest")

    @property
    def training_sources(self) -> Path:
        """The source episodes the training demos start from (for the leakage audit)."""
        return _table(self.out, "training_sources")

    @property
    def policies(self) -> Path:
        """Folder of the trained runs."""
        return self.out / "policies"

    def policy(self, run: str) -> Path:
        """Folder of one trained run (``run`` is a :func:`run_id`)."""
        return self.policies / run

    def run_record(self, run: str) -> Path:
        """Written last by a train unit (its done marker): the run's variant, matching, budget, demos, frames."""
        return PolicyFolder(self.policy(run)).run_record

    @property
    def evals(self) -> Path:
        """Folder of the eval tables."""
        return self.out / "eval"

    def eval_table(self, run: str, kind: str) -> Path:
        """Eval table of one policy and eval kind: ``eval/<run_id>__<kind>.parquet``."""
        return _table(self.evals, f"{run}__{kind}")

    def dataset(self, name: str) -> DatasetLayout:
        """A dataset under ``work`` (a nominal dataset by its name, a recovery dataset by its variant).

        Raises
        ------
        ValueError
            The layout has no ``work`` folder.
        """
        if self.work is None:
            raise ValueError(f"campaign layout of {self.out}: no work folder given, so no dataset {name!r}")
        return DatasetLayout(self.work / name)

    @property
    def leakage_audit(self) -> Path:
        """``kintsugi audit leakage --campaign`` summary of this campaign."""
        return _table(self.out, "leakage_audit")

    def recipe(self, name: str) -> CampaignLayout:
        """One recipe campaign of a pre-registered design (``<out>/recipe/<name>``; same ``work``)."""
        return CampaignLayout(self.out / "recipe" / name, self.work)

    @property
    def sequential(self) -> CampaignLayout:
        """The sequential campaign of a pre-registered design (``<out>/sequential``; same ``work``)."""
        return CampaignLayout(self.out / "sequential", self.work)


@dataclass(frozen=True)
class ProtocolGLayout:
    """The Protocol G folder (``kintsugi protocol-g ...``).

    Attributes
    ----------
    folder : pathlib.Path
    """

    folder: Path

    @property
    def conditions(self) -> Path:
        """One row per clutter–physics condition."""
        return _table(self.folder, "conditions")

    @property
    def pool(self) -> Path:
        """One row per candidate state (no snapshot bytes)."""
        return _table(self.folder, "pool")

    @property
    def pool_episodes(self) -> Path:
        """Episodes table of the collection rollouts."""
        return _table(self.folder, "pool_episodes")

    @property
    def pool_snapshots(self) -> Path:
        """State ID and snapshot bytes of every candidate."""
        return _table(self.folder, "pool_snapshots")

    @property
    def calibration(self) -> Path:
        """Branch outcomes of the calibration continuations."""
        return _table(self.folder, "calibration_outcomes")

    @property
    def pool_bins(self) -> Path:
        """Calibration counts, bins and the ``selected`` flag of every candidate."""
        return _table(self.folder, "pool_bins")

    @property
    def frozen_set(self) -> Path:
        """The frozen set (with snapshot bytes), written once with a SHA-256 record."""
        return _table(self.folder, "frozen_set")

    @property
    def teacher_eval(self) -> Path:
        """The teacher's eval rows on the frozen set and on nominal starts."""
        return _table(self.folder, "teacher_eval")

    @property
    def work(self) -> Path:
        """Resumable stores of the pool and calibration stages (not shipped)."""
        return self.folder / "work"


@dataclass(frozen=True)
class DataLayout:
    """The data folder and its shipped tables (``data/README.md`` says what each holds).

    Attributes
    ----------
    root : pathlib.Path
        The data folder (default :data:`DATA_DIR`).
    """

    root: Path = DATA_DIR

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    # the historical branch campaign (source rollouts of the degraded policies)
    @property
    def historical_sources(self) -> SourceTables:
        """Source episodes, traces and snapshots of the historical campaign (at the top of the folder)."""
        return SourceTables(self.root)

    @property
    def nominal_episodes(self) -> Path:
        """The scripted expert's canonical nominal evaluation (``kintsugi sim nominal``)."""
        return _table(self.root, "nominal_episodes")

    def branch_outcomes(self, tag: str = "") -> Path:
        """A branch-outcome table: ``branch_outcomes.parquet`` or ``branch_outcomes_<tag>.parquet``."""
        return _table(self.root, f"branch_outcomes_{tag}" if tag else "branch_outcomes")

    def branch_campaigns(self, tag: str = "") -> Path:
        """The campaign-settings table written beside :meth:`branch_outcomes` of the same tag."""
        return branch_campaigns_beside(self.branch_outcomes(tag))

    @property
    def coverage(self) -> Path:
        """Coverage simulations of the interval methods."""
        return _table(self.root, "coverage")

    @property
    def teacher_nominal_episodes(self) -> Path:
        """The PPO teachers' nominal evaluation (``kintsugi teacher eval``)."""
        return _table(self.root, "teacher_nominal_episodes")

    @property
    def teacher_audit(self) -> Path:
        """Branch outcomes of the teachers as continuation experts (``kintsugi teacher audit``)."""
        return _table(self.root, "teacher_audit")

    @property
    def teacher_agreement(self) -> Path:
        """Pairwise agreement of the teachers' p̂ (``kintsugi teacher audit``)."""
        return _table(self.root, "teacher_agreement")

    # sources and recovery starts
    @property
    def source_corpus(self) -> SourceTables:
        """The source corpus the recovery starts are selected from (``kintsugi sim corpus``)."""
        return SourceTables(self.root / "source_corpus")

    @property
    def recovery(self) -> Path:
        """Folder of the recovery starts and the Protocol A sets."""
        return self.root / "recovery"

    @property
    def recovery_starts(self) -> Path:
        """The selected recovery starts of every variant (``kintsugi recovery select``)."""
        return _table(self.recovery, "recovery_starts")

    @property
    def protocol_a(self) -> FrozenSetFiles:
        """Protocol A's frozen test set (``kintsugi recovery protocol-a``)."""
        return FrozenSetFiles(_table(self.recovery, "protocol_a_frozen"))

    @property
    def protocol_a_validation(self) -> FrozenSetFiles:
        """Protocol A's validation set (the recipe stage of the pre-registered design)."""
        return FrozenSetFiles(_table(self.recovery, "protocol_a_validation"))

    @property
    def protocol_g(self) -> ProtocolGLayout:
        """The Protocol G folder."""
        return ProtocolGLayout(self.root / "protocol_g")

    # policies
    @property
    def teachers(self) -> Path:
        """Folder of the PPO teacher checkpoints."""
        return self.root / "teachers"

    def teacher(self, seed: int) -> Path:
        """A distilled PPO teacher checkpoint (``kintsugi teacher train --seed``)."""
        return TeacherFiles(self.teachers).checkpoint(seed)

    @property
    def vla(self) -> Path:
        """Folder of the V0 visuomotor policies, their evaluations and rollouts."""
        return self.root / "vla"

    def v0_policy(self, seed: int) -> Path:
        """A shipped V0 policy folder (nominal demonstrations only)."""
        return self.vla / f"v0_s{int(seed)}"

    def v0_eval(self, seed: int, track: str) -> Path:
        """V0's Protocol B eval table of one track (``clean`` or ``disturbed``), evaluated outside the campaign."""
        return _table(self.vla, f"v0_s{int(seed)}_eval_{track}_nominal")

    @property
    def v0_demos(self) -> DatasetLayout:
        """V0's nominal demonstrations (``kintsugi demos record`` default; regenerable, not shipped)."""
        return DatasetLayout(self.vla / "demos_v0")

    @property
    def v0_rollouts(self) -> SourceTables:
        """V0's failed rollouts, a part of the source corpus (``kintsugi policy rollouts``)."""
        return SourceTables(self.vla / "v0_rollouts")

    # the downstream half
    @property
    def downstream(self) -> CampaignLayout:
        """The shipped downstream campaign (``downstream/``, datasets in ``downstream/work``)."""
        out = self.root / "downstream"
        return CampaignLayout(out, out / "work")

    @property
    def design(self) -> Path:
        """The pre-registered design file (``kintsugi_stats.design``)."""
        return self.downstream.out / "design.json"

    @property
    def media(self) -> Path:
        """Folder of the rollout clips and frame sheets the pages embed (``kintsugi report media``)."""
        return self.root / "media"

    @property
    def media_manifest(self) -> Path:
        """The media manifest: one entry per clip or image, with its spec, outcome and SHA-256."""
        return self.media / "manifest.json"
