"""Simulator cost, measured in one run: env.step against a raw replay of the same controls, per engine.

Prints, for 4 and 32 slots and for each physics engine (``loop``: ``mj_step`` slot after slot;
``batch``: :class:`mujoco.batch.Batch` on 1 and on 2 threads):

1. closed-loop env physics steps/s = control steps/s × substeps, with the scripted expert, IK, observations,
   rewards and success checks (only ``env.step`` is timed);
2. raw physics steps/s of an open-loop replay of the controls that closed-loop run produced, so both see
   the same contacts: with bare ``mj_step(model, data, nstep=10)`` interleaved over the live slots in the
   closed loop's order (the baseline of the loop engine), and with a bare ``Batch.step`` on the same
   thread count (the baseline of the batch engine); and, once per slot count, the replay slot after slot
   (each slot's data hot in the cache for a whole episode);
3. the ratios closed loop / raw (goal: >= 0.9 at 32 slots, >= 0.8 at 4), and the gain of 2 threads over 1;
4. snapshot + verified restore cost per call, and to/from bytes;
5. optionally (``--render``): scene+wrist pairs/s at 224×224 for each GL backend that starts (EGL, OSMesa),
   each in its own process since a process picks its GL backend once.

The engines and the replays are alternated round by round, so load drift hits them alike; the machine's
load average is printed at the start and the end.  Thread gains need a free core: on the project's 2-core
machine shared with a training job that keeps one core busy, 2 threads have at most ~1 core to gain.

Run: ``python benchmarks/bench_sim.py [--envs 4 32] [--rounds 1] [--render]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import mujoco
import numpy as np
from mujoco import batch as mj_batch

from kintsugi_sim.experts.scripted import ScriptedExpert
from kintsugi_sim.task.env import make_env
from kintsugi_sim.task.scene import SUBSTEPS
from kintsugi_sim.task.snapshot import Snapshot

from _results import write_results

ENGINES = (("loop", 1), ("batch", 1), ("batch", 2))


def closed_loop_batch(env, expert, batch: int):
    """One reset batch, closed loop; returns (physics steps, seconds, start snapshots, per-slot controls)."""
    obs = env.reset(seeds=np.arange(env.num_envs) + 1000 * batch)
    expert.reset(np.arange(env.num_envs), np.arange(env.num_envs) + 1000 * batch)
    start = [env.snapshot(s) for s in range(env.num_envs)]
    ctrls = [[] for _ in range(env.num_envs)]
    steps, elapsed = 0, 0.0
    while (active := env.active_slots()).size:
        actions = expert.act(obs)
        t0 = time.perf_counter()
        obs = env.step(actions, slots=active).obs
        elapsed += time.perf_counter() - t0
        steps += active.size * SUBSTEPS
        controls = env.controls()  # recording for the raw replay, outside the timed region
        for s in active:
            ctrls[s].append(controls[s].copy())
    return steps, elapsed, start, ctrls


def raw_replay(env, start, ctrls) -> tuple[int, float]:
    """Open-loop replay of the recorded controls with bare ``mj_step(model, data, nstep=SUBSTEPS)``, slot after slot."""
    steps, elapsed = 0, 0.0
    for slot, (snap, seq) in enumerate(zip(start, ctrls)):
        model, data = env.models[slot], mujoco.MjData(env.models[slot])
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
    datas = [mujoco.MjData(m) for m in env.models]
    for slot, snap in enumerate(start):
        mujoco.mj_setState(env.models[slot], datas[slot], np.asarray(snap.physics_state), snap.state_spec)
    steps, elapsed = 0, 0.0
    for t in range(max(len(seq) for seq in ctrls)):
        live = [slot for slot, seq in enumerate(ctrls) if t < len(seq)]
        t0 = time.perf_counter()
        for slot in live:
            data = datas[slot]
            data.ctrl[:] = ctrls[slot][t]
            mujoco.mj_step(env.models[slot], data, nstep=SUBSTEPS)
        elapsed += time.perf_counter() - t0
        steps += len(live) * SUBSTEPS
    return steps, elapsed


def raw_replay_batch(env, start, ctrls, nthread: int) -> tuple[int, float]:
    """The same replay on a bare persistent ``mujoco.batch.Batch`` of the slots' models, live slots per call."""
    batch = mj_batch.Batch(env.base_model, env.num_envs, nthread=nthread, persistent=True)
    batch.set_models(env.models)
    for slot, snap in enumerate(start):
        batch.state[slot] = snap.physics_state
    ctrl = batch.bind("ctrl")
    steps, elapsed = 0, 0.0
    for t in range(max(len(seq) for seq in ctrls)):
        live = np.array([slot for slot, seq in enumerate(ctrls) if t < len(seq)], dtype=np.int64)
        rows = np.stack([ctrls[slot][t] for slot in live])
        t0 = time.perf_counter()
        ctrl[live] = rows
        batch.step(ids=live, nstep=SUBSTEPS)
        elapsed += time.perf_counter() - t0
        steps += len(live) * SUBSTEPS
    return steps, elapsed


def _add(total: list, n: int, t: float) -> None:
    total[0] += n
    total[1] += t


def measure_step_rates(num_envs: int, rounds: int) -> dict:
    """Closed-loop and raw rates (physics steps/s) of every engine at ``num_envs`` slots."""
    totals = {key: {"closed": [0, 0.0], "raw": [0, 0.0]} for key in ENGINES}
    sequential, interleaved = [0, 0.0], [0, 0.0]
    envs = {key: make_env(num_envs, seed=0, physics=key[0], nthread=key[1]) for key in ENGINES}
    expert = ScriptedExpert(num_envs, noise_std=0.1)
    for batch in range(rounds):
        for key in ENGINES:  # alternated, so machine-load drift hits every engine alike
            env = envs[key]
            n, t, start, ctrls = closed_loop_batch(env, expert, batch)
            _add(totals[key]["closed"], n, t)
            if key[0] == "loop":
                n, t = raw_replay_interleaved(env, start, ctrls)
                _add(interleaved, n, t)
                _add(totals[key]["raw"], n, t)
                _add(sequential, *raw_replay(env, start, ctrls))
            else:
                _add(totals[key]["raw"], *raw_replay_batch(env, start, ctrls, key[1]))
    rates = {f"{e}_{k}": {part: v[0] / v[1] for part, v in parts.items()} for (e, k), parts in totals.items()}
    rates["raw_sequential"] = sequential[0] / sequential[1]
    rates["raw_interleaved"] = interleaved[0] / interleaved[1]
    return rates


def render_rate(backend: str, count: int = 20) -> float | None:
    """Scene+wrist pairs/s at 224×224 with ``MUJOCO_GL=backend``, in a child process; None if it does not start."""
    code = ("import time; from kintsugi_sim.task.env import make_env; e = make_env(1, seed=0, render_size=224); "
            f"e.render(); t = time.perf_counter(); [e.render() for _ in range({count})]; "
            f"print({count} / (time.perf_counter() - t))")
    env = {**os.environ, "MUJOCO_GL": backend}
    if backend == "osmesa":
        env["PYOPENGL_PLATFORM"] = "osmesa"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        print(f"  {backend}: did not start ({proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else '?'})")
        return None
    return float(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, nargs="+", default=[4, 32])
    parser.add_argument("--rounds", type=int, default=1, help="Reset batches per engine and slot count.")
    parser.add_argument("--render", action="store_true")
    args = parser.parse_args()

    load_start = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load_start[0]:.2f} at the start (the project's 2-core "
          f"machine is shared with a training job that keeps about one core busy; thread gains need a free core)")
    base = make_env(1, seed=0).base_model
    print(f"model: timestep {base.opt.timestep} s x {SUBSTEPS} substeps, nv={base.nv}")
    figures: dict = {"load_average_start": load_start[0]}
    for num_envs in args.envs:
        rates = measure_step_rates(num_envs, args.rounds)
        print(f"\n{num_envs} slots: raw mj_step replay slot after slot {rates['raw_sequential']:,.0f}, interleaved "
              f"{rates['raw_interleaved']:,.0f} physics steps/s")
        for engine, nthread in ENGINES:
            r = rates[f"{engine}_{nthread}"]
            baseline = "raw mj_step interleaved" if engine == "loop" else f"raw Batch.step, {nthread} thread(s)"
            print(f"  env.step {engine:5s} {nthread} thread(s): {r['closed']:,.0f} physics steps/s "
                  f"({r['closed'] / SUBSTEPS:,.0f} control steps/s); {baseline} {r['raw']:,.0f}; "
                  f"ratio {r['closed'] / r['raw']:.3f} (goal >= {0.9 if num_envs >= 32 else 0.8}); "
                  f"vs raw mj_step interleaved {r['closed'] / rates['raw_interleaved']:.3f}")
        one, two = rates["batch_1"], rates["batch_2"]
        print(f"  1 -> 2 threads: env.step x{two['closed'] / one['closed']:.2f}, raw Batch.step "
              f"x{two['raw'] / one['raw']:.2f}; batch 1 thread / loop env.step "
              f"x{one['closed'] / rates['loop_1']['closed']:.2f}")
        figures[f"slots_{num_envs}"] = {
            **{f"{k}_physics_steps_per_s": v for k, v in rates.items() if not isinstance(v, dict)},
            **{f"{k}_{part}_physics_steps_per_s": v for k, d in rates.items() if isinstance(d, dict)
               for part, v in d.items()},
            **{f"ratio_env_step_over_raw_{k}": d["closed"] / d["raw"] for k, d in rates.items() if isinstance(d, dict)},
            "gain_2_threads_env_step": two["closed"] / one["closed"], "gain_2_threads_raw": two["raw"] / one["raw"],
        }

    env = make_env(32, seed=0)
    env.reset(seeds=np.arange(32))
    n = 300
    t0 = time.perf_counter()
    for i in range(n):
        snap = env.snapshot(i % 32)
        env.restore((i + 1) % 32, snap)
    per = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        Snapshot.from_bytes(snap.to_bytes())
    ser = (time.perf_counter() - t0) / n
    print(f"\nsnapshot + verified restore: {per * 1e6:,.0f} us/call; to_bytes + from_bytes: {ser * 1e6:,.0f} us, "
          f"{len(snap.to_bytes())} bytes")
    figures.update(snapshot_restore_us_per_call=per * 1e6, to_from_bytes_us=ser * 1e6,
                   snapshot_bytes=len(snap.to_bytes()))
    if args.render:
        print("\nrender scene+wrist 224x224 (one process per backend):")
        for backend in ("egl", "osmesa"):
            fps = render_rate(backend)
            if fps is not None:
                print(f"  {backend}: {fps:.1f} synchronized pairs/s ({2 * fps:.1f} frames/s)")
            figures[f"render_pairs_per_s_224_{backend}"] = fps
    load_end = os.getloadavg()
    print(f"\nload average {load_end[0]:.2f} at the end")
    figures["load_average_end"] = load_end[0]
    write_results("bench_sim", figures, settings=vars(args))


if __name__ == "__main__":
    main()
