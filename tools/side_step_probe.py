#!/usr/bin/env python3
"""Can this robot side-step under its gait clock? A scripted hip-roll stride on a stepping policy.

    python3 tools/side_step_probe.py ACTOR.onnx SIM.toml [--command 0.2] [--seconds 8] [--json OUT]

The policy walks under a forward command `--command` m/s (it lifts its feet there) in MuJoCo,
nominal robot, from rest at phase 0; on top of its PD targets each foot is moved sideways by
a scripted stride: toward +y (left) through its swing (the gait clock's: the right foot
swings over phase [0, r), the left over [0.5, 0.5 + r); `--shifts` moves the stride against
that clock, since the policy's feet need not lift exactly when it says), back through its
stance, a sawtooth of `D` metres peak to peak at the foot, as hip roll (D / leg length, each leg's own axis sign)
with the ankle roll opposite so the sole stays level. A stride of D per cycle at f Hz asks for
D·f m/s sideways (0.2 m/s at 1.5 Hz: D = 0.133 m). For each D it prints the base's mean
velocity after the first 2 s and whether the robot fell: if the lateral velocity follows D,
the engine and the robot allow a side step that the policy has not learned; if the robot
falls or does not move, the side step is what the mechanics refuse. The policy's feedback sees
the stride as an error and works against it; `--hide-offset` takes the stride out of the joint
positions and velocities it observes (it still feels the body move).
"""
import json

import numpy as np

from wukong_mujoco import Probe, probe_arguments

LEG_M = 0.6  # hip-roll axis to sole at the default pose (0.684 m to the ankle, knee bent)
SETTLE_S = 2.0

ap = probe_arguments(__doc__, seconds=8.0)
ap.add_argument("--command", type=float, default=0.2, help="forward command the policy steps under, m/s")
ap.add_argument("--strides", default="0,0.05,0.1,0.133,-0.133", help="D values, m (negative: to the right)")
ap.add_argument("--shifts", default="0,0.25,0.5,0.75",
                help="phase shifts of the scripted stride against the gait clock's swing, cycles")
ap.add_argument("--hide-offset", action="store_true",
                help="take the stride out of the joints the policy observes, so that its feedback does not undo it")
a = ap.parse_args()
a.shifts = [float(x) for x in a.shifts.split(",")]

probe = Probe(a.onnx, a.sim_config)
actor, robot, gait_hz, swing = probe.actor, probe.robot, probe.gait_hz, probe.swing_ratio
idx = {j: k for k, j in enumerate(actor.joints)}
# Hip_X_R and Ankle_X_R turn about -x, the left leg's about +x: a +y foot move is -q on the right.
SIDES = [("R", 0.0, -1.0), ("L", 0.5, +1.0)]


def sawtooth(p, ratio):
    """Foot offset in [-0.5, 0.5] over its own phase p: up through swing, down through stance."""
    return -0.5 + p / ratio if p < ratio else 0.5 - (p - ratio) / (1.0 - ratio)


def hide_offset(frame, offset, last):
    """The frame as if the scripted stride were not there: its joint positions and velocities."""
    for name, value in (("joint_pos", offset), ("joint_vel", (offset - last) / actor.policy_dt_s)):
        f = actor.obs_fields[name]
        frame[f["offset"]: f["offset"] + f["len"]] -= value * f["scale"]


def run(stride_m, shift):
    t = probe.trial((a.command, 0.0))
    offset = np.zeros(len(actor.joints))
    vel, side_y, hip, fell = [], [], [], None
    for step in range(probe.steps(a.seconds)):
        target, action = actor.targets_rad(actor.action_means(t.history[None])[0])
        last = offset.copy()
        for side, start, sign in SIDES:
            q = sign * stride_m * sawtooth((t.phase - start - shift) % 1.0, swing) / LEG_M
            offset[idx[f"Hip_X_{side}"]], offset[idx[f"Ankle_X_{side}"]] = q, -q
        hide = (lambda frame: hide_offset(frame, offset, last)) if a.hide_offset else None
        if t.act(target + offset, action, hide):
            fell = round((step + 1) * actor.policy_dt_s, 2)
            break
        if step * actor.policy_dt_s >= SETTLE_S:
            vel.append(robot.base_velocity(t.data))
            side_y.append([p[1] for p in robot.feet_in_base(t.data)])
            hip.append(robot.joint_state(t.data)[0][[idx["Hip_X_R"], idx["Hip_X_L"]]])
    out = {"stride_m": stride_m, "phase_shift": shift, "asked_vy_m_s": round(stride_m * gait_hz, 3),
           "velocity_m_s": None, "foot_side_swing_m": None, "hip_roll_range_rad": None, "fell_at_s": fell}
    if vel:
        out["velocity_m_s"] = np.mean(vel, axis=0).round(3).tolist()
        out["foot_side_swing_m"] = np.ptp(side_y, axis=0).round(3).tolist()
        out["hip_roll_range_rad"] = np.ptp(hip, axis=0).round(3).tolist()
    return out


rows = []
print(f"forward command {a.command} m/s; stride D m, the vy it asks for, base velocity x, y m/s, "
      "the feet's side swing relative to the base and the hip roll joints' range")
for d, shift in ((float(x), sh) for x in a.strides.split(",") for sh in a.shifts):
    if d == 0.0 and shift:
        continue
    r = run(d, shift)
    rows.append(r)
    v = r["velocity_m_s"]
    got = f"{v[0]:+.3f}, {v[1]:+.3f}" if v else "-"
    fell = f"  fell at {r['fell_at_s']} s" if r["fell_at_s"] else ""
    print(f"  D {d:+.3f} shift {shift:.2f}  asks {r['asked_vy_m_s']:+.3f}  got {got}  feet's side swing R, L "
          f"{r['foot_side_swing_m']} m, hip roll range {r['hip_roll_range_rad']} rad{fell}", flush=True)
if a.json:
    with open(a.json, "w") as f:
        json.dump({"onnx": a.onnx, "sim_config": a.sim_config, "command_m_s": a.command, "trials": rows}, f, indent=1)
