"""Agreement numbers of the second-expert (PPO s7) campaign against the scripted one: the final table, or the
store of a running campaign (run from the repository root; `--full` forces the full-ladder part on a partial
store). The lead wires these into report page 13 once the campaign is complete."""
import glob
import sys
import warnings
from pathlib import Path

import pandas as pd

from kintsugi_stats.curves import curve_table, structure_summary
from kintsugi_stats.expert_agreement import (
    episode_frontier_agreement,
    reselect_recovery_starts,
    starts_change_summary,
    state_agreement,
)
from kintsugi_stats.horizon import frontier_agreement_summary
from kintsugi_stats.resampling import Resampling
from kintsugi_stats.tables import read_table

pd.set_option("display.width", 250)
pd.set_option("display.max_columns", 30)
warnings.simplefilter("ignore")
final = Path("data/branch_outcomes_corpus_expert_s7.parquet")
if final.is_file():
    s7 = read_table(final, "branch_outcomes")
    source = "final table"
else:
    s7 = pd.concat([pd.read_parquet(p) for p in glob.glob(str(final) + ".store/part-*.parquet")], ignore_index=True)
    source = "store (running)"
ref = read_table("data/branch_outcomes_corpus.parquet", "branch_outcomes")
starts = pd.read_parquet("data/recovery/recovery_starts.parquet")
snaps = pd.read_parquet("data/source_corpus/snapshots.parquet", columns=["state_id", "episode_id", "checkpoint_index", "checkpoint_step"])
eps = read_table("data/source_corpus/source_episodes.parquet", "episodes")
print(f"{source}: {len(s7)} trials, {s7.state_id.nunique()} states, {s7.source_episode_id.nunique()} episodes; "
      f"per stage {s7.groupby('ladder_stage').size().to_dict()}; success {s7.success.mean():.3f}; expert {s7.expert_id.unique().tolist()}")


def first(t):
    return t[t.trial_index < 5]


# Stage 1 on both sides: the first 5 trials (same branch seeds) of every state s7 has.
a5, b5 = curve_table(first(ref)), curve_table(first(s7))
BOOTSTRAP = Resampling(n_resamples=2_000, rng=20260113)
r5 = state_agreement(a5, b5, names=("scripted", "s7"), resampling=BOOTSTRAP)
print("\nFIRST 5 TRIALS per state, both experts (episode bootstrap):")
print(r5.table.round(3).to_string(index=False))
both01 = ((b5.p_hat > 0) & (b5.p_hat < 1)).mean()
print(f"s7 states with 0<p̂<1 at 5 trials: {((b5.p_hat>0)&(b5.p_hat<1)).sum()} of {len(b5)}; scripted same states: {(a5.set_index('state_id').loc[b5.state_id].p_hat.between(0,1,inclusive='neither')).sum()}")
print(f"mean p̂ (5 trials): scripted {a5.set_index('state_id').loc[b5.state_id].p_hat.mean():.3f}, s7 {b5.p_hat.mean():.3f}")
counts = s7.groupby("state_id").size()
done_ladder = s7.ladder_stage.max() == 3 and source == "final table"
if done_ladder or "--full" in sys.argv:
    a, b = curve_table(ref), curve_table(s7)
    r = state_agreement(a, b, names=("scripted", "s7"), resampling=BOOTSTRAP)
    print("\nFULL LADDER (episode bootstrap):")
    print(r.table.round(3).to_string(index=False))
    print(r.labels.to_string(index=False))
    rs = state_agreement(a, b, names=("scripted", "s7"), resampling=BOOTSTRAP, unit="state")
    print("state bootstrap:")
    print(rs.table.round(3).to_string(index=False))
    f = episode_frontier_agreement(a, b, names=("scripted", "s7"))
    print("\nfrontier status s7:", f.frontier_status_s7.value_counts().to_dict(), " scripted:", f.frontier_status_scripted.value_counts().to_dict())
    print(frontier_agreement_summary(f).round(3).to_string(index=False))
    print("frontier shift (s7 - scripted), localized pairs:", f.frontier_shift_steps.describe().round(1).to_dict())
    print("below-stretch start shift:", f.below_start_shift_steps.describe().round(1).to_dict())
    print(pd.crosstab(f.frontier_status_scripted, f.frontier_status_s7))
    print("islands s7:", int(f.has_island_s7.sum()), "scripted:", int(f.has_island_scripted.sum()), "crossings mean s7", f.crossings_s7.mean(), "scripted", f.crossings_scripted.mean())
    print(structure_summary(b, taus=(0.2,), episode_lengths=eps).T)
    sel = reselect_recovery_starts(starts, b, snaps, eps)
    print("\nwindows:", sel.episodes.source_tag_b.value_counts().to_dict(), "same window", int(sel.episodes.same_window.sum()), "of", len(sel.episodes))
    print(starts_change_summary(sel, variants=["V1", "V2", "V3", "V4"]).round(3).to_string(index=False))
