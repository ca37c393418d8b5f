#!/usr/bin/env bash
# The long run's trainers side by side in one invocation: `keyest train` against the cluster
# (`keyest up`, learner and workers on loopback), on-policy (`--max-policy-lag 0`) and with the
# default lag, at 98,304 and at the paper's 196,608 samples an iteration, each resumed from
# models/key2-gait-x3 with its configs for ITERATIONS iterations on every core of this machine.
# Prints seconds an iteration (the metrics' wall time, the first iteration left out: it warms
# up) and samples/s, with each setting's ratio to `keyest train` at the same batch.
# --baseline-keyest runs the cluster's settings again with another build (an earlier commit's),
# in the same invocation, so a change to the learner is measured against what it replaces.
#
#   bench/trainer_bench.sh [--iterations 3] [--keyest target/release/keyest] \
#     [--envs "2048 4096"] [--baseline-keyest PATH]
#
# Stop other work on the machine first (a paused run: kill -STOP PID, then kill -CONT PID).
set -euo pipefail
cd "$(dirname "$0")/.."
iterations=3
keyest=target/release/keyest
baseline=
env_counts="2048 4096"
while [ $# -gt 0 ]; do
  case "$1" in
    --iterations) iterations="$2"; shift 2 ;;
    --keyest) keyest="$2"; shift 2 ;;
    --baseline-keyest) baseline="$2"; shift 2 ;;
    --envs) env_counts="$2"; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
model=models/key2-gait-x3
start=$(sed 's/^iter-0*//' "$model/checkpoint/latest")
end=$((start + iterations))
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores; $iterations iterations from $model ($start)"
# The checkpoint with its Adam moments, restored from git history once for every setting.
cp -r "$model/checkpoint" "$tmp/checkpoints"
tools/restore_optimizer.sh "$model" "$tmp/checkpoints" > /dev/null
run() { # NAME SAMPLES_PER_ITERATION KEYEST KEYEST_ARGS...
  local name=$1 batch=$2 bin=$3 dir="$tmp/$1"
  shift 3
  mkdir -p "$dir/runs/b"
  cp -r "$tmp/checkpoints" "$dir/runs/b/checkpoints"
  "$bin" "$@" --train-config "$model/train.toml" --sim-config "$model/sim.toml" \
    --runs-dir "$dir/runs" --run b --resume --iterations "$end" > "$dir/log" 2>&1
  python3 - "$dir/runs/b/metrics.jsonl" "$name" "$batch" <<'PY'
import json, sys
path, name, batch = sys.argv[1], sys.argv[2], int(sys.argv[3])
rows = [json.loads(l) for l in open(path)]
later = rows[1:] or rows
per_it = sum(r["wall_time_s"] for r in later) / len(later)
ingest = [r["ingest_s"] for r in later if "ingest_s" in r]
ingest = f"{sum(ingest) / len(ingest):.2f}" if ingest else "-"
print(f"{name}\t{batch}\t{per_it:.2f}\t{batch / per_it:.0f}\t{ingest}")
PY
}
results=$tmp/results.tsv
for envs in $env_counts; do
  batch=$((envs * 48))
  run "keyest train, $envs envs" $batch "$keyest" train --num-envs $envs >> "$results"
  workers=$((envs / 1024))
  for bin in "$keyest" $baseline; do
    label=
    if [ "$bin" != "$keyest" ]; then label=", baseline build"; fi
    run "keyest up, $workers × 1024 envs, --max-policy-lag 0$label" $batch "$bin" \
      up --workers $workers --envs-per-worker 1024 --no-robot --port 7495 --max-policy-lag 0 >> "$results"
    run "keyest up, $workers × 1024 envs, lag 1 (default)$label" $batch "$bin" \
      up --workers $workers --envs-per-worker 1024 --no-robot --port 7496 >> "$results"
  done
done
python3 - "$results" <<'PY'
import sys
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1])]
print("\n| setting | samples an iteration | s an iteration | of it, chunks to rows (s) | samples/s | ratio to keyest train |")
print("|---|---|---|---|---|---|")
base = {}
for name, batch, per_it, rate, ingest in rows:
    base.setdefault(batch, float(rate))
    print(f"| {name} | {int(batch):,} | {float(per_it):.1f} | {ingest} | {float(rate):,.0f} | {float(rate) / base[batch]:.2f}× |")
PY
