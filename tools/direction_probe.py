#!/usr/bin/env python3
"""How a policy walks in each direction: `keyest eval` with one fixed command per direction.

    python3 tools/direction_probe.py (--model DIR | --weights FILE) [--randomization-scale 0]
        [--trials 16] [--keyest target/release/keyest] [--sim-config configs/flat-tracking-2ms.toml]
        [--json OUT]

For each command (forward 0.5, backward -0.5 m/s; left 0.2, right -0.2 m/s lateral; standing
0) it runs the tracking protocol with that command only (`--trials` robots, each from a fresh
reset at a random heading, 10 s), and prints the falls and the settled velocity (each upright
trial's mean after its first 2 s, then the mean and spread over trials) beside the command.
The targets the Key2 training is held to: within 0.15 m/s of -0.5 m/s and within 0.1 m/s of
+-0.2 m/s. Randomization 0 is the nominal robot; 1 the paper's ranges.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

DIRECTIONS = {
    "forward": (0.5, 0.0),
    "backward": (-0.5, 0.0),
    "left": (0.0, 0.2),
    "right": (0.0, -0.2),
    "stand": (0.0, 0.0),
}

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
g = ap.add_mutually_exclusive_group(required=True)
g.add_argument("--model")
g.add_argument("--weights")
ap.add_argument("--sim-config", default="configs/flat-tracking-2ms.toml",
                help="the evaluation simulator (default: the recipe A/Bs', native engine, 2 ms)")
ap.add_argument("--randomization-scale", type=float, default=0.0)
ap.add_argument("--trials", type=int, default=16)
ap.add_argument("--keyest", default="target/release/keyest")
ap.add_argument("--json")
a = ap.parse_args()

policy = ["--model", a.model] if a.model else ["--weights", a.weights]
rows = {}
with tempfile.TemporaryDirectory() as tmp:
    for name, (vx, vy) in DIRECTIONS.items():
        cfg = os.path.join(tmp, f"{name}.toml")
        with open(cfg, "w") as f:
            f.write(f"tracking_lin_vel_x_m_s = [{vx}, {vx}]\ntracking_lin_vel_y_m_s = [{vy}, {vy}]\n"
                    f"num_envs = {a.trials}\n")
        out = os.path.join(tmp, f"{name}.json")
        r = subprocess.run([a.keyest, "eval", *policy, "--sim-config", a.sim_config,
                            "--eval-config", cfg, "--tracking-commands", str(a.trials),
                            "--traversal-trials", "1", "--template-trials", "1",
                            "--randomization-scale", str(a.randomization_scale), "--out", out],
                           capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"keyest eval failed for {name}:\n{r.stderr}")
        trials = json.load(open(out))["tracking"]["trials"]
        settled = [t["settled_velocity_m_s"] for t in trials if t.get("settled_velocity_m_s")]
        row = {"command_m_s": [vx, vy], "trials": len(trials),
               "falls": sum(t["fell"] for t in trials) / len(trials)}
        for k, axis in (("sagittal", 0), ("coronal", 1)):
            v = [s[axis] for s in settled]
            row[f"{k}_mean_m_s"] = statistics.fmean(v) if v else float("nan")
            row[f"{k}_sd_m_s"] = statistics.pstdev(v) if len(v) > 1 else 0.0
        rows[name] = row

print(f"randomization {a.randomization_scale}, {a.trials} robots a direction, settled velocity "
      "(mean after 2 s, upright trials):")
print(f"{'direction':>9} {'command':>12} {'falls':>6} {'sagittal':>15} {'coronal':>15}")
for name, r in rows.items():
    vx, vy = r["command_m_s"]
    print(f"{name:>9} {vx:+5.2f},{vy:+5.2f} {r['falls']:6.0%} "
          f"{r['sagittal_mean_m_s']:+7.3f} ± {r['sagittal_sd_m_s']:.3f} "
          f"{r['coronal_mean_m_s']:+7.3f} ± {r['coronal_sd_m_s']:.3f}")
if a.json:
    with open(a.json, "w") as f:
        json.dump(rows, f, indent=1)
