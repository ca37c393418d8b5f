#!/usr/bin/env bash
# PPO update throughput: keyest (candle) beside JAX on CPU, same networks and losses.
# Installs JAX from PyPI into bench-venv/ (ignored by git). Prints JSON lines and a table.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x bench-venv/bin/python ]; then python3 -m venv bench-venv; fi
bench-venv/bin/python -c "import jax" 2>/dev/null || bench-venv/bin/pip install --quiet "jax[cpu]"
cargo build --release -p keyest-learner --example ppo_bench >&2
out=$(mktemp)
./target/release/examples/ppo_bench "$@" | tee "$out"
bench-venv/bin/python bench/ppo_jax.py | tee -a "$out"
bench-venv/bin/python - "$out" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
jax = {r["preset"]: r for r in rows if r["engine"] == "jax"}
print("\n| preset | parameters | mini-batch | keyest gradients | keyest samples/s | JAX samples/s | keyest / JAX |")
print("|---|---|---|---|---|---|---|")
for r in rows:
    if not r["engine"].startswith("keyest"):
        continue
    j = jax[r["preset"]]
    way = r["engine"].removeprefix("keyest-")
    print(f"| {r['preset']} ({r['device']}) | {r['parameters']:,} | {r['batch']} | {way} | {r['samples_per_s']:,} | {j['samples_per_s']:,} | {r['samples_per_s']/j['samples_per_s']:.2f}× |")
PY
