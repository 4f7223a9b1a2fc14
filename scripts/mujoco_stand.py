#!/usr/bin/env python3
"""MuJoCo reference for the "stand" scenario: the free G1 standing on flat ground under PD.

Writes tests/fixtures/g1_stand_mujoco.json (one JSON object: the scenario definition and one
result per MuJoCo setting) for the Rust cross-check (issue 3: steady base height and per-foot
vertical force within 5 %).

Model: scripts/make_g1_mjcf.py, generated on the fly from assets/g1/g1_29dof.urdf + the armature
TOML (self-checked against the Pinocchio forward-dynamics fixture before use).

Scenario:
* PD targets = the default pose (make_g1_mjcf.DEFAULT_POSE); kp 500 / kd 10 on legs and waist,
  kp 200 / kd 5 on arms; torque clipped to the URDF effort limit (MuJoCo position actuators).
* Initial state: default pose, zero velocities, pelvis orientation identity, pelvis x = y = 0 and
  pelvis z chosen by forward kinematics (mj_kinematics at pelvis z = 0, the 8 corners of both foot
  boxes from geom_xpos/geom_xmat) so that the lowest foot-box corner is at z = +0.0005 m.
* Gravity (0, 0, -9.81), 10 s, averages over the last 2 s (t in (8, 10]).
* Settings: timestep 0.002 and 0.001 (the fixture's main settings), plus 0.005 (the training rate,
  for information), each with cone pyramidal and elliptic; integrator implicitfast, Newton
  solver, MuJoCo default solref (0.02 1) / solimp (0.9 0.95 0.001 0.5 2), friction 1.

Per-foot vertical GRF: sum over contacts whose robot geom belongs to left/right_ankle_roll_link of
the contact force from mj_contactForce (contact frame) rotated to the world (frame^T f) and signed
as the force ON the robot; its world z component.  Penetration: -min z of the 4 bottom corners of
each foot box (positive = below the ground), and -min contact dist.

Usage: /work/venv-ref/bin/python scripts/mujoco_stand.py [--out tests/fixtures/g1_stand_mujoco.json]
"""

import argparse
import json
import os
import sys

import mujoco
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import make_g1_mjcf as g1  # noqa: E402

REPO = g1.REPO
OUT = os.path.join(REPO, "tests", "fixtures", "g1_stand_mujoco.json")
CLEARANCE = 0.0005  # m, lowest foot-box corner above the ground at t = 0
T_END = 10.0
AVG_FROM = 8.0
SETTINGS = [(dt, cone, 0.02) for dt in (0.002, 0.001, 0.005) for cone in ("pyramidal", "elliptic")]
# not MuJoCo's default contact: a softer solref time constant (0.04 s), which lets dt 0.005 stand
SETTINGS_OTHER_SOLREF = [(0.005, "pyramidal", 0.04), (0.005, "elliptic", 0.04),
                         (0.002, "pyramidal", 0.04)]


def foot_geoms(model):
    return {f: [g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(f).id]
            for f in g1.FOOT_BODIES}


def box_corners(model, data, g, bottom_only=False):
    s = model.geom_size[g]
    signs = [(a, b, c) for a in (-1, 1) for b in (-1, 1) for c in ((-1,) if bottom_only else (-1, 1))]
    R = data.geom_xmat[g].reshape(3, 3)
    return np.array([data.geom_xpos[g] + R @ (np.array(sg) * s) for sg in signs])


def initial_state(model, data):
    """Set data to the scenario's initial state; return the pelvis height used."""
    pose = g1.default_pose()
    mujoco.mj_resetData(model, data)
    data.qpos[0:7] = [0, 0, 0, 1, 0, 0, 0]
    for j, q in pose.items():
        data.qpos[model.jnt_qposadr[model.joint(j).id]] = q
    mujoco.mj_kinematics(model, data)
    zmin = min(box_corners(model, data, g).min(axis=0)[2]
               for gs in foot_geoms(model).values() for g in gs)
    # every other geom must be higher than the feet
    for g in range(1, model.ngeom):
        if model.geom_bodyid[g] not in [model.body(f).id for f in g1.FOOT_BODIES]:
            t = model.geom_type[g]
            if t == mujoco.mjtGeom.mjGEOM_SPHERE:
                low = data.geom_xpos[g][2] - model.geom_size[g][0]
            elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
                ax = data.geom_xmat[g].reshape(3, 3)[:, 2]
                low = data.geom_xpos[g][2] - abs(ax[2]) * model.geom_size[g][1] - model.geom_size[g][0]
            else:
                raise ValueError
            assert low > zmin + 0.05, (model.geom(g).name, low, zmin)
    z0 = CLEARANCE - zmin
    data.qpos[2] = z0
    data.ctrl[:] = [pose[model.actuator(i).name] for i in range(model.nu)]
    mujoco.mj_forward(model, data)
    return float(z0)


def contact_forces(model, data, foot_of_geom):
    """(per-foot world force on the robot [2x3], number of contacts)."""
    f = np.zeros((2, 3))
    f6 = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        mujoco.mj_contactForce(model, data, i, f6)
        fw = c.frame.reshape(3, 3).T @ f6[:3]  # force of geom1 on geom2, world frame
        if c.geom1 in foot_of_geom or c.geom2 in foot_of_geom:
            if c.geom2 in foot_of_geom:
                f[foot_of_geom[c.geom2]] += fw
            else:
                f[foot_of_geom[c.geom1]] -= fw
        else:
            f[:] += np.nan  # a non-foot geom touches the ground: fell
    return f, data.ncon


def run(dt, cone, timeconst=0.02):
    model = g1.compile_model(timestep=dt, cone=cone, solref=(timeconst, 1.0))
    data = mujoco.MjData(model)
    m_g = float(sum(model.body_mass)) * 9.81
    z0 = initial_state(model, data)
    fg = foot_geoms(model)
    foot_of_geom = {g: k for k, f in enumerate(g1.FOOT_BODIES) for g in fg[f]}
    pelvis = model.body("pelvis").id
    qadr = np.array([model.jnt_qposadr[model.joint(j).id] for j in g1.STANDARD_JOINT_ORDER])
    lo = np.array([model.jnt_range[model.joint(j).id][0] for j in g1.STANDARD_JOINT_ORDER])
    hi = np.array([model.jnt_range[model.joint(j).id][1] for j in g1.STANDARD_JOINT_ORDER])
    target = data.ctrl.copy()
    n = int(round(T_END / dt))
    n_avg_from = int(round(AVG_FROM / dt))
    rec = {k: [] for k in ("z", "xy", "fl", "fr", "ncon", "pen_l", "pen_r", "pen4_l", "pen4_r",
                           "dist", "qerr", "tau", "quat", "com")}
    z_hist = []
    max_limit_violation = 0.0
    min_z = np.inf
    finite = True
    for k in range(1, n + 1):
        mujoco.mj_step(model, data)
        if not np.all(np.isfinite(data.qpos)):
            finite = False
            break
        z = float(data.xpos[pelvis][2])
        min_z = min(min_z, z)
        q = data.qpos[qadr]
        max_limit_violation = max(max_limit_violation, float(np.max(np.maximum(lo - q, q - hi))))
        if k % int(round(0.5 / dt)) == 0:
            z_hist.append([round(k * dt, 6), z])
        if k > n_avg_from:
            f, nc = contact_forces(model, data, foot_of_geom)
            rec["z"].append(z)
            rec["xy"].append(data.xpos[pelvis][:2].copy())
            rec["fl"].append(f[0])
            rec["fr"].append(f[1])
            rec["ncon"].append(nc)
            cz = [box_corners(model, data, fg[f][0], bottom_only=True)[:, 2] for f in g1.FOOT_BODIES]
            rec["pen_l"].append(-cz[0].min())
            rec["pen_r"].append(-cz[1].min())
            rec["pen4_l"].append(-cz[0].mean())
            rec["pen4_r"].append(-cz[1].mean())
            rec["quat"].append(data.qpos[3:7].copy())
            rec["com"].append(data.subtree_com[pelvis].copy())
            rec["dist"].append(min((data.contact[i].dist for i in range(data.ncon)), default=np.nan))
            rec["qerr"].append(q - target)
            rec["tau"].append(data.actuator_force.copy())
    res = {"timestep": dt, "cone": cone, "integrator": "implicitfast", "solver": "Newton",
           "solref": [timeconst, 1.0], "solimp": [0.9, 0.95, 0.001, 0.5, 2.0], "finite": finite}
    zs = np.array(rec["z"])
    fl, fr = np.mean(rec["fl"], axis=0), np.mean(rec["fr"], axis=0)
    stands = bool(finite and len(zs) and np.all(np.isfinite(fl)) and np.all(np.isfinite(fr))
                  and min_z > z0 - 0.05 and np.ptp(zs) < 0.005)
    res["stands"] = stands
    res["base_height_every_0.5s"] = z_hist
    if not stands:
        res["fell_at_s"] = next((t for t, z in z_hist if z < z0 - 0.05), None)
        res["base_height_end"] = float(data.xpos[pelvis][2]) if finite else None
        return res
    xy = np.mean(rec["xy"], axis=0)
    qerr = np.mean(rec["qerr"], axis=0)
    quat = np.mean(rec["quat"], axis=0)
    quat /= np.linalg.norm(quat)
    com = np.mean(rec["com"], axis=0)
    res.update({
        "stands": stands,
        "base_height": float(zs.mean()),
        "base_height_std_last_2s": float(zs.std()),
        "base_height_ptp_last_2s": float(np.ptp(zs)),
        "base_height_min_whole_run": float(min_z),
        "left_foot_fz": float(fl[2]),
        "right_foot_fz": float(fr[2]),
        "total_fz": float(fl[2] + fr[2]),
        "m_g": m_g,
        "total_fz_over_m_g": float((fl[2] + fr[2]) / m_g),
        "left_foot_fxy": [float(fl[0]), float(fl[1])],
        "right_foot_fxy": [float(fr[0]), float(fr[1])],
        "penetration": {
            "left_foot_box_lowest_corner": float(np.mean(rec["pen_l"])),
            "right_foot_box_lowest_corner": float(np.mean(rec["pen_r"])),
            "left_foot_box_bottom_corners_mean": float(np.mean(rec["pen4_l"])),
            "right_foot_box_bottom_corners_mean": float(np.mean(rec["pen4_r"])),
            "max_contact_penetration": float(-np.mean(rec["dist"])),
            "note": "m, positive = below z = 0, means over the last 2 s; *_lowest_corner: -min z "
                    "of the foot box's 4 bottom corners; *_corners_mean: -mean z of the 4 bottom "
                    "corners; max_contact_penetration: -min contact dist",
        },
        "drift": {"x": float(xy[0]), "y": float(xy[1]), "xy_norm": float(np.hypot(*xy)),
                  "x_rate_last_2s": float((rec["xy"][-1][0] - rec["xy"][0][0]) / (T_END - AVG_FROM)),
                  "note": "pelvis x, y (mean over the last 2 s) minus the initial (0, 0), m; "
                          "x_rate: m/s over the window (≈ 0: a static lean, not a slide)"},
        "base_quat_wxyz": [float(x) for x in quat],
        "base_pitch": float(2 * np.arcsin(quat[2])),
        "com_xyz": [float(x) for x in com],
        "contacts_per_step_mean": float(np.mean(rec["ncon"])),
        "max_abs_joint_error": float(np.max(np.abs(qerr))),
        "max_abs_joint_error_joint": g1.STANDARD_JOINT_ORDER[int(np.argmax(np.abs(qerr)))],
        "joint_error_mean": {j: float(e) for j, e in zip(g1.STANDARD_JOINT_ORDER, qerr)},
        "joint_torque_mean": {j: float(t) for j, t in
                              zip(g1.STANDARD_JOINT_ORDER, np.mean(rec["tau"], axis=0))},
        "max_joint_limit_violation": max_limit_violation,
    })
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=OUT)
    a = ap.parse_args()
    g1.check_model(g1.compile_model())
    model = g1.compile_model()
    data = mujoco.MjData(model)
    z0 = initial_state(model, data)
    gains = g1.gains()
    fixture = {
        "generator": f"scripts/mujoco_stand.py (mujoco {mujoco.__version__}, numpy {np.__version__}); "
                     "model from scripts/make_g1_mjcf.py (assets/g1/g1_29dof.urdf + armature TOML)",
        "scenario": {
            "name": "stand",
            "joint_names": g1.STANDARD_JOINT_ORDER,
            "default_pose": g1.default_pose(),
            "pd_target": "default_pose",
            "kp": {j: gains[j][0] for j in g1.STANDARD_JOINT_ORDER},
            "kd": {j: gains[j][1] for j in g1.STANDARD_JOINT_ORDER},
            "torque_limit": "URDF effort, tau = clip(kp (q_target - q) - kd qdot, -effort, effort)",
            "armature": "assets/g1/g1_29dof.actuators.toml",
            "initial_pelvis_pos": [0.0, 0.0, z0],
            "initial_pelvis_quat_wxyz": [1.0, 0.0, 0.0, 0.0],
            "initial_pelvis_height": z0,
            "initial_height_rule": f"lowest corner of the two foot boxes at z = +{CLEARANCE} m "
                                   "(forward kinematics of the default pose, pelvis at the origin "
                                   "with identity orientation)",
            "initial_velocity": "zero",
            "friction": g1.FRICTION,
            "gravity": list(g1.GRAVITY),
            "total_mass": float(sum(model.body_mass)),
            "duration_s": T_END,
            "average_window_s": [AVG_FROM, T_END],
            "contacts": "robot geoms vs ground plane only (no self-collision); geoms: pelvis sphere, "
                        "capsules, one box per foot",
        },
        "results": [],
    }
    fixture["results_not_standing"] = []
    fixture["results_other_solref"] = []
    for dt, cone, tc in SETTINGS + SETTINGS_OTHER_SOLREF:
        r = run(dt, cone, tc)
        if tc != 0.02:
            fixture["results_other_solref"].append(r)
        else:
            fixture["results" if r["stands"] else "results_not_standing"].append(r)
        if r.get("stands"):
            print(f"dt {dt} {cone:9s} solref {tc}: h {r['base_height']:.5f} m  Fz L {r['left_foot_fz']:.2f} "
                  f"R {r['right_foot_fz']:.2f} tot {r['total_fz']:.2f} / mg {r['m_g']:.2f} "
                  f"({r['total_fz_over_m_g']:.5f})  pen L {r['penetration']['left_foot_box_lowest_corner']*1e3:.3f} "
                  f"R {r['penetration']['right_foot_box_lowest_corner']*1e3:.3f} mm  drift "
                  f"({r['drift']['x']*1e3:.2f}, {r['drift']['y']*1e3:.2f}) mm  qerr {r['max_abs_joint_error']:.4f} "
                  f"({r['max_abs_joint_error_joint']})  ncon {r['contacts_per_step_mean']:.1f}  "
                  f"h ptp {r['base_height_ptp_last_2s']*1e3:.3f} mm  lim {r['max_joint_limit_violation']:.2e}")
        else:
            print(f"dt {dt} {cone} solref {tc}: DOES NOT STAND: fell at {r['fell_at_s']} s, "
                  f"pelvis z at the end {r['base_height_end']}")
    with open(a.out, "w") as f:
        json.dump(fixture, f, indent=1, allow_nan=False)
        f.write("\n")
    print(f"wrote {os.path.relpath(a.out, REPO)}")


if __name__ == "__main__":
    main()
