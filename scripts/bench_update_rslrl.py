#!/usr/bin/env python3
"""Times one rsl_rl PPO update (5 epochs x 4 minibatches) on random data, as `ceer train bench-update` does.

The objects are built the way rsl_rl 5.5's `PPO.construct_algorithm` builds them (two `MLPModel`s, a
`GaussianDistribution` head with init std 1.0, `RolloutStorage("rl", ...)`, one Adam over both
networks, the library's default hyperparameters). The storage is filled as `OnPolicyRunner.learn` fills
it: 24 x `alg.act(obs)` + `alg.process_env_step(...)` under `torch.inference_mode()`, random
observations and rewards, dones with p = 1/200 and half of them time-outs, then `alg.compute_returns`.
Only `alg.update()` is timed; samples/s = envs * steps * epochs / median update time.

Setup (reference numbers only, never a runtime dependency of the Rust project):
    python3 -m venv venv-torch && venv-torch/bin/pip install torch rsl-rl-lib
Usage:
    venv-torch/bin/python scripts/bench_update_rslrl.py --threads 1 --hidden 512 256 128 --json
"""
import argparse
import json
import statistics
import sys
import time

import torch
from tensordict import TensorDict
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--hidden", type=int, nargs="+", default=[512, 256, 128])
    p.add_argument("--obs", type=int, default=96)
    p.add_argument("--actions", type=int, default=29)
    p.add_argument("--envs", type=int, default=4096)
    p.add_argument("--steps", type=int, default=24)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()

    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    n, o, na = a.envs, a.obs, a.actions
    obs = TensorDict({"policy": torch.randn(n, o)}, batch_size=[n])
    groups = {"actor": ["policy"], "critic": ["policy"]}
    dist = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 1.0}
    try:
        actor = MLPModel(obs, groups, "actor", na, hidden_dims=a.hidden, activation="elu", distribution_cfg=dist)
    except Exception:  # older spelling of the class path
        dist["class_name"] = "GaussianDistribution"
        actor = MLPModel(obs, groups, "actor", na, hidden_dims=a.hidden, activation="elu", distribution_cfg=dist)
    critic = MLPModel(obs, groups, "critic", 1, hidden_dims=a.hidden, activation="elu")
    storage = RolloutStorage("rl", n, a.steps, obs, [na], "cpu")
    alg = PPO(actor, critic, storage, device="cpu")
    params = sum(x.numel() for x in actor.parameters()) + sum(x.numel() for x in critic.parameters())

    def fill() -> None:
        with torch.inference_mode():
            for _ in range(a.steps):
                o_t = TensorDict({"policy": torch.randn(n, o)}, batch_size=[n])
                alg.act(o_t)
                dones = (torch.rand(n) < 1.0 / 200.0).float()
                time_outs = dones * (torch.rand(n) < 0.5).float()
                alg.process_env_step(o_t, torch.randn(n), dones, {"time_outs": time_outs})
            alg.compute_returns(TensorDict({"policy": torch.randn(n, o)}, batch_size=[n]))

    times = []
    for i in range(a.repeats + 1):
        fill()
        t = time.perf_counter()
        alg.update()
        dt = time.perf_counter() - t
        if i > 0:
            times.append(dt)
    med = statistics.median(times)
    samples = n * a.steps * alg.num_learning_epochs / med
    print(
        f"rsl_rl {torch.__version__} update {a.hidden} obs {o} act {na} batch {n}x{a.steps}: "
        f"median {med:.3f} s/update -> {samples:.0f} samples/s ({a.threads} threads)",
        file=sys.stderr,
    )
    if a.json:
        print(json.dumps({"impl": "rsl_rl", "torch": torch.__version__, "threads": a.threads, "hidden": a.hidden,
                          "params": params, "update_s": times, "median_update_s": med, "samples_per_s": samples}))


if __name__ == "__main__":
    main()
