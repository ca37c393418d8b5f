#!/usr/bin/env bash
# The backward-walking line at the robot's own gains with its randomization released: the gain
# steps from models/key2-flat-gains2 (tools/gain_steps.sh, runs/NAME-gains), then from their
# last checkpoint (iteration 3171) configs/experiments/key2-release-98k.toml on SIM (default
# the single-axis any-start simulator) until ITERATIONS, two runs at one thread each being the
# two cores' best use (THREADS=2 for one run alone). Re-running resumes either part.
#
#   [KEYEST=target/release/keyest] [SIM=...] tools/release_line.sh NAME [ITERATIONS=3700]
#
# Writes runs/NAME-gains (the gain steps and their probes) and runs/NAME.
set -euo pipefail
name=$1
iterations=${2:-3700}
keyest=${KEYEST:-target/release/keyest}
sim=${SIM:-configs/experiments/gains-1.0x-any-start-single-axis-sim.toml}
KEYEST=$keyest THREADS=${THREADS:-1} tools/gain_steps.sh "$name-gains"
run=runs/$name
if [ ! -d "$run/checkpoints" ]; then
  mkdir -p "$run/checkpoints"
  cp -r "runs/$name-gains/checkpoints/iter-003171" "$run/checkpoints/"
  echo iter-003171 > "$run/checkpoints/latest"
fi
RAYON_NUM_THREADS=${THREADS:-1} "$keyest" train --train-config configs/experiments/key2-release-98k.toml \
  --sim-config "$sim" --run "$name" --resume --iterations "$iterations"
