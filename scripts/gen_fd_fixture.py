#!/usr/bin/env python3
"""Reference forward-dynamics fixtures for the G1 from Pinocchio (independent of our Rust code).

Loads assets/g1/g1_29dof.urdf with a free-flyer root at the pelvis and writes

  tests/fixtures/g1_fd_armature.json      rotor armature from assets/g1/g1_29dof.actuators.toml
  tests/fixtures/g1_fd_no_armature.json   armature zero

each ONE JSON object {"generator": ..., "input": INPUT, "output": OUTPUT}, where INPUT / OUTPUT are
exactly the input and output formats of `ceer sim forward-dynamics --input IN.json --output OUT.json`.
Both fixtures use the same 64 random states (numpy default_rng(0)); odd samples carry a 20 N force
on a hand link.  Conventions (all world-frame quantities at the base ORIGIN, i.e. the pelvis link
frame, not its centre of mass):

  base_lin_vel_world   velocity of the base origin, world frame
  base_ang_vel_world   angular velocity, world frame
  base_lin_acc_world   classical acceleration of the base origin, world frame (d/dt of the above)
  base_ang_acc_world   angular acceleration, world frame
  external force       force_world applied at point_world on the named link (or frame)

Requires: pip install pin numpy.  Run from anywhere:  python scripts/gen_fd_fixture.py
"""

import json
import os
import re
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
URDF = os.path.join(REPO, "assets", "g1", "g1_29dof.urdf")
ACTUATORS = os.path.join(REPO, "assets", "g1", "g1_29dof.actuators.toml")
OUT_DIR = os.path.join(REPO, "tests", "fixtures")

N_SAMPLES = 64
SEED = 0
GRAVITY = [0.0, 0.0, -9.81]
FORCE_N = 20.0
FORCE_OFFSET_MAX = 0.03  # m, random offset of the application point from the link frame origin
FORCE_LINKS = ["left_rubber_hand", "right_wrist_yaw_link", "left_hand_ee", "right_rubber_hand"]

STANDARD_JOINT_ORDER = [
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint",
    "left_knee_joint", "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint",
    "right_knee_joint", "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint", "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint", "right_wrist_pitch_joint", "right_wrist_yaw_joint",
]


# ----------------------------------------------------------------------------- model
def urdf_without_collisions(path):
    """URDF text with <collision> elements removed: urdfdom does not know <capsule> (it logs an
    error per link), and collision geometry plays no part in forward dynamics."""
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for c in link.findall("collision"):
            link.remove(c)
    return ET.tostring(root, encoding="unicode")


def read_armature(path):
    """The [armature] table of the actuators TOML (tomllib where available)."""
    try:
        import tomllib
        with open(path, "rb") as f:
            return {k: float(v) for k, v in tomllib.load(f)["armature"].items()}
    except ImportError:
        out, section = {}, None
        for line in open(path):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            m = re.fullmatch(r"\[(\w+)\]", line)
            if m:
                section = m.group(1)
            elif section == "armature":
                k, v = (s.strip() for s in line.split("=", 1))
                out[k] = float(v)
        return out


def read_limits(path):
    """name -> (lower, upper, effort, velocity) for the moving joints, in document order."""
    root = ET.parse(path).getroot()
    out = {}
    for j in root.findall("joint"):
        if j.get("type") in ("revolute", "prismatic"):
            lim = j.find("limit")
            out[j.get("name")] = tuple(float(lim.get(k)) for k in ("lower", "upper", "effort", "velocity"))
    return out


def build_model(armature):
    model = pin.buildModelFromXML(urdf_without_collisions(URDF), pin.JointModelFreeFlyer())
    model.gravity.linear = np.array(GRAVITY)
    names = [model.names[i] for i in range(1, model.njoints)]
    assert names[0] == "root_joint", names[0]
    joint_names = names[1:]
    assert joint_names == STANDARD_JOINT_ORDER, joint_names
    iq = {n: model.idx_qs[model.getJointId(n)] for n in joint_names}
    iv = {n: model.idx_vs[model.getJointId(n)] for n in joint_names}
    for n in joint_names:
        assert model.nqs[model.getJointId(n)] == 1 and model.nvs[model.getJointId(n)] == 1, n
    arm = np.zeros(model.nv)
    if armature is not None:
        assert set(armature) == set(joint_names), set(armature) ^ set(joint_names)
        for n, a in armature.items():
            arm[iv[n]] = a
    model.armature = arm
    return model, joint_names, iq, iv


# ----------------------------------------------------------------------------- math helpers
def quat_wxyz_to_matrix(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def skew(p):
    return np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])


def unit(rng, n):
    v = rng.standard_normal(n)
    return v / np.linalg.norm(v)


# ----------------------------------------------------------------------------- sampling
def make_inputs(model, joint_names, iq, limits, armature_flag):
    """Random states; identical for both fixtures (own rng seeded with SEED)."""
    rng = np.random.default_rng(SEED)
    data = model.createData()
    samples = []
    for i in range(N_SAMPLES):
        base_pos = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.5, 1.0)])
        quat = unit(rng, 4)
        if quat[0] < 0:
            quat = -quat
        lin_vel = rng.uniform(-1, 1, 3)
        ang_vel = rng.uniform(-1, 1, 3)
        jp = {n: rng.uniform(limits[n][0], limits[n][1]) for n in joint_names}
        jv = {n: rng.uniform(-2, 2) for n in joint_names}
        jt = {n: rng.uniform(-limits[n][2], limits[n][2]) for n in joint_names}
        forces = []
        if i % 2 == 1:
            link = FORCE_LINKS[(i // 2) % len(FORCE_LINKS)]
            f = FORCE_N * unit(rng, 3)
            offset = rng.uniform(0, FORCE_OFFSET_MAX) * unit(rng, 3)
            q = config_vector(model, iq, base_pos, quat, jp)
            pin.framesForwardKinematics(model, data, q)
            origin = data.oMf[model.getFrameId(link)].translation.copy()
            forces.append({"link": link, "force_world": f.tolist(),
                           "point_world": (origin + offset).tolist()})
        samples.append({
            "base_pos": base_pos.tolist(),
            "base_quat_wxyz": quat.tolist(),
            "base_lin_vel_world": lin_vel.tolist(),
            "base_ang_vel_world": ang_vel.tolist(),
            "joint_pos": {n: float(v) for n, v in jp.items()},
            "joint_vel": {n: float(v) for n, v in jv.items()},
            "joint_torque": {n: float(v) for n, v in jt.items()},
            "external_forces": forces,
        })
    return {"armature": armature_flag, "gravity": GRAVITY, "samples": samples}


def config_vector(model, iq, base_pos, quat_wxyz, joint_pos):
    q = pin.neutral(model)
    q[0:3] = base_pos
    w, x, y, z = quat_wxyz
    q[3:7] = [x, y, z, w]  # Pinocchio free flyer: [x y z qx qy qz qw]
    for n, v in joint_pos.items():
        q[iq[n]] = v
    return q


# ----------------------------------------------------------------------------- dynamics
def to_pinocchio(model, data, iq, iv, s):
    """(q, v, tau, fext, R) from one INPUT sample."""
    quat = np.array(s["base_quat_wxyz"])
    R = quat_wxyz_to_matrix(quat)
    q = config_vector(model, iq, s["base_pos"], quat, s["joint_pos"])
    v = np.zeros(model.nv)
    v[0:3] = R.T @ np.array(s["base_lin_vel_world"])  # velocity of the base origin, base frame
    v[3:6] = R.T @ np.array(s["base_ang_vel_world"])
    tau = np.zeros(model.nv)
    for n in s["joint_vel"]:
        v[iv[n]] = s["joint_vel"][n]
        tau[iv[n]] = s["joint_torque"][n]
    pin.forwardKinematics(model, data, q)
    assert np.allclose(data.oMi[1].rotation, R, atol=1e-14), "base rotation convention"
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    for ef in s["external_forces"]:
        fid = model.getFrameId(ef["link"])
        assert fid < model.nframes, ef["link"]
        j = model.frames[fid].parentJoint
        oMi = data.oMi[j]
        F = np.array(ef["force_world"])
        p = np.array(ef["point_world"])
        f_local = oMi.rotation.T @ F
        r_local = oMi.rotation.T @ (p - oMi.translation)
        fext[j] = fext[j] + pin.Force(f_local, np.cross(r_local, f_local))
    return q, v, tau, fext, R


def classical_base_acc(R, v, a):
    """World-frame classical acceleration of the base origin and angular acceleration."""
    v_loc, w_loc = v[0:3], v[3:6]
    return R @ (a[0:3] + np.cross(w_loc, v_loc)), R @ a[3:6]


def run(model, joint_names, iq, iv, inp, checks):
    data = model.createData()
    out = []
    for k, s in enumerate(inp["samples"]):
        q, v, tau, fext, R = to_pinocchio(model, data, iq, iv, s)
        a = pin.aba(model, data, q, v, tau, fext).copy()
        lin, ang = classical_base_acc(R, v, a)
        out.append({"base_lin_acc_world": lin.tolist(), "base_ang_acc_world": ang.tolist(),
                    "joint_acc": [float(a[iv[n]]) for n in joint_names]})

        # --- check 1: inverse dynamics returns the applied torques (zero on the free flyer)
        tau_id = pin.rnea(model, data, q, v, a, fext)
        res = np.max(np.abs(tau_id - tau))
        checks["rnea_residual"] = max(checks.get("rnea_residual", 0.0), res)
        checks["rnea_residual_rel"] = max(checks.get("rnea_residual_rel", 0.0),
                                          res / max(1.0, np.max(np.abs(tau))))

        # --- check 2: CRBA + bias forces (independent path), armature on M's diagonal
        M = pin.crba(model, data, q).copy()
        M = np.triu(M) + np.triu(M, 1).T
        b = pin.rnea(model, data, q, v, np.zeros(model.nv), fext)
        a_crba = np.linalg.solve(M, tau - b)
        checks["crba_vs_aba_rel"] = max(checks.get("crba_vs_aba_rel", 0.0),
                                        np.max(np.abs(a_crba - a)) / np.max(np.abs(a)))

        # --- check 3: external-force convention = J_point^T F with the world-frame point Jacobian
        if s["external_forces"]:
            pin.computeJointJacobians(model, data, q)
            gen = np.zeros(model.nv)
            for ef in s["external_forces"]:
                j = model.frames[model.getFrameId(ef["link"])].parentJoint
                J = pin.getJointJacobian(model, data, j, pin.ReferenceFrame.WORLD)
                p = np.array(ef["point_world"])
                Jp = J[0:3] - skew(p) @ J[3:6]  # linear velocity of the material point at p
                gen += Jp.T @ np.array(ef["force_world"])
            no_f = pin.rnea(model, data, q, v, a)
            res_f = np.max(np.abs((no_f - tau_id) - gen))
            checks["fext_jacobian_residual"] = max(checks.get("fext_jacobian_residual", 0.0), res_f)

        # --- check 4: finite difference of the base origin's world velocity (and angular velocity)
        dt = 1e-7
        q1 = pin.integrate(model, q, v * dt)
        v1 = v + a * dt
        R1 = pin.Quaternion(q1[6], q1[3], q1[4], q1[5]).toRotationMatrix()
        fd_lin = (R1 @ v1[0:3] - R @ v[0:3]) / dt
        fd_ang = (R1 @ v1[3:6] - R @ v[3:6]) / dt
        err = max(np.max(np.abs(fd_lin - lin)), np.max(np.abs(fd_ang - ang)))
        scale = max(1.0, np.max(np.abs(lin)), np.max(np.abs(ang)))
        checks["fd_base_acc_err"] = max(checks.get("fd_base_acc_err", 0.0), err)
        checks["fd_base_acc_rel"] = max(checks.get("fd_base_acc_rel", 0.0), err / scale)
        # the base origin's world position also moves with the world velocity
        pos_rate = (q1[0:3] - q[0:3]) / dt
        checks["fd_base_pos_rate_err"] = max(checks.get("fd_base_pos_rate_err", 0.0),
                                             np.max(np.abs(pos_rate - np.array(s["base_lin_vel_world"]))))
        checks["max_abs_acc"] = max(checks.get("max_abs_acc", 0.0), np.max(np.abs(a)))
    return {"joint_names": joint_names, "samples": out}


def dump_fixture(obj):
    """json.dumps of the fixture with one sample per line (plain JSON, full float64 repr)."""
    def samples_block(samples):
        return "[\n" + ",\n".join("   " + json.dumps(x) for x in samples) + "\n  ]"

    def section(d):
        items = [f"  {json.dumps(k)}: " + (samples_block(v) if k == "samples" else json.dumps(v))
                 for k, v in d.items()]
        return "{\n" + ",\n".join(items) + "\n }"

    text = ("{\n " + json.dumps("generator") + ": " + json.dumps(obj["generator"]) + ",\n "
            + json.dumps("input") + ": " + section(obj["input"]) + ",\n "
            + json.dumps("output") + ": " + section(obj["output"]) + "\n}\n")
    assert json.loads(text) == json.loads(json.dumps(obj))
    return text


def main():
    limits = read_limits(URDF)
    armature = read_armature(ACTUATORS)
    os.makedirs(OUT_DIR, exist_ok=True)
    gen = (f"scripts/gen_fd_fixture.py with pinocchio {pin.__version__} (PyPI 'pin'), numpy "
           f"{np.__version__}; model assets/g1/g1_29dof.urdf, free flyer at pelvis; "
           f"numpy default_rng({SEED}), {N_SAMPLES} samples")
    ok = True
    results = {}
    for fname, arm in (("g1_fd_armature.json", armature), ("g1_fd_no_armature.json", None)):
        model, joint_names, iq, iv = build_model(arm)
        assert limits.keys() == set(joint_names)
        print(f"{fname}: nq={model.nq} nv={model.nv} total mass={pin.computeTotalMass(model):.9f} kg, "
              f"armature sum={model.armature.sum():.9f}")
        inp = make_inputs(model, joint_names, iq, limits, arm is not None)
        checks = {}
        out = run(model, joint_names, iq, iv, inp, checks)
        results[fname] = out
        for k, v in checks.items():
            print(f"  {k:24s} {v:.3e}")
        ok &= checks["rnea_residual"] < 1e-8
        ok &= checks["crba_vs_aba_rel"] < 1e-8
        ok &= checks["fext_jacobian_residual"] < 1e-9
        ok &= checks["fd_base_acc_rel"] < 1e-5
        ok &= checks["fd_base_pos_rate_err"] < 1e-6
        with open(os.path.join(OUT_DIR, fname), "w") as f:
            f.write(dump_fixture({"generator": gen, "input": inp, "output": out}))
        print(f"  wrote tests/fixtures/{fname}")

    # the armature must make a difference, and the same states are used in both fixtures
    d = max(np.max(np.abs(np.array(x["joint_acc"]) - np.array(y["joint_acc"])))
            for x, y in zip(results["g1_fd_armature.json"]["samples"],
                            results["g1_fd_no_armature.json"]["samples"]))
    print(f"max |joint_acc(armature) - joint_acc(no armature)| = {d:.3e} rad/s^2")
    ok &= d > 1e-3
    if not ok:
        sys.exit("SELF-CHECK FAILED")
    print("all self-checks passed")


if __name__ == "__main__":
    main()
