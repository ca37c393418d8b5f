"""A Wukong-IV in MuJoCo behind keyest's Zenoh bridge, driven by `keyest agent --interface zenoh-bridge`.

The driver is written from the bridge's wire format alone (keyest_proto::wire: an 8-byte header
of magic, version and kind, then little-endian fields):
every policy period, in free-running real time, it publishes the measured state on
`keyest/robot/<id>/state`, applies the newest `joint_targets` it holds for the next period
(PD at the robot's own rate, 1 kHz by default; a damping message or no message: Kp = 0, the
joints only damped), and publishes the trial's velocity command on `cmd_vel`. Each trial is a
fresh robot at rest at the default pose, after a pause of random length in which the agent
sees no state and damps: the policy takes over at a moment the agent does not choose, as on a
robot switched on by hand.

Trials (`--trials`, comma-separated KIND:SECONDS): `stand` (command 0), `walk` (`--walk-m-s`
forward), `back` (`--back-m-s`), `side` (`--side-m-s` lateral), and `fall` (standing, then
the base thrown sideways at 3 m/s after 1 s: a fall the agent must count). With `--keyest`
the script starts the agent itself on loopback and reads its report at the end.

Exit status 1 when a trial other than `fall` fell, a `walk` trial's mean forward velocity over
its second half is further than `--walk-tolerance-m-s` from the command, a `fall` trial did not
fall, or (with `--keyest`) the agent's report counts other falls than the driver saw.

Usage: python3 tools/mujoco_bridge_robot.py --keyest target/release/keyest --model models/key2-recipe \\
         [--trials stand:10,walk:10] [--out RESULT.json]
       python3 tools/mujoco_bridge_robot.py --sim-config SIM.toml --endpoint tcp/HOST:PORT   (an agent already running)
(needs mujoco, eclipse-zenoh and numpy from PyPI)
"""
import argparse
import json
import os
import random
import struct
import subprocess
import sys
import threading
import time

import mujoco
import numpy as np

from wukong_mujoco import JOINT_NAMES, Wukong, load_config, need, zenoh_peer


MAGIC, WIRE_VERSION = b"KEYE", 4
KIND_ROBOT_STATE, KIND_JOINT_TARGETS, KIND_CMD_VEL = 3, 4, 5
N = len(JOINT_NAMES)

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--model", help="a model directory: the agent runs its newest checkpoint (keyest agent --model)")
ap.add_argument("--sim-config", help="the simulator config the policy trained with [default: the model's sim.toml]")
ap.add_argument("--robot-id", default="mujoco0")
ap.add_argument("--endpoint", default="tcp/127.0.0.1:7463",
                help="the agent's Zenoh endpoint (with --keyest the agent listens on it)")
ap.add_argument("--trials", default="stand:10,walk:10,stand:10,walk:10,stand:10,walk:10,fall:3")
ap.add_argument("--walk-m-s", type=float, default=0.5)
ap.add_argument("--back-m-s", type=float, default=-0.5)
ap.add_argument("--side-m-s", type=float, default=0.2)
ap.add_argument("--walk-tolerance-m-s", type=float, default=0.25)
ap.add_argument("--physics-dt-s", type=float, default=0.001, help="the robot's PD and physics step")
ap.add_argument("--pause-s", default="0.2,1.7", help="range of the pause before each trial, s")
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--keyest", help="start `KEYEST agent` on --endpoint and check its report")
ap.add_argument("--weights", help="the agent's weights file (with --keyest)")
ap.add_argument("--agent-log", default="runs/mujoco-bridge-agent.log",
                help="the agent's stderr (with --keyest; runs/ stays out of git)")
ap.add_argument("--urdf", default="sim/assets/wukong4.urdf")
ap.add_argument("--out")
a = ap.parse_args()
if a.sim_config is None:
    if a.model is None:
        sys.exit("give --sim-config, or --model DIR")
    a.sim_config = f"{a.model}/sim.toml"

sim = load_config(a.sim_config)
kp = need(sim, a.sim_config, "control", "kp_nm_rad")
kd = need(sim, a.sim_config, "control", "kd_nms_rad")
default6 = need(sim, a.sim_config, "control", "default_angle_rad")
DEFAULT = np.array(default6 * 2)
robot = Wukong(sim, a.sim_config, kp * 2, kd * 2, pd_dt_s=a.physics_dt_s, urdf=a.urdf)
POLICY_DT = need(sim, a.sim_config, "physics", "dt_s") * need(sim, a.sim_config, "physics", "substeps")
SUBSTEPS = int(round(POLICY_DT / a.physics_dt_s))


def header(kind):
    return MAGIC + struct.pack("<HBB", WIRE_VERSION, kind, 0)


def encode_state(seq, stamp_s, ang_vel, gravity, q, qd):
    return header(KIND_ROBOT_STATE) + struct.pack(
        "<Qd3f3f12f12f", seq, stamp_s, *ang_vel, *gravity, *q, *qd)


def encode_cmd(vx, vy, yaw):
    return header(KIND_CMD_VEL) + struct.pack("<3f", vx, vy, yaw)


def decode_targets(b):
    """(sequence, targets, damping, policy_version) or None for a message that is not one."""
    body = struct.calcsize("<Qd12fBQ")
    if len(b) != 8 + body or b[:4] != MAGIC or struct.unpack("<H", b[4:6])[0] != WIRE_VERSION \
            or b[6] != KIND_JOINT_TARGETS:
        return None
    v = struct.unpack("<Qd12fBQ", b[8:])
    return v[0], np.array(v[2:14]), bool(v[14]), v[15]


latest = {"msg": None, "refused": 0}
lock = threading.Lock()


def on_targets(sample):
    m = decode_targets(bytes(sample.payload.to_bytes()))
    with lock:
        if m is None:
            latest["refused"] += 1
        else:
            latest["msg"] = m


agent = None
if a.keyest:
    if not (a.weights or a.model):
        sys.exit("--keyest needs --weights FILE or --model DIR")
    policy = ["--model", a.model] if a.model else ["--weights", a.weights, "--sim-config", a.sim_config]
    os.makedirs(os.path.dirname(a.agent_log) or ".", exist_ok=True)
    agent = subprocess.Popen(
        [a.keyest, "agent", "--interface", "zenoh-bridge", "--id", a.robot_id, *policy,
         "--listen", a.endpoint,
         "--allow-unsigned-weights", "--seconds", "3600"],
        stdout=subprocess.PIPE, stderr=open(a.agent_log, "w"), text=True)

session = zenoh_peer(a.endpoint)
key = f"keyest/robot/{a.robot_id}"
state_pub = session.declare_publisher(f"{key}/state", express=True)
cmd_pub = session.declare_publisher(f"{key}/cmd_vel")
sub = session.declare_subscriber(f"{key}/joint_targets", on_targets)
rng = random.Random(a.seed)
pause = [float(x) for x in a.pause_s.split(",")]


def wait_for_agent(timeout_s=60.0):
    """Until the agent answers a state with targets (it is up and holds its weights)."""
    data = robot.reset(DEFAULT)
    t0 = time.monotonic()
    seq = 0
    while time.monotonic() - t0 < timeout_s:
        g, w = robot.imu(data)
        q, qd = robot.joint_state(data)
        state_pub.put(encode_state(seq, 0.0, w, g, q, qd))
        seq += 1
        time.sleep(POLICY_DT)
        with lock:
            m = latest["msg"]
        if m is not None and not m[2]:
            return
    sys.exit(f"no policy targets from the agent on {a.endpoint} within {timeout_s:.0f} s")


def command_of(kind):
    return {"walk": (a.walk_m_s, 0.0), "back": (a.back_m_s, 0.0),
            "side": (0.0, a.side_m_s)}.get(kind, (0.0, 0.0))


def trial(kind, seconds):
    vx, vy = command_of(kind)
    data = robot.reset(DEFAULT)
    with lock:
        latest["msg"] = None
    steps = int(round(seconds / POLICY_DT))
    vel, fell_at, damping_ticks, first_targets, seq = [], None, 0, [], 0
    t0 = time.monotonic()
    for k in range(steps):
        # The state of this instant, then the newest targets for the next period.
        g, w = robot.imu(data)
        q, qd = robot.joint_state(data)
        cmd_pub.put(encode_cmd(vx, vy, 0.0))
        state_pub.put(encode_state(seq, k * POLICY_DT, w, g, q, qd))
        seq += 1
        deadline = t0 + (k + 1) * POLICY_DT
        time.sleep(max(0.0, deadline - time.monotonic()))
        with lock:
            m = latest["msg"]
        damping = m is None or m[2]
        damping_ticks += damping
        if m is not None and not m[2] and len(first_targets) < 4:
            first_targets.append(float(np.max(np.abs(m[1] - DEFAULT))))
        for _ in range(SUBSTEPS):
            data.ctrl[:] = robot.joint_state(data)[0] if damping else m[1]
            mujoco.mj_step(robot.model, data)
        if kind == "fall" and k == int(round(1.0 / POLICY_DT)):
            data.qvel[1] += 3.0
        if fell_at is None and robot.fallen(data):
            fell_at = (k + 1) * POLICY_DT
        if fell_at is not None and kind != "fall":
            break
        vel.append(robot.base_velocity(data))
    v = np.array(vel[len(vel) // 2:]) if vel else np.zeros((1, 2))
    return {
        "kind": kind, "seconds": seconds, "command_m_s": [vx, vy],
        "fell": fell_at is not None, "fell_at_s": fell_at,
        "mean_velocity_second_half_m_s": [float(v[:, 0].mean()), float(v[:, 1].mean())],
        "damping_ticks": int(damping_ticks),
        "first_targets_max_offset_rad": first_targets,
        "late_s": max(0.0, time.monotonic() - t0 - seconds),
    }


wait_for_agent()
trials = []
for spec in a.trials.split(","):
    kind, seconds = spec.split(":")
    time.sleep(rng.uniform(*pause))  # the agent sees no state: stale, damping
    t = trial(kind, float(seconds))
    trials.append(t)
    vx, vy = t["mean_velocity_second_half_m_s"]
    print(f"{kind:>5} {t['seconds']:4.0f} s  {'FELL at %.2f s' % t['fell_at_s'] if t['fell'] else 'up':>14}"
          f"  v {vx:+.2f},{vy:+.2f} m/s  first targets off default {['%.2f' % x for x in t['first_targets_max_offset_rad']]}",
          flush=True)

failures = []
for t in trials:
    if t["kind"] == "fall":
        if not t["fell"]:
            failures.append("the fall trial did not fall")
        continue
    if t["fell"]:
        failures.append(f"{t['kind']} trial fell at {t['fell_at_s']:.2f} s")
    if t["kind"] != "stand":
        err = np.hypot(*(np.array(t["mean_velocity_second_half_m_s"]) - np.array(t["command_m_s"])))
        if err > a.walk_tolerance_m_s:
            failures.append(f"{t['kind']} trial tracked {t['mean_velocity_second_half_m_s']} for {t['command_m_s']}")
driver_falls = sum(t["fell"] for t in trials)
result = {"trials": trials, "driver_falls": driver_falls, "targets_refused": latest["refused"]}
session.close()
if agent is not None:
    agent.send_signal(2)
    out, _ = agent.communicate(timeout=30)
    report = json.loads(out[out.index("{"):])
    result["agent_report"] = report
    if report["robot_falls"] != driver_falls:
        failures.append(f"the agent counted {report['robot_falls']} falls, the driver saw {driver_falls}")
    if report["robot_falls_under_policy"] != driver_falls:
        failures.append(f"the agent counted {report['robot_falls_under_policy']} falls under the policy, "
                        f"the driver saw {driver_falls} (every trial's fall comes while the policy drives)")
    print(f"agent: {report['ticks']} ticks, {report['deadline_misses']} deadline misses, "
          f"{report['robot_falls']} falls counted, {report['damping_ticks']} damping ticks, "
          f"{report['states_refused']} states refused")
result["failures"] = failures
if a.out:
    with open(a.out, "w") as f:
        json.dump(result, f, indent=1)
for f in failures:
    print("FAIL:", f)
sys.exit(1 if failures else 0)
