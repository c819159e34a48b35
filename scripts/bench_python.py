#!/usr/bin/env python3
"""Env steps per second from Python: wgrl.make_vec against EnvPool and Gymnasium's SyncVectorEnv,
pendulum (Pendulum-v1), host actions, in one process on the same machine; and the per-call cost
of step at N = 1. Each configuration is timed `--repeats` times, interleaved, and the median
kept. Ratios are what to read: absolute rates move with the machine.

    python scripts/bench_python.py [--sizes 1,1024,4096,65536] [--seconds 1.5] [--json out.json]

Needs `pip install ./python`; EnvPool (`pip install envpool`) and Gymnasium are optional rows.
"""

import argparse
import json
import statistics
import time

import numpy as np


def rate(env, n: int, seconds: float) -> float:
    """Env steps per second of `env.step` with fixed host actions, after a warm-up."""
    a = np.random.default_rng(0).uniform(-2, 2, (n, 1)).astype(np.float32)
    env.reset(seed=0)
    for _ in range(3):
        env.step(a)
    steps, start = 0, time.perf_counter()
    while True:
        for _ in range(10):
            env.step(a)
        steps += 10
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps * n / elapsed


def makers(threads: int):
    import wgrl

    yield "wgrl", lambda n: wgrl.make_vec("pendulum", n, backend="cpu")
    try:
        import envpool

        yield "envpool", lambda n: envpool.make_gymnasium("Pendulum-v1", num_envs=n, num_threads=min(threads, n))
    except ImportError:
        pass
    import gymnasium as gym

    yield "gymnasium-sync", lambda n: gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")] * n)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1,1024,4096,65536")
    p.add_argument("--seconds", type=float, default=1.5)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=__import__("os").cpu_count())
    p.add_argument("--sync-max", type=int, default=4096, help="largest N for SyncVectorEnv (it is slow)")
    p.add_argument("--json")
    args = p.parse_args()
    rows = []
    for n in [int(s) for s in args.sizes.split(",")]:
        envs = {name: make(n) for name, make in makers(args.threads) if name != "gymnasium-sync" or n <= args.sync_max}
        runs = {name: [] for name in envs}
        for _ in range(args.repeats):
            for name, env in envs.items():
                runs[name].append(rate(env, n, args.seconds))
        for name, r in runs.items():
            med = statistics.median(r)
            row = {"library": name, "num_envs": n, "steps_per_s": med, "us_per_call": 1e6 * n / med}
            rows.append(row)
            print(f"{name:16s} N={n:6d} {med:14.4g} steps/s {row['us_per_call']:10.2f} us/step-call", flush=True)
        base = statistics.median(runs["wgrl"])
        for name, r in runs.items():
            if name != "wgrl":
                print(f"    wgrl / {name} at N={n}: {base / statistics.median(r):.2f}x", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
