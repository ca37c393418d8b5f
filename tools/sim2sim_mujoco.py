"""sim2sim: a keyest policy driven in MuJoCo, on the same URDF with the same observation, PD and timing.

Takes the ONNX actor `keyest export --onnx` writes (its metadata carries the weights' control
constants and the frame layout) and the simulator config the policy was trained with, and runs
the tracking protocol of `keyest eval` on flat ground in MuJoCo: constant commands held for
10 s from a fresh reset (base at the config's initial height, joints at the default pose), no
randomization and no observation noise. With `--keyest-eval EVAL.json` (a `keyest eval`
output) it takes that run's commands and prints keyest's outcome of each beside MuJoCo's.

The robot is tools/wukong_mujoco.py's (what it shares with keyest's simulator and what differs);
the actor's side here is keyest's too: the PD targets default + scale * clipped action, the
physics step and substeps from the policy and PD rates, the observation (the previous clipped
action, the gait phase as sin/cos, the command beside the measured state), the 50-frame history
filled with the first frame, and the error measure (commanded minus base-frame velocity of the
base's centre of mass, RMS over upright steps).

Usage: python3 tools/sim2sim_mujoco.py ACTOR.onnx SIM.toml [--keyest-eval EVAL.json]
       [--commands 64] [--seconds 10] [--out RESULT.json]
(needs mujoco, onnxruntime and numpy from PyPI)
"""
import argparse
import json
import math
import sys

import mujoco
import numpy as np

from wukong_mujoco import OnnxActor, load_config, need as need_in

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("onnx")
ap.add_argument("sim_config")
ap.add_argument("--urdf", default="sim/assets/wukong4.urdf")
ap.add_argument("--keyest-eval", help="take the commands (and keyest's outcomes) from this eval JSON")
ap.add_argument("--commands", type=int, default=64, help="commands drawn when no eval is given")
ap.add_argument("--seconds", type=float, default=10.0)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--out")
a = ap.parse_args()

actor = OnnxActor(a.onnx)
sim = load_config(a.sim_config)


def need(section, key):
    return need_in(sim, a.sim_config, section, key)


if sim.get("terrain", {}).get("kind", "flat") != "flat":
    print("note: the policy trained on terrain; sim2sim runs flat ground", file=sys.stderr)

POLICY_DT = actor.policy_dt_s
GAIT_HZ = need("gait", "frequency_hz")[0]
SWING = need("gait", "swing_ratio")[0]

robot = actor.robot(sim, a.sim_config, urdf=a.urdf)
model = robot.model


def trial(cmd, yaw):
    data = robot.reset(actor.default_rad, yaw)
    prev = np.zeros(len(actor.joints), dtype=np.float32)
    phase = 0.0
    frame = actor.frame(robot, data, prev, phase, GAIT_HZ, SWING, cmd)
    history = np.tile(frame, actor.history_frames)
    err2, upright, fell, peak_torque = [], 0, False, 0.0
    for _ in range(int(round(a.seconds / POLICY_DT))):
        data.ctrl[:], prev = actor.targets_rad(actor.action_means(history[None, :])[0])
        mujoco.mj_step(model, data, nstep=actor.substeps)
        peak_torque = max(peak_torque, robot.peak_torque_of_limit(data))
        phase = (phase + GAIT_HZ * POLICY_DT) % 1.0
        frame = actor.frame(robot, data, prev, phase, GAIT_HZ, SWING, cmd)
        history = np.concatenate([history[actor.frame_dim:], frame])
        if robot.fallen(data):
            fell = True
            break
        v = robot.base_velocity(data)
        err2.append([(cmd[0] - v[0]) ** 2, (cmd[1] - v[1]) ** 2])
        upright += 1
    e = np.array(err2) if err2 else np.zeros((1, 2))
    return {
        "command_m_s": [float(cmd[0]), float(cmd[1])],
        "fell": fell,
        "upright_s": upright * POLICY_DT,
        "rms_sagittal_m_s": float(np.sqrt(e[:, 0].mean())),
        "rms_coronal_m_s": float(np.sqrt(e[:, 1].mean())),
        "rms_planar_m_s": float(np.sqrt(e.sum(axis=1).mean())),
        "_sq": e.sum(axis=1).tolist(),
        "peak_torque_of_limit": peak_torque,
    }


def summary(trials, sq_sum_and_steps):
    """Fall fraction, and the RMS error pooled over every upright step (as `keyest eval`)."""
    pooled = [sq_sum_and_steps(t) for t in trials]
    sq = sum(p[0] for p in pooled)
    steps = sum(p[1] for p in pooled)
    return {
        "trials": len(trials),
        "fall_fraction": sum(t["fell"] for t in trials) / max(1, len(trials)),
        "rms_planar_m_s": math.sqrt(sq / steps) if steps else 0.0,
    }


def mujoco_summary(trials):
    return summary(trials, lambda t: (sum(t["_sq"]), len(t["_sq"])))


def keyest_summary(trials):
    """keyest's trials carry each one's RMS and upright time; weight by upright steps."""
    def sq(t):
        n = round(t["upright_s"] / POLICY_DT)
        return t["rms_planar_m_s"] ** 2 * n, n
    return summary(trials, sq)


rng = np.random.default_rng(a.seed)
keyest_trials = None
if a.keyest_eval:
    with open(a.keyest_eval) as f:
        keyest_trials = json.load(f)["tracking"]["trials"]
    commands = [t["command_m_s"] for t in keyest_trials]
else:
    commands = [[rng.uniform(-1.0, 1.2), rng.uniform(-0.3, 0.3)] for _ in range(a.commands)]

trials = []
print(f"{'command x,y m/s':>16} {'mujoco':>16} {'keyest':>16}")
for i, cmd in enumerate(commands):
    t = trial(np.array(cmd), rng.uniform(-math.pi, math.pi))
    trials.append(t)
    mj = f"{'fell' if t['fell'] else 'up'} {t['upright_s']:4.1f}s {t['rms_planar_m_s']:.2f}"
    ks = ""
    if keyest_trials:
        k = keyest_trials[i]
        ks = f"{'fell' if k['fell'] else 'up'} {k['upright_s']:4.1f}s {k['rms_planar_m_s']:.2f}"
    print(f"{cmd[0]:7.2f},{cmd[1]:6.2f}  {mj:>16} {ks:>16}", flush=True)

result = {
    "engine": "mujoco " + mujoco.__version__,
    "onnx": a.onnx,
    "sim_config": a.sim_config,
    "physics_dt_s": actor.pd_dt_s,
    "substeps": actor.substeps,
    "seconds": a.seconds,
    "all": mujoco_summary(trials),
    "forward": mujoco_summary([t for t in trials if t["command_m_s"][0] >= 0]),
    "backward": mujoco_summary([t for t in trials if t["command_m_s"][0] < 0]),
    "trials": [{k: v for k, v in t.items() if not k.startswith("_")} for t in trials],
}
if keyest_trials:
    result["keyest"] = {
        "all": keyest_summary(keyest_trials),
        "forward": keyest_summary([t for t in keyest_trials if t["command_m_s"][0] >= 0]),
        "backward": keyest_summary([t for t in keyest_trials if t["command_m_s"][0] < 0]),
    }
print(json.dumps({k: result[k] for k in ("engine", "all", "forward", "backward") + (("keyest",) if keyest_trials else ())}))
if a.out:
    with open(a.out, "w") as f:
        json.dump(result, f, indent=1)
