"""PPO privileged teacher as an expert: an rsl-rl-lib ``MLPModel`` actor loaded from a checkpoint.

The teacher acts through the same :class:`~kintsugi_sim.experts.base.Expert` interface as the scripted
expert, so the branch engine can use either:

* the action is the actor's **deterministic mean** on the privileged observation (N, 45) → (N, 7);
* continuation noise ν is Gaussian of stationary standard deviation ``noise_std`` (action units) on the
  six motion channels, i.i.d. per control step (``noise_correlation`` ρ = 0) or a stationary AR(1) process
  of coefficient ρ — the scripted expert's noise, from the same code
  (:class:`~kintsugi_sim.experts.noise.AR1Noise`: one :class:`numpy.random.Generator` per slot seeded by
  :meth:`PPOExpert.reset` with the trial's branch seed), added to the actor's deterministic mean; with
  ρ = 0 it is the per-step sequence ``rng.normal(0, noise_std, 6)`` of earlier tables, unchanged;
* or, with ``sample_policy=True``, ν is **sampling from the teacher's own Gaussian policy**: every
  control step the action is mean + σ ⊙ ξ on all seven channels, σ the actor's learned standard
  deviation (:func:`policy_std`) and ξ standard normal from the same per-slot seeded generators — what
  PPO training executes (its sampled gripper channel is binarized as below);
* the gripper channel is binarized to ±1 (``< 0`` closes), as Isaac Lab's binary gripper action; training
  (:mod:`kintsugi_sim.teachers`) applies the same rule, so the teacher sees its own action convention in
  the ``prev_act`` observation entries.

Checkpoint format (``torch.save`` of a plain dict, loadable with ``weights_only=True``): rsl-rl's keys
``actor_state_dict``, ``critic_state_dict`` (optional), ``optimizer_state_dict`` (optional), ``iter`` and
``infos``; ``infos["kintsugi"]`` holds the actor architecture (:class:`ActorSpec` fields) and the training
record (seed, configuration, timings, validation results).
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kintsugi_sim.experts.noise import AR1Noise
from kintsugi_sim.task.config import DEFAULT_TASK
from kintsugi_sim.task.observations import PRIVILEGED_DIM

__all__ = ["ActorSpec", "PPOExpert", "build_actor", "load_checkpoint", "save_checkpoint", "ppo_expert_factory",
           "binarize_gripper", "policy_std", "CHECKPOINT_FORMAT"]

#: Version tag written into ``infos["kintsugi"]["format"]``.
CHECKPOINT_FORMAT = "kintsugi-teacher-v1"
_MOTION = slice(0, 6)
_GRIPPER = 6


@dataclass(frozen=True)
class ActorSpec:
    """Architecture of a teacher actor (an rsl-rl ``MLPModel`` with a Gaussian head).

    Attributes
    ----------
    hidden_dims : tuple of int
        Hidden layer widths (Isaac Lab lift: 256, 128, 64).
    activation : str
        rsl-rl activation name ("elu").
    obs_normalization : bool
        Empirical observation normalization inside the model.
    init_std : float
        Initial standard deviation of the Gaussian head (action units); only PPO sampling uses it.
    obs_dim, action_dim : int
        45 and 7.
    """

    hidden_dims: tuple[int, ...] = (256, 128, 64)
    activation: str = "elu"
    obs_normalization: bool = True
    init_std: float = 0.2
    obs_dim: int = PRIVILEGED_DIM
    action_dim: int = DEFAULT_TASK.action_dim

    def model_cfg(self) -> dict[str, Any]:
        """The ``actor`` / ``critic`` entry of an rsl-rl train config (without ``class_name`` resolution)."""
        return {
            "class_name": "MLPModel",
            "hidden_dims": list(self.hidden_dims),
            "activation": self.activation,
            "obs_normalization": self.obs_normalization,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": float(self.init_std),
                                 "std_type": "scalar"},
        }

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ActorSpec:
        """Inverse of :func:`dataclasses.asdict` (lists become tuples); unknown keys raise ``ValueError``."""
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"actor spec: unknown field(s) {sorted(unknown)}")
        values = dict(values)
        if "hidden_dims" in values:
            values["hidden_dims"] = tuple(int(h) for h in values["hidden_dims"])
        return cls(**values)


def _example_obs(obs_dim: int):
    import torch
    from tensordict import TensorDict

    return TensorDict({"policy": torch.zeros(1, obs_dim)}, batch_size=[1])


def build_actor(spec: ActorSpec = ActorSpec()):
    """A fresh rsl-rl ``MLPModel`` actor reading the ``"policy"`` observation group.

    Returns
    -------
    rsl_rl.models.MLPModel
        Maps a TensorDict with ``"policy"`` of shape (B, obs_dim) to actions (B, action_dim).
    """
    from rsl_rl.models import MLPModel

    cfg = spec.model_cfg()
    cfg.pop("class_name")
    return MLPModel(_example_obs(spec.obs_dim), {"actor": ["policy"]}, "actor", spec.action_dim, **cfg)


def binarize_gripper(actions):
    """Set the gripper channel (index 6) of actions (N, 7) to +1 (open, ``>= 0``) or -1 (close), in place."""
    gripper = actions[:, _GRIPPER]
    actions[:, _GRIPPER] = (gripper >= 0) * 2.0 - 1.0
    return actions


def policy_std(actor) -> np.ndarray:
    """The actor's Gaussian standard deviation per action channel, shape (7,), action units.

    Read through the distribution module itself (``update`` on a zero mean, then ``std``), so both of
    rsl-rl's parameterizations ("scalar" and "log", with their clamping) give what PPO sampled with.
    """
    import torch

    distribution = getattr(actor, "distribution", None)
    if distribution is None:
        raise ValueError("actor has no Gaussian distribution head: it cannot be sampled")
    with torch.no_grad():
        distribution.update(torch.zeros(1, int(distribution.output_dim)))
        return distribution.std[0].detach().cpu().numpy().astype(np.float64)


def save_checkpoint(path: str | Path, actor, record: dict[str, Any], spec: ActorSpec,
                    critic=None, optimizer=None, iteration: int = 0) -> Path:
    """Write a teacher checkpoint (format in the module docstring); returns the path.

    ``record`` must hold only JSON-like values (str, int, float, bool, None, lists, dicts), so the file
    loads with ``torch.load(..., weights_only=True)``.
    """
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "actor_state_dict": actor.state_dict(),
        "iter": int(iteration),
        "infos": {"kintsugi": {"format": CHECKPOINT_FORMAT, "actor_spec": _jsonable(asdict(spec)),
                               "record": _jsonable(record)}},
    }
    if critic is not None:
        payload["critic_state_dict"] = critic.state_dict()
    if optimizer is not None:
        payload["optimizer_state_dict"] = optimizer.state_dict()
    torch.save(payload, path)
    return path


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    raise TypeError(f"checkpoint record: value {value!r} of type {type(value).__name__} is not JSON-like")


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A teacher checkpoint read from disk.

    Attributes
    ----------
    actor : rsl_rl.models.MLPModel
        In eval mode.
    spec : ActorSpec
    record : dict
        Training record stored with the weights.
    sha256 : str
        Hex digest of the file bytes (identifies the teacher in ``expert_id``).
    path : pathlib.Path
    """

    actor: Any
    spec: ActorSpec
    record: dict
    sha256: str
    path: Path
    raw: dict = field(repr=False, default_factory=dict)


def load_checkpoint(path: str | Path) -> LoadedCheckpoint:
    """Read a teacher checkpoint written by :func:`save_checkpoint` (or by training).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the file is not a Kintsugi teacher checkpoint (names the missing key) or its weights do not
        match the stored architecture.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"teacher checkpoint {path} does not exist")
    blob = path.read_bytes()
    digest = hashlib.sha256(blob).hexdigest()
    raw = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
    if not isinstance(raw, dict) or "actor_state_dict" not in raw:
        raise ValueError(f"{path}: not a teacher checkpoint (no 'actor_state_dict' key)")
    meta = (raw.get("infos") or {}).get("kintsugi")
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: infos['kintsugi']['format'] must be {CHECKPOINT_FORMAT!r}, "
                         f"got {None if not isinstance(meta, dict) else meta.get('format')!r}")
    spec = ActorSpec.from_dict(meta["actor_spec"])
    actor = build_actor(spec)
    try:
        actor.load_state_dict(raw["actor_state_dict"], strict=True)
    except RuntimeError as err:
        raise ValueError(f"{path}: actor_state_dict does not match actor_spec {spec}: {err}") from err
    actor.eval()
    return LoadedCheckpoint(actor=actor, spec=spec, record=meta.get("record", {}), sha256=digest, path=path,
                            raw=raw)


class PPOExpert:
    """Batched PPO teacher (see module docstring).

    Parameters
    ----------
    num_envs : int
        Number of slots N.
    actor : rsl_rl.models.MLPModel
        Actor reading the ``"policy"`` group (45-D privileged vector).
    noise_std : float
        Stationary standard deviation of the continuation noise ν on the motion channels (action units, ≥ 0).
    seed : int
        Seed of the initial per-slot generators (``reset`` replaces them).
    teacher_id : str
        Identity of the weights (e.g. ``"s42-<sha12>"``); goes into ``expert_id``.
    sample_policy : bool
        Sample every action from the actor's own Gaussian (σ = :func:`policy_std`) instead of adding
        ``noise_std`` noise to the mean; ``noise_std`` and ``noise_correlation`` must then be 0.
        ``expert_id`` records ``sample=policy`` and σ.
    noise_correlation : float
        AR(1) coefficient ρ ∈ [0, 1) of the continuation noise per control step (0 = i.i.d.);
        ``expert_id`` records it as ``rho=<ρ>`` when > 0, as the scripted expert's does.

    Use :meth:`from_checkpoint` to load a trained teacher.
    """

    def __init__(self, num_envs: int, actor, noise_std: float = 0.0, seed: int = 0,
                 teacher_id: str = "untrained", sample_policy: bool = False,
                 noise_correlation: float = 0.0) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if not np.isfinite(noise_std) or noise_std < 0:
            raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std}")
        if not (np.isfinite(noise_correlation) and 0.0 <= noise_correlation < 1.0):
            raise ValueError(f"noise_correlation must be in [0, 1), got {noise_correlation}")
        for name, value in (("noise_std", noise_std), ("noise_correlation", noise_correlation)):
            if sample_policy and value != 0:
                raise ValueError(f"sample_policy=True draws the teacher's own Gaussian; {name} must be 0, "
                                 f"got {value}")
        import torch
        from tensordict import TensorDict

        self._torch, self._tensordict = torch, TensorDict
        self.num_envs = int(num_envs)
        self.actor = actor
        self.actor.eval()
        self.noise_std = float(noise_std)
        self.noise_correlation = float(noise_correlation)
        self.teacher_id = str(teacher_id)
        self.sample_policy = bool(sample_policy)
        self.action_std = policy_std(actor) if self.sample_policy else None
        self._noise = AR1Noise(self.num_envs, dim=6, correlation=self.noise_correlation, seed=seed)
        if self.sample_policy:
            sigma = ",".join(f"{v:.4g}" for v in self.action_std)
            self.expert_id = f"ppo-v1({self.teacher_id},sample=policy,std=[{sigma}])"
        else:
            self.expert_id = f"ppo-v1({self.teacher_id},noise={self.noise_std:g}{self._noise.tag()})"
        self.seeds = self._noise.seeds

    @property
    def _rngs(self) -> list:
        """The per-slot generators (the AR(1) noise's; policy sampling draws from them too)."""
        return self._noise.rngs

    @classmethod
    def from_checkpoint(cls, path: str | Path, num_envs: int, noise_std: float = 0.0, seed: int = 0,
                        sample_policy: bool = False, noise_correlation: float = 0.0) -> PPOExpert:
        """Load a teacher checkpoint; ``teacher_id`` is ``"s<training seed>-<first 12 hex of the file hash>"``."""
        loaded = load_checkpoint(path)
        train_seed = loaded.record.get("seed", "na")
        return cls(num_envs, loaded.actor, noise_std=noise_std, seed=seed,
                   teacher_id=f"s{train_seed}-{loaded.sha256[:12]}", sample_policy=sample_policy,
                   noise_correlation=noise_correlation)

    def reset(self, slots: np.ndarray, seeds: np.ndarray) -> None:
        """Re-seed the noise generators of ``slots`` with ``seeds`` (one non-negative int per slot)."""
        self._noise.reset(slots, seeds)

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        """The actor's deterministic mean, shape (N, 7), float64, not clipped, gripper not binarized.

        Each row is evaluated alone: float32 matrix products on the CPU pick kernels by the batch size
        (measured: batches of 1-3 rows differ in the last bits from larger ones), and a continuation must
        not depend on which slot, batch or worker ran it.  The row pass calls the actor's normalizer, MLP
        and deterministic output directly (the actor's own ``forward`` on a one-row tensordict, without
        its per-call container overhead).
        """
        obs = np.asarray(obs)
        if obs.ndim != 2 or obs.shape[1] != PRIVILEGED_DIM:
            raise ValueError(f"obs has shape {obs.shape}, expected (n, {PRIVILEGED_DIM})")
        if not np.all(np.isfinite(obs)):
            raise ValueError("obs contains NaN/inf")
        torch, actor = self._torch, self.actor
        with torch.inference_mode():
            tensor = torch.as_tensor(obs, dtype=torch.float32)
            rows = [actor.mlp(actor.obs_normalizer(row[None])) for row in tensor]
            if actor.distribution is not None:
                rows = [actor.distribution.deterministic_output(row) for row in rows]
            out = torch.cat(rows)
        return out.numpy().astype(np.float64)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 7) in [-1, 1] for privileged observations (N, 45): mean + seeded noise (or a seeded
        sample of the policy's Gaussian), binary gripper."""
        obs = np.asarray(obs)
        if obs.shape != (self.num_envs, PRIVILEGED_DIM):
            raise ValueError(f"act: obs has shape {obs.shape}, expected ({self.num_envs}, {PRIVILEGED_DIM})")
        action = self.mean_action(obs)
        if self.sample_policy:
            action += self.action_std * np.stack([rng.standard_normal(action.shape[1]) for rng in self._rngs])
        elif self.noise_std > 0:
            action[:, _MOTION] += self.noise_std * self._noise.draw()
        binarize_gripper(action)
        return np.clip(action, -1.0, 1.0)


def ppo_expert_factory(num_envs: int, checkpoint: str, noise_std: float = 0.0,
                       sample_policy: bool = False, noise_correlation: float = 0.0) -> PPOExpert:
    """Picklable factory for worker processes: ``functools.partial(ppo_expert_factory, checkpoint=..., ...)``.

    ``sample_policy=True`` gives the teacher-sampled branch expert (continuations sample the teacher's own
    Gaussian policy, seeded per trial by the branch seed); ``noise_std`` σ > 0 with ``noise_correlation``
    ρ > 0 gives the teacher's mean plus the scripted expert's AR(1) continuation noise (the second-expert
    campaign: σ 0.3, ρ 0.8, ``docs/horizon_experts.md``).
    """
    return PPOExpert.from_checkpoint(checkpoint, num_envs, noise_std=noise_std, sample_policy=sample_policy,
                                     noise_correlation=noise_correlation)
