"""Wukong-IV in MuJoCo, built from the same URDF and simulator config keyest trains with.

Shared by tools/sim2sim_mujoco.py (a policy run by an independent numpy/onnxruntime actor),
tools/mujoco_bridge_robot.py (a robot behind keyest's Zenoh bridge, driven by `keyest agent`)
and the probes (tools/*_probe.py: one exported actor, trials from rest under held commands).
What is the same as keyest's simulator: the URDF (MuJoCo's importer fuses the fixed links), the
PD law tau = kp (target - q) - kd qdot at the physics rate clipped at the URDF effort limits
(position actuators with an affine bias and a force range), the rotor armature, joint damping,
gravity, the measured quantities (projected gravity and angular velocity in the base frame,
joint positions and velocities), the fall rule (base height under `fall_height_m` or tilt over
`fall_tilt_rad`, or a forbidden link touching the ground) and the velocity measure (base-frame
planar velocity of the base's centre of mass). What differs is the engine: MuJoCo's soft
contacts and joint limits against keyest's.
"""
import argparse
import json
import math
import sys

import mujoco
import numpy as np

from keyest_config import load_config  # noqa: F401 (re-exported for the tools)

# The policy's joints in action order (keyest_proto::JOINT_NAMES): right leg, then left.
JOINT_NAMES = [f"{j}_{side}" for side in "RL"
               for j in ("Hip_Z", "Hip_X", "Hip_Y", "Knee", "Ankle_Y", "Ankle_X")]


def need(sim, path, section, key):
    try:
        return sim[section][key]
    except KeyError:
        sys.exit(f"{path}: no [{section}] {key} (give a config written out in full, as "
                 "models/<name>/sim.toml are, or `keyest sim --print-default-config`'s)")


class Wukong:
    """The robot on flat ground: model, the joints' addresses, and what a driver measures."""

    def __init__(self, sim, sim_path, kp, kd, joints=JOINT_NAMES, pd_dt_s=None,
                 urdf="sim/assets/wukong4.urdf"):
        self.joints = list(joints)
        self.pd_dt_s = pd_dt_s or need(sim, sim_path, "physics", "dt_s")
        self.fall_height_m = need(sim, sim_path, "episode", "fall_height_m")
        self.fall_tilt_rad = need(sim, sim_path, "episode", "fall_tilt_rad")
        self.init_height_m = need(sim, sim_path, "episode", "init_base_height_m")
        forbidden = set(need(sim, sim_path, "episode", "forbidden_contact_links"))
        spec = mujoco.MjSpec.from_file(urdf)
        spec.option.timestep = self.pd_dt_s
        spec.option.gravity = [0.0, 0.0, -need(sim, sim_path, "physics", "gravity_m_s2")]
        spec.body("SACRUM").add_freejoint()
        for g in spec.geoms:
            g.contype, g.conaffinity = 1, 0
        armature = need(sim, sim_path, "physics", "armature_kg_m2")
        damping = need(sim, sim_path, "physics", "joint_damping_nms")
        for k, name in enumerate(self.joints):
            j = spec.joint(name)
            j.armature = armature
            j.damping = [damping] * 3
            act = spec.add_actuator()
            act.name, act.target = name, name
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
            act.gainprm[0] = kp[k]
            act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            act.biasprm[0], act.biasprm[1], act.biasprm[2] = 0.0, -kp[k], -kd[k]
            act.forcelimited = True
            effort = j.actfrcrange[1] if j.actfrcrange[1] > 0 else 1e9
            act.forcerange = [-effort, effort]
        ground = spec.worldbody.add_geom()
        ground.name = "ground"
        ground.type = mujoco.mjtGeom.mjGEOM_PLANE
        ground.size = [0, 0, 1]
        ground.contype, ground.conaffinity = 0, 1
        ground.friction = [1.0, 0.005, 0.0001]
        m = self.model = spec.compile()
        self.kp, self.kd = np.array(kp, dtype=float), np.array(kd, dtype=float)
        self.efforts = np.array([float(m.actuator_forcerange[k][1]) for k in range(len(self.joints))])
        self.base = m.body("SACRUM").id
        self.feet = [m.body(f"FOOT_{side}").id for side in "RL"]
        self.qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in self.joints])
        self.vadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in self.joints])
        self.ground = m.geom("ground").id
        self.forbidden_bodies = {m.body(n).id for n in forbidden
                                 if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) >= 0}

    def reset(self, default_rad, yaw_rad=0.0):
        """A fresh robot at rest: base at the initial height, joints at `default_rad`."""
        data = mujoco.MjData(self.model)
        data.qpos[2] = self.init_height_m
        data.qpos[3:7] = [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]
        data.qpos[self.qadr] = default_rad
        data.ctrl[:] = default_rad
        mujoco.mj_forward(self.model, data)
        return data

    def imu(self, data):
        """Gravity direction and angular velocity in the base frame."""
        rot = data.xmat[self.base].reshape(3, 3)  # body to world
        # A free joint's angular velocity is already in the body frame.
        return rot.T @ np.array([0.0, 0.0, -1.0]), np.array(data.qvel[3:6])

    def joint_state(self, data):
        return np.array(data.qpos[self.qadr]), np.array(data.qvel[self.vadr])

    def base_velocity(self, data):
        """Base-frame planar velocity of the base's centre of mass, m/s."""
        rot = data.xmat[self.base].reshape(3, 3)
        w_world = rot @ data.qvel[3:6]
        v = data.qvel[0:3] + np.cross(w_world, data.xipos[self.base] - data.xpos[self.base])
        return (rot.T @ v)[:2]

    def feet_in_base(self, data):
        """Each foot link's position relative to the base, in the base frame (right, left), m."""
        rot = data.xmat[self.base].reshape(3, 3)
        return [rot.T @ (data.xpos[f] - data.xpos[self.base]) for f in self.feet]

    def fallen(self, data):
        up_z = data.xmat[self.base].reshape(3, 3)[2, 2]
        if data.qpos[2] < self.fall_height_m or math.acos(max(-1.0, min(1.0, up_z))) > self.fall_tilt_rad:
            return True
        for c in data.contact[: data.ncon]:
            pair = {self.model.geom_bodyid[c.geom1], self.model.geom_bodyid[c.geom2]}
            if self.model.geom_bodyid[self.ground] in pair and pair & self.forbidden_bodies:
                return True
        return False

    def peak_torque_of_limit(self, data):
        return float(np.max(np.abs(data.actuator_force) / self.efforts))


def zenoh_peer(endpoint):
    """A Zenoh peer session connected to `endpoint` only (no multicast scouting): how the
    robot tools reach the agent they start. zenoh is imported here, so the tools that only
    simulate need not install it."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


class OnnxActor:
    """A keyest actor exported with `keyest export --onnx`, and the frame it reads.

    Its metadata carries the frame layout and the control constants the weights trained with:
    PD targets are default + scale * clipped action, `substeps` physics steps a policy step,
    and the frame is the measured state, the previous clipped action, the gait phase as
    sin/cos and the command (scaled as the layout says). onnxruntime is imported here, so the
    tools that only simulate need not install it."""

    def __init__(self, path):
        import onnxruntime as ort

        self.session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        if "keyest.frame_layout" not in meta or "keyest.control" not in meta:
            sys.exit(f"{path}: no keyest.frame_layout / keyest.control metadata (export it with this keyest)")
        self.layout = json.loads(meta["keyest.frame_layout"])
        self.control = json.loads(meta["keyest.control"])
        c = self.control
        self.joints = self.layout["joint_names"]
        self.obs_fields = {f["name"]: f for f in self.layout["obs"]}
        self.cmd_fields = {f["name"]: f for f in self.layout["command"]}
        self.frame_dim = self.layout["frame_dim"]
        self.history_frames = self.layout["history_frames"]
        self.command_offset = self.layout["command_offset"]
        self.pd_dt_s = 1.0 / c["pd_hz"]
        self.substeps = int(round(c["pd_hz"] / c["policy_hz"]))
        self.policy_dt_s = self.pd_dt_s * self.substeps
        self.default_rad = np.array(c["default_angle_rad"])
        self.action_scale = np.array(c["action_scale"])
        self.action_clip = c["action_clip"]

    def robot(self, sim, sim_path, urdf="sim/assets/wukong4.urdf"):
        """The MuJoCo robot at this actor's PD gains and physics step."""
        return Wukong(sim, sim_path, self.control["kp_nm_rad"], self.control["kd_nms_rad"],
                      joints=self.joints, pd_dt_s=self.pd_dt_s, urdf=urdf)

    def _put(self, frame, fields, name, values, offset=0):
        f = fields[name]
        frame[offset + f["offset"]: offset + f["offset"] + f["len"]] = np.asarray(values) * f["scale"]

    def frame(self, robot, data, prev_action, phase, gait_hz, swing_ratio, cmd_xy, yaw_rate=0.0):
        """One actor frame of the robot's state now, under the gait signal and command."""
        gravity, ang_vel = robot.imu(data)
        q, qd = robot.joint_state(data)
        out = np.zeros(self.frame_dim, dtype=np.float32)
        o, c, k = self.obs_fields, self.cmd_fields, self.command_offset
        self._put(out, o, "projected_gravity", gravity)
        self._put(out, o, "base_ang_vel", ang_vel)
        self._put(out, o, "joint_pos", q - self.default_rad)
        self._put(out, o, "joint_vel", qd)
        self._put(out, o, "prev_action", prev_action)
        self._put(out, c, "gait_phase", [math.sin(2 * math.pi * phase), math.cos(2 * math.pi * phase)], k)
        self._put(out, c, "gait_frequency_hz", [gait_hz], k)
        self._put(out, c, "swing_ratio", [swing_ratio], k)
        self._put(out, c, "lin_vel_xy", cmd_xy, k)
        self._put(out, c, "yaw_rate", [yaw_rate], k)
        return out

    def with_command(self, history, cmd_xy):
        """The same history with every frame's planar velocity command replaced."""
        f = self.cmd_fields["lin_vel_xy"]
        h = np.array(history, dtype=np.float32).reshape(self.history_frames, self.frame_dim)
        start = self.command_offset + f["offset"]
        h[:, start: start + f["len"]] = np.asarray(cmd_xy) * f["scale"]
        return h.reshape(-1)

    def action_means(self, histories):
        """Action means (before clipping) of a batch of histories, [N, joints]."""
        return self.session.run(["action_mean"], {"history": np.asarray(histories, dtype=np.float32)})[0]

    def targets_rad(self, action):
        """PD targets of an action: default + scale * clipped action (NaN taken as 0)."""
        act = np.clip(np.nan_to_num(action), -self.action_clip, self.action_clip)
        return self.default_rad + self.action_scale * act, act.astype(np.float32)


def probe_arguments(doc, seconds):
    """The probes' shared command line: the actor, the simulator config it trained with, the
    trial length and where to write the JSON; a probe adds its own flags to it."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("onnx", help="the actor, as `keyest export --onnx` writes it")
    ap.add_argument("sim_config", help="the simulator config it trained with, written out in full")
    ap.add_argument("--seconds", type=float, default=seconds, help="each trial's length, s")
    ap.add_argument("--json", help="write the figures here too")
    return ap


class Probe:
    """An exported actor on the nominal robot in MuJoCo, at its own gains, under the gait clock of
    the simulator config it trained with."""

    def __init__(self, onnx_path, sim_path):
        self.actor = OnnxActor(onnx_path)
        sim = load_config(sim_path)
        self.gait_hz = need(sim, sim_path, "gait", "frequency_hz")[0]
        self.swing_ratio = need(sim, sim_path, "gait", "swing_ratio")[0]
        self.robot = self.actor.robot(sim, sim_path)

    def steps(self, seconds):
        """Policy steps in `seconds`."""
        return int(round(seconds / self.actor.policy_dt_s))

    def trial(self, cmd_xy):
        return Trial(self, cmd_xy)


class Trial:
    """One robot from rest at phase 0 under a held planar command, a policy step at a time; the
    history starts as its first frame repeated, as keyest's does after a reset."""

    def __init__(self, probe, cmd_xy):
        self.probe, self.cmd_xy = probe, cmd_xy
        actor = probe.actor
        self.data = probe.robot.reset(actor.default_rad)
        self.prev_action = np.zeros(len(actor.joints), dtype=np.float32)
        self.phase = 0.0
        self.history = np.tile(self.frame(), actor.history_frames)

    def frame(self):
        p = self.probe
        return p.actor.frame(p.robot, self.data, self.prev_action, self.phase, p.gait_hz,
                             p.swing_ratio, self.cmd_xy)

    def act(self, target_rad, action, edit_frame=None):
        """Holds the PD targets `target_rad` for one policy step (`action`, the clipped action,
        goes into the next frame), moves the gait clock on and appends the new frame to the
        history, after `edit_frame(frame)` where given. True once the robot has fallen."""
        p, actor = self.probe, self.probe.actor
        self.prev_action = action
        self.data.ctrl[:] = target_rad
        mujoco.mj_step(p.robot.model, self.data, nstep=actor.substeps)
        self.phase = (self.phase + p.gait_hz * actor.policy_dt_s) % 1.0
        frame = self.frame()
        if edit_frame is not None:
            edit_frame(frame)
        self.history = np.concatenate([self.history[actor.frame_dim:], frame])
        return p.robot.fallen(self.data)
