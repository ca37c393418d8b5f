#!/usr/bin/env python3
"""Does the policy step? Foot lift, stride and velocity per command, in MuJoCo, nominal robot.

    python3 tools/step_probe.py ACTOR.onnx SIM.toml [--seconds 6] [--json OUT]

ACTOR.onnx is `keyest export --onnx`'s; SIM.toml the simulator config the policy trained with
(written out in full, as models/<name>/sim.toml are). For each command (standing, forward 0.2,
0.5 and 1.0, backward -0.2 and -0.5, left and right 0.2 m/s) the robot starts at rest at phase
0 and runs `--seconds`; after the first 2 s it records, for each foot, how high it lifts (the
foot link's height range, m), its stride (the range of its position along the base's x axis,
m), its side swing (the same along the base's y axis, m) and the base's mean planar velocity.
The gait clock asks every foot to swing 40 % of each cycle whatever the command, so a lift
under 1 cm is a foot that does not step.

Then, with the robot stepping under the standing command, each other command is swapped into
the same histories (every frame's command, as if it had been held): the RMS change of the PD
targets it makes (rad), and the mean of that change per joint, which says whether the actor
answers the command at all and how (a constant lean, or a stride that changes with the phase:
the change's spread over the steps, printed for the joints that step sideways, Hip_X and
Ankle_X, where a lateral gait has to move them by about 0.1 rad each cycle).
"""
import json
import sys

import numpy as np

from wukong_mujoco import Probe, probe_arguments

COMMANDS = {
    "stand": (0.0, 0.0),
    "forward 0.2": (0.2, 0.0),
    "forward 0.5": (0.5, 0.0),
    "forward 1.0": (1.0, 0.0),
    "backward -0.2": (-0.2, 0.0),
    "backward -0.5": (-0.5, 0.0),
    "left 0.2": (0.0, 0.2),
    "right -0.2": (0.0, -0.2),
}
SETTLE_S = 2.0
STEP_LIFT_M = 0.01

a = probe_arguments(__doc__, seconds=6.0).parse_args()
if a.seconds <= SETTLE_S:
    sys.exit(f"--seconds must exceed the {SETTLE_S} s the robot settles in")

probe = Probe(a.onnx, a.sim_config)
actor, robot = probe.actor, probe.robot


def run(cmd, swaps=None):
    """One trial under `cmd`; with `swaps`, also the actor's targets for each swapped command."""
    t = probe.trial(cmd)
    settle = probe.steps(SETTLE_S)
    rows, vel, shifts, fell_s = [], [], {k: [] for k in swaps or {}}, None
    for step in range(probe.steps(a.seconds)):
        batch = [t.history] + [actor.with_command(t.history, c) for c in (swaps or {}).values()]
        means = actor.action_means(np.array(batch))
        target, action = actor.targets_rad(means[0])
        if step >= settle:
            for k, m in zip(shifts, means[1:]):
                shifts[k].append(actor.targets_rad(m)[0] - target)
        if t.act(target, action):
            fell_s = (step + 1) * actor.policy_dt_s
            break
        if step >= settle:
            rel = robot.feet_in_base(t.data)
            rows.append([p[0] for p in rel] + [t.data.xpos[f][2] for f in robot.feet] + [p[1] for p in rel])
            vel.append(robot.base_velocity(t.data))
    out = {"command_m_s": list(cmd), "fell_at_s": fell_s}
    if rows:
        r = np.array(rows)
        out["velocity_m_s"] = np.mean(vel, axis=0).round(3).tolist()
        out["lift_m"] = [round(float(np.ptp(r[:, 2 + k])), 4) for k in range(2)]
        out["stride_m"] = [round(float(np.ptp(r[:, k])), 4) for k in range(2)]
        out["side_m"] = [round(float(np.ptp(r[:, 4 + k])), 4) for k in range(2)]
    if swaps and all(shifts.values()):
        out["swapped"] = {}
        for k, d in shifts.items():
            d = np.array(d)
            out["swapped"][k] = {"rms_rad": round(float(np.sqrt((d ** 2).sum(axis=1).mean())), 4),
                                 "mean_rad": dict(zip(actor.joints, d.mean(axis=0).round(4).tolist())),
                                 "spread_rad": dict(zip(actor.joints, d.std(axis=0).round(4).tolist()))}
    return out


result = {"onnx": a.onnx, "sim_config": a.sim_config, "trials": {}}
print(f"{'command':>14} {'velocity x, y m/s':>18} {'lift R, L m':>14} {'stride R, L m':>14} "
      f"{'side R, L m':>14}  steps?")
for name, cmd in COMMANDS.items():
    swaps = {k: c for k, c in COMMANDS.items() if k != "stand"} if name == "stand" else None
    t = run(cmd, swaps)
    result["trials"][name] = t
    if "lift_m" not in t:
        print(f"{name:>14}  fell at {t['fell_at_s']:.2f} s")
        continue
    v, lift, stride, side = t["velocity_m_s"], t["lift_m"], t["stride_m"], t["side_m"]
    steps = "yes" if min(lift) >= STEP_LIFT_M else "no"
    fell = f" (fell at {t['fell_at_s']:.2f} s)" if t["fell_at_s"] else ""
    print(f"{name:>14} {v[0]:+8.3f}, {v[1]:+6.3f}  {lift[0]:6.3f}, {lift[1]:5.3f}  "
          f"{stride[0]:6.3f}, {stride[1]:5.3f}  {side[0]:6.3f}, {side[1]:5.3f}  {steps}{fell}", flush=True)

pitch = [j for j in actor.joints if j.startswith(("Hip_Y", "Knee", "Ankle_Y"))]
print("\ncommand swapped into the standing robot's histories: RMS PD-target change, rad; mean change of",
      " ".join(pitch))
for k, s in result["trials"]["stand"].get("swapped", {}).items():
    print(f"{k:>14} {s['rms_rad']:.3f}   " + " ".join(f"{s['mean_rad'][j]:+.3f}" for j in pitch))
coronal = [j for j in actor.joints if j.startswith(("Hip_X", "Ankle_X"))]
print("\nthe same change's mean and spread over the steps, rad, of", " ".join(coronal))
for k, s in result["trials"]["stand"].get("swapped", {}).items():
    print(f"{k:>14}   " + " ".join(f"{s['mean_rad'][j]:+.3f}/{s['spread_rad'][j]:.3f}" for j in coronal))
if a.json:
    with open(a.json, "w") as f:
        json.dump(result, f, indent=1)
