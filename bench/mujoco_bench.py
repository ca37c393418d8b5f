"""MuJoCo reference for keyest's simulator benchmark.

Steps the same URDF (sim/assets/wukong4.urdf, static links fused by MuJoCo's URDF importer) with
the same PD gains (x3, the stand-in controller's), armature, effort limits, dt and substeps, and
the same 100 Hz ankle-pitch feedback, on flat and on rough ground. PD runs inside mj_step
(position actuators with damping), so Python is touched once per policy step. Prints JSON lines.
"""
import json
import sys
import time

import mujoco
import numpy as np

URDF = sys.argv[1] if len(sys.argv) > 1 else "sim/assets/wukong4.urdf"
SECONDS = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0

JOINTS = ["Hip_Z_R", "Hip_X_R", "Hip_Y_R", "Knee_R", "Ankle_Y_R", "Ankle_X_R",
          "Hip_Z_L", "Hip_X_L", "Hip_Y_L", "Knee_L", "Ankle_Y_L", "Ankle_X_L"]
KP = [100.0, 80.0, 240.0, 240.0, 80.0, 80.0]
KD = [1.0, 1.0, 2.5, 4.0, 1.6, 1.6]
EFFORT = [84.0, 84.0, 84.0, 180.0, 28.0, 28.0]
DEFAULT = [0.0, -0.08, -0.4, 0.95, -0.44, 0.04]
GAIN_SCALE = 3.0
ARMATURE = 0.01
ROUGH_M = 0.01  # keyest's rough-slope column at level 0: no slope, +-1 cm


def build(dt, rough):
    spec = mujoco.MjSpec.from_file(URDF)
    spec.option.timestep = dt
    spec.body("SACRUM").add_freejoint()
    for g in spec.geoms:
        g.contype, g.conaffinity = 1, 0
    for k, name in enumerate(JOINTS):
        j = spec.joint(name)
        j.armature = ARMATURE
        j.damping = [0.0, 0.0, 0.0]
        a = spec.add_actuator()
        a.name = name
        a.target = name
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        kp, kd = KP[k % 6] * GAIN_SCALE, KD[k % 6] * GAIN_SCALE
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.gainprm[0] = kp
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.biasprm[0], a.biasprm[1], a.biasprm[2] = 0.0, -kp, -kd
        a.forcelimited = True
        a.forcerange = [-EFFORT[k % 6], EFFORT[k % 6]]
    if rough:
        n = 161  # 8 m at 0.05 m, as keyest's rough tiles
        rng = np.random.default_rng(0)
        h = rng.uniform(-ROUGH_M, ROUGH_M, size=(n, n))
        top = ROUGH_M
        hf = spec.add_hfield()
        hf.name = "rough"
        hf.nrow, hf.ncol = n, n
        hf.size = [4.0, 4.0, 2 * top, 0.1]
        hf.userdata = ((h + top) / (2 * top)).flatten().tolist()
        g = spec.worldbody.add_geom()
        g.type = mujoco.mjtGeom.mjGEOM_HFIELD
        g.hfieldname = "rough"
        g.pos = [0, 0, -top]
    else:
        g = spec.worldbody.add_geom()
        g.type = mujoco.mjtGeom.mjGEOM_PLANE
        g.size = [0, 0, 1]
    g.contype, g.conaffinity = 0, 1
    g.friction = [1.0, 0.005, 0.0001]
    model = spec.compile()
    return model


def run(dt, substeps, rough):
    model = build(dt, rough)
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[model.joint(n).id] for n in JOINTS]
    for k, adr in enumerate(qadr):
        data.qpos[adr] = DEFAULT[k % 6]
    data.qpos[2] = 0.72
    mujoco.mj_forward(model, data)
    ctrl = np.array([DEFAULT[k % 6] for k in range(12)])
    steps = int(round(SECONDS / (dt * substeps)))
    stood = steps
    falls = 0
    qpos0 = data.qpos.copy()
    t0 = time.perf_counter()
    for i in range(steps):
        q = data.qpos[3:7]  # w, x, y, z
        w, x, y, z = q
        # Pitch of the heading frame and the pitch rate in the base frame.
        fx = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
        yaw = np.arctan2(fx[1], fx[0])
        cy, sy = np.cos(yaw), np.sin(yaw)
        lx = np.array([cy * fx[0] + sy * fx[1], -sy * fx[0] + cy * fx[1], fx[2]])
        pitch = np.arctan2(-lx[2], lx[0])
        rate = data.qvel[4]  # free joint angular velocity is in the body frame
        c = ctrl.copy()
        c[4] += pitch + 0.1 * rate
        c[10] += pitch + 0.1 * rate
        data.ctrl[:] = c
        mujoco.mj_step(model, data, nstep=substeps)
        if data.qpos[2] < 0.45:
            # Reset as keyest's env does after a fall.
            stood = min(stood, i + 1)
            falls += 1
            mujoco.mj_resetData(model, data)
            data.qpos[:] = qpos0
            mujoco.mj_forward(model, data)
    wall = time.perf_counter() - t0
    return {
        "engine": "mujoco", "version": mujoco.__version__, "terrain": "rough" if rough else "flat",
        "dt_ms": dt * 1e3, "substeps": substeps, "policy_steps": steps,
        "policy_steps_per_s": steps / wall, "us_per_physics_step": wall / (steps * substeps) * 1e6,
        "stood_s": stood * dt * substeps, "falls": falls, "base_height_m": float(data.qpos[2]) - (0.0),
    }


if __name__ == "__main__":
    for dt, sub in [(0.001, 10), (0.002, 5)]:
        for rough in [False, True]:
            print(json.dumps(run(dt, sub, rough)), flush=True)
