#!/usr/bin/env bash
# V0 campaign, one resumable unit per step; rerun to continue (finished units are skipped, a killed training
# run resumes from its last checkpoint).  Usage: bash data/vla/v0_campaign.sh SEED [STEPS]
# Run from the repository root with MUJOCO_GL=egl HF_HUB_OFFLINE=1.
set -euo pipefail
seed=$1
steps=${2:-7000}
config='{"scene_size": 64, "wrist_size": 64, "scene_crop": [0.0833333, 0.1666667, 0.6666667, 0.6666667]}'
data=data/vla
if [ ! -f "$data/v0_s$seed/training_manifest.json" ] || ! grep -q "\"optimizer_steps\": $steps," "$data/v0_s$seed/training_manifest.json"; then
  kintsugi policy train --dataset "$data/demos_v0" --dataset "$data/demos_v0_part2" --out "$data/v0_s$seed" \
    --seed "$seed" --steps "$steps" --batch-size 32 --threads 1 --config "$config"
fi
if [ ! -f "$data/v0_s${seed}_eval_clean_nominal.parquet" ]; then
  kintsugi policy eval --checkpoint "$data/v0_s$seed" --out "$data/v0_s${seed}_eval_clean_nominal.parquet.tmp" \
    --episodes 64 --envs 16 --eval-seed 2026 --variant V0 --protocol B --track clean
  mv "$data/v0_s${seed}_eval_clean_nominal.parquet.tmp" "$data/v0_s${seed}_eval_clean_nominal.parquet"
fi
if [ ! -f "$data/v0_s${seed}_eval_disturbed_nominal.parquet" ]; then
  kintsugi policy eval --checkpoint "$data/v0_s$seed" --out "$data/v0_s${seed}_eval_disturbed_nominal.parquet.tmp" \
    --episodes 64 --envs 16 --eval-seed 2026 --variant V0 --protocol B --track disturbed
  mv "$data/v0_s${seed}_eval_disturbed_nominal.parquet.tmp" "$data/v0_s${seed}_eval_disturbed_nominal.parquet"
fi
