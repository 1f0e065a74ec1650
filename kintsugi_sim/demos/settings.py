"""Settings of one nominal demonstration recording (:func:`kintsugi_sim.demos.record.record_demos`).

Light (no MuJoCo, no torch), so ``kintsugi demos record`` takes its option defaults and help from
:class:`DemoRecordingSettings` before any heavy import.
"""

from __future__ import annotations

from dataclasses import dataclass

from kintsugi_stats.protocol import IMAGE_SIZE
from kintsugi_stats.setting_fields import setting
from kintsugi_stats.validation import check_int_at_least

__all__ = ["DemoRecordingSettings"]


@dataclass(frozen=True)
class DemoRecordingSettings:
    """How nominal demonstrations are recorded (the expert itself is passed as factories).

    Attributes
    ----------
    num_envs : int
        Slots per recording batch.
    seed : int
        Recording seed: slot ``s`` of batch ``b`` resets from ``reset_seeds(seed, b, num_envs)[s]`` and its
        expert noise from ``perturbation_seed(seed, reset_seed)``.
    image_size : int
        Height = width of both rendered views (pixels).
    hold_steps : int
        Control steps the expert keeps acting after its first success (cut at the last success).
    variant : str
        ``variant`` column of the demo manifest.
    """

    num_envs: int = setting(16, "Slots per recording batch.")
    seed: int = setting(0, "Recording seed (reset and noise seeds derive from it).")
    image_size: int = setting(IMAGE_SIZE, "Height = width of both views (pixels).")
    hold_steps: int = setting(20, "Steps recorded after the first success (the expert settling at the goal); "
                                  "cut at the last success.")
    variant: str = setting("V0", "variant column of the demo manifest.")

    def __post_init__(self) -> None:
        for name, minimum in (("num_envs", 1), ("seed", 0), ("image_size", 1), ("hold_steps", 0)):
            object.__setattr__(self, name, check_int_at_least(getattr(self, name), f"DemoRecordingSettings.{name}",
                                                              minimum))
        if not isinstance(self.variant, str) or not self.variant:
            raise ValueError(f"DemoRecordingSettings.variant must be a non-empty string, got {self.variant!r}")
