#!/usr/bin/env bash
# A backward/lateral arm at a held randomization scale (docs/learning.md, "Backward and
# sideways"): copies FROM's checkpoint into runs/NAME, sets its state's randomization scale to
# SCALE (the train config holds it there), reopens the lateral joints' action noise to at least
# 0.4 (tools/raise_action_std.py), trains SAMPLES more samples with tools/batch_arm.sh (which
# also evaluates at the paper's randomization), then probes each direction on the nominal robot
# and at SCALE. Re-running it resumes where the arm stopped.
#
#   [FROM=models/NAME (default key2-any-start)] [NICE=19] tools/direction_arm.sh NAME SCALE SAMPLES
set -euo pipefail
name=$1 scale=$2 samples=$3
from=${FROM:-models/key2-any-start}
run=runs/$name
if [ ! -d "$run/checkpoints" ]; then
  mkdir -p "$run"
  cp -r "$from/checkpoint" "$run/checkpoints"
  tools/restore_optimizer.sh "$from" "$run/checkpoints"
  last=$run/checkpoints/$(cat "$run/checkpoints/latest")
  python3 - "$last/state.json" "$scale" <<'PY'
import json, os, sys
path, scale = sys.argv[1], float(sys.argv[2])
with open(path) as f:
    state = json.load(f)
state["randomization"] = {"scale": scale, "recent_lengths_s": []}
with open(path + ".tmp", "w") as f:
    json.dump(state, f, indent=2)
os.replace(path + ".tmp", path)
print(f"{path}: randomization scale {scale}")
PY
  python3 tools/raise_action_std.py "$last/policy.safetensors" 0.4 0,1,5,6,7,11
fi
FROM=$from SIM=configs/experiments/direction-low-randomization-sim.toml \
  tools/batch_arm.sh "$name" configs/experiments/key2-98k-held-randomization.toml "$samples"
last=$run/checkpoints/$(cat "$run/checkpoints/latest")
for s in 0 "$scale"; do
  python3 tools/direction_probe.py --weights "$last/policy.safetensors" --randomization-scale "$s" \
    --json "$run/directions-randomization-$s.json" | tee "$run/directions-randomization-$s.txt"
done
