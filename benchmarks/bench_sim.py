"""Simulator cost, measured in one run on one core.

Prints
1. raw ``mujoco.mj_step`` physics steps/s of the task model, replaying (open loop) the controls that the
   closed-loop run produced, so both see the same contacts — twice: slot after slot (each slot's
   model and data stay hot in the CPU cache for a whole episode), and interleaved over slots in the
   closed loop's order (one control step of every active slot, then the next — the memory traffic any
   N-slot batched env has);
2. closed-loop env physics steps/s = control steps/s × substeps, with the scripted expert, observations,
   rewards and success checks — and its ratio to both raw rates.  The goal (closed loop ≥ 0.80 of raw)
   is about our per-step Python overhead, so it is judged against the interleaved replay; the
   sequential ratio also shows what batching slots costs in cache misses;
3. snapshot + restore (verified) cost per call, and to/from bytes;
4. optionally (``--render``, needs MUJOCO_GL=egl/osmesa) scene+wrist frames/s at 224×224.

Run: ``python benchmarks/bench_sim.py [--envs 32] [--batches 2] [--render]``.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from kintsugi_sim.experts.scripted import ScriptedExpert
from kintsugi_sim.snapshot import Snapshot
from kintsugi_sim.task.env import make_env
from kintsugi_sim.task.scene import SUBSTEPS

from _results import write_results


def closed_loop_batch(env, expert, batch: int):
    """One reset batch, closed loop; returns (physics steps, seconds, start snapshots, per-slot controls)."""
    obs = env.reset(seeds=np.arange(env.num_envs) + 1000 * batch)
    start = [env.snapshot(s) for s in range(env.num_envs)]
    ctrls = [[] for _ in range(env.num_envs)]
    steps, elapsed = 0, 0.0
    while (active := env.active_slots()).size:
        t0 = time.perf_counter()
        obs = env.step(expert.act(obs), slots=active).obs
        elapsed += time.perf_counter() - t0
        steps += active.size * SUBSTEPS
        for s in active:  # recording for the raw replay, outside the timed region
            ctrls[s].append(env.datas[s].ctrl.copy())
    return steps, elapsed, start, ctrls


def raw_replay(env, start, ctrls) -> tuple[int, float]:
    """Open-loop replay of the recorded controls with bare ``mj_step(model, data, nstep=SUBSTEPS)``."""
    steps, elapsed = 0, 0.0
    for slot, (snap, seq) in enumerate(zip(start, ctrls)):
        model, data = env.models[slot], env.datas[slot]
        mujoco.mj_setState(model, data, np.asarray(snap.physics_state), snap.state_spec)
        t0 = time.perf_counter()
        for ctrl in seq:
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, nstep=SUBSTEPS)
        elapsed += time.perf_counter() - t0
        steps += len(seq) * SUBSTEPS
    return steps, elapsed


def raw_replay_interleaved(env, start, ctrls) -> tuple[int, float]:
    """The same open-loop replay, but stepping the slots round-robin in the closed loop's order."""
    for slot, snap in enumerate(start):
        mujoco.mj_setState(env.models[slot], env.datas[slot], np.asarray(snap.physics_state), snap.state_spec)
    steps, elapsed = 0, 0.0
    for t in range(max(len(seq) for seq in ctrls)):
        live = [slot for slot, seq in enumerate(ctrls) if t < len(seq)]
        t0 = time.perf_counter()
        for slot in live:
            data = env.datas[slot]
            data.ctrl[:] = ctrls[slot][t]
            mujoco.mj_step(env.models[slot], data, nstep=SUBSTEPS)
        elapsed += time.perf_counter() - t0
        steps += len(live) * SUBSTEPS
    return steps, elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=32)
    parser.add_argument("--batches", type=int, default=2)
    parser.add_argument("--render", action="store_true")
    args = parser.parse_args()

    env = make_env(args.envs, seed=0)
    expert = ScriptedExpert(args.envs, noise_std=0.1)
    closed = [0, 0.0]
    raw = [0, 0.0]
    raw_rr = [0, 0.0]
    for batch in range(args.batches):  # alternated, so machine-load drift hits all three alike
        n, t, start, ctrls = closed_loop_batch(env, expert, batch)
        closed = [closed[0] + n, closed[1] + t]
        n, t = raw_replay(env, start, ctrls)
        raw = [raw[0] + n, raw[1] + t]
        n, t = raw_replay_interleaved(env, start, ctrls)
        raw_rr = [raw_rr[0] + n, raw_rr[1] + t]
    closed_rate, raw_rate, raw_rr_rate = closed[0] / closed[1], raw[0] / raw[1], raw_rr[0] / raw_rr[1]
    print(f"model: timestep {env.base_model.opt.timestep} s x {SUBSTEPS} substeps, nv={env.base_model.nv}, "
          f"{args.envs} slots")
    print(f"raw mj_step(nstep={SUBSTEPS}), open-loop replay of the same controls, slot after slot: "
          f"{raw_rate:,.0f} physics steps/s")
    print(f"raw mj_step(nstep={SUBSTEPS}), same replay interleaved over slots as the env steps them: "
          f"{raw_rr_rate:,.0f} physics steps/s")
    print(f"closed-loop env (expert + IK + obs + reward + success): {closed_rate:,.0f} physics steps/s "
          f"= {closed_rate / SUBSTEPS:,.0f} control steps/s")
    print(f"ratio closed-loop / raw interleaved = {closed_rate / raw_rr_rate:.3f}  (goal >= 0.80)")
    print(f"ratio closed-loop / raw slot-after-slot = {closed_rate / raw_rate:.3f}")

    n = 500
    t0 = time.perf_counter()
    for i in range(n):
        snap = env.snapshot(i % args.envs)
        env.restore((i + 1) % args.envs, snap)
    per = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        Snapshot.from_bytes(snap.to_bytes())
    ser = (time.perf_counter() - t0) / n
    print(f"snapshot + verified restore: {per * 1e6:,.0f} us/call "
          f"(= {per * raw_rate:,.1f} raw physics steps); to_bytes + from_bytes: {ser * 1e6:,.0f} us, "
          f"{len(snap.to_bytes())} bytes")

    figures = {
        "raw_physics_steps_per_s_sequential": raw_rate, "raw_physics_steps_per_s_interleaved": raw_rr_rate,
        "closed_loop_physics_steps_per_s": closed_rate,
        "ratio_closed_loop_over_raw_interleaved": closed_rate / raw_rr_rate,
        "ratio_closed_loop_over_raw_sequential": closed_rate / raw_rate,
        "snapshot_restore_us_per_call": per * 1e6, "to_from_bytes_us": ser * 1e6,
        "snapshot_bytes": len(snap.to_bytes()),
    }
    if args.render:
        renv = make_env(1, seed=0, render_size=224)
        renv.render()
        t0 = time.perf_counter()
        for _ in range(20):
            renv.render()
        fps = 20 / (time.perf_counter() - t0)
        print(f"render scene+wrist 224x224: {fps:.1f} synchronized pairs/s ({2 * fps:.1f} frames/s)")
        figures["render_pairs_per_s_224"] = fps
    write_results("bench_sim", figures, settings=vars(args))


if __name__ == "__main__":
    main()
