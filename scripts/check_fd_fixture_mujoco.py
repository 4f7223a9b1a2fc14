#!/usr/bin/env python3
"""Cross-check the Pinocchio fixtures with MuJoCo (a second, independent rigid-body library).

Loads assets/g1/g1_29dof.urdf into MuJoCo (fixed links fused into their moving parent, as MuJoCo
does for URDF), adds a free joint at the pelvis, sets the armature from the fixture's flag, and
recomputes every sample of tests/fixtures/g1_fd_{armature,no_armature}.json with mj_forward.
Conventions on the MuJoCo side: free-joint qvel = (linear velocity of the body origin in WORLD
frame, angular velocity in the BODY frame); qacc[0:3] is therefore directly the classical
acceleration of the base origin in the world frame, and the world angular acceleration is
R @ qacc[3:6].  External forces go through xfrc_applied (force and torque about the body's
centre of mass, world frame).

Requires: pip install mujoco numpy.  Usage: python scripts/check_fd_fixture_mujoco.py
Prints the worst relative error per fixture; exits non-zero above 1e-9.
"""

import json
import os
import sys
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
URDF = os.path.join(REPO, "assets", "g1", "g1_29dof.urdf")
ACTUATORS = os.path.join(REPO, "assets", "g1", "g1_29dof.actuators.toml")
FIXTURES = [os.path.join(REPO, "tests", "fixtures", f)
            for f in ("g1_fd_armature.json", "g1_fd_no_armature.json")]
TOL = 1e-9


def load():
    root = ET.parse(URDF).getroot()
    for link in root.findall("link"):
        for c in link.findall("collision"):
            link.remove(c)
    # moving ancestor of every link (MuJoCo fuses fixed links into it)
    parent = {j.find("child").get("link"): (j.find("parent").get("link"), j.get("type"))
              for j in root.findall("joint")}

    def body_of(link):
        while link in parent and parent[link][1] == "fixed":
            link = parent[link][0]
        return link

    spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    spec.compiler.fusestatic = True
    pelvis = spec.body("pelvis")
    pelvis.add_freejoint()
    model = spec.compile()
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    model.dof_damping[:] = 0
    model.dof_frictionloss[:] = 0
    return model, body_of


def armature_table():
    import tomllib
    with open(ACTUATORS, "rb") as f:
        return tomllib.load(f)["armature"]


def main():
    model, body_of = load()
    data = mujoco.MjData(model)
    print(f"mujoco {mujoco.__version__}: nq={model.nq} nv={model.nv} nbody={model.nbody} "
          f"total mass={sum(model.body_mass):.9f} kg")
    arm = armature_table()
    worst_all = 0.0
    for path in FIXTURES:
        fx = json.load(open(path))
        inp, out = fx["input"], fx["output"]
        names = out["joint_names"]
        model.opt.gravity[:] = inp.get("gravity", [0, 0, -9.81])
        jadr = {n: (model.jnt_qposadr[model.joint(n).id], model.jnt_dofadr[model.joint(n).id])
                for n in names}
        for n in names:
            model.dof_armature[jadr[n][1]] = arm[n] if inp["armature"] else 0.0
        worst = 0.0
        for k, (s, ref) in enumerate(zip(inp["samples"], out["samples"])):
            mujoco.mj_resetData(model, data)
            data.qpos[0:3] = s["base_pos"]
            data.qpos[3:7] = s["base_quat_wxyz"]
            mujoco.mj_kinematics(model, data)
            R = data.xmat[model.body("pelvis").id].reshape(3, 3).copy()
            data.qvel[0:3] = s["base_lin_vel_world"]
            data.qvel[3:6] = R.T @ np.array(s["base_ang_vel_world"])
            for n in names:
                qa, da = jadr[n]
                data.qpos[qa] = s["joint_pos"].get(n, 0.0)
                data.qvel[da] = s["joint_vel"].get(n, 0.0)
                data.qfrc_applied[da] = s["joint_torque"].get(n, 0.0)
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            for ef in s.get("external_forces", []):
                b = model.body(body_of(ef["link"])).id
                F = np.array(ef["force_world"])
                p = np.array(ef["point_world"])
                data.xfrc_applied[b, 0:3] += F
                data.xfrc_applied[b, 3:6] += np.cross(p - data.xipos[b], F)
            mujoco.mj_forward(model, data)
            a = data.qacc
            lin = a[0:3]
            ang = R @ a[3:6]
            jacc = np.array([a[jadr[n][1]] for n in names])
            mine = np.concatenate([lin, ang, jacc])
            theirs = np.concatenate([ref["base_lin_acc_world"], ref["base_ang_acc_world"],
                                     ref["joint_acc"]])
            rel = np.max(np.abs(mine - theirs)) / np.max(np.abs(theirs))
            worst = max(worst, rel)
        print(f"{os.path.relpath(path, REPO)}: worst ||a_mujoco - a_pinocchio||_inf / "
              f"||a_pinocchio||_inf = {worst:.3e} over {len(inp['samples'])} samples")
        worst_all = max(worst_all, worst)
    if worst_all > TOL:
        sys.exit(f"MuJoCo disagrees with the fixtures (> {TOL})")
    print("MuJoCo agrees with the Pinocchio fixtures")


if __name__ == "__main__":
    main()
