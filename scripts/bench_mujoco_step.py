#!/usr/bin/env python3
"""MuJoCo mj_step throughput on the G1 "swing" scenario (one environment, one thread).

Scenario "swing": the model and initial state of scripts/mujoco_stand.py (the G1 on flat ground
under PD, kp 500 / kd 10 legs + waist, kp 200 / kd 5 arms, pelvis at z0 with the lowest foot-box
corner 0.5 mm above the ground, zero velocity); from t = 0, every 0.02 s the PD targets of the
upper-body joints are set to the default pose plus fresh noise U(-a, a) rad (clipped to the joint
range), so the robot keeps moving and the contact solver works every step.  After each 0.02 s
control period, if the pelvis is more than 5 cm below z0 (a fall) or not finite, the state is
reset to the initial state (time and the noise stream go on).  Noise: numpy default_rng(seed),
a table of 4096 control periods (uniform(-1, 1) x amplitude), cycled.

Variants:
  swing           a = 0.3 on waist (3) and arms (14): the brief's scenario.  The G1 without a
                  balance policy FALLS under it (after 1.4-6 s at dt 0.002 and 0.001 alike: physics,
                  the 15 kg upper body jerked by +-0.3 rad of waist), so this variant includes
                  falls and resets.
  swing_standing  a = 0.1 on the waist, 0.3 on the arms: stands (20 s probe here; 60 s ad hoc).
Timestep: dt 0.005 (the training rate) is probed first with implicitfast (20 s); if it falls
there and not at dt 0.002, dt 0.002 is used; "swing" falls at both, and is timed at dt 0.002
(as the brief says) and, for the record, at 0.005 as "swing_dt0.005".

Timed, each for >= --seconds of wall time, repeated --repeats times (median and best reported):
  step_loop   Python loop, one mujoco.mj_step(m, d) per iteration, ctrl written every 0.02 s
  step_nstep  mujoco.mj_step(m, d, nstep=k) once per 0.02 s control period (k steps in C)
  rollout     mujoco.rollout.Rollout(nthread=0) (runs on the calling thread, one MjData):
              open-loop control array (the same noise schedule), chunks of --chunk steps
Each run also records process CPU time (steps per CPU second = the rate when the core is ours)
and the 1-minute load average before and after; the CPU has 2 cores shared with other jobs.

Prints one JSON line and writes it to experiments/sim-step/mujoco_bench.json.

Usage: /work/venv-ref/bin/python scripts/bench_mujoco_step.py [--seconds 5] [--repeats 5] [--only VARIANT ...]
"""

import argparse
import json
import os
import platform
import sys
import time

import mujoco
import mujoco.rollout
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import make_g1_mjcf as g1  # noqa: E402
import mujoco_stand as stand  # noqa: E402

OUT = os.path.join(g1.REPO, "experiments", "sim-step", "mujoco_bench.json")
CONTROL_PERIOD = 0.02
NOISE = 0.3
FALL_DROP = 0.05
N_TABLE = 4096  # control periods of pre-drawn noise, cycled


def make(dt, cone):
    model = g1.compile_model(timestep=dt, cone=cone)
    data = mujoco.MjData(model)
    z0 = stand.initial_state(model, data)
    return model, data, z0


WAIST = g1.UPPER_BODY[:3]
VARIANTS = {  # name: ({joint: noise amplitude}, timestep or None = probe)
    "swing": ({j: NOISE for j in g1.UPPER_BODY}, None),
    "swing_standing": ({**{j: 0.1 for j in WAIST}, **{j: NOISE for j in g1.UPPER_BODY[3:]}}, None),
    "swing_dt0.005": ({j: NOISE for j in g1.UPPER_BODY}, 0.005),
}


def ctrl_table(model, seed, amps):
    pose = g1.default_pose()
    names = [model.actuator(i).name for i in range(model.nu)]
    base = np.array([pose[n] for n in names])
    amp = np.array([amps.get(n, 0.0) for n in names])
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    rng = np.random.default_rng(seed)
    tab = base + amp * rng.uniform(-1.0, 1.0, size=(N_TABLE, model.nu))
    return np.clip(tab, lo, hi), base


def probe(dt, cone, seed, amps, seconds=20.0):
    """Swing for `seconds` without resets; report whether it stands."""
    model, data, z0 = make(dt, cone)
    tab, base = ctrl_table(model, seed, amps)
    k_sub = int(round(CONTROL_PERIOD / dt))
    zmin, ncon, n = np.inf, 0, 0
    for p in range(int(round(seconds / CONTROL_PERIOD))):
        data.ctrl[:] = tab[p % N_TABLE]
        for _ in range(k_sub):
            mujoco.mj_step(model, data)
            ncon += data.ncon
            n += 1
        zmin = min(zmin, data.qpos[2])
        if not np.isfinite(data.qpos[2]) or zmin < z0 - FALL_DROP:
            break
    ok = bool(np.isfinite(zmin) and zmin > z0 - FALL_DROP)
    return {"timestep": dt, "cone": cone, "seconds": seconds, "stands": ok,
            "fell_at_s": None if ok else round(n * dt, 3), "pelvis_z0": z0,
            "pelvis_z_min": float(zmin), "contacts_per_step_mean": ncon / max(n, 1)}


def loadavg():
    return round(os.getloadavg()[0], 2)


def timed(fn, seconds):
    l0, c0, t0 = loadavg(), time.process_time(), time.perf_counter()
    out = fn(seconds)
    t1, c1 = time.perf_counter(), time.process_time()
    wall, cpu = t1 - t0, c1 - c0
    out.update({"wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
                "steps_per_s": round(out["steps"] / wall, 1),
                "steps_per_cpu_s": round(out["steps"] / cpu, 1),
                "load_1min_before": l0, "load_1min_after": loadavg()})
    return out


def bench_step_loop(model, data, tab, base, z0, seconds):
    init = fresh_state(model, data, base)
    k_sub = int(round(CONTROL_PERIOD / model.opt.timestep))
    step = mujoco.mj_step

    def run(seconds):
        steps, ncon, resets, p = 0, 0, 0, 0
        t_end = time.perf_counter() + seconds
        while True:
            data.ctrl[:] = tab[p % N_TABLE]
            p += 1
            for _ in range(k_sub):
                step(model, data)
                ncon += data.ncon
            steps += k_sub
            if data.qpos[2] < z0 - FALL_DROP or not np.isfinite(data.qpos[2]):
                mujoco.mj_setState(model, data, init, mujoco.mjtState.mjSTATE_FULLPHYSICS)
                resets += 1
            if p % 50 == 0 and time.perf_counter() > t_end:
                break
        return {"mode": "step_loop", "steps": steps, "contacts_per_step_mean": ncon / steps,
                "resets_after_fall": resets}
    return run


def bench_step_nstep(model, data, tab, base, z0, seconds):
    init = fresh_state(model, data, base)
    k_sub = int(round(CONTROL_PERIOD / model.opt.timestep))

    def run(seconds):
        steps, ncon, resets, p = 0, 0, 0, 0
        t_end = time.perf_counter() + seconds
        while True:
            data.ctrl[:] = tab[p % N_TABLE]
            p += 1
            mujoco.mj_step(model, data, nstep=k_sub)
            ncon += data.ncon
            steps += k_sub
            if data.qpos[2] < z0 - FALL_DROP or not np.isfinite(data.qpos[2]):
                mujoco.mj_setState(model, data, init, mujoco.mjtState.mjSTATE_FULLPHYSICS)
                resets += 1
            if p % 50 == 0 and time.perf_counter() > t_end:
                break
        return {"mode": "step_nstep", "nstep": k_sub, "steps": steps,
                "contacts_per_control_period_end_mean": ncon / p, "resets_after_fall": resets}
    return run


def bench_rollout(model, data, tab, base, z0, seconds, chunk):
    init = fresh_state(model, data, base)
    k_sub = int(round(CONTROL_PERIOD / model.opt.timestep))
    n_per = chunk // k_sub
    chunk = n_per * k_sub
    # control for chunk c: periods c*n_per .. (c+1)*n_per - 1 of the table, each held k_sub steps
    ctrls = [np.repeat(np.take(tab, np.arange(c * n_per, (c + 1) * n_per), axis=0, mode="wrap"),
                       k_sub, axis=0)[None] for c in range(max(1, N_TABLE // n_per))]
    nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state_out = np.empty((1, chunk, nstate))
    sens_out = np.empty((1, chunk, 0))
    zi = 1 + 2  # FULLPHYSICS state = [time, qpos, ...]

    def run(seconds):
        steps, resets, c = 0, 0, 0
        s0 = init.copy()[None]
        warm = np.zeros((1, model.nv))
        t_end = time.perf_counter() + seconds
        with mujoco.rollout.Rollout(nthread=0) as ro:
            while time.perf_counter() < t_end:
                ro.rollout([model], [data], s0, ctrls[c % len(ctrls)], nstep=chunk,
                           initial_warmstart=warm, state=state_out, sensordata=sens_out,
                           skip_checks=True)
                c += 1
                steps += chunk
                zmin = state_out[0, :, zi].min()
                if zmin < z0 - FALL_DROP or not np.isfinite(zmin):
                    s0, resets = init.copy()[None], resets + 1
                    warm = np.zeros((1, model.nv))
                else:
                    s0 = state_out[0, -1][None].copy()
                    warm = data.qacc_warmstart.copy()[None]
        return {"mode": "rollout", "nthread": 0, "chunk_steps": chunk, "steps": steps,
                "resets_after_fall": resets}
    return run


def fresh_state(model, data, base):
    """Set data to the scenario's initial state; returns it as a FULLPHYSICS state vector."""
    stand.initial_state(model, data)
    st = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, data, st, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return st


def cpu_model():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def summarize(runs, key="steps_per_s"):
    v = sorted(r[key] for r in runs)
    return {"median": v[len(v) // 2], "best": v[-1], "all": [r[key] for r in runs]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--chunk", type=int, default=500,
                    help="rollout steps per call (falls are detected and reset between calls)")
    ap.add_argument("--cone", default="pyramidal", choices=["pyramidal", "elliptic"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", help="run only these variants")
    ap.add_argument("--out", default=OUT)
    a = ap.parse_args()
    g1.check_model(g1.compile_model())

    variants = {}
    for name, (amps, fixed_dt) in VARIANTS.items():
        if a.only and name not in a.only:
            continue
        probes = []
        if fixed_dt is None:
            for dt in (0.005, 0.002):
                probes.append(probe(dt, a.cone, a.seed, amps))
                print(f"{name} probe: {probes[-1]}", file=sys.stderr)
                if probes[-1]["stands"]:
                    break
            dt = probes[-1]["timestep"]
        else:
            dt = fixed_dt
            probes.append(probe(dt, a.cone, a.seed, amps))
        model, data, z0 = make(dt, a.cone)
        tab, base = ctrl_table(model, a.seed, amps)
        fns = {"step_loop": bench_step_loop(model, data, tab, base, z0, a.seconds),
               "step_nstep": bench_step_nstep(model, data, tab, base, z0, a.seconds),
               "rollout": bench_rollout(model, data, tab, base, z0, a.seconds, a.chunk)}
        runs = {k: [] for k in fns}
        for rep in range(a.repeats):
            for k, fn in fns.items():
                r = timed(fn, a.seconds)
                runs[k].append(r)
                print(f"{name} rep {rep} {k}: {r}", file=sys.stderr)
        variants[name] = {
            "noise_amplitude_rad": {"waist": amps[WAIST[0]], "arms": amps[g1.UPPER_BODY[3]]},
            "timestep": dt, "steps_per_control_period": int(round(CONTROL_PERIOD / dt)),
            "probes": probes,
            "contacts_per_step_mean": round(float(np.mean(
                [r["contacts_per_step_mean"] for r in runs["step_loop"]])), 3),
            "steps_per_s": {k: summarize(v) for k, v in runs.items()},
            "steps_per_cpu_s": {k: summarize(v, "steps_per_cpu_s") for k, v in runs.items()},
            "resets_after_fall_per_1000_steps": round(1000 * sum(
                r["resets_after_fall"] for v in runs.values() for r in v) / sum(
                r["steps"] for v in runs.values() for r in v), 4),
            "load_1min": [min(r["load_1min_before"] for v in runs.values() for r in v),
                          max(r["load_1min_after"] for v in runs.values() for r in v)],
            "runs": runs,
        }
    res = {
        "library": "mujoco", "version": mujoco.__version__, "numpy": np.__version__,
        "python": platform.python_version(), "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "model": "scripts/make_g1_mjcf.py (assets/g1/g1_29dof.urdf + armature TOML)",
        "integrator": "implicitfast", "cone": a.cone, "solver": "Newton",
        "control_period_s": CONTROL_PERIOD, "threads": 1, "envs": 1,
        "seconds_per_run": a.seconds, "repeats": a.repeats, "seed": a.seed,
        "variants": variants,
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    line = json.dumps(res)
    print(line)
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        f.write(line + "\n")


if __name__ == "__main__":
    main()
