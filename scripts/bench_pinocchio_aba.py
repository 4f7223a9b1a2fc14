#!/usr/bin/env python3
"""Time Pinocchio's ABA (Python bindings, one thread) on the project's G1 (assets/g1).

Free flyer at the pelvis, rotor armature from assets/g1/g1_29dof.actuators.toml, gravity on.
States are pre-generated (random base pose and twist, joints within limits, torques within effort
limits, as in gen_fd_fixture.py); the timed loop is a plain Python loop over `pin.aba` calls, so the
figure includes the binding's per-call overhead, which is how a Python user pays for it.

Prints ONE JSON line on stdout:
  {"library": "pinocchio", "version": ..., "us_per_call": ..., "calls_per_s": ...,
   "us_per_call_fext": ..., "calls_per_s_fext": ..., "calls": ..., "repeats": ..., "threads": 1}
(`*_fext`: the same with a per-joint external-force list, one 20 N force on a hand).  Each figure
is the median over the repeats.  Details go to stderr.

Usage: python scripts/bench_pinocchio_aba.py [--calls 20000] [--repeats 5]
"""

import argparse
import json
import os
import sys
import time

# one thread for anything that might look at these (Pinocchio's ABA itself is serial)
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import gen_fd_fixture as fx  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--states", type=int, default=1000)
    args = ap.parse_args()

    model, joint_names, iq, iv = fx.build_model(fx.read_armature(fx.ACTUATORS))
    limits = fx.read_limits(fx.URDF)
    data = model.createData()
    rng = np.random.default_rng(1)
    lo = np.array([limits[n][0] for n in joint_names])
    hi = np.array([limits[n][1] for n in joint_names])
    eff = np.array([limits[n][2] for n in joint_names])
    jq = np.array([iq[n] for n in joint_names])
    jv = np.array([iv[n] for n in joint_names])
    states = []
    for _ in range(args.states):
        q = pin.neutral(model)
        q[0:3] = [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.5, 1.0)]
        quat = fx.unit(rng, 4)
        q[3:7] = quat[[1, 2, 3, 0]]
        q[jq] = rng.uniform(lo, hi)
        v = np.zeros(model.nv)
        v[0:6] = rng.uniform(-1, 1, 6)
        v[jv] = rng.uniform(-2, 2, len(jv))
        tau = np.zeros(model.nv)
        tau[jv] = rng.uniform(-eff, eff)
        # one 20 N force on the left rubber hand, at the frame origin, in that joint's frame
        pin.framesForwardKinematics(model, data, q)
        fid = model.getFrameId("left_rubber_hand")
        j = model.frames[fid].parentJoint
        oMi = data.oMi[j]
        F = 20.0 * fx.unit(rng, 3)
        fl = oMi.rotation.T @ F
        r = oMi.rotation.T @ (data.oMf[fid].translation - oMi.translation)
        fext = pin.StdVec_Force()
        for k in range(model.njoints):
            fext.append(pin.Force(fl, np.cross(r, fl)) if k == j else pin.Force.Zero())
        states.append((q, v, tau, fext))

    def timed(with_fext):
        n = args.calls
        ns = len(states)
        aba = pin.aba
        t0 = time.perf_counter()
        if with_fext:
            for i in range(n):
                q, v, tau, fe = states[i % ns]
                aba(model, data, q, v, tau, fe)
        else:
            for i in range(n):
                q, v, tau, _ = states[i % ns]
                aba(model, data, q, v, tau)
        return (time.perf_counter() - t0) / n

    timed(False)  # warm-up
    plain = sorted(timed(False) for _ in range(args.repeats))
    fext = sorted(timed(True) for _ in range(args.repeats))
    med = lambda xs: xs[len(xs) // 2]  # noqa: E731
    print(f"pinocchio {pin.__version__}: aba {args.calls} calls x {args.repeats} repeats; "
          f"us/call min {plain[0] * 1e6:.3f} median {med(plain) * 1e6:.3f}; with fext min "
          f"{fext[0] * 1e6:.3f} median {med(fext) * 1e6:.3f}", file=sys.stderr)
    print(json.dumps({
        "library": "pinocchio", "version": pin.__version__,
        "us_per_call": round(med(plain) * 1e6, 4), "calls_per_s": round(1.0 / med(plain), 1),
        "us_per_call_fext": round(med(fext) * 1e6, 4), "calls_per_s_fext": round(1.0 / med(fext), 1),
        "calls": args.calls, "repeats": args.repeats, "threads": 1,
        "model": "assets/g1/g1_29dof.urdf (free flyer, armature)",
    }))


if __name__ == "__main__":
    main()
