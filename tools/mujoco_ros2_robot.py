"""A Wukong-IV in MuJoCo as a ROS 2 robot on rmw_zenoh, driven by `keyest agent --interface ros2`.

An implementation independent of keyest's: the messages, their CDR bytes and their RIHS01 type
hashes are rosbags' (PyPI, its own serializer and ROS 2 Jazzy's message definitions), the
transport is Python's eclipse-zenoh, and the keys, attachments and graph tokens follow
rmw_zenoh's design as this script writes them. Every policy period, in free-running real time,
the robot publishes `sensor_msgs/JointState` on /joint_states (joints in a shuffled order: the
agent must match them by name) and `sensor_msgs/Imu` on /imu/data, each with rmw_zenoh's
attachment; it applies the newest `std_msgs/Float64MultiArray` from
/forward_position_controller/commands (in the controller's own joint order, which the agent's
config sets to the reverse of the policy's) with the robot's PD at 1 kHz, and takes
`geometry_msgs/Twist` from the operator on /cmd_vel.

Checks, each a failure (exit 1) when it does not hold:
- the agent's node and endpoints are in the ROS 2 graph (its liveliness tokens, with the type
  hashes rosbags computes);
- trials (`--trials`, KIND:SECONDS; `stand`, `walk` forward `--walk-m-s`), each a fresh robot
  after a random pause: no fall, a walk within `--walk-tolerance-m-s` of its command;
- bad input while the robot stands (malformed CDR, wrong array lengths, NaN, a missing and an
  extra joint, a publisher of std_msgs/String on /joint_states, a NaN cmd_vel, a flood of
  states): each refused by its reason in the agent's status, the robot still standing, the
  loop on its deadline; then a silence longer than the staleness limit, which the agent damps;
- the agent's telemetry as ROS 2 messages: live on its topics (`sensor_msgs/JointState` of the
  commanded joints, `geometry_msgs/TwistStamped` of its base velocity estimate), decoded by
  rosbags; and its `--record-format ros2` recording read by the `mcap` reader with
  `mcap-ros2-support`'s decoder (which parses the `ros2msg` schemas itself): every message
  decodes, the commanded joints match the targets the robot received.

Usage: python3 tools/mujoco_ros2_robot.py --keyest target/release/keyest --model models/key2-batch98k [--out RESULT.json]
(needs mujoco, eclipse-zenoh, rosbags, mcap, mcap-ros2-support and numpy from PyPI)
"""
import argparse
import json
import random
import struct
import subprocess
import sys
import tempfile
import threading
import time

import mujoco
import numpy as np
import zenoh
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore

from wukong_mujoco import JOINT_NAMES, Wukong, load_config, need, zenoh_peer

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--model", required=True, help="a model directory (keyest agent --model)")
ap.add_argument("--keyest", required=True, help="the keyest binary: the script starts the agent")
ap.add_argument("--robot-id", default="ros0")
ap.add_argument("--endpoint", default="tcp/127.0.0.1:7465")
ap.add_argument("--domain", type=int, default=0)
ap.add_argument("--trials", default="stand:8,walk:8")
ap.add_argument("--walk-m-s", type=float, default=0.5)
ap.add_argument("--walk-tolerance-m-s", type=float, default=0.25)
ap.add_argument("--physics-dt-s", type=float, default=0.001)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--agent-log", default="target/mujoco-ros2-agent.log")
ap.add_argument("--urdf", default="sim/assets/wukong4.urdf")
ap.add_argument("--record", default="target/mujoco-ros2-agent.mcap", help="the agent's ROS 2 recording")
ap.add_argument("--out")
a = ap.parse_args()

sim_path = f"{a.model}/sim.toml"
sim = load_config(sim_path)
kp = need(sim, sim_path, "control", "kp_nm_rad")
kd = need(sim, sim_path, "control", "kd_nms_rad")
DEFAULT = np.array(need(sim, sim_path, "control", "default_angle_rad") * 2)
robot = Wukong(sim, sim_path, kp * 2, kd * 2, pd_dt_s=a.physics_dt_s, urdf=a.urdf)
POLICY_DT = need(sim, sim_path, "physics", "dt_s") * need(sim, sim_path, "physics", "substeps")
SUBSTEPS = int(round(POLICY_DT / a.physics_dt_s))
N = len(JOINT_NAMES)
rng = random.Random(a.seed)

ts = get_typestore(Stores.ROS2_JAZZY)
T = ts.types
JS, IMU, TWIST = "sensor_msgs/msg/JointState", "sensor_msgs/msg/Imu", "geometry_msgs/msg/Twist"
F64A, STRING = "std_msgs/msg/Float64MultiArray", "std_msgs/msg/String"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"


def dds(name):
    pkg, _, typ = name.split("/")
    return f"{pkg}::msg::dds_::{typ}_"


def key(topic, name):
    return f"{a.domain}/{topic.strip('/')}/{dds(name)}/{ts.hash_rihs01(name)}"


# The controller's joint order: the reverse of the policy's (the agent maps by name).
COMMAND_JOINTS = list(reversed(JOINT_NAMES))
config = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)
config.write("[ros2]\ncommand_joints = [%s]\n" % ", ".join(f'"{j}"' for j in COMMAND_JOINTS))
config.close()
agent = subprocess.Popen(
    [a.keyest, "agent", "--interface", "ros2", "--config", config.name, "--id", a.robot_id,
     "--model", a.model, "--listen", a.endpoint, "--allow-unsigned-weights", "--seconds", "3600",
     "--ros-domain-id", str(a.domain), "--record", a.record, "--record-format", "ros2"],
    stdout=subprocess.PIPE, stderr=open(a.agent_log, "w"), text=True)

session = zenoh_peer(a.endpoint)
GID = bytes(rng.getrandbits(8) for _ in range(16))
seq = {"n": 0}


def put(pub, payload):
    seq["n"] += 1
    pub.put(bytes(payload), attachment=struct.pack("<qqB16s", seq["n"], time.time_ns(), 16, GID))


# The robot's publishers wait for room rather than drop when the link is full, so no bad sample
# is lost in the robot's own send queue; the flood's publisher drops, as a real flood would.
BLOCK = zenoh.CongestionControl.BLOCK
js_pub = session.declare_publisher(key("/joint_states", JS), express=True, congestion_control=BLOCK)
imu_pub = session.declare_publisher(key("/imu/data", IMU), express=True, congestion_control=BLOCK)
cmd_pub = session.declare_publisher(key("/cmd_vel", TWIST), congestion_control=BLOCK)
wrong_pub = session.declare_publisher(key("/joint_states", STRING), congestion_control=BLOCK)
flood_pub = session.declare_publisher(key("/joint_states", JS), express=True)
latest = {"msg": None, "at": None, "refused": 0, "count": 0, "attachments_ok": 0, "latency_s": []}
last_state_at = {"t": None}
lock = threading.Lock()


def on_command(sample):
    now = time.monotonic()
    try:
        m = ts.deserialize_cdr(bytes(sample.payload.to_bytes()), F64A)
        data = np.array(m.data, dtype=float)
        assert data.shape == (N,)
    except Exception:
        with lock:
            latest["refused"] += 1
        return
    att = sample.attachment
    ok = att is not None and len(bytes(att.to_bytes())) == 33 and bytes(att.to_bytes())[16] == 16
    # Back to the policy's order from the controller's.
    targets = np.array([data[COMMAND_JOINTS.index(j)] for j in JOINT_NAMES])
    with lock:
        latest["msg"], latest["at"] = targets, now
        latest["count"] += 1
        latest["attachments_ok"] += ok
        if last_state_at["t"] is not None:
            latest["latency_s"].append(now - last_state_at["t"])


sub = session.declare_subscriber(key("/forward_position_controller/commands", F64A), on_command)

# The agent's telemetry topics, decoded by rosbags as they come.
telemetry = {"joint_targets": 0, "estimates": [], "refused": 0}


def on_joint_targets(sample):
    try:
        m = ts.deserialize_cdr(bytes(sample.payload.to_bytes()), JS)
        assert list(m.name) == list(JOINT_NAMES) and len(m.position) == N
    except Exception:
        telemetry["refused"] += 1
        return
    telemetry["joint_targets"] += 1


def on_estimate(sample):
    try:
        m = ts.deserialize_cdr(bytes(sample.payload.to_bytes()), TWIST_STAMPED)
    except Exception:
        telemetry["refused"] += 1
        return
    telemetry["estimates"].append((time.monotonic(), m.twist.linear.x, m.twist.linear.y))


tele_subs = [session.declare_subscriber(key("/keyest_agent/joint_targets", JS), on_joint_targets),
             session.declare_subscriber(key("/keyest_agent/base_lin_vel_estimate", TWIST_STAMPED), on_estimate)]


def stamp(t):
    return T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int((t % 1) * 1e9))


def header(t, frame):
    return T["std_msgs/msg/Header"](stamp=stamp(t), frame_id=frame)


def joint_state_msg(q, qd, names=None, t=0.0):
    names = names or JOINT_NAMES
    order = list(range(N))
    rng.shuffle(order)
    idx = {j: i for i, j in enumerate(JOINT_NAMES)}
    pick = [names[k] for k in order]
    pos = np.array([q[idx[j]] if j in idx else 0.0 for j in pick], dtype=np.float64)
    vel = np.array([qd[idx[j]] if j in idx else 0.0 for j in pick], dtype=np.float64)
    return T[JS](header=header(t, "base_link"), name=pick, position=pos, velocity=vel,
                 effort=np.zeros(0, dtype=np.float64))


def imu_msg(data, t=0.0):
    w, x, y, z = data.xquat[robot.base]
    _, omega = robot.imu(data)
    V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    cov = np.zeros(9, dtype=np.float64)
    return T[IMU](header=header(t, "imu_link"), orientation=Q(x=x, y=y, z=z, w=w),
                  orientation_covariance=cov, angular_velocity=V(x=omega[0], y=omega[1], z=omega[2]),
                  angular_velocity_covariance=cov, linear_acceleration=V(x=0.0, y=0.0, z=9.81),
                  linear_acceleration_covariance=cov)


def twist_msg(vx, vy=0.0, yaw=0.0):
    V = T["geometry_msgs/msg/Vector3"]
    return T[TWIST](linear=V(x=vx, y=vy, z=0.0), angular=V(x=0.0, y=0.0, z=yaw))


def publish_state(data, t):
    q, qd = robot.joint_state(data)
    put(js_pub, ts.serialize_cdr(joint_state_msg(q, qd, t=t), JS))
    put(imu_pub, ts.serialize_cdr(imu_msg(data, t), IMU))
    with lock:
        last_state_at["t"] = time.monotonic()


def status():
    for r in session.get(f"keyest/robot/{a.robot_id}/status", timeout=2.0):
        if r.ok is not None:
            return json.loads(bytes(r.ok.payload.to_bytes()))
    return None


def graph():
    tokens = []
    for r in session.liveliness().get(f"@ros2_lv/{a.domain}/**", timeout=2.0):
        if r.ok is not None:
            tokens.append(str(r.ok.key_expr))
    return tokens


def step(data, k, t0, extra=None):
    """One policy period: state out, wait for the period's end, the newest targets applied."""
    publish_state(data, k * POLICY_DT)
    if extra:
        extra(k, data)
    time.sleep(max(0.0, t0 + (k + 1) * POLICY_DT - time.monotonic()))
    with lock:
        m = latest["msg"]
    for _ in range(SUBSTEPS):
        data.ctrl[:] = robot.joint_state(data)[0] if m is None else m
        mujoco.mj_step(robot.model, data)
    return m is not None


def run(kind, seconds, data=None, extra=None):
    vx = a.walk_m_s if kind == "walk" else 0.0
    data = data if data is not None else robot.reset(DEFAULT)
    with lock:
        latest["msg"] = None
    vel, fell_at = [], None
    t0 = time.monotonic()
    for k in range(int(round(seconds / POLICY_DT))):
        put(cmd_pub, ts.serialize_cdr(twist_msg(vx), TWIST))
        step(data, k, t0, extra)
        if fell_at is None and robot.fallen(data):
            fell_at = (k + 1) * POLICY_DT
            break
        vel.append(robot.base_velocity(data))
    v = np.array(vel[len(vel) // 2:]) if vel else np.zeros((1, 2))
    half = t0 + seconds / 2
    est = [e[1] for e in telemetry["estimates"] if e[0] > half and e[0] < time.monotonic()]
    return data, {"estimate_x_second_half_m_s": float(np.mean(est)) if est else None,
                  "kind": kind, "seconds": seconds, "command_m_s": vx, "fell": fell_at is not None,
                  "fell_at_s": fell_at, "mean_velocity_second_half_m_s": [float(v[:, 0].mean()),
                                                                          float(v[:, 1].mean())]}


failures = []
# Up: the agent answers states with targets.
data = robot.reset(DEFAULT)
t0 = time.monotonic()
k = 0
while latest["count"] == 0:
    step(data, k, t0)
    k += 1
    if time.monotonic() - t0 > 90:
        sys.exit("no commands from the agent within 90 s (see %s)" % a.agent_log)
tokens = graph()
want = [("NN", None), ("MS", ("%joint_states", JS)), ("MS", ("%imu%data", IMU)), ("MS", ("%cmd_vel", TWIST)),
        ("MP", ("%forward_position_controller%commands", F64A)),
        ("MP", ("%keyest_agent%joint_targets", JS)), ("MP", ("%keyest_agent%base_lin_vel_estimate", TWIST_STAMPED))]
for kind, topic in want:
    found = [t for t in tokens if f"/{kind}/" in t and "keyest_agent" in t
             and (topic is None or f"/{topic[0]}/{dds(topic[1])}/{ts.hash_rihs01(topic[1])}/" in t)]
    if not found:
        failures.append(f"no {kind} token for {topic} in the graph: {tokens}")

trials = []
for spec in a.trials.split(","):
    kind, seconds = spec.split(":")
    time.sleep(rng.uniform(0.2, 1.7))  # no state: the agent damps, then takes over afresh
    _, t = run(kind, float(seconds))
    trials.append(t)
    print(f"{kind:>5} {t['seconds']:4.0f} s  {'FELL at %.2f s' % t['fell_at_s'] if t['fell'] else 'up':>14}"
          f"  v {t['mean_velocity_second_half_m_s'][0]:+.2f} m/s, estimated {t['estimate_x_second_half_m_s'] or 0:+.2f}",
          flush=True)
    if t["fell"]:
        failures.append(f"{kind} trial fell at {t['fell_at_s']:.2f} s")
    elif kind == "walk" and abs(t["mean_velocity_second_half_m_s"][0] - t["command_m_s"]) > a.walk_tolerance_m_s:
        failures.append(f"walk trial tracked {t['mean_velocity_second_half_m_s'][0]:.2f} for {t['command_m_s']}")

# Bad input while the robot stands; each reason's count in the agent's status afterwards.
before = status() or {}
ticks_before, misses_before = before.get("ticks", 0), before.get("deadline_misses", 0)
q0, qd0 = DEFAULT, np.zeros(N)
sent = {"malformed": 0, "wrong_length": 0, "non_finite": 0, "missing_joints": 0, "unknown_joints": 0,
        "wrong_type": 0, "cmd_vel": 0}


flood_s = []


def bad(k, data):
    which = (k // 10) % 8
    if which == 7 and k % 10 >= 5:
        # A flood: 500 copies of the current state, 100 in each of five periods (100 times the
        # state rate; the agent keeps the newest). All 500 at once took the robot's own loop
        # 6-30 ms, past the agent's 30 ms staleness limit with its next state, and the agent
        # rightly damped the standing robot to a fall.
        q, qd = robot.joint_state(data)
        raw = ts.serialize_cdr(joint_state_msg(q, qd), JS)
        t = time.monotonic()
        for _ in range(100):
            put(flood_pub, raw)
        flood_s.append(time.monotonic() - t)
        return
    if k % 10 != 5:
        return
    if which == 0:
        put(js_pub, b"\x00\x01\x00\x00garbage")
        sent["malformed"] += 1
    elif which == 1:
        m = joint_state_msg(q0, qd0)
        m.velocity = m.velocity[:5]
        put(js_pub, ts.serialize_cdr(m, JS))
        sent["wrong_length"] += 1
    elif which == 2:
        m = joint_state_msg(q0, qd0)
        m.position[3] = float("nan")
        put(js_pub, ts.serialize_cdr(m, JS))
        sent["non_finite"] += 1
    elif which == 3:
        m = joint_state_msg(q0, qd0)
        m.name, m.position, m.velocity = m.name[1:], m.position[1:], m.velocity[1:]
        put(js_pub, ts.serialize_cdr(m, JS))
        sent["missing_joints"] += 1
    elif which == 4:
        m = joint_state_msg(q0, qd0)
        m.name = m.name + ["head_pan"]
        m.position, m.velocity = np.append(m.position, 0.0), np.append(m.velocity, 0.0)
        put(js_pub, ts.serialize_cdr(m, JS))
        sent["unknown_joints"] += 1
    elif which == 5:
        put(wrong_pub, ts.serialize_cdr(T[STRING](data="not a joint state"), STRING))
        sent["wrong_type"] += 1
    else:
        put(cmd_pub, ts.serialize_cdr(twist_msg(float("nan")), TWIST))
        sent["cmd_vel"] += 1


# A fresh robot after a pause, as every trial: the agent damps, then takes over at phase 0 (a
# robot teleported to rest under a policy in mid-stride is a fall the agent cannot prevent).
time.sleep(0.5)
data, t = run("stand", 8.0, extra=bad)
t["kind"] = "stand under bad input"
trials.append(t)
print(f"stand under bad input: {'FELL' if t['fell'] else 'up'}", flush=True)
if t["fell"]:
    failures.append("the robot fell under bad input")
time.sleep(0.5)
after = status() or {}
by_reason = after.get("states_refused_by_reason", {})
for reason, n in sent.items():
    if by_reason.get(reason, 0) < n:
        failures.append(f"{n} {reason} samples sent, the agent counted {by_reason.get(reason, 0)}")
ticks = after.get("ticks", 0) - ticks_before
misses = after.get("deadline_misses", 0) - misses_before
if ticks > 0 and misses > 0.02 * ticks:
    failures.append(f"{misses} of {ticks} ticks missed their deadline under bad input")
# Silence past the staleness limit: the agent damps.
time.sleep(0.2)
s = status() or {}
if s.get("mode") != "damping" or "stale" not in s.get("mode_reason", ""):
    failures.append(f"silent robot, agent mode {s.get('mode')!r} ({s.get('mode_reason')!r})")

session.close()
agent.send_signal(2)
out, _ = agent.communicate(timeout=30)
report = json.loads(out[out.index("{"):])
if telemetry["joint_targets"] < 0.5 * latest["count"] or telemetry["refused"]:
    failures.append(f"live telemetry: {telemetry['joint_targets']} joint targets decoded "
                    f"({telemetry['refused']} not) for {latest['count']} commands")
if not telemetry["estimates"]:
    failures.append("no base velocity estimate on the live telemetry")

# The recording, read as ROS 2 tools read it.
recorded = {}
with open(a.record, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    profile = reader.get_header().profile
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        r = recorded.setdefault(channel.topic, {"type": schema.name, "encoding": schema.encoding,
                                                "message_encoding": channel.message_encoding, "n": 0})
        r["n"] += 1
        if channel.topic == "/keyest_agent/joint_targets":
            r.setdefault("names_ok", True)
            r["names_ok"] &= list(decoded.name) == list(JOINT_NAMES)
            # The same bytes through rosbags' own deserializer.
            again = ts.deserialize_cdr(bytes(message.data), JS)
            r.setdefault("rosbags_ok", True)
            r["rosbags_ok"] &= np.allclose(again.position, decoded.position)
if profile != "ros2":
    failures.append(f"recording profile {profile!r}, not ros2")
for topic, t in [("/keyest_agent/joint_targets", JS), ("/keyest_agent/joint_measured", JS),
                 ("/keyest_agent/base_lin_vel_estimate", TWIST_STAMPED), ("/cmd_vel", TWIST)]:
    r = recorded.get(topic)
    if not r or r["n"] == 0 or r["type"] != t or r["encoding"] != "ros2msg" or r["message_encoding"] != "cdr":
        failures.append(f"recording: {topic} as {t}: {r}")
jt = recorded.get("/keyest_agent/joint_targets", {})
if not (jt.get("names_ok") and jt.get("rosbags_ok")):
    failures.append(f"recording: joint targets do not decode alike: {jt}")
lat = np.array(latest["latency_s"]) * 1e3
result = {"trials": trials, "refused_sent": sent, "agent_refused_by_reason": by_reason,
          "graph_tokens": tokens, "commands_received": latest["count"],
          "commands_with_attachment": latest["attachments_ok"], "commands_refused": latest["refused"],
          "state_to_command_ms": {"mean": float(lat.mean()), "p50": float(np.percentile(lat, 50)),
                                  "p99": float(np.percentile(lat, 99))} if lat.size else None,
          "telemetry_live": {"joint_targets": telemetry["joint_targets"],
                             "estimates": len(telemetry["estimates"]), "refused": telemetry["refused"]},
          "flood_100_put_s": flood_s, "recording": recorded, "agent_report": report, "failures": failures}
if latest["refused"]:
    failures.append(f"{latest['refused']} commands rosbags could not decode as {F64A} of {N}")
if latest["attachments_ok"] != latest["count"]:
    failures.append(f"{latest['count'] - latest['attachments_ok']} commands without rmw_zenoh's attachment")
print(f"agent: {report['ticks']} ticks, {report['deadline_misses']} deadline misses, refused by reason "
      f"{report.get('states_refused_by_reason')}; {latest['count']} commands decoded by rosbags; state to "
      f"command {result['state_to_command_ms']}")
if a.out:
    with open(a.out, "w") as f:
        json.dump(result, f, indent=1)
for f in failures:
    print("FAIL:", f)
sys.exit(1 if failures else 0)
