#!/usr/bin/env bash
# Models that are not a line being trained keep their policy file only (models/README.md);
# their Adam moments stay in git history. Before an A/B resumes such a model, this writes the
# optimizer state of MODEL_DIR's latest checkpoint into the copy CHECKPOINTS_DIR (a run's
# `checkpoints/`), from the last commit that held it. Nothing happens when the copy has one.
#
#   tools/restore_optimizer.sh models/NAME runs/RUN/checkpoints
set -euo pipefail
model=$1 dest=$2
latest=$(cat "$model/checkpoint/latest")
target=$dest/$latest/optimizer.safetensors
[ -f "$target" ] && exit 0
path=$model/checkpoint/$latest/optimizer.safetensors
removed=$(git log -1 --format=%H -- "$path")
[ -n "$removed" ] || { echo "no commit holds $path" >&2; exit 1; }
git show "$removed^:$path" > "$target.tmp"
mv "$target.tmp" "$target"
echo "restored $path from ${removed:0:12}^"
