"""Render the scene and wrist views of a few task states to docs/scene_views.png (MUJOCO_GL=egl)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from kintsugi_sim.experts.scripted import ScriptedExpert
from kintsugi_sim.task.conditions import protocol_g_conditions
from kintsugi_sim.task.env import make_env

DEFAULT_OUT = Path(__file__).with_name("scene_views.png")


def main(out: Path = DEFAULT_OUT) -> None:
    panels = []
    for label, cond, stops in (("nominal", None, (0, 60, 110)), ("Protocol G (clutter, scale 1.23)",
                                                                 protocol_g_conditions()[0], (70,))):
        env = make_env(1, seed=0, condition=cond, render_size=224)
        expert = ScriptedExpert(1)
        obs = env.reset(seeds=[3])
        for step in range(max(stops) + 1):
            if step in stops:
                views = env.render([0])
                panels.append((f"{label}, step {step}", views["scene"][0], views["wrist"][0]))
            if not env.done[0]:
                obs = env.step(expert.act(obs)).obs
        env.close()
    fig, axes = plt.subplots(2, len(panels), figsize=(3.2 * len(panels), 6.6))
    for col, (title, scene, wrist) in enumerate(panels):
        axes[0, col].imshow(scene)
        axes[0, col].set_title(f"scene: {title}", fontsize=8)
        axes[1, col].imshow(wrist)
        axes[1, col].set_title("wrist camera", fontsize=8)
    for ax in np.ravel(axes):
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
