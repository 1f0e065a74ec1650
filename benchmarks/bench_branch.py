"""Benchmark of restore-and-branch: throughput vs raw physics, and trials used by the ladder rules.

Everything is measured in one run on this machine and printed as ratios:

1. raw ``mujoco.mj_step`` rate of the task model (one core), in physics steps/s, from a mid-episode state,
   and the raw rate of whole scripted-expert episodes (32 slots) replayed open loop on the same model —
   the physics limit a campaign is held against is that rate × the cores used;
2. branching throughput, all in one run on the same states and seeds: a local pool of 1 and of 2 worker
   processes (loop engine), and one in-process worker whose env steps on MuJoCo's batch executor with 1 and
   with 2 threads (``SerialExecutor(physics_threads=k)``); trials/s, policy steps/s, policy steps ×
   substeps as a fraction of the whole-episode raw rate × workers (or threads), the 1 → 2 gains, and the
   paper's rate beside ours; the four tables must be identical;
3. total trials used by the batch ladder (paper), the per-slot ladder and the anytime-valid
   (beta-binomial) ladder on the same states and seeds, and how often their final below / above decisions
   agree; then the frontier-directed rule (``kintsugi_stats.ladder_replay``) scored on the batch
   ladder's trials, with its launches and estimated wall time beside the paper's 2 825 launches in
   17 779 s.  Trials are pure functions of (state, trial_index seed), so every rule is walked on one shared
   pool of outcomes: a trial any rule needs is simulated once (through the engine's work units) and
   reused by the other rules — exactly the rows each rule's own campaign would produce;
4. with ``--campaign-records``: the measured wall time, trials/s and policy steps/s of shipped campaigns,
   from their ``branch_campaigns`` records (written by ``kintsugi sim branch`` as the campaign ran, with
   its worker count), beside the paper's 2 825 launches in 17 779 s.  No simulation; ``--records-only``
   prints just these rows;
5. with ``--frontier-subset``: a frontier-rule campaign that really ran on the simulator
   (``data/branch_outcomes_frontier_subset.parquet``) against the shipped batch table on the same states —
   trials whose outcome differs from the batch table's same (state, trial index) row, trials and policy
   steps × batch, launches, rounds, wall time, and decision / frontier agreement.  No simulation:
   ``--frontier-subset-only`` prints just these rows in seconds.

The machine's load average is printed with the throughput rows: on the project's 2-core machine shared
with a training job that keeps about one core busy, neither 2 processes nor 2 threads have a free core.
With ``--cli-episodes N`` the first N failed episodes are also branched by ``kintsugi sim branch`` as a
whole process (start-up, imports and table writing included; outputs in a temporary folder), once with
``--executor local --workers 2`` and once with ``--executor serial --physics-threads 2``.

Usage::

    python benchmarks/bench_branch.py --data data [--table data/branch_outcomes.parquet]
        [--throughput-states 48] [--ladder-episodes 0 (= all)] [--skip-ladder] [--cli-episodes 12]
    python benchmarks/bench_branch.py --data data --frontier-subset data/branch_outcomes_frontier_subset.parquet \
        --frontier-subset-only
    python benchmarks/bench_branch.py --campaign-records data/branch_campaigns_corpus.parquet \
        data/branch_campaigns_heldout.parquet --records-only
"""

from __future__ import annotations

import argparse
import functools
import time

import numpy as np
import pandas as pd

from _results import write_results


def raw_physics_rate(seconds: float = 2.0) -> tuple[float, int]:
    """Raw ``mj_step`` physics steps/s of the task model on one core, from a mid-episode state."""
    import mujoco

    from kintsugi_sim.task.env import make_env

    env = make_env(1, seed=0)
    env.reset(seeds=[123])
    model, data = env.models[0], env.datas[0]
    substeps = int(env.substeps)
    mujoco.mj_step(model, data, nstep=200)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        mujoco.mj_step(model, data, nstep=1000)
        steps += 1000
    return steps / (time.perf_counter() - start), substeps


def episode_raw_rate(num_envs: int = 32, rounds: int = 1) -> float:
    """Raw ``mj_step`` physics steps/s of whole scripted-expert episodes replayed open loop, slot after slot."""
    from bench_sim import closed_loop_batch, raw_replay

    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.task.env import make_env

    env = make_env(num_envs, seed=0)
    expert = ScriptedExpert(num_envs, noise_std=0.1)
    steps, seconds = 0, 0.0
    for batch in range(rounds):
        _, _, start, ctrls = closed_loop_batch(env, expert, batch)
        n, t = raw_replay(env, start, ctrls)
        steps, seconds = steps + n, seconds + t
    return steps / seconds


def throughput(states: pd.DataFrame, workers: int, expert, num_envs: int, physics_threads: int = 0) -> dict:
    """Branching rate of one executor: a pool of ``workers`` processes, or with ``physics_threads`` > 0 one
    in-process worker whose env steps on the batch engine with that many threads."""
    from kintsugi_sim.campaign import measure_recoverability
    from kintsugi_sim.campaign_config import CampaignConfig
    from kintsugi_sim.executors import LocalPoolExecutor, SerialExecutor

    warm = CampaignConfig(budgets=(1,), tau=0.2, num_envs=num_envs, unit_trials=1, campaign_seed=999,
                          expert="external")
    timed = CampaignConfig(budgets=(5,), tau=0.2, num_envs=num_envs, unit_trials=2 * num_envs, campaign_seed=1,
                           expert="external")
    executor = SerialExecutor(physics_threads) if physics_threads else LocalPoolExecutor(workers)
    with executor as pool:
        # Warm every worker (process start, imports, model compile) outside the timed region: one
        # short unit per worker, submitted together so each idle worker takes one.
        measure_recoverability(states.iloc[-4 * workers:], warm, expert, executor=pool, progress=False)
        start = time.perf_counter()
        result = measure_recoverability(states, timed, expert, executor=pool, progress=False)
        wall = time.perf_counter() - start
    label = f"{physics_threads} thread(s), 1 process" if physics_threads else f"{workers} process(es)"
    return {"label": label, "workers": workers, "threads": physics_threads, "cores": max(workers, physics_threads),
            "trials": result.stats.trials, "policy_steps": result.stats.policy_steps,
            "wall_s": wall, "trials_per_s": result.stats.trials / wall,
            "policy_steps_per_s": result.stats.policy_steps / wall, "outcomes": result.outcomes}


#: The paper's branching rate as the issue states it (Isaac Lab on a GPU; 2 825 launches in 17 779 s).
PAPER_POLICY_STEPS_PER_S_AT_MOST = 1250.0


def cli_branch_rates(data: str, episodes: list[str], args) -> dict:
    """``kintsugi sim branch`` on ``episodes`` as a whole process (outputs in a temporary folder), two executors."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    out = {}
    runs = {"2 processes": ["--executor", "local", "--workers", "2"],
            "2 threads, 1 process": ["--executor", "serial", "--physics-threads", "2"]}
    for label, options in runs.items():
        with tempfile.TemporaryDirectory(prefix="bench-branch-") as tmp:
            table = Path(tmp) / "branch_outcomes.parquet"
            command = [sys.executable, "-m", "kintsugi_sim.cli", "sim", "branch", "--data", data, "--out", str(table),
                       "--budgets", "5", "--tau", str(args.tau), "--seed", str(args.seed), "--noise-std",
                       str(args.noise_std), "--noise-correlation", str(args.noise_correlation), "--envs",
                       str(args.num_envs), "--episodes", ",".join(episodes), *options]
            start = time.perf_counter()
            proc = subprocess.run(command, capture_output=True, text=True)
            wall = time.perf_counter() - start
            if proc.returncode != 0:
                raise SystemExit(f"kintsugi sim branch ({label}) failed:\n{proc.stderr[-2000:]}")
            frame = pd.read_parquet(table)
        out[label] = {"trials": len(frame), "policy_steps": int(frame["policy_steps"].sum()), "wall_s": wall,
                      "policy_steps_per_s": int(frame["policy_steps"].sum()) / wall, "outcomes": frame}
    return out


def _status(successes: np.ndarray, trials: np.ndarray, rule: str, tau: float) -> np.ndarray:
    from kintsugi_stats.intervals import threshold_status

    return np.asarray(threshold_status(successes, trials, tau,
                                       method="beta_binomial" if rule == "anytime" else "wilson"))


def walk_ladders(states, pool_rows, rules, budgets, tau, expert, executor, campaign_seed, num_envs):
    """Walk each rule's ladder on one shared pool of trial outcomes, simulating missing trials."""
    from kintsugi_sim.branching import BranchWorkerFactory
    from kintsugi_sim.campaign import default_env_factory, expand_plan, make_units, state_counts
    from kintsugi_stats.ladder import plan_next_stage

    factory = BranchWorkerFactory(default_env_factory, expert, num_envs=num_envs)
    meta = states.set_index("state_id")
    payloads = meta["snapshot_bytes"].to_dict()
    pool = pool_rows[["state_id", "trial_index", "success", "policy_steps"]].copy()
    simulated = 0
    summary = {}
    for rule, ladder in rules:
        used = pd.DataFrame(columns=["state_id", "trial_index"])
        for stage in range(1, len(ladder) + 1):
            rows = used.merge(pool, on=["state_id", "trial_index"])
            plan = plan_next_stage(state_counts(states, rows.assign(ladder_stage=1)), budgets=ladder, tau=tau,
                                   rule=rule)
            plan = plan[plan["new_trials"] > 0]
            if plan.empty:
                break
            want = expand_plan(plan, campaign_seed, stage)
            known = want.merge(pool[["state_id", "trial_index"]], on=["state_id", "trial_index"], how="left",
                               indicator=True)
            missing = want[(known["_merge"] == "left_only").to_numpy()]
            if len(missing):
                units = make_units(missing, meta, payloads, 2 * num_envs)
                frames = [frame for _, (frame, _) in executor.imap_unordered(factory, units)]
                new = pd.concat(frames, ignore_index=True)[["state_id", "trial_index", "success", "policy_steps"]]
                pool = pd.concat([pool, new], ignore_index=True)
                simulated += len(new)
            used = pd.concat([used, want[["state_id", "trial_index"]]], ignore_index=True)
        rows = used.merge(pool, on=["state_id", "trial_index"])
        agg = rows.groupby("state_id").agg(x=("success", "sum"), n=("success", "size"),
                                           steps=("policy_steps", "sum")).reindex(meta.index)
        status = _status(agg["x"].to_numpy(), agg["n"].to_numpy(), rule, tau)
        summary[(rule, ladder)] = {"trials": int(agg["n"].sum()), "policy_steps": int(agg["steps"].sum()),
                                   "status": pd.Series(status, index=meta.index), "rows": rows}
    return summary, simulated


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default="data")
    parser.add_argument("--table", default=None, help="An existing branch outcome table to reuse as trial pool.")
    parser.add_argument("--throughput-states", type=int, default=96)
    parser.add_argument("--skip-ladder", action="store_true", help="Only the throughput part.")
    parser.add_argument("--ladder-episodes", type=int, default=0, help="Failed episodes for the ladder part (0 = all).")
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--noise-std", type=float, default=0.3)
    parser.add_argument("--noise-correlation", type=float, default=0.8,
                        help="AR(1) coefficient of the continuation noise (the shipped campaign: 0.8).")
    parser.add_argument("--tau", type=float, default=0.2)
    parser.add_argument("--seed", type=int, default=0, help="Campaign seed (0 = the shipped campaign).")
    parser.add_argument("--frontier-subset", default=None,
                        help="Outcome table of a frontier-rule campaign run on a subset of the shipped states.")
    parser.add_argument("--frontier-subset-only", action="store_true",
                        help="Only print the --frontier-subset comparison (no simulation).")
    parser.add_argument("--campaign-records", nargs="+", default=None,
                        help="branch_campaigns tables of shipped campaigns: print their measured rates.")
    parser.add_argument("--records-only", action="store_true", help="Only print the --campaign-records rows.")
    parser.add_argument("--cli-episodes", type=int, default=0,
                        help="Also time `kintsugi sim branch` as a whole process on this many failed episodes.")
    args = parser.parse_args()

    if args.campaign_records:
        records = campaign_record_figures(args.campaign_records)
        if args.records_only:
            write_results("bench_branch_campaign_records", records, settings=vars(args))
            return

    if args.frontier_subset:
        subset = frontier_subset_figures(args.frontier_subset, args.table or f"{args.data}/branch_outcomes.parquet",
                                         args.tau)
        if args.frontier_subset_only:
            write_results("bench_branch_frontier_subset", subset, settings=vars(args))
            return

    from kintsugi_sim.campaign import branch_states
    from kintsugi_sim.executors import LocalPoolExecutor
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_stats.tables import read_table

    expert = functools.partial(ScriptedExpert, noise_std=args.noise_std, noise_correlation=args.noise_correlation)
    states = branch_states(read_table(f"{args.data}/snapshots.parquet", "snapshots"),
                           read_table(f"{args.data}/source_episodes.parquet", "episodes"))
    states = states[states["eligible"]].reset_index(drop=True)

    import os

    load_start = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} CPUs, load average {load_start:.2f} at the start (the project's 2-core "
          f"machine is shared with a training job that keeps about one core busy)")
    raw, substeps = raw_physics_rate()
    print(f"raw mj_step: {raw:,.0f} physics steps/s on one core = {raw / substeps:,.0f} control steps/s "
          f"({substeps} substeps per control step)")
    episode_raw = episode_raw_rate()
    print(f"raw mj_step of whole scripted-expert episodes (32 slots, open-loop replay, slot after slot): "
          f"{episode_raw:,.0f} physics steps/s on one core; the physics limit of k cores is k x this")

    sample = states.iloc[np.linspace(0, len(states) - 1, args.throughput_states).astype(int)]
    runs = [throughput(sample, 1, expert, args.num_envs), throughput(sample, 2, expert, args.num_envs),
            throughput(sample, 1, expert, args.num_envs, physics_threads=1),
            throughput(sample, 1, expert, args.num_envs, physics_threads=2)]
    reference = runs[0]["outcomes"]
    for r in runs:
        pd.testing.assert_frame_equal(r.pop("outcomes"), reference)  # identical tables
    one, two, thread_one, thread_two = runs
    for r in runs:
        frac = r["policy_steps_per_s"] * substeps / (episode_raw * r["cores"])
        print(f"{r['label']}: {r['trials']} trials in {r['wall_s']:.1f} s = {r['trials_per_s']:.1f} trials/s, "
              f"{r['policy_steps_per_s']:,.0f} policy steps/s; share of {r['cores']} x the whole-episode raw rate: "
              f"{frac:.2f}")
    print(f"1 -> 2 processes: x{two['trials_per_s'] / one['trials_per_s']:.2f}; 1 -> 2 threads: "
          f"x{thread_two['trials_per_s'] / thread_one['trials_per_s']:.2f}; 2 threads / 2 processes: "
          f"x{thread_two['trials_per_s'] / two['trials_per_s']:.2f}; tables identical: yes")
    best = max(r["policy_steps_per_s"] for r in runs)
    print(f"paper (Isaac Lab on a GPU): <= {PAPER_POLICY_STEPS_PER_S_AT_MOST:,.0f} policy steps/s; ours at best "
          f"{best:,.0f} (x{best / PAPER_POLICY_STEPS_PER_S_AT_MOST:.2f}); load average now {os.getloadavg()[0]:.2f}")

    figures = {"raw_physics_steps_per_s": raw, "episode_raw_physics_steps_per_s": episode_raw,
               "tables_identical_processes_and_threads": True, "load_average_start": load_start,
               "ratio_2_workers_over_1": two["trials_per_s"] / one["trials_per_s"],
               "ratio_2_threads_over_1": thread_two["trials_per_s"] / thread_one["trials_per_s"],
               "ratio_2_threads_over_2_workers": thread_two["trials_per_s"] / two["trials_per_s"],
               "paper_policy_steps_per_s_at_most": PAPER_POLICY_STEPS_PER_S_AT_MOST,
               **{f"{k}_{r['workers']}_worker": r[k] for r in (one, two)
                  for k in ("trials", "wall_s", "trials_per_s", "policy_steps_per_s")},
               **{f"{k}_{r['threads']}_thread": r[k] for r in (thread_one, thread_two)
                  for k in ("trials", "wall_s", "trials_per_s", "policy_steps_per_s")}}
    if args.cli_episodes:
        episodes = sorted(states["source_episode_id"].unique())[: args.cli_episodes]
        cli = cli_branch_rates(args.data, episodes, args)
        tables = [r.pop("outcomes") for r in cli.values()]
        pd.testing.assert_frame_equal(tables[0], tables[1])
        print(f"\nkintsugi sim branch as a whole process, {len(episodes)} failed episodes, budget 5 "
              f"(baseline: 2 x the whole-episode raw rate = {2 * episode_raw / substeps:,.0f} policy steps/s):")
        for label, r in cli.items():
            share = r["policy_steps_per_s"] * substeps / (2 * episode_raw)
            print(f"  {label}: {r['trials']} trials, {r['policy_steps']:,} policy steps in {r['wall_s']:.1f} s = "
                  f"{r['policy_steps_per_s']:,.0f} policy steps/s = {share:.2f} of the physics limit (goal >= 0.7)")
        figures["cli_branch"] = cli
    if args.frontier_subset:
        figures.update(subset)
    if args.campaign_records:
        figures.update(records)
    if args.skip_ladder:
        write_results("bench_branch", figures, settings=vars(args))
        return
    episodes = sorted(states["source_episode_id"].unique())
    if args.ladder_episodes:
        episodes = episodes[: args.ladder_episodes]
    ladder_states = states[states["source_episode_id"].isin(episodes)].reset_index(drop=True)
    pool_rows = (pd.read_parquet(args.table) if args.table else
                 pd.DataFrame(columns=["state_id", "trial_index", "success", "policy_steps"]))
    if args.table:  # reusing trials of another expert would mix two different p_rec
        expert_id = expert(1).expert_id
        other = sorted(set(pool_rows["expert_id"]) - {expert_id})
        if other:
            raise SystemExit(f"{args.table} holds trials of expert_id {other}, not of {expert_id!r}: "
                             "pass the campaign's --noise-std / --noise-correlation")
    rules = [("batch", (5, 15, 30)), ("per_slot", (5, 15, 30)), ("anytime", (5, 15, 30)),
             ("anytime", (5, 10, 15, 20, 25, 30))]
    start = time.perf_counter()
    with LocalPoolExecutor(2) as pool:
        summary, simulated = walk_ladders(ladder_states, pool_rows, rules, (5, 15, 30), args.tau, expert, pool,
                                          args.seed, args.num_envs)
    print(f"\nladder rules on {len(ladder_states)} states of {len(episodes)} failed episodes "
          f"(tau={args.tau}; {simulated} trials simulated here in {time.perf_counter() - start:.0f} s, "
          f"{len(pool_rows)} reused from {args.table})")
    base = summary[("batch", (5, 15, 30))]
    for (rule, ladder), s in summary.items():
        counts = s["status"].value_counts().to_dict()
        agree = (s["status"] == base["status"]).mean()
        decided = (s["status"] != "unresolved") & (base["status"] != "unresolved")
        conflict = int(((s["status"] != base["status"]) & decided).sum())
        print(f"  {rule:9s} {'/'.join(map(str, ladder)):17s} trials {s['trials']:6d} "
              f"(x{s['trials'] / base['trials']:.2f} of batch), policy steps {s['policy_steps']:8d} "
              f"(x{s['policy_steps'] / base['policy_steps']:.2f}); status {counts}; same status as batch "
              f"{agree:.3f}; opposite below/above {conflict}")
        figures[f"ladder_{rule}_{'-'.join(map(str, ladder))}"] = {
            "trials": s["trials"], "policy_steps": s["policy_steps"],
            "trials_ratio_to_batch": s["trials"] / base["trials"], "status_counts": counts,
            "same_status_as_batch": agree, "opposite_below_above": conflict}
    figures.update(frontier_rule_figures(ladder_states, base, args.tau, two["policy_steps_per_s"]))
    write_results("bench_branch", figures, settings=vars(args))


def frontier_rule_figures(ladder_states, base, tau, policy_steps_per_s) -> dict:
    """The frontier-directed rule scored on the batch ladder's own trials (no simulation), beside the paper."""
    from kintsugi_stats.ladder_replay import compare_with_full_ladder, replay_ladder
    from kintsugi_stats.paper import HISTORICAL_CAMPAIGN

    rows = base["rows"].merge(ladder_states[["state_id", "reset_id", "slot", "checkpoint_index"]], on="state_id")
    rows["ladder_stage"] = 1 + np.searchsorted([5, 15], rows["trial_index"].to_numpy(), side="right")
    paper = HISTORICAL_CAMPAIGN
    print(f"\nfrontier-directed rule replayed on the batch ladder's trials (same seeds, no new simulation); "
          f"paper: {paper['launches']:,} launches in {paper['branching_seconds']:,} s "
          f"({paper['branching_seconds'] / paper['launches']:.1f} s per launch, Isaac Lab on a GPU)")
    out = {}
    for lookahead in (1, 2, 4):
        r = compare_with_full_ladder(replay_ladder(rows, "frontier", (5, 15, 30), tau, lookahead=lookahead), rows, tau)
        wall = r["policy_steps"] / policy_steps_per_s
        print(f"  frontier  lookahead {lookahead}: trials {r['trials']:6d} (x{r['trial_ratio']:.2f} of batch), "
              f"policy steps x{r['policy_steps'] / r['full_policy_steps']:.2f}, launches {r['launches']} "
              f"(batch {r['full_launches']}), rounds {r['rounds']}, est. {wall:.0f} s on 2 workers "
              f"(batch {r['full_policy_steps'] / policy_steps_per_s:.0f} s); frontiers agree "
              f"{r['frontiers_agree']}/{r['episodes']}, below/not-below decisions agree "
              f"{r['decisions_agree']}/{r['decided_states']}")
        out[f"ladder_frontier_lookahead_{lookahead}"] = {**r, "estimated_wall_s_2_workers": wall}
    return out


def campaign_record_figures(paths) -> dict:
    """Measured rates of shipped campaigns from their ``branch_campaigns`` records, beside the paper's.

    One row per record file: states, trials, policy steps, ladder launches, wall time (summed over the
    ladder stages and resumptions), workers, trials/s and policy steps/s; the paper's figure is launches
    per second (2 825 batch launches in 17 779 s on its GPU cluster), so the ratio of launches/s is shown too.
    """
    from kintsugi_stats.paper import HISTORICAL_CAMPAIGN
    from kintsugi_stats.tables import read_table

    paper_rate = HISTORICAL_CAMPAIGN["launches"] / HISTORICAL_CAMPAIGN["branching_seconds"]
    print(f"\nshipped campaigns (measured while they ran; paper: {HISTORICAL_CAMPAIGN['launches']} launches in "
          f"{HISTORICAL_CAMPAIGN['branching_seconds']} s = {paper_rate:.3f} launches/s):")
    figures = {}
    for path in paths:
        record = read_table(path, "branch_campaigns")
        wall = float(record["wall_time_s"].sum())
        row = {"states": int(record.loc[record["ladder_stage"] == record["ladder_stage"].min(), "states"].sum()),
               "trials": int(record["trials"].sum()), "policy_steps": int(record["policy_steps"].sum()),
               "launches": int(record["batch_launches"].sum()), "wall_time_s": wall,
               "workers": sorted(int(w) for w in set(record["workers"])),
               "clock": sorted(set(record["clock"])), "rule": sorted(set(record["rule"]))}
        row.update(trials_per_s=row["trials"] / wall, policy_steps_per_s=row["policy_steps"] / wall,
                   launches_per_s=row["launches"] / wall)
        print(f"  {path}: {row['states']} states, {row['trials']} trials, {row['policy_steps']:,} policy steps, "
              f"{row['launches']} launches in {wall:.0f} s on {row['workers']} worker(s) "
              f"({', '.join(row['rule'])}, clock {', '.join(row['clock'])}) = {row['trials_per_s']:.1f} trials/s, "
              f"{row['policy_steps_per_s']:,.0f} policy steps/s, {row['launches_per_s']:.3f} launches/s "
              f"(x{row['launches_per_s'] / paper_rate:.2f} the paper's)")
        figures[str(path)] = row
    return {"campaign_records": figures}


def frontier_subset_figures(subset_path: str, batch_path: str, tau: float) -> dict:
    """A frontier-rule campaign run on the simulator, scored against the batch table on the same states.

    Reads ``subset_path`` (branch outcomes of ``kintsugi sim branch --rule frontier --episodes ...``) and
    its campaign record (``branch_campaigns_<suffix>.parquet`` beside it, when present) and the shipped
    batch-ladder table ``batch_path``; prints one block and returns its figures.
    """
    from pathlib import Path

    from kintsugi_stats.ladder_replay import compare_trials, compare_with_full_ladder, ladder_run_from_outcomes
    from kintsugi_stats.tables import read_table

    measured = read_table(subset_path, "branch_outcomes")
    batch = read_table(batch_path, "branch_outcomes")
    expert = sorted(set(measured["expert_id"]))
    if sorted(set(batch["expert_id"])) != expert:
        raise SystemExit(f"{subset_path} has expert_id {expert}, {batch_path} {sorted(set(batch['expert_id']))}: "
                         "the two tables are not the same campaign settings")
    episodes = sorted(measured["source_episode_id"].unique())
    same_states = batch[batch["source_episode_id"].isin(episodes)]
    states = same_states.drop_duplicates("state_id")
    record_path = Path(subset_path).with_name(Path(subset_path).name.replace("branch_outcomes", "branch_campaigns"))
    wall = workers = None
    if record_path.exists() and record_path != Path(subset_path):
        record = read_table(record_path, "branch_campaigns")
        if set(record["rule"]) != {"frontier"} or set(record["tau"]) != {tau}:
            raise SystemExit(f"{record_path} records rule {sorted(set(record['rule']))} at tau "
                             f"{sorted(set(record['tau']))}, not the frontier rule at tau {tau}")
        wall, workers = float(record["wall_time_s"].sum()), sorted(set(record["workers"]))
    trials = compare_trials(measured, batch)
    run = ladder_run_from_outcomes(measured, states, "frontier", (5, 15, 30), tau)
    r = compare_with_full_ladder(run, same_states, tau)
    print(f"\nfrontier rule run on the simulator ({subset_path}; {len(episodes)} failed episodes, "
          f"{len(states)} states) against the batch table on the same states (tau={tau}):")
    print(f"  trials measured {trials.measured}: {trials.found} found in the batch table, {trials.missing} not; "
          f"differing from the batch table's row: {trials.mismatches}")
    print(f"  trials {r['trials']} vs batch {r['full_trials']} (x{r['trial_ratio']:.2f}), policy steps "
          f"{r['policy_steps']} vs {r['full_policy_steps']} (x{r['policy_steps'] / r['full_policy_steps']:.2f}), "
          f"launches {r['launches']} vs {r['full_launches']}, rounds {r['rounds']} vs 3"
          + (f", wall {wall:.1f} s on {workers} worker(s)" if wall is not None else ""))
    print(f"  below / not-below decisions agree {r['decisions_agree']}/{r['decided_states']} decided states "
          f"({len(states) - r['decided_states']} left not_needed); frontiers agree "
          f"{r['frontiers_agree']}/{r['episodes']}")
    return {"frontier_subset": {**r, "trials_found_in_batch": trials.found, "trials_missing_in_batch": trials.missing,
                                "trial_mismatches": trials.mismatches, "wall_time_s": wall, "workers": workers,
                                "source_episode_ids": episodes}}


if __name__ == "__main__":
    main()
