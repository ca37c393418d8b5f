#!/usr/bin/env bash
# PPO update throughput: keyest (by hand and by candle's autograd) beside JAX on CPU, same
# networks and losses. Installs JAX 0.10.2 from PyPI into bench-venv/ (bench/venv.sh). Prints JSON
# lines and a table.
#
#   bench/ppo_bench.sh [--rounds N] [--baseline PATH]
#
# --rounds N      runs everything N times in a row (default 1);
# --baseline PATH another build's ppo_bench example (e.g. a worktree of an older commit:
#                 `git worktree add /tmp/old COMMIT` and
#                 `cargo build --release -p keyest-learner --example ppo_bench` there),
#                 run beside this build's in every round.
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=1
baseline=""
while [ $# -gt 0 ]; do
  case "$1" in
    --rounds) rounds="$2"; shift 2 ;;
    --baseline) baseline="$2"; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
. bench/venv.sh
bench_need jax "jax[cpu]==0.10.2"
cargo build --release -p keyest-learner --example ppo_bench >&2
out=$(mktemp)
for _ in $(seq "$rounds"); do
  for preset in cpu paper; do
    if [ -n "$baseline" ]; then
      "$baseline" "$preset" | sed 's/"engine":"[a-z-]*"/"engine":"baseline"/' | tee -a "$out"
    fi
    ./target/release/examples/ppo_bench "$preset" | tee -a "$out"
  done
  bench-venv/bin/python bench/ppo_jax.py | tee -a "$out"
done
bench-venv/bin/python - "$out" <<'PY'
import json, sys
from collections import defaultdict
rows = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
runs = defaultdict(list)
for r in rows:
    runs[(r["preset"], r["engine"])].append(r["samples_per_s"])
print("\n| preset | engine | samples/s (each round) | mean | / JAX |")
print("|---|---|---|---|---|")
for preset in ["cpu", "paper"]:
    jax = runs.get((preset, "jax"))
    for (p, engine), v in sorted(runs.items()):
        if p != preset:
            continue
        mean = sum(v) / len(v)
        ratio = f"{mean / (sum(jax) / len(jax)):.2f}×" if jax else "–"
        print(f"| {preset} | {engine} | {' / '.join(f'{x:,}' for x in v)} | {mean:,.0f} | {ratio} |")
PY
