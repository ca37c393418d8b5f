#!/usr/bin/env bash
# One process's training at the batch-scale A/B's sizes: `keyest train` resumed from
# models/key2-recipe for ITERATIONS iterations of each CONFIG, under /usr/bin/time: seconds per
# iteration (after the first, which warms up), samples/s end to end, CPU use, kernel time,
# minor page faults and peak memory. With --baseline PATH another build's keyest runs the same
# configs in the same invocation, first, and the two builds' metric rows must agree (the same
# math): the script says so or fails.
#
#   bench/batch_bench.sh [--iterations 3] [--baseline PATH] [CONFIG ...]
#
# CONFIG defaults to the A/B's three arms (configs/experiments/key2-batch-{3k,24k,98k}.toml).
# Stop other work on the machine first (a paused run: kill -STOP PID, then kill -CONT PID).
set -euo pipefail
cd "$(dirname "$0")/.."
iterations=3
baseline=""
configs=()
while [ $# -gt 0 ]; do
  case "$1" in
    --iterations) iterations="$2"; shift 2 ;;
    --baseline) baseline="$2"; shift 2 ;;
    *) configs+=("$1"); shift ;;
  esac
done
[ ${#configs[@]} -gt 0 ] || configs=(configs/experiments/key2-batch-{3k,24k,98k}.toml)
cargo build --release -p keyest >&2
start=$(sed 's/^iter-0*//' models/key2-recipe/checkpoint/latest)
end=$((start + iterations))
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
run() { # BUILD_NAME KEYEST CONFIG
  local name=$1 bin=$2 cfg=$3 dir="$tmp/$1-$(basename "$3" .toml)"
  mkdir -p "$dir/runs/b"
  cp -r models/key2-recipe/checkpoint "$dir/runs/b/checkpoints"
  tools/restore_optimizer.sh models/key2-recipe "$dir/runs/b/checkpoints"
  /usr/bin/time -f '%e %U %S %P %R %M' -o "$dir/time" "$bin" train --train-config "$cfg" \
    --sim-config models/key2-recipe/sim.toml --runs-dir "$dir/runs" --run b --resume \
    --iterations "$end" > "$dir/log" 2>&1
  read -r wall user sys cpu faults rss_kb < "$dir/time"
  python3 - "$dir/runs/b/metrics.jsonl" "$name" "$cfg" "$wall" "$user" "$sys" "$cpu" "$faults" "$rss_kb" <<'PY'
import json, sys
path, name, cfg, wall, user, sys_s, cpu, faults, rss = sys.argv[1:]
rows = [json.loads(l) for l in open(path)]
later = rows[1:] or rows
per_it = sum(r["wall_time_s"] for r in later) / len(later)
sys.path.insert(0, "tools")
from keyest_config import load_config
ppo = load_config(cfg)["ppo"]
batch = ppo["num_envs"] * ppo["steps_per_env"]
print(f"{name:>9} {cfg.split('/')[-1]:>22} {batch:7d} samples {per_it:7.2f} s/it {batch / per_it:7.0f} samples/s  cpu {cpu:>5}  "
      f"kernel {float(sys_s):6.1f} s  faults {int(faults) / 1e6:5.2f} M  rss {int(rss) / 1e6:5.2f} GB")
# What the two builds must agree on: every figure but the timings.
same = [[r["iteration"], r["mean_return"], r["update"]] for r in rows]
print(json.dumps(same), file=open(path + ".rows", "w"))
PY
  cp "$dir/runs/b/metrics.jsonl.rows" "$tmp/$1-$(basename "$3" .toml).rows"
}
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores; $iterations iterations from $start"
for cfg in "${configs[@]}"; do
  if [ -n "$baseline" ]; then
    run baseline "$baseline" "$cfg"
  fi
  run this target/release/keyest "$cfg"
  if [ -n "$baseline" ]; then
    b="$tmp/baseline-$(basename "$cfg" .toml).rows" t="$tmp/this-$(basename "$cfg" .toml).rows"
    if cmp -s "$b" "$t"; then echo "  same metric rows in both builds"; else echo "  the builds' metric rows differ:"; cat "$b" "$t"; exit 1; fi
  fi
done
