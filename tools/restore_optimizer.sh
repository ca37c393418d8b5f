#!/usr/bin/env bash
# Models that are not a line being trained keep their policy file only (models/README.md);
# their Adam moments stay in git history. Before an A/B resumes such a model, this writes the
# optimizer state of MODEL_DIR's latest checkpoint into the copy CHECKPOINTS_DIR (a run's
# `checkpoints/`), from the last commit that held it. Nothing happens when the copy has one.
#
# A line whose moments were never committed (git history's size limit) names, in
# `checkpoint/moments-from`, the model whose moments it resumes with instead: its parent's,
# from the iteration it started at. Adam's second moment (beta2 0.999, a memory of ~1,000
# steps) is then that many updates old; the first (beta1 0.9) refills within ten.
#
#   tools/restore_optimizer.sh models/NAME runs/RUN/checkpoints
set -euo pipefail
model=$1 dest=$2
latest=$(cat "$model/checkpoint/latest")
target=$dest/$latest/optimizer.safetensors
[ -f "$target" ] && exit 0
path=$model/checkpoint/$latest/optimizer.safetensors
if [ -f "$path" ]; then
  cp "$path" "$target.tmp"
  mv "$target.tmp" "$target"
  exit 0
fi
removed=$(git log -1 --format=%H -- "$path" 2>/dev/null || true)
if [ -z "$removed" ] && [ -f "$model/checkpoint/moments-from" ]; then
  parent=$(cat "$model/checkpoint/moments-from")
  parent_latest=$(cat "$parent/checkpoint/latest")
  tmp=$(mktemp -d)
  mkdir -p "$tmp/$parent_latest"
  "$0" "$parent" "$tmp"
  mv "$tmp/$parent_latest/optimizer.safetensors" "$target.tmp"
  rm -r "$tmp"
  mv "$target.tmp" "$target"
  echo "restored $target with the moments of $parent (checkpoint/moments-from)"
  exit 0
fi
[ -n "$removed" ] || { echo "no commit holds $path" >&2; exit 1; }
git show "$removed^:$path" > "$target.tmp"
mv "$target.tmp" "$target"
echo "restored $path from ${removed:0:12}^"
