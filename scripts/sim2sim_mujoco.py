#!/usr/bin/env python3
"""Sim-to-sim check of a ceer deployable bundle (`ceer-bundle/1`) in MuJoCo (issue 16).

Runs the bundle's `backbone` network with onnxruntime on a MuJoCo G1 and reports, in one JSON:

1. **Contract validation** (before any MuJoCo run):
   * onnxruntime on the `reference_io.json` samples vs. the training model's outputs (<= 1e-4);
   * onnxruntime on every observation of the 200-step closed-loop trace vs. its actions;
   * the trace's layout, which this script's observation builder assumes: history oldest first
     (frame slot j of obs[k] = slot j+1 of obs[k-1]), a reset fills every slot with the first
     frame, `prev_actions` of obs[k+1] = action[k] (zeros at step 0), and the command of obs[0]
     (the reset command) = the nominal standing command this script computes by forward
     kinematics;
   * the trace records observations, not states, so the builder is checked by a state round
     trip: every trace frame is turned into a MuJoCo state (qpos/qvel set by joint NAME, the
     pelvis quaternion from projected gravity, the free joint's angular velocity from
     base_ang_vel), the builder rebuilds the frame from MuJoCo's data, and MuJoCo's own sensors
     (gyro, framequat at the pelvis IMU site) give an independent second reading; max abs error
     per term;
   * MuJoCo's free-joint convention, measured: qpos[3:7] is (w, x, y, z) pelvis -> world and
     qvel[3:6] the angular velocity in the pelvis (body) frame (one integration step compared
     with q <- q (x) exp(w h / 2) and with exp(w h / 2) (x) q).
2. **Standing** 20 s from the default pose under the nominal command: upright / fallen (pelvis
   height < 0.5 m or tilt > 60 deg, or the env's own termination: height < 0.45 m, tilt > 1 rad),
   pelvis drift, mean |q - q_default| and |q - q_target|.
3. **The stiffness protocol** of `crates/ceer-env/src/protocol/` (its `env_run.rs` form, the one
   `ceer eval backbone` runs): 2 hands x 3 pelvis axes x 2 signs x {5, 10, 15, 20, 30} N = 60
   trials + 1 unforced baseline, each a separate MuJoCo run from the same initial state; settle
   1.0 s, ramp 0.5 s, hold 2.0 s, counted in policy steps; the force is fixed in the pelvis frame
   (rotated into the world with the pelvis orientation at each policy step) and acts at the hand
   EE point (`left_hand_ee` / `right_hand_ee`: a fixed offset on `*_wrist_yaw_link`, read from the
   project's URDF); the EE displacement vs. the baseline run in the pelvis frame, averaged over the
   last 0.5 s of the hold; apparent stiffness |F| / |d . dp|; per-axis medians (linear
   percentiles, NumPy's default = the project's); falls. The same protocol with the zero action
   (PD only) separates the physics from the policy.

Control, exactly the manifest's rules: the policy at `control.policy_dt`; `a_f = alpha a + (1 -
alpha) a_f_prev`; `q_target = clamp(q_default + action_scale a_f, joint_lower, joint_upper)`;
`tau = clamp(kp (q_target - q) - kd qd, +-effort_limit)` at every physics step (MuJoCo timestep =
`control.physics_dt`). Two ways to apply the torque rule (`--pd`):
  * `implicit` (default): MuJoCo servo actuators built from the manifest gains (gain kp, bias
    -kp q - kd qd, forcerange +-effort) with the `implicitfast` integrator, which takes the kd term
    implicitly, as the project's simulator takes kp and kd implicitly (see the README);
  * `explicit`: the model's own motors, tau computed here from the state at the start of every
    physics step (integrator as in the MJCF).

With `control.arm_feedforward` (the walkers), the arm joints' `q_default` in that rule is the
IK of the command's hand poses, rebuilt here from the manifest's chains and solver (`ArmIk`,
updated once per policy step after the physics, reset to the default pose), and the IK is
replayed against the trace's `closed_loop.arm_ik` before any simulation; `gait_phase` is
[0, 0, 0] under the standing command this script runs.

Joints are mapped by name (manifest `robot.joint_names` -> MuJoCo joint -> qpos/qvel address, and
-> the actuator driving it); nothing assumes MuJoCo's index order.

The MJCF: `--mjcf PATH` (required), e.g. Unitree's G1 29-DoF MJCF (the holosoma 0.0.3 copy,
`g1_29dof.xml`). Mesh assets and mesh geoms (visual only) are dropped, so the mesh files are not
needed; a ground plane named `floor` is added when the model has none (the MJCF's foot-floor
`<contact><pair>`s refer to it). Everything else (collision geoms, explicit contact pairs,
frictionloss, armature, the ankle tendons) is used as the file has it.

Requires: pip install mujoco onnxruntime numpy   (a dev tool, never a dependency of the project)

Usage:
  target/release/ceer export bundle --out /tmp/bundle
  python scripts/sim2sim_mujoco.py --bundle /tmp/bundle --mjcf g1_29dof.xml \\
      [--out experiments/sim2sim/result.json] [--project-eval /tmp/evb]
"""

import argparse
import datetime
import hashlib
import json
import math
import pathlib
import sys
import time
import xml.etree.ElementTree as ET

import numpy as np

try:
    import mujoco
    import onnxruntime as ort
except ImportError as e:  # pragma: no cover
    raise SystemExit(f"{e}: pip install mujoco onnxruntime numpy")

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parent
DEFAULT_URDF = REPO / "assets" / "g1" / "g1_29dof.urdf"

KNOWN_TERMS = {"base_ang_vel": 3, "projected_gravity": 3, "prev_actions": None,
               "joint_pos_rel": None, "joint_vel": None, "command": None,
               # The walkers' terms: the gait clock ([0, 0, 0] under the standing command this
               # script runs) and the IK arm feed-forward (control.arm_feedforward, rebuilt here).
               "gait_phase": 3, "arm_feedforward": 14}
COMMAND_3KP = [("root_lin_vel_xy", 0, 2), ("root_yaw_rate", 2, 1), ("root_height", 3, 1),
               ("left_hand_pos", 4, 3), ("right_hand_pos", 7, 3), ("left_hand_rot6d", 10, 6),
               ("right_hand_rot6d", 16, 6)]
HANDS = ("left", "right")
AXES = ("x", "y", "z")
# The protocol (crates/ceer-env/src/protocol: trials.rs, config.rs, timing.rs).
MAGNITUDES_N = (5.0, 10.0, 15.0, 20.0, 30.0)
SETTLE_S, RAMP_S, HOLD_S, MEASURE_S = 1.0, 0.5, 2.0, 0.5
FALL_HEIGHT_M, FALL_TILT_DEG = 0.5, 60.0          # ProtocolConfig
TERM_MIN_HEIGHT_M, TERM_MAX_TILT_RAD = 0.45, 1.0  # TerminationConfig (the env's own falls)
INITIAL_CLEARANCE_M = 0.0005                      # ceer_sim::scenario::INITIAL_CLEARANCE
STAND_S = 20.0


class BundleError(SystemExit):
    pass


# --------------------------------------------------------------------------------------------
# Bundle and manifest
# --------------------------------------------------------------------------------------------

def read_json(path: pathlib.Path, what: str):
    if not path.is_file():
        raise BundleError(f"{path}: no such file ({what})")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise BundleError(f"{path}: not JSON ({e})")


def need(d: dict, key: str, where: str):
    if key not in d:
        raise BundleError(f"manifest: `{where}.{key}` is missing (a manifest this script does not "
                          "understand; see docs/bundle.md)")
    return d[key]


class Manifest:
    """The parts of manifest.json this script uses, checked against docs/bundle.md."""

    def __init__(self, bundle: pathlib.Path):
        self.bundle = bundle
        m = read_json(bundle / "manifest.json", "the bundle's manifest")
        if m.get("format") != "ceer-bundle/1":
            raise BundleError(f"{bundle / 'manifest.json'}: format {m.get('format')!r}, this script "
                              "reads 'ceer-bundle/1'")
        self.raw = m
        robot, ctl = need(m, "robot", ""), need(m, "control", "")
        self.joint_names = list(need(robot, "joint_names", "robot"))
        nj = len(self.joint_names)
        self.urdf_sha256 = robot.get("urdf_sha256")
        vec = lambda d, k, w: np.asarray(need(d, k, w), dtype=np.float64)
        self.lower, self.upper = vec(robot, "joint_lower", "robot"), vec(robot, "joint_upper", "robot")
        self.policy_dt = float(need(ctl, "policy_dt", "control"))
        self.physics_dt = float(need(ctl, "physics_dt", "control"))
        self.decimation = int(need(ctl, "decimation", "control"))
        if abs(self.decimation * self.physics_dt - self.policy_dt) > 1e-9:
            raise BundleError(f"manifest: decimation {self.decimation} x physics_dt {self.physics_dt} "
                              f"!= policy_dt {self.policy_dt}")
        self.actuation = ctl.get("actuation")
        self.q_default = vec(ctl, "default_joint_pos", "control")
        self.kp, self.kd = vec(ctl, "kp", "control"), vec(ctl, "kd", "control")
        self.effort = vec(ctl, "effort_limit", "control")
        scale = need(ctl, "action_scale", "control")
        self.action_scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (nj,)).copy()
        self.alpha = float(need(ctl, "action_filter_alpha", "control"))
        for k in ("q_target_rule", "torque_rule"):
            need(ctl, k, "control")
        for name, v in [("joint_lower", self.lower), ("joint_upper", self.upper),
                        ("default_joint_pos", self.q_default), ("kp", self.kp), ("kd", self.kd),
                        ("effort_limit", self.effort)]:
            if v.shape != (nj,):
                raise BundleError(f"manifest: {name} has {v.shape} entries, joint_names {nj}")
        cmd = need(m, "command", "")
        self.interface = need(cmd, "interface", "command")
        fields = [(f["name"], int(f["offset"]), int(f["dim"])) for f in need(cmd, "fields", "command")]
        if self.interface != "3kp" or fields != COMMAND_3KP:
            raise BundleError(f"manifest: command interface {self.interface!r} with fields {fields}; "
                              f"this script builds the 3-kp command {COMMAND_3KP}")
        self.command_dim = int(need(cmd, "dim", "command"))
        nets = need(m, "networks", "")
        if "backbone" not in nets:
            raise BundleError(f"manifest: no `networks.backbone` (networks: {sorted(nets)})")
        net = nets["backbone"]
        self.onnx = bundle / need(net, "onnx", "networks.backbone")
        if not self.onnx.is_file():
            raise BundleError(f"{self.onnx}: no such file (networks.backbone.onnx)")
        self.input_dim = int(need(net, "input_dim", "networks.backbone"))
        self.output_dim = int(need(net, "output_dim", "networks.backbone"))
        if self.output_dim != nj:
            raise BundleError(f"manifest: backbone output_dim {self.output_dim} != {nj} joints")
        obs = need(net, "observation", "networks.backbone")
        self.history = int(need(obs, "history", "networks.backbone.observation"))
        if obs.get("history_order") != "oldest_first":
            raise BundleError(f"manifest: history_order {obs.get('history_order')!r}; this script "
                              "stacks 'oldest_first' (docs/bundle.md)")
        self.frame_dim = int(need(obs, "frame_dim", "networks.backbone.observation"))
        self.terms = []
        off = 0
        for t in need(obs, "terms", "networks.backbone.observation"):
            name, dim, offset = t["name"], int(t["dim"]), int(t["offset"])
            if name not in KNOWN_TERMS:
                raise BundleError(f"manifest: observation term {name!r} is not one this script "
                                  f"builds ({sorted(KNOWN_TERMS)})")
            want = KNOWN_TERMS[name] or (self.command_dim if name == "command" else nj)
            if dim != want or offset != off:
                raise BundleError(f"manifest: term {name} dim {dim} offset {offset}; expected dim "
                                  f"{want} at offset {off}")
            if float(t.get("scale", 1.0)) != 1.0 or int(t.get("history", self.history)) != self.history:
                raise BundleError(f"manifest: term {name} has scale {t.get('scale')} / history "
                                  f"{t.get('history')}; this script reads scale 1 and one history")
            self.terms.append((name, offset, dim))
            off += dim
        if off != self.frame_dim or self.frame_dim * self.history != self.input_dim:
            raise BundleError(f"manifest: terms sum to {off}, frame_dim {self.frame_dim}, history "
                              f"{self.history}, input_dim {self.input_dim}: inconsistent")
        self.reference_io = bundle / m.get("reference_io", "reference_io.json")
        self.arm_ff = None
        ff = ctl.get("arm_feedforward")
        if ff is not None:
            self.arm_ff = ArmIk(ff, self)
        elif "arm_feedforward" in [t[0] for t in self.terms]:
            raise BundleError("manifest: the `arm_feedforward` term without control.arm_feedforward")


class ArmIk:
    """The IK arm feed-forward rebuilt from `control.arm_feedforward` alone (docs/bundle.md): a
    third implementation beside the training environment's and `ceer export verify`'s."""

    def __init__(self, ff: dict, man: "Manifest"):
        where = "control.arm_feedforward"
        self.joints = [list(a) for a in need(ff, "joints", where)]
        self.idx = [np.array([man.joint_names.index(n) for n in arm]) for arm in self.joints]
        self.chains = need(ff, "chains", where)
        sol = need(ff, "solver", where)
        if sol.get("method") != "damped_least_squares":
            raise BundleError(f"manifest: {where}.solver.method {sol.get('method')!r}")
        self.iterations = int(need(sol, "iterations_per_update", where + ".solver"))
        self.damping = float(need(sol, "damping_m", where + ".solver"))
        self.w = float(need(sol, "orientation_weight_m_per_rad", where + ".solver"))
        self.lower = [np.asarray(v, np.float64) for v in need(sol, "lower", where + ".solver")]
        self.upper = [np.asarray(v, np.float64) for v in need(sol, "upper", where + ".solver")]
        self.default = [man.q_default[i].copy() for i in self.idx]
        # control.arm_feedforward.gravity_compensation: q_ik + tau_g(q_ik) / kp (docs/bundle.md).
        gc = ff.get("gravity_compensation")
        self.gravity = None if gc is None else np.asarray(need(gc, "gravity_mps2", where), np.float64)
        self.gravity_kp = None if gc is None else [np.asarray(k, np.float64) for k in need(gc, "kp", where)]

    @staticmethod
    def _rot(axis, angle):
        x, y, z = axis
        c, s = math.cos(angle), math.sin(angle)
        K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
        return np.eye(3) + s * K + (1 - c) * K @ K

    def forward(self, h, q):
        R, p, axes = np.eye(3), np.zeros(3), [None] * len(q)
        for link in self.chains[h]["links"]:
            p = p + R @ np.asarray(link["origin_pos"])
            R = R @ np.asarray(link["origin_rot"])
            k = link["variable_index"]
            axis = np.asarray(link["axis"], np.float64)
            if k is None:
                angle = float(link["fixed_angle"])
            else:
                axes[k] = (R @ axis, p.copy())
                angle = q[k]
            R = R @ self._rot(axis, angle)
        tip = self.chains[h]
        return p + R @ np.asarray(tip["tip_pos"]), R @ np.asarray(tip["tip_rot"]), axes

    def gravity_offsets(self, h, q):
        """tau_g(q) / kp of arm h (rad; zeros without gravity compensation): the static torque
        that holds the chain at q, -a_k . sum_{i >= link of k} (c_i - p_k) x m_i g."""
        if self.gravity is None:
            return np.zeros(len(q))
        R, p, joints, masses = np.eye(3), np.zeros(3), [], []
        for link in self.chains[h]["links"]:
            p = p + R @ np.asarray(link["origin_pos"])
            R = R @ np.asarray(link["origin_rot"])
            k, axis = link["variable_index"], np.asarray(link["axis"], np.float64)
            joints.append((k, R @ axis, p.copy()))
            R = R @ self._rot(axis, float(link["fixed_angle"]) if k is None else q[k])
            masses.append((float(link["mass_kg"]), p + R @ np.asarray(link["com"], np.float64)))
        dq = np.zeros(len(q))
        for i, (k, a, o) in enumerate(joints):
            if k is not None:
                moment = sum(np.cross(c - o, m * self.gravity) for m, c in masses[i:])
                dq[k] = -a @ moment / self.gravity_kp[h][k]
        return dq

    def update(self, h, p_target, R_target, q):
        """`iterations_per_update` damped-least-squares iterations of arm h (q in place)."""
        for _ in range(self.iterations):
            p, R, axes = self.forward(h, q)
            Rd = R_target @ R.T
            ang = math.acos(np.clip((np.trace(Rd) - 1) / 2, -1, 1))
            skew = np.array([Rd[2, 1] - Rd[1, 2], Rd[0, 2] - Rd[2, 0], Rd[1, 0] - Rd[0, 1]])
            rv = skew * (0.5 if abs(math.sin(ang)) < 1e-9 else ang / (2 * math.sin(ang)))
            e = np.concatenate([p_target - p, self.w * rv])
            J = np.stack([np.concatenate([np.cross(z, p - o), self.w * z]) for z, o in axes], axis=1)
            dq = J.T @ np.linalg.solve(J @ J.T + self.damping ** 2 * np.eye(6), e)
            q[:] = np.clip(q + dq, self.lower[h], self.upper[h])

    def targets(self, command):
        """The hand poses of the 3-kp command (heading frame): positions and rot6d -> R."""
        out = []
        for k in range(2):
            c1, c2 = command[10 + 6 * k:13 + 6 * k], command[13 + 6 * k:16 + 6 * k]
            out.append((np.asarray(command[4 + 3 * k:7 + 3 * k], np.float64),
                        np.stack([c1, c2, np.cross(c1, c2)], axis=1)))
        return out


class Policy:
    """The ONNX backbone on onnxruntime (input `obs` [N, D] f32 -> `action` [N, A] f32)."""

    def __init__(self, man: Manifest):
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self.sess = ort.InferenceSession(str(man.onnx), opts, providers=["CPUExecutionProvider"])
        ins, outs = [i.name for i in self.sess.get_inputs()], [o.name for o in self.sess.get_outputs()]
        if ins != ["obs"] or outs != ["action"]:
            raise BundleError(f"{man.onnx}: inputs {ins}, outputs {outs}; want ['obs'] -> ['action']")
        self.name = "backbone"

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.sess.get_inputs()[0].shape[1])
        (a,) = self.sess.run(["action"], {"obs": x})
        return a


class ZeroPolicy:
    name = "pd_only (zero action)"

    def __init__(self, nj):
        self.nj = nj

    def __call__(self, obs):
        return np.zeros((1, self.nj), np.float32)


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------

def quat_to_mat(q):
    """(w, x, y, z) -> rotation matrix (normalised first)."""
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64) / np.linalg.norm(q))
    return m.reshape(3, 3)


def quat_mul(a, b):
    r = np.zeros(4)
    mujoco.mju_mulQuat(r, np.asarray(a, float), np.asarray(b, float))
    return r


def quat_exp(w, h):
    """Quaternion of a rotation by w h (rad vector)."""
    r = np.zeros(4)
    mujoco.mju_axisAngle2Quat(r, w / (np.linalg.norm(w) or 1.0), np.linalg.norm(w) * h)
    return r


def heading_rot(R):
    """Rotation heading -> world: Rz of the pelvis x axis's yaw (docs/bundle.md)."""
    yaw = math.atan2(R[1, 0], R[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot6d(R):
    """First two columns, column by column: r00, r10, r20, r01, r11, r21."""
    return np.concatenate([R[:, 0], R[:, 1]])


def tilt_rad(R):
    return math.acos(max(-1.0, min(1.0, R[2, 2])))


# --------------------------------------------------------------------------------------------
# The project's URDF: EE frames and the foot boxes (for the nominal command's height)
# --------------------------------------------------------------------------------------------

def read_project_urdf(path: pathlib.Path, man: Manifest):
    if not path.is_file():
        raise BundleError(f"{path}: no such file (the project's URDF, for the hand EE frames; "
                          "--urdf PATH)")
    data = path.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    root = ET.fromstring(data)
    ee = {}
    for hand in HANDS:
        frame = f"{hand}_hand_ee"
        j = next((j for j in root.iter("joint") if j.find("child") is not None
                  and j.find("child").get("link") == frame), None)
        if j is None or j.get("type") != "fixed":
            raise BundleError(f"{path}: no fixed joint with child link {frame}")
        origin = j.find("origin")
        if origin is not None and any(abs(float(x)) > 0 for x in origin.get("rpy", "0 0 0").split()):
            raise BundleError(f"{path}: {frame} has a rotation; this script takes a pure offset")
        ee[hand] = {"frame": frame, "link": j.find("parent").get("link"),
                    "offset": [float(x) for x in (origin.get("xyz", "0 0 0") if origin is not None
                                                  else "0 0 0").split()]}
    # Foot collision boxes: the project's contact candidates are the box corners (step.rs).
    boxes = {}
    for link in root.iter("link"):
        for col in link.findall("collision"):
            b = col.find("geometry/box")
            if b is not None:
                o = col.find("origin")
                boxes[link.get("name")] = {
                    "xyz": [float(x) for x in o.get("xyz").split()],
                    "half": [float(x) / 2 for x in b.get("size").split()]}
    return {"path": str(path), "sha256": sha, "matches_manifest": sha == man.urdf_sha256,
            "ee": ee, "boxes": boxes}


# --------------------------------------------------------------------------------------------
# MuJoCo model
# --------------------------------------------------------------------------------------------

def load_mjcf(path: pathlib.Path, man: Manifest, pd_mode: str, substeps: int = 1):
    """The MJCF without meshes, with a floor, timestep = physics_dt, and (implicit) servo
    actuators from the manifest gains. Returns (model, notes)."""
    if not path.is_file():
        raise BundleError(f"{path}: no such file (--mjcf)")
    root = ET.parse(path).getroot()
    notes = []
    asset = root.find("asset")
    n_mesh = 0
    if asset is not None:
        for m in list(asset):
            if m.tag == "mesh":
                asset.remove(m)
                n_mesh += 1

    def strip(el):
        k = 0
        for c in list(el):
            if c.tag == "geom" and (c.get("mesh") is not None or c.get("type") == "mesh"):
                el.remove(c)
                k += 1
            else:
                k += strip(c)
        return k

    n_geom = strip(root)
    notes.append(f"dropped {n_mesh} mesh assets and {n_geom} mesh geoms (visual)")
    wb = root.find("worldbody")
    if not any(g.get("type") == "plane" for g in wb.iter("geom")):
        ET.SubElement(wb, "geom", name="floor", type="plane", size="0 0 1")
        notes.append("added a ground plane `floor` at z = 0 (MuJoCo default contact/friction "
                     "settings; the MJCF's foot-floor <pair>s set theirs)")
    opt = root.find("option")
    if opt is None:
        opt = ET.Element("option")
        root.insert(1, opt)
    opt.set("timestep", repr(man.physics_dt / substeps))
    if pd_mode == "implicit":
        opt.set("integrator", "implicitfast")
        act = root.find("actuator")
        if act is None:
            act = ET.SubElement(root, "actuator")
        for a in list(act):
            act.remove(a)
        for j, name in enumerate(man.joint_names):
            kp, kd, eff = float(man.kp[j]), float(man.kd[j]), float(man.effort[j])
            ET.SubElement(act, "general", name=name, joint=name, gainprm=f"{kp!r}",
                          biasprm=f"0 {-kp!r} {-kd!r}", biastype="affine", gaintype="fixed",
                          ctrllimited="false", forcelimited="true",
                          forcerange=f"{-eff!r} {eff!r}")
        notes.append("actuators replaced by servos (gain kp, bias -kp q - kd qd, forcerange "
                     "+-effort_limit) from the manifest; integrator implicitfast")
    else:
        notes.append("the MJCF's own motor actuators, torque computed by this script every "
                     f"MuJoCo step (timestep physics_dt / {substeps})")
    try:
        model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    except Exception as e:  # noqa: BLE001
        raise BundleError(f"{path}: MuJoCo could not compile it ({e})")
    return model, notes


class G1:
    """Name-based index maps between the manifest's joints and a MuJoCo model."""

    def __init__(self, model, man: Manifest, urdf: dict):
        self.m = model
        self.man = man
        free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if len(free) != 1:
            raise BundleError(f"MJCF: {len(free)} free joints, want 1 (the pelvis)")
        self.pelvis = int(model.jnt_bodyid[free[0]])
        self.free_qadr = int(model.jnt_qposadr[free[0]])
        self.free_vadr = int(model.jnt_dofadr[free[0]])
        qadr, vadr, act = [], [], []
        for name in man.joint_names:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise BundleError(f"MJCF: no joint named {name!r} (manifest robot.joint_names)")
            if model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
                raise BundleError(f"MJCF: joint {name!r} is not a hinge")
            qadr.append(int(model.jnt_qposadr[jid]))
            vadr.append(int(model.jnt_dofadr[jid]))
            a = [i for i in range(model.nu) if model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
                 and model.actuator_trnid[i, 0] == jid]
            if len(a) != 1:
                raise BundleError(f"MJCF: {len(a)} actuators drive {name!r}, want 1")
            if model.actuator_gear[a[0], 0] != 1.0:
                raise BundleError(f"MJCF: actuator of {name!r} has gear {model.actuator_gear[a[0], 0]}")
            act.append(a[0])
        self.qadr, self.vadr, self.act = np.array(qadr), np.array(vadr), np.array(act)
        self.ee = {}
        for hand in HANDS:
            e = urdf["ee"][hand]
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, e["link"])
            if bid < 0:
                raise BundleError(f"MJCF: no body {e['link']!r} (carries {e['frame']})")
            self.ee[hand] = (bid, np.array(e["offset"]))
        self.imu_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "imu_in_pelvis")

    # state access -------------------------------------------------------------------------
    def q(self, d):
        return d.qpos[self.qadr].copy()

    def qd(self, d):
        return d.qvel[self.vadr].copy()

    def base_quat(self, d):
        return d.qpos[self.free_qadr + 3:self.free_qadr + 7].copy()

    def base_rot(self, d):
        return quat_to_mat(self.base_quat(d))

    def base_pos(self, d):
        return d.qpos[self.free_qadr:self.free_qadr + 3].copy()

    def base_ang_vel_body(self, d):
        # MuJoCo free joint: qvel[3:6] is the angular velocity in the body (local) frame
        # (measured in validate_free_joint below).
        return d.qvel[self.free_vadr + 3:self.free_vadr + 6].copy()

    def ee_world(self, d, hand):
        bid, off = self.ee[hand]
        return d.xpos[bid] + d.xmat[bid].reshape(3, 3) @ off

    def ee_root(self, d, hand):
        """EE point relative to the pelvis in pelvis axes (needs current kinematics)."""
        Rp = d.xmat[self.pelvis].reshape(3, 3)
        return Rp.T @ (self.ee_world(d, hand) - d.xpos[self.pelvis])

    def set_default(self, d, z):
        mujoco.mj_resetData(self.m, d)
        d.qpos[self.free_qadr:self.free_qadr + 7] = [0, 0, z, 1, 0, 0, 0]
        d.qpos[self.qadr] = self.man.q_default
        mujoco.mj_forward(self.m, d)

    def standing_height(self):
        """Pelvis height that puts the lowest robot collision geom of the MJCF
        INITIAL_CLEARANCE_M above the floor (pelvis upright, default pose)."""
        d = mujoco.MjData(self.m)
        self.set_default(d, 0.0)
        low = np.inf
        for g in range(self.m.ngeom):
            if self.m.geom_bodyid[g] == 0 or (self.m.geom_contype[g] == 0 and self.m.geom_conaffinity[g] == 0
                                              and not self._in_pair(g)):
                continue
            low = min(low, self._geom_low(d, g))
        return INITIAL_CLEARANCE_M - low

    def _in_pair(self, g):
        return bool(np.any(self.m.pair_geom1 == g) or np.any(self.m.pair_geom2 == g))

    def _geom_low(self, d, g):
        t, s = int(self.m.geom_type[g]), self.m.geom_size[g]
        p, R = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)
        if t == int(mujoco.mjtGeom.mjGEOM_SPHERE):
            return p[2] - s[0]
        if t in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
            return p[2] - abs(R[2, 2]) * s[1] - s[0]
        if t == int(mujoco.mjtGeom.mjGEOM_BOX):
            return p[2] - np.abs(R[2, :]) @ s
        return np.inf


# --------------------------------------------------------------------------------------------
# Observations
# --------------------------------------------------------------------------------------------

class ObsBuilder:
    """Frames term by term in the manifest's order; history oldest first; a reset fills every
    slot with the first frame."""

    def __init__(self, man: Manifest):
        self.man = man
        self.hist = None

    def frame(self, s: dict) -> np.ndarray:
        """s: base_ang_vel_body, base_rot (pelvis -> world), q, qd, prev_action, command."""
        f = np.zeros(self.man.frame_dim)
        for name, off, dim in self.man.terms:
            if name == "base_ang_vel":
                v = s["base_ang_vel_body"]
            elif name == "projected_gravity":
                v = s["base_rot"].T @ np.array([0.0, 0.0, -1.0])
            elif name == "joint_pos_rel":
                v = s["q"] - self.man.q_default
            elif name == "joint_vel":
                v = s["qd"]
            elif name == "prev_actions":
                a = np.asarray(s["prev_action"], dtype=np.float64)
                v = np.where(np.isfinite(a), a, 0.0)
            elif name == "command":
                v = s["command"]
            elif name == "gait_phase":
                v = s.get("gait_phase", np.zeros(3))
            elif name == "arm_feedforward":
                v = s["arm_ff"]
            f[off:off + dim] = v
        return f

    def reset(self, frame):
        self.hist = [frame.copy() for _ in range(self.man.history)]
        return self.obs()

    def push(self, frame):
        self.hist = self.hist[1:] + [frame.copy()]
        return self.obs()

    def obs(self):
        return np.concatenate(self.hist).astype(np.float32)

    def term(self, frame, name):
        off, dim = next((o, d) for n, o, d in self.man.terms if n == name)
        return frame[off:off + dim]


def mj_state(g: G1, d, prev_action, command, arm_ff=None):
    """arm_ff: q_ik - default over the 14 arm joints (with control.arm_feedforward)."""
    return {"base_ang_vel_body": g.base_ang_vel_body(d), "base_rot": g.base_rot(d), "q": g.q(d),
            "qd": g.qd(d), "prev_action": prev_action, "command": command, "arm_ff": arm_ff}


def nominal_command(g: G1, man: Manifest, urdf: dict):
    """The protocol's nominal command (run.rs `nominal_command`): standing still, both hands at
    the default pose's EE poses in the pelvis frame (pelvis at the origin, identity), the root
    height = the project's `standing_base_height` (lowest corner of the URDF foot boxes
    INITIAL_CLEARANCE above the ground)."""
    d = mujoco.MjData(g.m)
    g.set_default(d, 0.0)
    c = np.zeros(man.command_dim)
    low = np.inf
    for link, b in urdf["boxes"].items():
        bid = mujoco.mj_name2id(g.m, mujoco.mjtObj.mjOBJ_BODY, link)
        if bid < 0:
            continue
        R, p = d.xmat[bid].reshape(3, 3), d.xpos[bid]
        for sx in (-1, 1):
            for sy in (-1, 1):
                for sz in (-1, 1):
                    corner = np.array(b["xyz"]) + np.array(b["half"]) * [sx, sy, sz]
                    low = min(low, (p + R @ corner)[2])
    c[3] = INITIAL_CLEARANCE_M - low
    for k, hand in enumerate(HANDS):
        bid, _ = g.ee[hand]
        c[4 + 3 * k:7 + 3 * k] = g.ee_root(d, hand)
        c[10 + 6 * k:16 + 6 * k] = rot6d(d.xmat[bid].reshape(3, 3))
    return c


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------

def validate(man: Manifest, policy: Policy, g: G1, command_fk: np.ndarray):
    refs = read_json(man.reference_io, "reference_io.json")
    out = {}
    net = refs.get("networks", {}).get("backbone")
    if net is None:
        raise BundleError(f"{man.reference_io}: no networks.backbone samples")
    x, want = np.asarray(net["inputs"], np.float32), np.asarray(net["outputs"], np.float32)
    if x.shape[1] != man.input_dim:
        raise BundleError(f"{man.reference_io}: sample width {x.shape[1]} != input_dim {man.input_dim}")
    err = float(np.max(np.abs(policy(x) - want)))
    out["reference_samples"] = {"n": int(x.shape[0]), "onnxruntime_max_abs_err": err,
                                "tol": 1e-4, "passed": err <= 1e-4}
    cl = refs.get("closed_loop")
    if not cl:
        out["closed_loop"] = None
        return out, None
    obs = np.asarray(cl["obs"], np.float32)
    act = np.asarray(cl["action"], np.float32)
    ends = set(cl.get("episode_ends", []))
    H, F = man.history, man.frame_dim
    frames = obs.reshape(len(obs), H, F)
    err_trace = float(np.max(np.abs(policy(obs) - act)))
    shift = max((float(np.max(np.abs(frames[k, :-1] - frames[k - 1, 1:])))
                 for k in range(1, len(obs)) if (k - 1) not in ends), default=0.0)
    first_fill = float(np.max(np.abs(frames[0] - frames[0, -1][None])))
    pa = lambda fr: fr[[o for n, o, d in man.terms if n == "prev_actions"][0]:][:man.output_dim]
    prev_err = max((float(np.max(np.abs(pa(frames[k + 1, -1]) - act[k])))
                    for k in range(len(obs) - 1) if k not in ends), default=0.0)
    prev0 = float(np.max(np.abs(pa(frames[0, -1]))))
    cmd0 = frames[0, -1, [o for n, o, d in man.terms if n == "command"][0]:][:man.command_dim]
    out["closed_loop"] = {
        "steps": int(len(obs)), "episode_ends": sorted(ends),
        "onnxruntime_vs_trace_actions_max_abs_err": err_trace,
        "history_oldest_first_shift_max_abs_err": shift,
        "reset_fills_history_with_first_frame_max_abs_err": first_fill,
        "prev_actions_of_obs_k+1_vs_action_k_max_abs_err": prev_err,
        "prev_actions_zero_at_reset_max_abs": prev0,
        "command_obs0_vs_nominal_fk_max_abs_err": float(np.max(np.abs(cmd0 - command_fk))),
        "command_obs0_vs_nominal_fk_per_field": {
            n: float(np.max(np.abs(cmd0[o:o + dd] - command_fk[o:o + dd]))) for n, o, dd in COMMAND_3KP},
        "command_obs0": [float(v) for v in cmd0],
    }
    out["closed_loop"]["passed"] = bool(
        err_trace <= 1e-4 and shift == 0.0 and first_fill == 0.0 and prev_err <= 1e-6 and prev0 == 0.0)
    out["state_round_trip"] = state_round_trip(man, g, frames[:, -1])
    if man.arm_ff is not None:
        out["arm_feedforward"] = validate_arm_ik(man, cl, frames[:, -1])
    return out, cmd0.astype(np.float64)


def validate_arm_ik(man: Manifest, cl: dict, newest: np.ndarray):
    """Replays the trace's feed-forward (closed_loop.arm_ik) with this script's IK from the
    manifest, and checks the trace frames' `arm_feedforward` term against it."""
    ff, steps = man.arm_ff, cl.get("arm_ik", [])
    if len(steps) != len(newest) + 1:
        raise BundleError(f"{man.reference_io}: closed_loop.arm_ik has {len(steps)} entries, the "
                          f"trace {len(newest)} steps (+1 wanted)")
    ends = set(cl.get("episode_ends", []))
    q = [v.copy() for v in ff.default]
    off, dim = next((o, d) for n, o, d in man.terms if n == "arm_feedforward")
    err_ik, err_obs = 0.0, 0.0
    for k in range(len(steps)):
        rec = steps[k]
        if k > 0:
            if (k - 1) in ends:
                q = [v.copy() for v in ff.default]
            else:
                for h in range(2):
                    R = quat_to_mat(np.asarray(rec["hand_quat"][h], np.float64))
                    ff.update(h, np.asarray(rec["hand_pos"][h], np.float64), R, q[h])
        err_ik = max(err_ik, max(float(np.max(np.abs(q[h] - np.asarray(rec["q"][h])))) for h in range(2)))
        if k < len(newest):
            want = np.concatenate([qh - q0 for qh, q0 in zip(q, ff.default)])
            err_obs = max(err_obs, float(np.max(np.abs(newest[k][off:off + dim] - want))))
    return {"steps": len(steps), "numpy_ik_vs_trace_max_abs_err_rad": err_ik,
            "obs_term_vs_numpy_ik_max_abs_err_rad": err_obs,
            "passed": bool(err_ik <= 1e-8 and err_obs <= 1e-5)}


def state_round_trip(man: Manifest, g: G1, newest: np.ndarray):
    """Trace frame -> MuJoCo state (by joint name) -> builder frame, and MuJoCo's own sensors."""
    b = ObsBuilder(man)
    d = mujoco.MjData(g.m)
    term = {n: (o, dd) for n, o, dd in man.terms}
    sl = lambda fr, n: fr[term[n][0]:term[n][0] + term[n][1]].astype(np.float64)
    errs = {n: 0.0 for n, _, _ in man.terms}
    sensor_errs = {"base_ang_vel (gyro at imu_in_pelvis)": 0.0,
                   "projected_gravity (framequat at imu_in_pelvis)": 0.0}
    gyro = mujoco.mj_name2id(g.m, mujoco.mjtObj.mjOBJ_SENSOR, "base_gyro")
    fq = mujoco.mj_name2id(g.m, mujoco.mjtObj.mjOBJ_SENSOR, "base_quat")
    rng = np.random.default_rng(0)
    for fr in newest:
        mujoco.mj_resetData(g.m, d)
        pg = sl(fr, "projected_gravity")
        gb = pg / np.linalg.norm(pg)  # the trace carries training noise: a unit vector is needed
        # Pelvis orientation with R^T (0,0,-1) = gb and a random yaw (the frame is yaw-free).
        zb = -gb  # world z in body axes
        xw = np.cross([0.0, 1.0, 0.0], zb)
        xw /= np.linalg.norm(xw)
        yw = np.cross(zb, xw)
        Rt = np.stack([xw, yw, zb])  # rows: world axes in body coordinates -> R^T
        yaw = rng.uniform(-math.pi, math.pi)
        Rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        R = Rz @ Rt  # rows of R (body -> world) are the world axes in body coordinates
        qw = np.zeros(4)
        mujoco.mju_mat2Quat(qw, R.flatten())
        d.qpos[g.free_qadr:g.free_qadr + 7] = np.concatenate([[0, 0, 0.8], qw])
        d.qvel[g.free_vadr + 3:g.free_vadr + 6] = sl(fr, "base_ang_vel")
        d.qpos[g.qadr] = sl(fr, "joint_pos_rel") + man.q_default
        d.qvel[g.vadr] = sl(fr, "joint_vel")
        mujoco.mj_forward(g.m, d)
        arm = sl(fr, "arm_feedforward") if "arm_feedforward" in term else None
        rebuilt = b.frame(mj_state(g, d, sl(fr, "prev_actions"), sl(fr, "command"), arm))
        if "gait_phase" in term:  # a clock, not a state: copied (checked in validate)
            o, dd = term["gait_phase"]
            rebuilt[o:o + dd] = sl(fr, "gait_phase")
        want = fr.astype(np.float64).copy()
        o, dd = term["projected_gravity"]
        want[o:o + dd] = gb
        for n, o, dd in man.terms:
            errs[n] = max(errs[n], float(np.max(np.abs(rebuilt[o:o + dd] - want[o:o + dd]))))
        if gyro >= 0 and g.imu_site >= 0:
            adr = g.m.sensor_adr[gyro]
            Rs = d.site_xmat[g.imu_site].reshape(3, 3)
            Rp = d.xmat[g.pelvis].reshape(3, 3)
            # gyro is in the site frame; the site's rotation relative to the pelvis is Rp^T Rs
            w_body = (Rp.T @ Rs) @ d.sensordata[adr:adr + 3]
            sensor_errs["base_ang_vel (gyro at imu_in_pelvis)"] = max(
                sensor_errs["base_ang_vel (gyro at imu_in_pelvis)"],
                float(np.max(np.abs(w_body - sl(fr, "base_ang_vel")))))
        if fq >= 0 and g.imu_site >= 0:
            adr = g.m.sensor_adr[fq]
            Rq = quat_to_mat(d.sensordata[adr:adr + 4]) @ (Rs.T @ Rp)
            sensor_errs["projected_gravity (framequat at imu_in_pelvis)"] = max(
                sensor_errs["projected_gravity (framequat at imu_in_pelvis)"],
                float(np.max(np.abs(Rq.T @ [0, 0, -1.0] - gb))))
    return {"frames": int(len(newest)),
            "note": "the trace records observations only (no states): each newest frame is set as a "
                    "MuJoCo state by joint name and rebuilt by this script's builder; projected "
                    "gravity is compared after normalising the trace's (training-noise) vector",
            "builder_max_abs_err_per_term": errs,
            "mujoco_sensor_max_abs_err": sensor_errs if gyro >= 0 else None}


def validate_free_joint(g: G1):
    """Measures MuJoCo's free-joint conventions: qpos[3:7] against MuJoCo's own body rotation
    (xmat), and the frame of qvel[3:6] by integrating a large rotation (mj_integratePos, the map
    mj_step uses) and comparing with q (x) exp(w h) (body frame) and exp(w h) (x) q (world)."""
    m = g.m
    d = mujoco.MjData(m)
    g.set_default(d, 2.0)
    q0 = quat_exp(np.array([0.3, -0.5, 0.8]), 1.0)
    d.qpos[g.free_qadr + 3:g.free_qadr + 7] = q0
    mujoco.mj_kinematics(m, d)
    R0 = d.xmat[g.pelvis].reshape(3, 3).copy()
    w = np.array([0.7, -1.1, 0.4])
    qvel = np.zeros(m.nv)
    qvel[g.free_vadr + 3:g.free_vadr + 6] = w
    qpos = d.qpos.copy()
    h = 0.5
    mujoco.mj_integratePos(m, qpos, qvel, h)
    q1 = qpos[g.free_qadr + 3:g.free_qadr + 7]
    local = quat_mul(q0, quat_exp(w, h))
    glob = quat_mul(quat_exp(w, h), q0)
    dist = lambda a, b: float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))
    return {"qpos_quat_wxyz_vs_xmat_max_abs_err": float(np.max(np.abs(quat_to_mat(q0) - R0))),
            "integrate_err_if_body_frame": dist(q1, local),
            "integrate_err_if_world_frame": dist(q1, glob),
            "angular_velocity_frame": "body (pelvis)" if dist(q1, local) < dist(q1, glob) else "world"}


# --------------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------------

class Sim:
    """One MuJoCo G1 driven by a policy through the manifest's control rules."""

    def __init__(self, g: G1, man: Manifest, pd_mode: str, z0: float, command: np.ndarray,
                 substeps: int = 1):
        self.g, self.man, self.pd_mode, self.z0, self.command = g, man, pd_mode, z0, command
        self.substeps = substeps
        self.d = mujoco.MjData(g.m)
        self.builder = ObsBuilder(man)

    def reset(self):
        g, d = self.g, self.d
        g.set_default(d, self.z0)
        self.a_f = np.zeros(self.man.output_dim)
        self.prev_action = np.zeros(self.man.output_dim)
        self.q_target = self.man.q_default.copy()
        self.force = None  # (hand, world force)
        ff = self.man.arm_ff
        self.q_ik = None if ff is None else [q.copy() for q in ff.default]
        return self.builder.reset(self.builder.frame(self._state()))

    def _state(self):
        ff = self.man.arm_ff
        arm = None if ff is None else np.concatenate(
            [q - q0 for q, q0 in zip(self.q_ik, ff.default)])
        return mj_state(self.g, self.d, self.prev_action, self.command, arm)

    def step(self, action):
        """One policy step: action map, `decimation` physics steps, the new observation."""
        man, g, d = self.man, self.g, self.d
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        a_clean = np.where(np.isfinite(a), a, 0.0)
        self.a_f = man.alpha * a_clean + (1.0 - man.alpha) * self.a_f
        base = man.q_default.copy()
        if man.arm_ff is not None:
            for h, (idx, q) in enumerate(zip(man.arm_ff.idx, self.q_ik)):
                base[idx] = q + man.arm_ff.gravity_offsets(h, q)
        self.q_target = np.clip(base + man.action_scale * self.a_f, man.lower, man.upper)
        self.prev_action = a_clean
        for _ in range(man.decimation * self.substeps):
            mujoco.mj_step1(g.m, d)  # positions/velocities of the current state (fresh xpos)
            d.qfrc_applied[:] = 0.0
            if self.force is not None:
                hand, f = self.force
                bid, _ = g.ee[hand]
                mujoco.mj_applyFT(g.m, d, f, np.zeros(3), g.ee_world(d, hand), bid, d.qfrc_applied)
            if self.pd_mode == "implicit":
                d.ctrl[g.act] = self.q_target
            else:
                tau = man.kp * (self.q_target - g.q(d)) - man.kd * g.qd(d)
                d.ctrl[g.act] = np.clip(tau, -man.effort, man.effort)
            mujoco.mj_step2(g.m, d)
        mujoco.mj_kinematics(g.m, d)  # xpos/xmat of the new state, for measurements
        if man.arm_ff is not None:
            # The command is set for the next step: the feed-forward's update (its schedule).
            for h, (p, R) in enumerate(man.arm_ff.targets(self.command)):
                man.arm_ff.update(h, p, R, self.q_ik[h])
        return self.builder.push(self.builder.frame(self._state()))

    def finite(self):
        return bool(np.all(np.isfinite(self.d.qpos)) and np.all(np.isfinite(self.d.qvel)))

    def fallen(self):
        R = self.g.base_rot(self.d)
        h = self.g.base_pos(self.d)[2]
        t = tilt_rad(R)
        return (not self.finite()) or h < FALL_HEIGHT_M or t > math.radians(FALL_TILT_DEG) \
            or h < TERM_MIN_HEIGHT_M or t > TERM_MAX_TILT_RAD


def run_stand(sim: Sim, policy, seconds=STAND_S):
    g, man = sim.g, sim.man
    n = int(round(seconds / man.policy_dt))
    obs = sim.reset()
    p0 = g.base_pos(sim.d)
    fell_at, hmin, tmax = None, np.inf, 0.0
    qerr_def, qerr_tgt, heights, drift_max = [], [], [], 0.0
    last = int(round(5.0 / man.policy_dt))
    for k in range(n):
        obs = sim.step(policy(obs)[0])
        d = sim.d
        p, R = g.base_pos(d), g.base_rot(d)
        hmin, tmax = min(hmin, p[2]), max(tmax, math.degrees(tilt_rad(R)))
        drift_max = max(drift_max, float(np.hypot(*(p[:2] - p0[:2]))))
        if fell_at is None and sim.fallen():
            fell_at = (k + 1) * man.policy_dt
        if k >= n - last:
            q = g.q(d)
            qerr_def.append(np.abs(q - man.q_default))
            qerr_tgt.append(np.abs(q - sim.q_target))
            heights.append(p[2])
    p = g.base_pos(sim.d)
    return {"seconds": seconds, "upright": fell_at is None, "fell_at_s": fell_at,
            "pelvis_height_initial_m": float(p0[2]), "pelvis_height_last5s_mean_m": float(np.mean(heights)),
            "pelvis_height_min_m": float(hmin), "tilt_max_deg": float(tmax),
            "pelvis_drift_xy_end_m": float(np.hypot(*(p[:2] - p0[:2]))), "pelvis_drift_xy_max_m": drift_max,
            "mean_abs_joint_err_vs_default_last5s_rad": float(np.mean(qerr_def)),
            "mean_abs_joint_err_vs_target_last5s_rad": float(np.mean(qerr_tgt)),
            "max_abs_joint_err_vs_default_last5s_rad": float(np.max(np.mean(qerr_def, axis=0))),
            "max_abs_joint_err_vs_default_joint": man.joint_names[int(np.argmax(np.mean(qerr_def, axis=0)))]}


def trials():
    """trials.rs `eval_trials`: hand, then axis, then sign (+ first), then magnitude."""
    return [{"hand": h, "axis": a, "sign": s, "magnitude_n": f}
            for h in HANDS for a in AXES for s in (1.0, -1.0) for f in MAGNITUDES_N]


def run_protocol(sim: Sim, policy):
    """The env_run.rs protocol: timeline in policy steps, force set before every policy step."""
    g, man = sim.g, sim.man
    steps = lambda t: int(round(t / man.policy_dt))
    settle, ramp, hold, meas = steps(SETTLE_S), steps(RAMP_S), steps(HOLD_S), steps(MEASURE_S)
    total = settle + ramp + hold

    def scale(k):  # timing.rs force_scale
        if k < settle or k >= total:
            return 0.0
        return (k + 1 - settle) / ramp if k < settle + ramp else 1.0

    runs = trials() + [None]  # the last: the baseline
    res = []
    for tr in runs:
        obs = sim.reset()
        fell = False
        acc = {"ee_root": {h: np.zeros(3) for h in HANDS}, "ee_heading": {h: np.zeros(3) for h in HANDS},
               "ee_pre": {h: np.zeros(3) for h in HANDS}, "base": np.zeros(3), "tilt": 0.0,
               "q": np.zeros(man.output_dim)}
        n_meas = n_pre = 0
        action = policy(obs)[0]
        for k in range(total):
            sim.force = None
            if tr is not None:
                R = g.base_rot(sim.d)
                f_root = np.zeros(3)
                f_root[AXES.index(tr["axis"])] = tr["sign"] * tr["magnitude_n"]
                sim.force = (tr["hand"], R @ f_root * scale(k))
            obs = sim.step(action)
            if k + 1 < total:
                action = policy(obs)[0]
            fell |= sim.fallen()
            measured = total - meas <= k < total
            pre = k + meas >= settle and k < settle
            if measured or pre:
                d = sim.d
                Rp, pp = d.xmat[g.pelvis].reshape(3, 3), d.xpos[g.pelvis]
                for h in HANDS:
                    root = g.ee_root(d, h)
                    if measured:
                        acc["ee_root"][h] += root
                        acc["ee_heading"][h] += heading_rot(Rp).T @ (Rp @ root)
                    else:
                        acc["ee_pre"][h] += root
                if measured:
                    acc["base"] += pp
                    acc["tilt"] += math.degrees(tilt_rad(Rp))
                    acc["q"] += g.q(d)
                    n_meas += 1
                else:
                    n_pre += 1
        res.append({"trial": tr, "fell": bool(fell),
                    "ee_root": {h: acc["ee_root"][h] / n_meas for h in HANDS},
                    "ee_heading": {h: acc["ee_heading"][h] / n_meas for h in HANDS},
                    "ee_pre": {h: acc["ee_pre"][h] / n_pre for h in HANDS},
                    "base": acc["base"] / n_meas, "tilt": acc["tilt"] / n_meas, "q": acc["q"] / n_meas})
    return report(res, sim.command, man)


def percentile(sorted_vals, p):
    return float(np.percentile(sorted_vals, p)) if len(sorted_vals) else float("nan")


def axis_stats(rs):
    k = sorted(r["apparent_stiffness_n_per_m"] for r in rs if not r["fell"])
    return {"n_trials": len(k), "apparent_median": percentile(k, 50), "apparent_p5": percentile(k, 5),
            "apparent_p25": percentile(k, 25), "apparent_p75": percentile(k, 75),
            "apparent_p95": percentile(k, 95),
            "max_displacement_m": max((abs(r["displacement_along_force_m"]) for r in rs if not r["fell"]),
                                      default=0.0)}


def report(res, command, man):
    """report.rs: per trial, per hand/axis, overall, nominal errors, falls."""
    base = res[-1]
    nominal = {h: command[4 + 3 * i:7 + 3 * i] for i, h in enumerate(HANDS)}
    out_trials = []
    for i, r in enumerate(res[:-1]):
        t = r["trial"]
        d = np.zeros(3)
        d[AXES.index(t["axis"])] = t["sign"]
        dp = r["ee_root"][t["hand"]] - base["ee_root"][t["hand"]]
        dph = r["ee_heading"][t["hand"]] - base["ee_heading"][t["hand"]]
        along = float(d @ dp)
        out_trials.append({**t, "env": i, "force_root_n": list(d * t["magnitude_n"]),
                           "displacement_root_m": dp.tolist(), "displacement_along_force_m": along,
                           "reversed": along < 0, "displacement_heading_m": dph.tolist(),
                           "displacement_along_force_heading_m": float(d @ dph),
                           "apparent_stiffness_n_per_m": t["magnitude_n"] / abs(along) if along else float("inf"),
                           "nominal_error_m": float(np.linalg.norm(r["ee_root"][t["hand"]] - nominal[t["hand"]])),
                           "pelvis_tilt_deg": r["tilt"],
                           "base_drift_m": float(np.hypot(*(r["base"][:2] - base["base"][:2]))),
                           "fell": r["fell"]})
    per_axis = {h: {a: axis_stats([r for r in out_trials if r["hand"] == h and r["axis"] == a])
                    for a in AXES} for h in HANDS}
    standing = [r for r in out_trials if not r["fell"]]
    errs = [r["nominal_error_m"] for r in standing]
    pre = [float(np.linalg.norm(r["ee_pre"][h] - nominal[h])) for r in res for h in HANDS]
    ms = lambda v: {"mean": float(np.mean(v)) if v else float("nan"),
                    "std": float(np.std(v)) if v else float("nan"), "n": len(v)}
    return {
        "per_axis": per_axis,
        "per_axis_median_n_per_m": {h: {a: per_axis[h][a]["apparent_median"] for a in AXES} for h in HANDS},
        "overall": axis_stats(out_trials),
        "overall_right_signed": axis_stats([r for r in out_trials if not r["reversed"]]),
        "apparent_stiffness_median_n_per_m": axis_stats(out_trials)["apparent_median"],
        "reversed_trials": sum(1 for r in standing if r["reversed"]),
        "trials_below_5mm": sum(1 for r in standing if abs(r["displacement_along_force_m"]) < 0.005),
        "nominal_error": {"perturbed": ms(errs),
                          "perturbed_by_hand": {h: ms([r["nominal_error_m"] for r in standing if r["hand"] == h])
                                                for h in HANDS},
                          "pre_ramp": ms(pre),
                          "baseline_env": {h: float(np.linalg.norm(base["ee_root"][h] - nominal[h])) for h in HANDS}},
        "nominal_ee_err_mean_m": ms(errs)["mean"],
        "falls": sum(1 for r in res if r["fell"]),
        "baseline_fell": base["fell"],
        "nominal_ee_pos_root": {h: nominal[h].tolist() for h in HANDS},
        "baseline_ee_pos_root": {h: base["ee_root"][h].tolist() for h in HANDS},
        "baseline_joint_pos": dict(zip(man.joint_names, base["q"].tolist())),
        "trials": out_trials,
    }


# --------------------------------------------------------------------------------------------
# The project's numbers (optional, for the side-by-side)
# --------------------------------------------------------------------------------------------

def project_numbers(evb: pathlib.Path):
    b = read_json(evb / "backbone.json", "`ceer eval backbone --out DIR`'s summary")
    out = {"source": str(evb), "controller": b.get("controller"), "falls": b.get("falls"),
           "apparent_stiffness_median_n_per_m": b.get("apparent_stiffness_median_n_per_m"),
           "nominal_ee_err_mean_m": b.get("nominal_ee_err_mean_m"),
           "reversed_trials": b.get("reversed_trials"), "trials_below_5mm": b.get("trials_below_5mm"),
           "per_axis_median_n_per_m": {h: {a: b["per_axis"][h][a]["apparent_median"] for a in AXES}
                                       for h in HANDS} if "per_axis" in b else None}
    if "pd_only" in b:
        p = b["pd_only"]
        out["pd_only"] = {"falls": p.get("falls"),
                          "apparent_stiffness_median_n_per_m": p.get("apparent_stiffness_median_n_per_m"),
                          "nominal_ee_err_mean_m": p.get("nominal_ee_err_mean_m"),
                          "per_axis_median_n_per_m": {h: {a: p["per_axis"][h][a]["apparent_median"]
                                                          for a in AXES} for h in HANDS}
                          if "per_axis" in p else None}
    rep = evb / "student_report.json"
    if rep.is_file():
        r = json.loads(rep.read_text())
        out["nominal_ee_pos_root"] = r.get("nominal_ee_pos_root")
        out["baseline_ee_pos_root"] = r.get("baseline_ee_pos_root")
        out["ee"] = r.get("ee")
        out["nominal_error"] = r.get("nominal_error")
    return out


def compare_trials(mj: dict, project_report: pathlib.Path):
    """Trial-by-trial MuJoCo vs. the project's report of the same protocol (same trial order)."""
    if not project_report.is_file():
        return None
    pj = json.loads(project_report.read_text())
    a = np.array([t["displacement_along_force_m"] for t in mj["trials"]])
    b = np.array([t["displacement_along_force_m"] for t in pj["trials"]])
    key = lambda t: (t["hand"], t["axis"], t["sign"], t["magnitude_n"])
    if [key(t) for t in mj["trials"]] != [key(t) for t in pj["trials"]]:
        return {"error": f"{project_report}: trials in another order"}
    ok = [i for i, (x, y) in enumerate(zip(mj["trials"], pj["trials"])) if not x["fell"] and not y["fell"]]
    return {"report": str(project_report),
            "displacement_along_force_corr": float(np.corrcoef(a[ok], b[ok])[0, 1]) if len(ok) > 2 else None,
            "displacement_along_force_mean_abs_diff_m": float(np.mean(np.abs(a[ok] - b[ok]))) if ok else None,
            "displacement_along_force_max_abs_diff_m": float(np.max(np.abs(a[ok] - b[ok]))) if ok else None,
            "falls_mujoco": [key(t) for t in mj["trials"] if t["fell"]],
            "falls_project": [key(t) for t in pj["trials"] if t["fell"]],
            "baseline_ee_pos_root_mujoco": mj["baseline_ee_pos_root"],
            "baseline_ee_pos_root_project": pj.get("baseline_ee_pos_root"),
            "pre_ramp_nominal_err_mean_m": {"mujoco": mj["nominal_error"]["pre_ramp"]["mean"],
                                            "project": pj["nominal_error"]["pre_ramp"]["mean"]}}


def explicit_pd_margin(g: G1):
    """h kd / M_ii and h^2 kp / M_ii per joint at the default pose (M with armature): an explicit
    joint damper is unstable on its own once h kd / M_ii > 2."""
    m, man = g.m, g.man
    d = mujoco.MjData(m)
    g.set_default(d, 0.8)
    out = {}
    for j, name in enumerate(man.joint_names):
        e = np.zeros(m.nv)
        e[g.vadr[j]] = 1.0
        r = np.zeros(m.nv)
        mujoco.mj_mulM(m, d, r, e)
        mii = r[g.vadr[j]]
        out[name] = {"M_ii": float(mii), "h_kd_over_M": float(man.physics_dt * man.kd[j] / mii),
                     "h2_kp_over_M": float(man.physics_dt ** 2 * man.kp[j] / mii)}
    return out


# --------------------------------------------------------------------------------------------

def jsonable(x):
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", required=True, type=pathlib.Path, help="a `ceer export bundle` folder")
    ap.add_argument("--mjcf", required=True, type=pathlib.Path,
                    help="G1 29-DoF MJCF (e.g. Unitree's g1_29dof.xml; meshes not needed)")
    ap.add_argument("--out", type=pathlib.Path, default=REPO / "experiments" / "sim2sim" / "result.json")
    ap.add_argument("--urdf", type=pathlib.Path, default=DEFAULT_URDF,
                    help="the project's URDF, for the hand EE frames and the nominal height "
                         "(default: assets/g1/g1_29dof.urdf)")
    ap.add_argument("--pd", choices=("implicit", "explicit"), default="implicit",
                    help="how the torque rule is applied (see above; default implicit)")
    ap.add_argument("--explicit-substeps", type=int, default=1,
                    help="--pd explicit only: MuJoCo steps (and torque updates) per physics_dt "
                         "(default 1 = the manifest's rate; > 1 = a faster PD loop, a diagnostic)")
    ap.add_argument("--project-eval", type=pathlib.Path, default=None,
                    help="`ceer eval backbone --out DIR` folder: its numbers go into the JSON side by side")
    ap.add_argument("--skip-protocol", action="store_true", help="validation and standing only")
    ap.add_argument("--no-pd-only", action="store_true", help="skip the zero-action protocol run")
    ap.add_argument("--command", choices=("trace", "fk"), default="trace",
                    help="nominal command: the reference trace's reset command (obs[0], default) or "
                         "this script's forward kinematics")
    args = ap.parse_args()
    t0 = time.time()

    man = Manifest(args.bundle)
    urdf = read_project_urdf(args.urdf, man)
    if not urdf["matches_manifest"]:
        print(f"warning: {args.urdf} sha256 {urdf['sha256'][:12]}… != manifest robot.urdf_sha256 "
              f"{str(man.urdf_sha256)[:12]}…", file=sys.stderr)
    policy = Policy(man)
    if args.explicit_substeps < 1 or (args.pd == "implicit" and args.explicit_substeps != 1):
        raise SystemExit("--explicit-substeps must be >= 1, and only with --pd explicit")
    model, notes = load_mjcf(args.mjcf, man, args.pd, args.explicit_substeps)
    g = G1(model, man, urdf)
    command_fk = nominal_command(g, man, urdf)
    val, command_trace = validate(man, policy, g, command_fk)
    val["free_joint"] = validate_free_joint(g)
    val["explicit_pd_margin_at_physics_dt"] = explicit_pd_margin(g)
    command = command_trace if (args.command == "trace" and command_trace is not None) else command_fk
    print(json.dumps(jsonable(val), indent=1))
    z0 = g.standing_height()
    sim = Sim(g, man, args.pd, z0, command, args.explicit_substeps)

    result = {
        "generator": f"scripts/sim2sim_mujoco.py (mujoco {mujoco.__version__}, onnxruntime "
                     f"{ort.__version__}, numpy {np.__version__})",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "argv": sys.argv[1:],
        "bundle": {"path": str(args.bundle), "source": man.raw["networks"]["backbone"].get("source"),
                   "onnx_sha256": hashlib.sha256(man.onnx.read_bytes()).hexdigest(),
                   "actuation": man.actuation, "policy_dt": man.policy_dt, "physics_dt": man.physics_dt,
                   "decimation": man.decimation, "action_filter_alpha": man.alpha},
        "mjcf": {"path": str(args.mjcf), "sha256": hashlib.sha256(args.mjcf.read_bytes()).hexdigest(),
                 "edits": notes, "timestep": model.opt.timestep,
                 "integrator": mujoco.mjtIntegrator(model.opt.integrator).name,
                 "cone": mujoco.mjtCone(model.opt.cone).name, "solver": mujoco.mjtSolver(model.opt.solver).name,
                 "iterations": int(model.opt.iterations), "total_mass_kg": float(np.sum(model.body_mass)),
                 "contact_pairs": int(model.npair)},
        "pd_mode": args.pd,
        "explicit_substeps": args.explicit_substeps,
        "urdf": {k: urdf[k] for k in ("path", "sha256", "matches_manifest", "ee")},
        "joint_map": {n: {"qpos": int(a), "qvel": int(v), "actuator": int(u)}
                      for n, a, v, u in zip(man.joint_names, g.qadr, g.vadr, g.act)},
        "initial_pelvis_height_m": z0,
        "command_used": {"source": "trace obs[0]" if command is command_trace else "fk",
                         "values": command, "fk_values": command_fk},
        "validation": val,
    }
    print(f"stand {STAND_S:.0f} s …", file=sys.stderr)
    result["stand"] = run_stand(sim, policy)
    print(json.dumps(jsonable(result["stand"])), file=sys.stderr)
    if not args.skip_protocol:
        print("protocol (61 runs) …", file=sys.stderr)
        result["protocol"] = run_protocol(sim, policy)
        p = result["protocol"]
        print(f"backbone: median {p['apparent_stiffness_median_n_per_m']:.1f} N/m, falls {p['falls']}, "
              f"nominal EE err {p['nominal_ee_err_mean_m']:.4f} m, per axis "
              f"{json.dumps(jsonable(p['per_axis_median_n_per_m']))}", file=sys.stderr)
        if not args.no_pd_only:
            zp = ZeroPolicy(man.output_dim)
            result["stand_pd_only"] = run_stand(sim, zp)
            result["protocol_pd_only"] = run_protocol(sim, zp)
            p = result["protocol_pd_only"]
            print(f"pd only: median {p['apparent_stiffness_median_n_per_m']:.1f} N/m, falls {p['falls']}, "
                  f"nominal EE err {p['nominal_ee_err_mean_m']:.4f} m", file=sys.stderr)
    if args.project_eval is not None:
        result["project_simulator"] = project_numbers(args.project_eval)
        if "protocol" in result:
            result["trial_by_trial"] = {
                "backbone": compare_trials(result["protocol"], args.project_eval / "student_report.json")}
            if "protocol_pd_only" in result:
                result["trial_by_trial"]["pd_only"] = compare_trials(
                    result["protocol_pd_only"], args.project_eval / "pd_report.json")
    result["wall_s"] = time.time() - t0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(jsonable(result), indent=1, allow_nan=False) + "\n")
    print(f"wrote {args.out} ({result['wall_s']:.0f} s)", file=sys.stderr)
    ok = val["reference_samples"]["passed"] and (val.get("closed_loop") or {}).get("passed", True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
