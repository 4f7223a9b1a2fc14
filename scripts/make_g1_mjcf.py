#!/usr/bin/env python3
"""Convert the project's G1 URDF (assets/g1/g1_29dof.urdf + g1_29dof.actuators.toml) into MJCF.

The MJCF is written by hand from the parsed URDF (xml.etree), not through MuJoCo's URDF importer
(which drops the root inertial and does not know <capsule>).  It is generated on the fly by the
MuJoCo reference scripts (scripts/mujoco_stand.py, scripts/bench_mujoco_step.py); nothing is
committed.  `--out FILE` writes it for inspection.

What the MJCF contains (the modelling choices the Rust simulator mirrors):

* Bodies: one MuJoCo body per MOVING link (pelvis + the 29 revolute children), nested as in the
  URDF; body frame = URDF link frame, placed by the joint origin (xyz, rpy -> quaternion,
  R = Rz(yaw) Ry(pitch) Rx(roll)).  Fixed links (pelvis_contour_link, logo_link, head_link,
  imu_*, mid360_link, rubber hands, foot contact points, LL/LR_FOOT, *_ee) are merged into their
  moving ancestor: masses summed, CoM and inertia combined exactly (parallel axis theorem), one
  <inertial fullinertia> per body.  Each fixed link is kept as a <site> with its name.
* Joints: a free joint `floating_base` at the pelvis; 29 hinges with the URDF axis (in the child
  link frame), range = URDF [lower, upper] (limited), armature from the TOML, damping 0,
  frictionloss 0.
* Collision: URDF capsule (axis = local z, `length` = distance between the hemisphere centres)
  -> MuJoCo capsule size = (r, length/2) at the URDF collision origin; sphere -> sphere;
  box (full sizes) -> box (half sizes).  Every robot geom: contype 0, conaffinity 1; the ground
  plane (z = 0, infinite): contype 1, conaffinity 0 -> only robot-ground contact pairs exist
  (no self-collision).  friction = 1.0 sliding (torsional 0.005, rolling 0.0001 are MuJoCo
  defaults and unused with condim 3), MuJoCo default solref (0.02 1) and solimp (0.9 0.95 0.001
  0.5 2), margin 0.  Geoms have no mass (inertiafromgeom false).
* Actuators: a <position> actuator per hinge, gear 1: tau = clip(kp (ctrl - q) - kv qdot,
  -effort, +effort), ctrlrange = joint range (ctrllimited).  kp/kv from `gains()` below.
* Options: gravity (0 0 -9.81), integrator implicitfast, Newton solver (MuJoCo defaults:
  iterations 100, tolerance 1e-8), cone pyramidal or elliptic, timestep as given.

Self-check (`--check`, and on import by the reference scripts via `check_model`): total mass
33.343142022 kg, 30 bodies + world, nv 35, and the forward dynamics of the MJCF (contacts,
constraints, actuation off) against the committed Pinocchio fixture
tests/fixtures/g1_fd_armature.json (max relative error must be < 1e-9).

Requires: mujoco, numpy (only for --check / compile).  Usage:
  python scripts/make_g1_mjcf.py [--out g1.xml] [--timestep 0.002] [--cone pyramidal] [--check]
"""

import argparse
import json
import math
import os
import sys
import tomllib
import xml.etree.ElementTree as ET

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
URDF = os.path.join(REPO, "assets", "g1", "g1_29dof.urdf")
ACTUATORS = os.path.join(REPO, "assets", "g1", "g1_29dof.actuators.toml")
FD_FIXTURE = os.path.join(REPO, "tests", "fixtures", "g1_fd_armature.json")

GRAVITY = (0.0, 0.0, -9.81)
FRICTION = 1.0
TOTAL_MASS = 33.343142022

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
FOOT_BODIES = ["left_ankle_roll_link", "right_ankle_roll_link"]

# Scenario "stand" default pose (rad); every joint not listed is 0.
DEFAULT_POSE = {
    "left_hip_pitch_joint": -0.1, "right_hip_pitch_joint": -0.1,
    "left_knee_joint": 0.3, "right_knee_joint": 0.3,
    "left_ankle_pitch_joint": -0.2, "right_ankle_pitch_joint": -0.2,
    "left_shoulder_roll_joint": 0.2, "right_shoulder_roll_joint": -0.2,
    "left_elbow_joint": 0.9, "right_elbow_joint": 0.9,
}
LEG_WAIST_GAINS = (500.0, 10.0)  # kp N m/rad, kd N m s/rad: hips x3, knee, ankles x2, waist x3
ARM_GAINS = (200.0, 5.0)  # shoulders x3, elbow, wrists x3
UPPER_BODY = [j for j in STANDARD_JOINT_ORDER[12:]]  # waist + arms (the "swing" noise joints)


def default_pose():
    return {j: DEFAULT_POSE.get(j, 0.0) for j in STANDARD_JOINT_ORDER}


def gains():
    """{joint: (kp, kd)} for the stand/swing scenarios."""
    out = {}
    for j in STANDARD_JOINT_ORDER:
        arm = any(k in j for k in ("shoulder", "elbow", "wrist"))
        out[j] = ARM_GAINS if arm else LEG_WAIST_GAINS
    return out


# ---------------------------------------------------------------- small rigid-transform helpers
def vec(s, default=(0.0, 0.0, 0.0)):
    return tuple(float(x) for x in s.split()) if s is not None else default


def rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]


def rpy_quat(r, p, y):
    """URDF rpy (R = Rz(y) Ry(p) Rx(r)) -> unit quaternion (w, x, y, z)."""
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def matvec(a, v):
    return tuple(sum(a[i][k] * v[k] for k in range(3)) for i in range(3))


def transpose(a):
    return [[a[j][i] for j in range(3)] for i in range(3)]


def mat_quat(m):
    """Rotation matrix -> quaternion (w, x, y, z), w >= 0."""
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s)
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2
        q = ((m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s)
    elif m[1][1] > m[2][2]:
        s = math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2
        q = ((m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s)
    else:
        s = math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2
        q = ((m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s)
    if q[0] < 0:
        q = tuple(-x for x in q)
    return q


IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def compose(T1, T2):
    """(R1, p1) o (R2, p2)."""
    R1, p1 = T1
    R2, p2 = T2
    return matmul(R1, R2), tuple(a + b for a, b in zip(p1, matvec(R1, p2)))


def origin_of(el):
    o = el.find("origin") if el is not None else None
    if o is None:
        return IDENTITY, (0.0, 0.0, 0.0)
    return rpy_matrix(*vec(o.get("rpy"))), vec(o.get("xyz"))


def fmt(x):
    return repr(float(x)) if x != 0 else "0"


def fmts(xs):
    return " ".join(fmt(x) for x in xs)


# ---------------------------------------------------------------- URDF -> MJCF
def parse_urdf(path=URDF):
    root = ET.parse(path).getroot()
    links = {l.get("name"): l for l in root.findall("link")}
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    children = {}
    for j in root.findall("joint"):
        children.setdefault(j.find("parent").get("link"), []).append(j)
    roots = [l for l in links if l not in joints]
    assert roots == ["pelvis"], roots
    return links, joints, children


def build_mjcf(timestep=0.002, cone="pyramidal", integrator="implicitfast", gain_table=None,
               armature=True, solref=(0.02, 1.0)):
    """Return the MJCF XML string of the G1 standing scenario model."""
    links, joints, children = parse_urdf()
    with open(ACTUATORS, "rb") as f:
        arm = tomllib.load(f)["armature"]
    gain_table = gain_table or gains()

    mj = ET.Element("mujoco", model="g1_29dof_ours")
    ET.SubElement(mj, "compiler", angle="radian", inertiafromgeom="false", autolimits="true")
    ET.SubElement(mj, "option", timestep=fmt(timestep), gravity=fmts(GRAVITY),
                  integrator=integrator, cone=cone, solver="Newton")
    default = ET.SubElement(mj, "default")
    ET.SubElement(default, "geom", friction=f"{FRICTION} 0.005 0.0001", condim="3",
                  contype="0", conaffinity="1", solref=fmts(solref), solimp="0.9 0.95 0.001 0.5 2",
                  margin="0", gap="0")
    ET.SubElement(default, "joint", damping="0", frictionloss="0")
    world = ET.SubElement(mj, "worldbody")
    ET.SubElement(world, "geom", name="ground", type="plane", size="0 0 1", pos="0 0 0",
                  contype="1", conaffinity="0")

    def fixed_subtree(link, T):
        """(link name, transform from the moving body frame) for link and its fixed descendants."""
        out = [(link, T)]
        for j in children.get(link, []):
            if j.get("type") == "fixed":
                out += fixed_subtree(j.find("child").get("link"), compose(T, origin_of(j)))
        return out

    def emit_body(parent_el, link, joint):
        if joint is None:
            pos, quat = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
        else:
            o = joint.find("origin")
            pos = vec(o.get("xyz")) if o is not None else (0.0, 0.0, 0.0)
            quat = rpy_quat(*vec(o.get("rpy"))) if o is not None else (1.0, 0.0, 0.0, 0.0)
        body = ET.SubElement(parent_el, "body", name=link, pos=fmts(pos), quat=fmts(quat))
        members = fixed_subtree(link, (IDENTITY, (0.0, 0.0, 0.0)))
        # merged inertial
        mass, mc = 0.0, [0.0, 0.0, 0.0]
        parts = []
        for name, (R, p) in members:
            ine = links[name].find("inertial")
            if ine is None:
                continue
            m = float(ine.find("mass").get("value"))
            Ri, ci = origin_of(ine)
            Rb, cb = compose((R, p), (Ri, ci))
            I = ine.find("inertia")
            g = {k: float(I.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
            Il = [[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]],
                  [g["ixz"], g["iyz"], g["izz"]]]
            parts.append((m, cb, matmul(matmul(Rb, Il), transpose(Rb))))
            mass += m
            mc = [a + m * b for a, b in zip(mc, cb)]
        com = tuple(x / mass for x in mc)
        Ic = [[0.0] * 3 for _ in range(3)]
        for m, c, I in parts:
            d = [c[i] - com[i] for i in range(3)]
            dd = sum(x * x for x in d)
            for a in range(3):
                for b in range(3):
                    Ic[a][b] += I[a][b] + m * ((dd if a == b else 0.0) - d[a] * d[b])
        ET.SubElement(body, "inertial", pos=fmts(com), mass=fmt(mass),
                      fullinertia=fmts((Ic[0][0], Ic[1][1], Ic[2][2], Ic[0][1], Ic[0][2], Ic[1][2])))
        # joint
        if joint is None:
            ET.SubElement(body, "freejoint", name="floating_base")
        else:
            assert joint.get("type") == "revolute", joint.get("name")
            jn = joint.get("name")
            lim = joint.find("limit")
            ax = joint.find("axis")
            ET.SubElement(body, "joint", name=jn, type="hinge",
                          axis=fmts(vec(ax.get("xyz") if ax is not None else "1 0 0")),
                          range=f"{lim.get('lower')} {lim.get('upper')}", limited="true",
                          armature=fmt(arm[jn] if armature else 0.0))
        # collision geoms (of the link and its fixed descendants) and sites for fixed links
        for name, T in members:
            for k, col in enumerate(links[name].findall("collision")):
                R, p = compose(T, origin_of(col))
                g = col.find("geometry")[0]
                attrs = dict(name=f"{name}_col{k}", pos=fmts(p), quat=fmts(mat_quat(R)))
                if g.tag == "capsule":
                    attrs.update(type="capsule",
                                 size=fmts((float(g.get("radius")), float(g.get("length")) / 2)))
                elif g.tag == "sphere":
                    attrs.update(type="sphere", size=fmt(float(g.get("radius"))))
                elif g.tag == "box":
                    attrs.update(type="box", size=fmts(x / 2 for x in vec(g.get("size"))))
                else:
                    raise ValueError(f"unsupported collision geometry {g.tag} on {name}")
                ET.SubElement(body, "geom", **attrs)
            if name != link:
                R, p = T
                ET.SubElement(body, "site", name=name, pos=fmts(p), quat=fmts(mat_quat(R)),
                              size="0.005")
        for j in children.get(link, []):
            if j.get("type") != "fixed":
                emit_body(body, j.find("child").get("link"), j)

    emit_body(world, "pelvis", None)

    act = ET.SubElement(mj, "actuator")
    for jn in STANDARD_JOINT_ORDER:
        lim = joints_by_name(joints)[jn].find("limit")
        kp, kd = gain_table[jn]
        e = lim.get("effort")
        ET.SubElement(act, "position", name=jn, joint=jn, kp=fmt(kp), kv=fmt(kd),
                      forcelimited="true", forcerange=f"-{e} {e}", ctrllimited="true",
                      ctrlrange=f"{lim.get('lower')} {lim.get('upper')}")
    ET.indent(mj)
    return ET.tostring(mj, encoding="unicode")


def joints_by_name(joints):
    return {j.get("name"): j for j in joints.values()}


def compile_model(**kw):
    import mujoco
    return mujoco.MjModel.from_xml_string(build_mjcf(**kw))


def fixed_link_body():
    """{link name: name of the MuJoCo body it belongs to} (fixed links -> moving ancestor)."""
    links, joints, _ = parse_urdf()
    out = {}
    for l in links:
        b = l
        while b in joints and joints[b].get("type") == "fixed":
            b = joints[b].find("parent").get("link")
        out[l] = b
    return out


def check_model(model, verbose=True):
    """Mass, sizes, and forward dynamics vs the Pinocchio fixture.  Raises on failure."""
    import mujoco
    import numpy as np
    m_tot = float(sum(model.body_mass))
    assert abs(m_tot - TOTAL_MASS) < 1e-9, m_tot
    assert model.nbody == 31 and model.nv == 35 and model.nq == 36 and model.nu == 29, \
        (model.nbody, model.nv, model.nq, model.nu)
    for i, jn in enumerate(STANDARD_JOINT_ORDER):
        assert model.actuator(i).name == jn and model.jnt_dofadr[model.joint(jn).id] == 6 + i
    # foot boxes: bottom face at z = -0.037 in the ankle-roll frame
    for fb in FOOT_BODIES:
        gid = [g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(fb).id]
        assert len(gid) == 1 and model.geom_type[gid[0]] == mujoco.mjtGeom.mjGEOM_BOX
        bottom = model.geom_pos[gid[0]][2] - model.geom_size[gid[0]][2]
        assert abs(bottom + 0.037) < 1e-12, bottom
    # forward dynamics vs Pinocchio (the committed fixture)
    m2 = mujoco.MjModel.from_xml_string(build_mjcf())  # armature on (fixture: armature)
    m2.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    m2.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    m2.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
    d = mujoco.MjData(m2)
    fx = json.load(open(FD_FIXTURE))
    assert fx["input"]["armature"]
    names = fx["output"]["joint_names"]
    body_of = fixed_link_body()
    worst = 0.0
    for s, ref in zip(fx["input"]["samples"], fx["output"]["samples"]):
        mujoco.mj_resetData(m2, d)
        d.qpos[0:3] = s["base_pos"]
        d.qpos[3:7] = s["base_quat_wxyz"]
        for n in names:
            d.qpos[m2.jnt_qposadr[m2.joint(n).id]] = s["joint_pos"].get(n, 0.0)
        mujoco.mj_kinematics(m2, d)
        R = d.xmat[m2.body("pelvis").id].reshape(3, 3).copy()
        d.qvel[0:3] = s["base_lin_vel_world"]
        d.qvel[3:6] = R.T @ np.array(s["base_ang_vel_world"])
        for n in names:
            da = m2.jnt_dofadr[m2.joint(n).id]
            d.qvel[da] = s["joint_vel"].get(n, 0.0)
            d.qfrc_applied[da] = s["joint_torque"].get(n, 0.0)
        mujoco.mj_kinematics(m2, d)
        mujoco.mj_comPos(m2, d)
        for ef in s.get("external_forces", []):
            b = m2.body(body_of[ef["link"]]).id
            F, p = np.array(ef["force_world"]), np.array(ef["point_world"])
            d.xfrc_applied[b, 0:3] += F
            d.xfrc_applied[b, 3:6] += np.cross(p - d.xipos[b], F)
        mujoco.mj_forward(m2, d)
        a = d.qacc
        mine = np.concatenate([a[0:3], R @ a[3:6],
                               [a[m2.jnt_dofadr[m2.joint(n).id]] for n in names]])
        theirs = np.concatenate([ref["base_lin_acc_world"], ref["base_ang_acc_world"],
                                 ref["joint_acc"]])
        worst = max(worst, float(np.max(np.abs(mine - theirs)) / np.max(np.abs(theirs))))
    if verbose:
        print(f"make_g1_mjcf check: mujoco {mujoco.__version__}, nbody {model.nbody}, "
              f"nq {model.nq}, nv {model.nv}, nu {model.nu}, ngeom {model.ngeom}, "
              f"total mass {m_tot:.9f} kg; FD vs Pinocchio fixture: worst rel err {worst:.2e} "
              f"over {len(fx['input']['samples'])} samples", file=sys.stderr)
    if worst > 1e-9:
        raise AssertionError(f"MJCF forward dynamics disagree with the Pinocchio fixture: {worst}")
    return worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", help="write the MJCF here (default: print nothing)")
    ap.add_argument("--timestep", type=float, default=0.002)
    ap.add_argument("--cone", default="pyramidal", choices=["pyramidal", "elliptic"])
    ap.add_argument("--check", action="store_true", help="compile and run the self-checks")
    a = ap.parse_args()
    xml = build_mjcf(timestep=a.timestep, cone=a.cone)
    if a.out:
        with open(a.out, "w") as f:
            f.write(xml + "\n")
        print(f"wrote {a.out} ({len(xml)} chars)")
    if a.check or not a.out:
        check_model(compile_model(timestep=a.timestep, cone=a.cone))


if __name__ == "__main__":
    main()
