#!/usr/bin/env bash
# Simulator benchmark: keyest's env on both physics backends (native, rapier) beside MuJoCo on
# the same URDF, dt and substeps.
# Installs MuJoCo 4.1.0 from PyPI into bench-venv/ (bench/venv.sh), prints JSON lines from both
# engines, then a Markdown table of policy steps per second per core and their ratios.
# Usage: bench/sim_bench.sh [seconds of simulated time per scenario, default 10]
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_SIM="${1:-10}"
. bench/venv.sh
bench_need mujoco mujoco==4.1.0
bench_need numpy numpy
cargo build --release -p keyest-sim --example sim_bench >&2
cargo build --release -p keyest-analysis --example walking_bench >&2
out=$(mktemp)
./target/release/examples/sim_bench "$SECONDS_SIM" | tee "$out"
./target/release/examples/walking_bench "$SECONDS_SIM" | tee -a "$out"
bench-venv/bin/python bench/mujoco_bench.py sim/assets/wukong4.urdf "$SECONDS_SIM" | tee -a "$out"
bench-venv/bin/python - "$out" <<'PY'
import json, sys, platform, os
rows = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
mj = {(r["terrain"], r["dt_ms"]): r for r in rows if r["engine"] == "mujoco"}
key = lambda r: (r["terrain"], r["dt_ms"], r["envs"], r["threads"])
rapier = {key(r): r for r in rows if r["engine"] == "keyest-rapier"}
cpu = platform.processor() or platform.machine()
try:
    cpu = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
except (OSError, StopIteration):
    pass
print()
print(f"CPU: {cpu}, {os.cpu_count()} cores; MuJoCo {next((r.get('version', '?') for r in rows if r['engine'] == 'mujoco'), '?')}")
print("| engine | terrain | dt × substeps | envs | threads | steps/s | per core | µs/physics step | MuJoCo steps/s (1 core) | per core / MuJoCo | native / rapier | falls (keyest / MuJoCo) | base height m (keyest / MuJoCo) |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
for r in rows:
    if not r["engine"].startswith("keyest-") or r.get("scenario") == "walking":
        continue
    m = mj.get((r["terrain"], r["dt_ms"]))
    ratio = r["policy_steps_per_s_per_core"] / m["policy_steps_per_s"] if m else float("nan")
    ref = rapier.get(key(r))
    vs_rapier = f"{r['policy_steps_per_s_per_core'] / ref['policy_steps_per_s_per_core']:.2f}×" if ref and r["engine"] == "keyest-native" else "–"
    print(f"| {r['engine'][7:]} | {r['terrain']} | {r['dt_ms']:g} ms × {r['substeps']} | {r['envs']} | {r['threads']} | {r['policy_steps_per_s']:.0f} | {r['policy_steps_per_s_per_core']:.0f} | {r['us_per_physics_step']:.1f} | {m['policy_steps_per_s']:.0f} | {ratio:.2f}× | {vs_rapier} | {r['falls']} / {m['falls']} | {r['base_height_m']:.4f} / {m['base_height_m']:.4f} |")
walking = [r for r in rows if r.get("scenario") == "walking"]
if walking:
    print()
    print("Under a walking policy (models/key2-flat-2ms, 64 envs, one thread, the envs' stepping timed, not inference):")
    print("| engine | dt × substeps | per core | µs/physics step | MuJoCo standing (1 core) | per core / MuJoCo standing | native / rapier | falls |")
    print("|---|---|---|---|---|---|---|---|")
    wr = {r["dt_ms"]: r for r in walking if r["engine"] == "keyest-rapier"}
    for r in walking:
        m = mj.get(("flat", r["dt_ms"]))
        ref = wr.get(r["dt_ms"])
        vs = f"{r['policy_steps_per_s_per_core'] / ref['policy_steps_per_s_per_core']:.2f}×" if ref and r["engine"] == "keyest-native" else "–"
        print(f"| {r['engine'][7:]} | {r['dt_ms']:g} ms × {r['substeps']} | {r['policy_steps_per_s_per_core']:.0f} | {r['us_per_physics_step']:.1f} | {m['policy_steps_per_s']:.0f} | {r['policy_steps_per_s_per_core'] / m['policy_steps_per_s']:.2f}× | {vs} | {r['falls']} |")
PY
