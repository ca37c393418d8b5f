#!/usr/bin/env bash
# A line of training through the cluster (`keyest up`: the learner and WORKERS actor workers on
# loopback, so its figures are the cluster's own), resumed from a model directory or from where
# the line stopped, for MINUTES of wall time (the learner checkpoints before it stops); then
# `keyest eval` of the last checkpoint at the paper's randomization on 256 commands, from phase
# 0 and from random phases, and the summaries. Re-running it continues the line.
#
#   [FROM=models/NAME (default key2-any-start)] [WORKERS=2] [ENVS=1024] [LAG=N] [NICE=19] \
#     tools/cluster_line.sh NAME TRAIN_CONFIG SIM_CONFIG MINUTES
#
# An iteration is WORKERS × ENVS × the config's steps per env (a worker's chunk holds at most
# 65,536 samples: the paper's 196,608 is WORKERS=4 ENVS=1024). LAG is `--max-policy-lag`
# (0: on-policy; unset: the learner's default, 1).
#
# Writes runs/NAME/{checkpoints,metrics.jsonl,eval.json,eval-random-start-phase.json,*-summary.txt}.
set -euo pipefail
name=$1 train=$2 sim=$3 minutes=$4
keyest=${KEYEST:-target/release/keyest}
from=${FROM:-models/key2-any-start}
nice=${NICE:-19}
run=runs/$name
if [ ! -d "$run/checkpoints" ]; then
  mkdir -p "$run"
  cp -r "$from/checkpoint" "$run/checkpoints"
  tools/restore_optimizer.sh "$from" "$run/checkpoints"
fi
lag=()
if [ -n "${LAG:-}" ]; then lag=(--max-policy-lag "$LAG"); fi
nice -n "$nice" "$keyest" up --train-config "$train" --sim-config "$sim" --workers "${WORKERS:-2}" \
  --envs-per-worker "${ENVS:-1024}" --no-robot --run "$name" --resume --iterations 999999 \
  --minutes "$minutes" "${lag[@]}"
last=$(cat "$run/checkpoints/latest")
for start in phase-0 random-start-phase; do
  out=$run/eval.json flag=
  if [ "$start" = random-start-phase ]; then out=$run/eval-random-start-phase.json flag=--random-start-phase; fi
  RAYON_NUM_THREADS=2 nice -n "$nice" "$keyest" eval --weights "$run/checkpoints/$last/policy.safetensors" \
    --sim-config configs/flat-tracking-2ms.toml --randomization-scale 1.0 $flag \
    --tracking-commands 256 --traversal-trials 1 --template-trials 1 --out "$out"
  python3 tools/eval_summary.py "$out" | tee "${out%.json}-summary.txt"
done
python3 tools/metrics_summary.py --last 50 "$run/metrics.jsonl" | tee "$run/metrics-summary.txt"
