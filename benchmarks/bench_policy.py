"""Visuomotor policy speed: rendering, closed-loop evaluation and training, ratios measured in one run.

Prints (and writes ``benchmarks/results/bench_policy.json``):

* synchronized scene + wrist pairs rendered per second (one process);
* closed-loop evaluation: share of wall time in rendering vs physics vs policy inference, policy steps/s
  with 1 worker and with 2 workers on the same start set (``kintsugi policy eval --workers 2``:
  :func:`kintsugi_sim.policy.parallel_eval.evaluate_checkpoint_parallel`, process start and policy loading
  included; its table is checked equal to the 1-worker one), and the 2-worker ratio;
* training optimizer steps/s at batch 64 on the in-memory data.

Usage::

    MUJOCO_GL=egl python benchmarks/bench_policy.py --checkpoint data/vla/v0_s42 --dataset data/vla/demos_v0
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")


def _eval_one_worker(checkpoint: str, episodes: int, envs: int, eval_seed: int, image_size: int):
    import torch

    from kintsugi_sim.policy.eval_settings import EvalSettings
    from kintsugi_sim.policy.evaluate import evaluate_policy, nominal_starts
    from kintsugi_sim.policy.load import load_any_policy

    torch.set_num_threads(1)
    policy = load_any_policy(checkpoint)
    return evaluate_policy(policy, nominal_starts(episodes, eval_seed),
                           EvalSettings(image_size=image_size, num_envs=envs, eval_seed=eval_seed))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True, help="Trained policy folder.")
    parser.add_argument("--dataset", type=Path, required=True, help="Demonstration dataset (training benchmark).")
    parser.add_argument("--episodes", type=int, default=32,
                        help="Evaluation episodes (the same start set on 1 and on 2 workers).")
    parser.add_argument("--envs", type=int, default=16, help="Slots per batch (per worker).")
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--train-steps", type=int, default=60)
    args = parser.parse_args()

    import torch

    from kintsugi_sim.policy.data import load_training_datasets
    from kintsugi_sim.policy.train import build_policy
    from kintsugi_sim.task.env import make_env

    from _results import write_results

    env = make_env(8, seed=0, render_size=args.image_size)
    env.render()
    started = time.perf_counter()
    for _ in range(5):
        env.render()
    pairs_per_s = 40 / (time.perf_counter() - started)
    env.close()

    one = _eval_one_worker(str(args.checkpoint), args.episodes, args.envs, 1, args.image_size)
    stats1 = one.stats
    steps1 = stats1.policy_steps / stats1.total_s
    from kintsugi_sim.policy.eval_settings import EvalSettings
    from kintsugi_sim.policy.evaluate import nominal_starts
    from kintsugi_sim.policy.parallel_eval import evaluate_checkpoint_parallel

    two = evaluate_checkpoint_parallel(args.checkpoint, nominal_starts(args.episodes, 1),
                                       EvalSettings(image_size=args.image_size, num_envs=args.envs, eval_seed=1),
                                       workers=2)
    steps2 = two.stats.policy_steps / two.stats.total_s
    tables_equal = bool(one.outcomes.equals(two.outcomes))

    torch.set_num_threads(2)
    probe = build_policy("kintsugi_cnn", None, {})
    cfg = probe.config
    data = load_training_datasets([args.dataset], cfg.chunk_size, cfg.scene_size, cfg.wrist_size)
    policy = build_policy("kintsugi_cnn", data, {})
    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr)
    generator = torch.Generator().manual_seed(0)

    def step() -> None:
        loss, _ = policy.forward(data.batch(torch.randint(0, len(data), (64,), generator=generator)))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    for _ in range(5):
        step()
    started = time.perf_counter()
    for _ in range(args.train_steps):
        step()
    train_steps_per_s = args.train_steps / (time.perf_counter() - started)

    total = stats1.total_s
    figures = {
        "render_pairs_per_s": pairs_per_s,
        "eval_share_render": stats1.render_s / total, "eval_share_physics": stats1.physics_s / total,
        "eval_share_policy": stats1.policy_s / total,
        "eval_share_other": 1 - (stats1.render_s + stats1.physics_s + stats1.policy_s) / total,
        "eval_renders_per_policy_step": stats1.renders / stats1.policy_steps,
        "eval_policy_steps_per_s_1_worker": steps1, "eval_policy_steps_per_s_2_workers": steps2,
        "eval_2_workers_over_1": steps2 / steps1, "eval_2_worker_table_equals_1_worker": tables_equal,
        "train_steps_per_s_batch64": train_steps_per_s,
    }
    print(f"rendering: {pairs_per_s:.1f} synchronized pairs/s ({args.image_size}x{args.image_size})")
    print(f"eval time shares (1 worker): render {figures['eval_share_render']:.2f}, physics "
          f"{figures['eval_share_physics']:.2f}, policy {figures['eval_share_policy']:.2f}, other "
          f"{figures['eval_share_other']:.2f}; {figures['eval_renders_per_policy_step']:.2f} renders per policy step")
    print(f"eval policy steps/s on {args.episodes} starts: 1 worker {steps1:.0f}, 2 workers {steps2:.0f} "
          f"({steps2 / steps1:.2f}x; goal >= 200/s; 2-worker table == 1-worker table: {tables_equal})")
    print(f"training: {train_steps_per_s:.1f} optimizer steps/s at batch 64 (goal >= 10)")
    write_results("bench_policy", figures, settings={k: str(v) for k, v in vars(args).items()})


if __name__ == "__main__":
    main()
