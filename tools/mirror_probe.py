"""How far an exported actor is from its mirror image, joint by joint, in MuJoCo.

Runs the actor (`keyest export --onnx`) on the nominal robot from rest at phase 0 for each
command and, at every step after the first 2 s, compares its action mean on the history with
the mirror image of its mean on the mirrored history (the map of `keyest_proto::mirror`: legs
swapped, gravity's y, the angular velocity's x and z, the lateral command and yaw rate negated,
the gait phase moved half a cycle). Prints, per joint, the mean action (network units) and the
RMS difference in network units and in radians of PD target (x the action scale).

    python3 tools/mirror_probe.py ACTOR.onnx SIM_CONFIG [--seconds 6] [--json OUT]
"""

import json
import sys

import numpy as np

from wukong_mujoco import Probe, probe_arguments

COMMANDS = {"stand": (0.0, 0.0), "forward 0.5": (0.5, 0.0), "left 0.2": (0.0, 0.2)}
SETTLE_S = 2.0

a = probe_arguments(__doc__, seconds=6.0).parse_args()
if a.seconds <= SETTLE_S:
    sys.exit(f"--seconds must exceed the {SETTLE_S} s the robot settles in")

probe = Probe(a.onnx, a.sim_config)
actor = probe.actor
legs = len(actor.joints) // 2


def mirror_joints(v):
    return np.concatenate([v[..., legs:], v[..., :legs]], axis=-1)


def mirror_history(history):
    """The mirror image of a flat history, frame by frame."""
    h = np.array(history, dtype=np.float32).reshape(actor.history_frames, actor.frame_dim)
    o, c, k = actor.obs_fields, actor.cmd_fields, actor.command_offset
    g, w = o["projected_gravity"]["offset"], o["base_ang_vel"]["offset"]
    h[:, g + 1] *= -1
    h[:, w] *= -1
    h[:, w + 2] *= -1
    for name in ("joint_pos", "joint_vel", "prev_action"):
        f = o[name]
        h[:, f["offset"]: f["offset"] + f["len"]] = mirror_joints(h[:, f["offset"]: f["offset"] + f["len"]])
    p, v, y = c["gait_phase"]["offset"], c["lin_vel_xy"]["offset"], c["yaw_rate"]["offset"]
    h[:, k + p: k + p + 2] *= -1
    h[:, k + v + 1] *= -1
    h[:, k + y] *= -1
    return h.reshape(-1)


def run(cmd):
    t = probe.trial(cmd)
    settle = probe.steps(SETTLE_S)
    means, diffs, fell_s = [], [], None
    for step in range(probe.steps(a.seconds)):
        m, mm = actor.action_means(np.array([t.history, mirror_history(t.history)]))
        target, action = actor.targets_rad(m)
        if step >= settle:
            means.append(m)
            diffs.append(m - mirror_joints(mm))
        if t.act(target, action):
            fell_s = (step + 1) * actor.policy_dt_s
            break
    out = {"command_m_s": list(cmd), "fell_at_s": fell_s}
    if diffs:
        d, m = np.array(diffs), np.array(means)
        rms = np.sqrt((d ** 2).mean(axis=0))
        out["mirror_loss"] = round(float((d ** 2).sum(axis=1).mean()), 4)
        out["mean_action"] = dict(zip(actor.joints, m.mean(axis=0).round(3).tolist()))
        out["rms_difference"] = dict(zip(actor.joints, rms.round(3).tolist()))
        out["rms_difference_rad"] = dict(zip(actor.joints, (rms * actor.action_scale).round(4).tolist()))
    return out


result = {"onnx": a.onnx, "sim_config": a.sim_config, "trials": {}}
for name, cmd in COMMANDS.items():
    t = run(cmd)
    result["trials"][name] = t
    if "mirror_loss" not in t:
        print(f"{name}: fell at {t['fell_at_s']:.2f} s")
        continue
    fell = f" (fell at {t['fell_at_s']:.2f} s)" if t["fell_at_s"] else ""
    print(f"\n{name}: mirror loss {t['mirror_loss']:.3f}{fell}")
    print(f"{'joint':>10} {'mean action':>12} {'RMS diff':>9} {'RMS diff rad':>13}")
    for j in actor.joints:
        print(f"{j:>10} {t['mean_action'][j]:+12.3f} {t['rms_difference'][j]:9.3f} "
              f"{t['rms_difference_rad'][j]:13.4f}")
if a.json:
    with open(a.json, "w") as f:
        json.dump(result, f, indent=1)
