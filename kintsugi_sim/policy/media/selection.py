"""Which rollouts get a clip: fixed rules on the shipped tables, one function per report page.

No choice by hand: each ``_page*`` function's docstring states its rule, and
``tests/test_report_media.py`` checks that the shipped manifest records exactly the clips these rules pick.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kintsugi_sim.policy.media.spec import ClipSpec, ImageSpec
from kintsugi_stats.condition_ids import parse_protocol_g_condition_id
from kintsugi_stats.curves import curve_table, summarize_curves
from kintsugi_stats.frozen_set import BINS, read_frozen_set
from kintsugi_stats.layout import DataLayout, run_id
from kintsugi_stats.protocol import TAU
from kintsugi_stats.tables import read_table

__all__ = ["A_RUNS", "select_clips"]

#: Paths relative to the data folder: a spec records them so (``kintsugi_sim.policy.media.spec``).
_REL = DataLayout(Path())


def _page02(data: Path) -> list[ClipSpec]:
    """A failed V0 s42 source episode of the historical corpus and three continuations around its frontier.

    Episode: the first (in the corpus's order) historical failed episode of V0 s42 with a localized terminal
    frontier at τ whose frontier step equals the median frontier step of all localized corpus curves, and
    whose last checkpoint before the frontier has 0 < p̂ < 1.  Continuations: from that checkpoint its
    first successful and its first failed trial (by trial index); from the frontier checkpoint its first trial.
    """
    table, branch, states = (str(_REL.source_corpus.episodes), str(_REL.branch_outcomes("corpus")),
                             str(_REL.source_corpus.snapshots))
    episodes = read_table(data / table, "episodes")
    outcomes = read_table(data / branch, "branch_outcomes")
    curves = curve_table(outcomes)
    summary = summarize_curves(curves, tau=TAU, episode_lengths=episodes)
    localized = summary[summary["frontier_status"] == "localized"].set_index("source_episode_id")
    median_step = float(np.median(localized["frontier_step"]))
    candidates = episodes[~episodes["success"].astype(bool) & episodes["historical"].astype(bool)
                          & episodes["episode_id"].str.startswith("v0-s42-")]
    for episode_id in candidates["episode_id"]:
        if episode_id not in localized.index or localized.loc[episode_id, "frontier_step"] != median_step:
            continue
        curve = curves[curves["source_episode_id"] == episode_id].set_index("checkpoint_index")
        f = int(localized.loc[episode_id, "frontier_index"])
        if 0 < curve.loc[f - 1, "p_hat"] < 1:
            break
    else:
        raise ValueError(f"{table}: no historical V0 s42 failure with a frontier at the median step {median_step}")
    before, at = curve.loc[f - 1], curve.loc[f]
    trials = outcomes[outcomes["state_id"] == before["state_id"]].sort_values("trial_index")
    first_success = int(trials.loc[trials["success"].astype(bool), "trial_index"].iloc[0])
    first_failure = int(trials.loc[~trials["success"].astype(bool), "trial_index"].iloc[0])
    first_at = int(outcomes.loc[outcomes["state_id"] == at["state_id"], "trial_index"].min())
    common = dict(page="02", table=branch, states=states, campaigns=str(_REL.branch_campaigns("corpus")),
                  kind="continuation")
    p_before = f"p̂ = {before['p_hat']:.2f}, {int(before['successes'])}/{int(before['trials'])}"
    return [
        ClipSpec(clip_id="p02-source-episode", page="02", kind="source_checkpoints", table=table,
                 start_id=episode_id, states=states, branch=branch, fps=5,
                 title=f"Failed source episode {episode_id} (V0 s42 under Protocol B's disturbance schedule, "
                       f"timeout at 250 steps): its {len(curve)} checkpoints, restored and shown at the episode's "
                       "speed, the banner giving each checkpoint's p̂",
                 images=(ImageSpec("p02-frontier-strip", "p02-frontier-strip.png", "frontier_strip",
                                   f"{episode_id}: checkpoints around the terminal frontier (tau = {TAU})"),)),
        ClipSpec(clip_id="p02-continuation-before-success", start_id=str(before["state_id"]), trial_index=first_success,
                 title=f"Continuation {first_success} from step {int(before['checkpoint_step'])}, the last "
                       f"checkpoint above τ ({p_before}): the scripted expert with AR(1) noise", **common),
        ClipSpec(clip_id="p02-continuation-before-failure", start_id=str(before["state_id"]), trial_index=first_failure,
                 title=f"Continuation {first_failure} from the same checkpoint (step {int(before['checkpoint_step'])}, "
                       f"{p_before}): another noise seed", **common),
        ClipSpec(clip_id="p02-continuation-frontier", start_id=str(at["state_id"]), trial_index=first_at,
                 title=f"Continuation {first_at} from the frontier checkpoint, step {int(at['checkpoint_step'])} "
                       f"(p̂ = {at['p_hat']:.2f}, {int(at['successes'])}/{int(at['trials'])})", **common),
    ]


def _page09(data: Path) -> list[ClipSpec]:
    """V0 s42 on the Protocol B clean nominal starts: the first success and the first attempt of each
    failure mode, in the evaluation's row order (modes by falling count)."""
    table = str(_REL.v0_eval(42, "clean"))
    rows = read_table(data / table, "eval_outcomes")
    failed = rows[~rows["success"].astype(bool)]
    counts = failed["failure_mode"].value_counts()
    modes = sorted(counts.index, key=lambda m: (-counts[m], m))
    picks = [("success", rows[rows["success"].astype(bool)].iloc[0])]
    picks += [(mode, failed[failed["failure_mode"] == mode].iloc[0]) for mode in modes]
    return [ClipSpec(clip_id=f"p09-v0-s42-clean-{mode.replace('_', '-')}", page="09", kind="policy_eval", table=table,
                     start_id=str(row["start_id"]), policy=str(_REL.v0_policy(42)), eval_seed=2026,
                     title=f"V0 s42, Protocol B clean, start {row['start_id']}"
                           + ("" if mode == "success" else f" ({counts[mode]} of {len(rows)} attempts end {mode})"))
            for mode, row in picks]


def _campaign(data: Path) -> dict:
    return json.loads(DataLayout(data).downstream.config.read_text())


def _page10(data: Path) -> list[ClipSpec]:
    """V0 s42 on Protocol G: one frozen state per condition, whatever its outcome: condition ``k`` of the
    frozen set's condition order shows its first state (the evaluation's row order) of difficulty bin
    ``k mod 3`` (hard, medium, easy, hard, …), so every bin appears."""
    table = str(_REL.downstream.eval_table(run_id("V0", "none", 0.0, 42), "G_recovery"))
    rows = read_table(data / table, "eval_outcomes")
    frozen, record = read_frozen_set(DataLayout(data).protocol_g.frozen_set)
    bin_of = frozen.set_index("state_id")["bin"]
    specs = []
    for k, condition_id in enumerate(record["condition_order"]):
        wanted = BINS[k % len(BINS)][0]
        row = rows[(rows["condition_id"] == condition_id) & (rows["start_id"].map(bin_of) == wanted)].iloc[0]
        state = frozen.set_index("state_id").loc[row["start_id"]]
        profile = parse_protocol_g_condition_id(condition_id).profile.replace("_", " ")
        specs.append(ClipSpec(
            clip_id=f"p10-v0-s42-{condition_id}", page="10", kind="policy_eval", table=table,
            start_id=str(row["start_id"]), policy=str(_REL.v0_policy(42)), states=str(_REL.protocol_g.frozen_set),
            eval_seed=int(_campaign(data)["eval_seed_g"]),
            title=f"{condition_id} ({profile}, {state['distractor_family']} distractors), {state['bin']} state"))
    return specs


A_RUNS = {"V0": (run_id("V0", "none", 0.0, 42), str(_REL.v0_policy(42))),
          **{v: (run_id(v, "difficulty", 1.0, 42), None) for v in ("V1", "V2", "V3", "V4")}}
"""Variant → (downstream run ID, policy folder; None: ``downstream/policies/<run>``) shown on page 11."""


def _page11(data: Path) -> list[ClipSpec]:
    """V0–V4 (seed 42, difficulty matching, budget 1) from one Protocol A state: the first frozen state (in
    the frozen set's order) whose first attempt ends differently under V2 and under V3."""
    frozen, _ = read_frozen_set(DataLayout(data).protocol_a.path)
    tables = {v: str(_REL.downstream.eval_table(run, "A_recovery")) for v, (run, _) in A_RUNS.items()}
    first = {v: read_table(data / t, "eval_outcomes").query("attempt_index == 0").set_index("start_id")["success"]
             for v, t in tables.items()}
    differ = [s for s in frozen.sort_values("selection_index")["state_id"] if first["V2"][s] != first["V3"][s]]
    if not differ:
        raise ValueError("no Protocol A state where V2 s42 and V3 s42 end differently")
    state = frozen.set_index("state_id").loc[differ[0]]
    specs = []
    for variant, (run, folder) in A_RUNS.items():
        label = "V0 (nominal demos only)" if variant == "V0" else f"{variant} (difficulty matching, budget 1)"
        specs.append(ClipSpec(
            clip_id=f"p11-{variant}-s42-A", page="11", kind="policy_eval", table=tables[variant],
            start_id=str(differ[0]), policy=folder or str(_REL.downstream.policy(run)),
            states=str(_REL.protocol_a.snapshots), eval_seed=int(_campaign(data)["eval_seed_a"]),
            compare_failure_mode=False,  # the A tables carry the earlier distance rule's labels
            title=f"{label} s42 from Protocol A state {differ[0][:12]}… ({state['bin']} bin, "
                  f"step {int(state['checkpoint_step'])} of {state['source_episode_id']})",
            images=(ImageSpec(f"frame-sheet-{variant}", f"frame_sheet_{variant}.png", "sheet",
                              f"{variant} s42 from Protocol A state {differ[0][:12]} ({state['bin']} bin): "
                              "scene | wrist at 8 moments"),)))
    return specs


def select_clips(data_dir: str | Path) -> list[ClipSpec]:
    """The clips of pages 02, 09, 10 and 11, chosen by the fixed rules of ``_page02`` … ``_page11``."""
    data = Path(data_dir)
    return [*_page02(data), *_page09(data), *_page10(data), *_page11(data)]
