#!/usr/bin/env bash
# One arm of the batch-scale A/B (docs/learning.md, "Batch scale"): resume FROM (a model
# directory, default models/key2-recipe) under TRAIN_CONFIG until SAMPLES more samples are
# spent (rounded up to whole iterations of the config's envs x steps), on the simulator config
# the model trained with (or SIM); then evaluate the last checkpoint at the paper's randomization
# (configs/flat-tracking-2ms.toml: native engine, latency on the sensors only, as the robot
# agent runs) and summarize it. Re-running it resumes where the arm stopped.
#
#   [SEED=N] [FROM=models/NAME] [SIM=SIM_CONFIG] [NICE=19] tools/batch_arm.sh NAME TRAIN_CONFIG SAMPLES
#
# Writes runs/NAME/{checkpoints,metrics.jsonl,eval.json,eval-summary.txt,metrics-summary.txt}.
set -euo pipefail
name=$1 train=$2 samples=$3
keyest=${KEYEST:-target/release/keyest}
from=${FROM:-models/key2-recipe}
nice=${NICE:-19}
sim=${SIM:-$from/sim.toml}
run=runs/$name
start=$(sed 's/^iter-0*//' "$from/checkpoint/latest")
# envs x steps of the config, following its `extends` chain.
read -r envs steps < <(python3 tools/keyest_config.py "$train" ppo.num_envs ppo.steps_per_env | paste -sd' ')
per_iteration=$((envs * steps))
iterations=$(( (samples + per_iteration - 1) / per_iteration ))
end=$((start + iterations))
echo "$name: $per_iteration samples an iteration, iterations $start -> $end"
if [ ! -d "$run/checkpoints" ]; then
  mkdir -p "$run"
  cp -r "$from/checkpoint" "$run/checkpoints"
  tools/restore_optimizer.sh "$from" "$run/checkpoints"
fi
RAYON_NUM_THREADS=1 nice -n "$nice" "$keyest" train --train-config "$train" \
  --sim-config "$sim" --run "$name" --resume --iterations "$end" ${SEED:+--seed "$SEED"}
last=$(cat "$run/checkpoints/latest")
[ "$last" = "$(printf 'iter-%06d' "$end")" ] || { echo "$name stopped at $last, before $end"; exit 0; }
RAYON_NUM_THREADS=1 nice -n "$nice" "$keyest" eval --weights "$run/checkpoints/$last/policy.safetensors" \
  --sim-config configs/flat-tracking-2ms.toml --randomization-scale 1.0 \
  --tracking-commands 256 --traversal-trials 1 --template-trials 1 --out "$run/eval.json"
python3 tools/eval_summary.py "$run/eval.json" | tee "$run/eval-summary.txt"
python3 tools/metrics_summary.py --last 50 "$run/metrics.jsonl" | tee "$run/metrics-summary.txt"
