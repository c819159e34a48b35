"""Update rate of d3rlpy's offline learners on pendulum-shaped data (observation 3, action 1), to
compare with `wgrl bench --env pendulum --backend cpu --learner cql,calql,iql,td3bc,bc` in the
same sitting: 2x256 networks, batch 256, CQL with 10 sampled actions per proposal, d3rlpy's
defaults otherwise. Synthetic transitions (observations N(0, 1), actions U(-1, 1)), as wgrl's
bench uses: the cost of an update does not depend on the values.

    python scripts/compare/d3rlpy_updates.py [--seconds 5] [--algos cql,calql,iql,td3bc,bc]

Prints one JSON line per learner (updates/s, threads). Needs d3rlpy (pip install d3rlpy).
"""

import argparse
import json
import time

import numpy as np
import torch
import d3rlpy
from d3rlpy.models.encoders import VectorEncoderFactory


def dataset(n=10_000, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((n, 3)).astype(np.float32)
    act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    rew = rng.standard_normal(n).astype(np.float32)
    term = np.zeros(n, dtype=np.float32)
    timeouts = np.zeros(n, dtype=np.float32)
    timeouts[199::200] = 1.0  # 200-step episodes, as pendulum's
    return d3rlpy.dataset.MDPDataset(obs, act, rew, term, timeouts=timeouts,
                                     action_space=d3rlpy.constants.ActionSpace.CONTINUOUS)


def config(name):
    enc = VectorEncoderFactory([256, 256])
    common = dict(batch_size=256, actor_encoder_factory=enc, critic_encoder_factory=enc)
    if name == "cql":
        return d3rlpy.algos.CQLConfig(n_action_samples=10, **common)
    if name == "calql":
        return d3rlpy.algos.CalQLConfig(n_action_samples=10, **common)
    if name == "iql":
        return d3rlpy.algos.IQLConfig(value_encoder_factory=enc, **common)
    if name == "td3bc":
        return d3rlpy.algos.TD3PlusBCConfig(**common)
    if name == "bc":
        return d3rlpy.algos.BCConfig(batch_size=256, encoder_factory=enc)
    raise SystemExit(f"unknown algo {name}")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--algos", default="cql,calql,iql,td3bc,bc")
    args = p.parse_args()
    data = dataset()
    for name in args.algos.split(","):
        algo = config(name).create(device="cpu:0")
        algo.build_with_dataset(data)
        buffer = data
        sample = lambda: buffer.sample_transition_batch(256)
        for _ in range(3):  # warm-up
            algo.update(sample())
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < args.seconds or n < 3:
            algo.update(sample())
            n += 1
        s = time.perf_counter() - start
        print(json.dumps({"library": f"d3rlpy {d3rlpy.__version__} (torch {torch.__version__})", "algo": name,
                          "updates": n, "seconds": round(s, 3), "updates_per_sec": round(n / s, 2),
                          "threads": torch.get_num_threads()}), flush=True)


if __name__ == "__main__":
    main()
