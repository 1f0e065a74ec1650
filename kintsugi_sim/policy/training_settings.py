"""Settings of one behaviour-cloning run (:func:`kintsugi_sim.policy.train.train_policy`).

Light (no torch), so ``kintsugi policy train`` takes its option defaults and help from
:class:`TrainingSettings` before any heavy import.
"""

from __future__ import annotations

from dataclasses import dataclass

from kintsugi_stats.protocol import TRAINING_SEEDS
from kintsugi_stats.setting_fields import setting
from kintsugi_stats.validation import check_int_at_least

__all__ = ["TrainingSettings"]


@dataclass(frozen=True)
class TrainingSettings:
    """Optimizer-loop settings (the model's own settings live in its lerobot config).

    Attributes
    ----------
    steps : int
        Optimizer steps in total (0: the initialised policy, untrained).
    batch_size : int
        Frames per optimizer step.
    seed : int
        Training seed (initialisation and batch order); default the first of the protocol's seeds.
    checkpoint_every, log_every : int
        Steps between checkpoints / loss-log rows.
    threads : int
        ``torch.set_num_threads``.
    cosine_decay : bool
        Cosine learning-rate decay from the configured rate to 0 over ``steps`` (a function of the step
        only, so a resumed run follows the same schedule).
    ema_decay : float or None
        When set, an exponential moving average of the weights and buffers (Polyak averaging,
        ``torch.optim.swa_utils.AveragedModel`` with ``get_ema_multi_avg_fn``) is updated after every
        optimizer step with this decay, and the saved policy is the average instead of the last iterate.
        ``None`` (the default) trains exactly as before.
    """

    steps: int = setting(4000, "Optimizer steps.")
    batch_size: int = setting(64, "Batch size (frames per optimizer step).")
    seed: int = setting(TRAINING_SEEDS[0], "Training seed.")
    checkpoint_every: int = setting(250, "Steps between resumable checkpoints.")
    log_every: int = setting(50, "Steps between loss-log rows.")
    threads: int = setting(2, "torch threads.")
    cosine_decay: bool = setting(True, "Cosine learning-rate decay to 0 over the run.")
    ema_decay: float | None = setting(None, "Decay of the weight average the saved policy takes; none trains "
                                            "without one.")

    def __post_init__(self) -> None:
        for name, minimum in (("steps", 0), ("batch_size", 1), ("seed", 0), ("checkpoint_every", 1),
                              ("log_every", 1), ("threads", 1)):
            check_int_at_least(getattr(self, name), f"TrainingSettings.{name}", minimum)
        if self.ema_decay is not None and not 0.0 < float(self.ema_decay) < 1.0:
            raise ValueError(f"TrainingSettings.ema_decay must lie in (0, 1) or be None, got {self.ema_decay!r}")
