#!/usr/bin/env bash
# One arm of the recipe A/Bs (docs/learning.md, "Recipe faults"): resume
# models/key2-flat-2ms (iteration 12657) under TRAIN_CONFIG and SIM_CONFIG for ITERATIONS
# iterations (1,000 = 3.07 M samples), then evaluate the last checkpoint at the paper's
# randomization on the evaluation simulator (configs/flat-tracking-2ms.toml: native engine,
# latency on the sensors only, as the robot agent runs) and summarize it.
#
#   [SEED=N] tools/recipe_arm.sh NAME TRAIN_CONFIG SIM_CONFIG [ITERATIONS]
#
# SEED (default: the train config's, 0) reseeds the environments and mini-batches of the
# resumed run: a replicate of an arm.
# Writes runs/NAME/{checkpoints,metrics.jsonl,eval.json,eval-summary.txt,metrics-summary.txt}.
set -euo pipefail
name=$1 train=$2 sim=$3 iterations=${4:-1000}
keyest=${KEYEST:-target/release/keyest}
start=12657
end=$((start + iterations))
run=runs/$name
if [ ! -d "$run/checkpoints" ]; then
  mkdir -p "$run"
  cp -r models/key2-flat-2ms/checkpoint "$run/checkpoints"
  tools/restore_optimizer.sh models/key2-flat-2ms "$run/checkpoints"
fi
RAYON_NUM_THREADS=1 "$keyest" train --train-config "$train" --sim-config "$sim" \
  --run "$name" --resume --iterations "$end" ${SEED:+--seed "$SEED"}
last=$(printf 'iter-%06d' "$end")
RAYON_NUM_THREADS=1 "$keyest" eval --weights "$run/checkpoints/$last/policy.safetensors" \
  --sim-config configs/flat-tracking-2ms.toml --randomization-scale 1.0 \
  --tracking-commands 256 --traversal-trials 1 --template-trials 1 --out "$run/eval.json"
python3 tools/eval_summary.py "$run/eval.json" | tee "$run/eval-summary.txt"
python3 tools/metrics_summary.py --last 200 "$run/metrics.jsonl" | tee "$run/metrics-summary.txt"
