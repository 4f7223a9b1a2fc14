#!/usr/bin/env python3
"""Writes crates/ceer-learn/tests/fixtures/pendulum_gymnasium.json from gymnasium's Pendulum-v1.

Each case sets the pendulum to a fixed initial state (theta, theta_dot) right after reset and
applies a fixed action sequence, recording the state, observation, reward and truncation flag
of every step. Usage (gymnasium 1.4.0, numpy 2.4.6):

    python3 -m venv /work/venv-gym && /work/venv-gym/bin/pip install gymnasium numpy
    /work/venv-gym/bin/python scripts/gen_pendulum_fixture.py
"""

import json
import math
import pathlib

import gymnasium as gym
import numpy as np

OUT = pathlib.Path(__file__).resolve().parent.parent / "crates/ceer-learn/tests/fixtures/pendulum_gymnasium.json"


def actions_for(case: int, n: int) -> list[float]:
    """Deterministic action sequences: in range, out of range (clipped), and pseudo-random."""
    rng = np.random.default_rng(1234 + case)
    if case == 0:
        return [0.0] * n
    if case == 1:
        return [2.0 if (i // 10) % 2 == 0 else -2.0 for i in range(n)]
    if case == 2:
        return [3.5 * math.sin(0.3 * i) for i in range(n)]
    return [float(a) for a in rng.uniform(-3.0, 3.0, size=n).astype(np.float32)]


def rollout(env, theta: float, theta_dot: float, actions: list[float]) -> dict:
    env.reset(seed=0)
    env.unwrapped.state = np.array([theta, theta_dot], dtype=np.float64)
    steps = []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(np.array([a], dtype=np.float32))
        th, thdot = env.unwrapped.state
        steps.append({
            "action": float(np.float32(a)),
            "state": [float(th), float(thdot)],
            "obs": [float(x) for x in obs],
            "reward": float(reward),
            "terminated": bool(terminated),
            "truncated": bool(truncated),
        })
        if terminated or truncated:
            break
    return {"initial_state": [theta, theta_dot], "steps": steps}


def main() -> None:
    env = gym.make("Pendulum-v1")
    starts = [(math.pi, 0.0), (0.1, -0.5), (-2.5, 7.9), (1.0, -8.0), (3.0, 1.0)]
    lengths = [200, 60, 80, 80, 200]
    cases = [rollout(env, th, w, actions_for(i, n)) for i, ((th, w), n) in enumerate(zip(starts, lengths))]
    meta = {"gymnasium": gym.__version__, "numpy": np.__version__, "env": "Pendulum-v1"}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"meta": meta, "cases": cases}, indent=None) + "\n")
    print(f"wrote {OUT} ({sum(len(c['steps']) for c in cases)} steps)")


if __name__ == "__main__":
    main()
