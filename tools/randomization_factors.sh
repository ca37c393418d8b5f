#!/usr/bin/env bash
# What the falls at the paper's randomization come from: `keyest eval` of one weights file
# with one randomization factor at a time at its full range (scale 1.0) and every other at its
# nominal value, plus none at all (observation noise only). Writes the overlay configs, one
# evaluation JSON per factor and summary.json (RMS planar error and falls per factor) to OUT.
# Usage: tools/randomization_factors.sh WEIGHTS SIM_CONFIG OUT [COMMANDS=64]
set -euo pipefail
weights=$1; sim=$(realpath "$2"); out=$3; commands=${4:-64}
keyest=${KEYEST:-target/release/keyest}
mkdir -p "$out"
python3 - "$sim" "$out" <<'PY'
import sys
sim, out = sys.argv[1], sys.argv[2]
nominal = dict(base_com_offset_m="0.0", payload_kg="[0.0, 0.0]", friction="[1.0, 1.0]",
               motor_strength="[1.0, 1.0]", kp_factor="[1.0, 1.0]", kd_factor="[1.0, 1.0]",
               latency_steps="[0, 0]")
# The paper's ranges (docs/robot.md); motor strength and PD gains count as one factor.
factors = {"none": {}, "com": {"base_com_offset_m": "0.15"},
           "payload": {"payload_kg": "[-2.0, 12.5]"}, "friction": {"friction": "[0.25, 1.25]"},
           "motor": {"motor_strength": "[0.8, 1.2]", "kp_factor": "[0.9, 1.1]",
                     "kd_factor": "[0.9, 1.1]"},
           "latency": {"latency_steps": "[0, 2]"}}
for name, over in factors.items():
    r = dict(nominal, **over)
    with open(f"{out}/{name}.toml", "w") as f:
        f.write(f'extends = "{sim}"\n[randomization]\nenabled = true\n')
        f.writelines(f"{k} = {v}\n" for k, v in r.items())
PY
for f in none com payload friction motor latency; do
  RAYON_NUM_THREADS=1 "$keyest" eval --weights "$weights" --sim-config "$out/$f.toml" \
    --randomization-scale 1.0 --tracking-commands "$commands" --traversal-trials 1 \
    --template-trials 1 --out "$out/$f.json" > "$out/$f.log" 2>&1
done
python3 - "$out" <<'PY'
import json, sys
out = sys.argv[1]
rows = {}
for f in ["none", "com", "payload", "friction", "motor", "latency"]:
    t = json.load(open(f"{out}/{f}.json"))["tracking"]
    rows[f] = {"rms_planar_m_s": round(t["rms_planar_m_s"], 3),
               "fall_fraction": round(t["fall_fraction"], 3)}
    print(f"{f:9s} {rows[f]['rms_planar_m_s']:.3f} m/s  {100 * rows[f]['fall_fraction']:.1f} % falls")
json.dump(rows, open(f"{out}/summary.json", "w"), indent=1)
PY
