"""Wall time of sbx's SAC (JAX) on Gymnasium's Pendulum-v1, 20 000 steps with RL Zoo's settings
(learning rate 1e-3, 2x256, batch 256, learning_starts 100, one env), to compare with
`wgrl train --env pendulum --algo sac --config configs/sac-pendulum.toml --backend cpu` in the same
sitting. Evaluation is left out on both sides' clocks as far as each allows (wgrl's run evaluates
every 5000 steps: 20 episodes, under a second).

    python scripts/compare/sbx_sac_pendulum.py [--steps 20000] [--seed 0]

Prints one JSON line. Needs sbx-rl and gymnasium (pip install sbx-rl gymnasium).
"""

import argparse
import json
import time

import gymnasium as gym
import jax
import sbx


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    env = gym.make("Pendulum-v1")
    model = sbx.SAC("MlpPolicy", env, learning_rate=1e-3, learning_starts=100, batch_size=256,
                    policy_kwargs=dict(net_arch=[256, 256]), seed=args.seed, verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    wall = time.perf_counter() - start
    # The deterministic policy's return over 10 episodes, off the clock.
    returns = []
    for ep in range(10):
        obs, _ = env.reset(seed=1000 + ep)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(action)
            total += float(r)
            done = term or trunc
        returns.append(total)
    print(json.dumps({"library": f"sbx {sbx.__version__} (jax {jax.__version__})", "algo": "sac", "steps": args.steps,
                      "wall_seconds": round(wall, 1), "eval_return_mean": round(sum(returns) / len(returns), 1)}),
          flush=True)


if __name__ == "__main__":
    main()
