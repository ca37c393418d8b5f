#!/usr/bin/env bash
# Takes models/key2-flat-gains2 (walks backward at doubled PD gains) to the robot's own gains
# in steps at 98,304 samples an iteration: STEPS is a list of GAINS:ITERATIONS, each trained on
# configs/experiments/gains-GAINS-sim.toml, then every direction probed on the nominal robot
# at those gains (tools/direction_probe.py, 8 robots a direction). Re-running resumes where it
# stopped.
#
#   [KEYEST=target/release/keyest] [STEPS="1.5x:30 1.25x:25 1.0x:50"] tools/gain_steps.sh NAME
#
# Writes runs/NAME/{checkpoints,metrics.jsonl,probe-GAINS.json}.
set -euo pipefail
name=$1
keyest=${KEYEST:-target/release/keyest}
steps=${STEPS:-1.5x:30 1.25x:25 1.0x:50}
from=models/key2-flat-gains2
train=configs/experiments/key2-gain-steps-98k.toml
run=runs/$name
start=$(sed 's/^iter-0*//' "$from/checkpoint/latest")
if [ ! -d "$run/checkpoints" ]; then
  mkdir -p "$run"
  cp -r "$from/checkpoint" "$run/checkpoints"
  tools/restore_optimizer.sh "$from" "$run/checkpoints"
fi
end=$start
for step in $steps; do
  gains=${step%%:*} iterations=${step#*:}
  end=$((end + iterations))
  sim=configs/experiments/gains-$gains-sim.toml
  at=$(sed 's/^iter-0*//' "$run/checkpoints/latest")
  # A step the run is already past is skipped, so a re-run goes on from the step it stopped in.
  if [ "$at" -lt "$end" ]; then
    RAYON_NUM_THREADS=${THREADS:-1} "$keyest" train --train-config "$train" --sim-config "$sim" \
      --run "$name" --resume --iterations "$end"
    at=$(sed 's/^iter-0*//' "$run/checkpoints/latest")
    [ "$at" -ge "$end" ] || { echo "$name stopped at $at, before $end"; exit 0; }
  fi
  [ -f "$run/probe-$gains.json" ] || python3 tools/direction_probe.py --keyest "$keyest" \
    --weights "$run/checkpoints/$(printf 'iter-%06d' "$end")/policy.safetensors" --sim-config "$sim" --trials 8 \
    --json "$run/probe-$gains.json"
done
