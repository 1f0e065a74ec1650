"""Teacher training configuration: plain dataclasses and two factories (:func:`default_config`, :func:`smoke_config`).

The recipe (documented choice; see also the README):

1. **Warm start by imitation** (:class:`ImitationConfig`): behaviour cloning of the privileged scripted
   expert, refined by DAgger — the student drives, the noise-free scripted expert labels every visited
   state.  The scripted expert infers its phase from the observation alone, so it can label any state the
   student reaches; plain behaviour cloning would only see the expert's own state distribution.
2. **PPO fine-tuning** with rsl-rl-lib's ``OnPolicyRunner`` (:class:`PPOConfig`): Isaac Lab's lift
   network and discounting (MLP [256, 128, 64] ELU, γ = 0.98, λ = 0.95, 24 steps per env) but a small
   learning rate, small initial action std, no entropy bonus and a few critic-only warm-up iterations, so
   that the untrained critic cannot wreck the imitation actor.  The reward is Isaac Lab's lift reward
   plus a terminal success bonus (:mod:`kintsugi_sim.teachers.vecenv` explains why).
3. **Selection on a validation evaluation** (seed distinct from the canonical evaluation seed 2026): the
   PPO-fine-tuned actor is kept only if its validation success is at least that of the imitation actor.

PPO from scratch is not the route on a 2-core CPU: the env's throughput there (``benchmarks/bench_sim.py``)
allows a few million steps in a working session, while Isaac Lab's lift teacher is trained on the order of
10^8 steps.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from kintsugi_sim.experts.ppo import ActorSpec

#: Canonical evaluation seed of ``kintsugi sim nominal`` / ``kintsugi teacher eval``; never used for selection.
CANONICAL_EVAL_SEED = 2026


@dataclass(frozen=True)
class ImitationConfig:
    """DAgger warm start from the scripted expert.

    Attributes
    ----------
    rounds : int
        Data-collection rounds (round 0 is driven by the expert, later rounds by the student); 0 disables.
    episodes_per_round : int
        Episodes collected per round (in batches of ``num_envs``).
    num_envs : int
        Slots of the collection env.
    expert_noise_std : float
        Continuation noise of the expert when it drives (round 0, and mixed steps), action units.
    student_noise_std : float
        Continuation noise of the student when it drives, action units.
    expert_mix : tuple of float
        Per-round probability β that a step's executed action is the (noisy) expert's instead of the
        student's; the last value repeats for later rounds.
    epochs_per_round : int
        Passes over the aggregated data set after each round.
    batch_size : int
        Minibatch size (samples).
    learning_rate : float
        Adam learning rate.
    gripper_weight : float
        Loss weight of the gripper channel relative to each motion channel (the gripper decides grasps).
    """

    rounds: int = 8
    episodes_per_round: int = 128
    num_envs: int = 32
    expert_noise_std: float = 0.3
    student_noise_std: float = 0.2
    expert_mix: tuple[float, ...] = (1.0, 0.5, 0.25, 0.0)
    epochs_per_round: int = 8
    batch_size: int = 512
    learning_rate: float = 1e-3
    gripper_weight: float = 4.0


@dataclass(frozen=True)
class PPOConfig:
    """PPO fine-tuning with rsl-rl-lib's ``OnPolicyRunner``.

    Attributes
    ----------
    iterations : int
        Learning iterations (each ``num_envs * num_steps_per_env`` env steps); 0 disables PPO.
    critic_warmup_iterations : int
        First iterations that update only the critic (actor parameters frozen).
    num_envs, num_steps_per_env : int
        Rollout size per iteration.
    learning_rate, schedule, desired_kl : float, str, float
        Adam learning rate and rsl-rl's schedule ("adaptive" changes it to keep KL near ``desired_kl``).
    init_std : float
        Action std of the Gaussian head at the start of PPO (action units).
    gamma, lam, clip_param, entropy_coef, value_loss_coef, max_grad_norm : float
    num_learning_epochs, num_mini_batches : int
    success_bonus : float or None
        Terminal reward on success; None means :func:`kintsugi_sim.teachers.vecenv.default_success_bonus`.
    """

    iterations: int = 40
    critic_warmup_iterations: int = 10
    num_envs: int = 32
    num_steps_per_env: int = 24
    learning_rate: float = 1e-5
    schedule: str = "adaptive"
    desired_kl: float = 0.005
    init_std: float = 0.1
    gamma: float = 0.98
    lam: float = 0.95
    clip_param: float = 0.2
    entropy_coef: float = 0.0
    value_loss_coef: float = 1.0
    max_grad_norm: float = 1.0
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    success_bonus: float | None = None


@dataclass(frozen=True)
class TeacherConfig:
    """Everything that defines a teacher training run (the seed is passed separately).

    Attributes
    ----------
    name : str
        Config name recorded in the checkpoint ("default", "smoke", ...).
    actor : ActorSpec
    imitation : ImitationConfig
    ppo : PPOConfig
    validation_batches, validation_envs : int
        Validation evaluation size (episodes = batches × envs); 0 batches skips validation and selection.
    validation_seed : int
        Seed of the validation evaluation (must differ from :data:`CANONICAL_EVAL_SEED`).
    eval_noise_std : float
        Continuation noise of the teacher in validation (same default as ``kintsugi teacher eval``).
    torch_threads : int
        ``torch.set_num_threads`` during training (the machine is shared; 1 is fastest for this MLP).
    """

    name: str = "default"
    actor: ActorSpec = field(default_factory=ActorSpec)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    validation_batches: int = 2
    validation_envs: int = 32
    validation_seed: int = 7_000_001
    eval_noise_std: float = 0.1
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if self.validation_batches > 0 and self.validation_seed == CANONICAL_EVAL_SEED:
            raise ValueError(f"validation_seed must differ from the canonical evaluation seed {CANONICAL_EVAL_SEED}")
        for name, value in (("imitation.rounds", self.imitation.rounds), ("ppo.iterations", self.ppo.iterations),
                            ("ppo.critic_warmup_iterations", self.ppo.critic_warmup_iterations),
                            ("validation_batches", self.validation_batches)):
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        if self.ppo.schedule not in ("adaptive", "fixed"):
            raise ValueError(f"ppo.schedule must be 'adaptive' or 'fixed', got {self.ppo.schedule!r}")
        if not self.imitation.expert_mix or any(not 0.0 <= b <= 1.0 for b in self.imitation.expert_mix):
            raise ValueError(f"imitation.expert_mix must be a non-empty tuple of values in [0, 1], "
                             f"got {self.imitation.expert_mix}")
        if self.imitation.rounds == 0 and self.ppo.iterations == 0:
            raise ValueError("nothing to train: imitation.rounds and ppo.iterations are both 0")

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (recorded in the checkpoint)."""
        return asdict(self)

    def with_ppo_iterations(self, iterations: int) -> TeacherConfig:
        """Copy with ``ppo.iterations`` replaced (the ``--iterations`` CLI option)."""
        return replace(self, ppo=replace(self.ppo, iterations=int(iterations)))


def default_config() -> TeacherConfig:
    """The recipe used for the shipped teachers (seeds 42, 1234, 2026)."""
    return TeacherConfig()


def smoke_config() -> TeacherConfig:
    """A seconds-long configuration for tests: tiny imitation data set, a few PPO iterations."""
    return TeacherConfig(
        name="smoke",
        imitation=ImitationConfig(rounds=2, episodes_per_round=4, num_envs=4, epochs_per_round=20,
                                  batch_size=256, expert_mix=(1.0, 0.5)),
        ppo=PPOConfig(iterations=3, critic_warmup_iterations=1, num_envs=4, num_steps_per_env=16,
                      num_mini_batches=2, num_learning_epochs=2),
        validation_batches=1, validation_envs=4,
    )


CONFIGS = {"default": default_config, "smoke": smoke_config}


def config_by_name(name: str) -> TeacherConfig:
    """One of :data:`CONFIGS` by name; unknown names raise ``ValueError`` listing the known ones."""
    if name not in CONFIGS:
        raise ValueError(f"unknown teacher config {name!r}; known: {sorted(CONFIGS)}")
    return CONFIGS[name]()
