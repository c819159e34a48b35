#!/usr/bin/env python3
"""A CleanRL-style SAC in JAX trained on `wgrl.make_vec`, as any Gymnasium client would use it:
Gymnasium's next-step autoreset and its RecordEpisodeStatistics wrapper, nothing wgrl-specific
beyond `make_vec`. It shows a real client learning pendulum through the Python package.

    pip install ./python jax optax
    python scripts/clients/sac_jax.py [--steps 20000] [--seed 0] [--num-envs 1]

Hyperparameters are CleanRL's sac_continuous_action defaults (2x256 networks, batch 256, policy lr
3e-4, Q lr 1e-3, tau 0.005, gamma 0.99, automatic entropy tuning, policy updated every 2nd step),
with learning starting after 1000 steps. At the end the deterministic policy is evaluated on 10
fresh episodes and the mean return printed (above -200 is solved).
"""

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from gymnasium.wrappers.vector import RecordEpisodeStatistics

import wgrl


def mlp_init(key, sizes):
    params = []
    for k, (a, b) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        lim = 1.0 / np.sqrt(a)
        w = jax.random.uniform(k, (a, b), minval=-lim, maxval=lim)
        params.append((w, jnp.zeros(b)))
    return params


def mlp(params, x):
    for w, b in params[:-1]:
        x = jax.nn.relu(x @ w + b)
    w, b = params[-1]
    return x @ w + b


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=1)
    p.add_argument("--learning-starts", type=int, default=1000)
    p.add_argument("--json")
    args = p.parse_args()

    env = RecordEpisodeStatistics(wgrl.make_vec("pendulum", args.num_envs, backend="cpu", seed=args.seed))
    od = env.single_observation_space.shape[0]
    ad = env.single_action_space.shape[0]
    low, high = env.single_action_space.low, env.single_action_space.high
    scale, bias = (high - low) / 2, (high + low) / 2

    key = jax.random.PRNGKey(args.seed)
    k_actor, k_q1, k_q2, key = jax.random.split(key, 4)
    actor = mlp_init(k_actor, [od, 256, 256, 2 * ad])
    qs = (mlp_init(k_q1, [od + ad, 256, 256, 1]), mlp_init(k_q2, [od + ad, 256, 256, 1]))
    target_qs = qs
    log_alpha = jnp.zeros(())
    target_entropy = -float(ad)
    actor_opt, q_opt, alpha_opt = optax.adam(3e-4), optax.adam(1e-3), optax.adam(1e-3)
    actor_state, q_state, alpha_state = actor_opt.init(actor), q_opt.init(qs), alpha_opt.init(log_alpha)
    gamma, tau = 0.99, 0.005

    def sample(actor, obs, key):
        out = mlp(actor, obs)
        mean, log_std = out[..., :ad], jnp.clip(out[..., ad:], -5, 2)
        std = jnp.exp(log_std)
        u = mean + std * jax.random.normal(key, mean.shape)
        a = jnp.tanh(u)
        logp = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)
        logp -= (jnp.log(scale * (1 - a**2) + 1e-6)).sum(-1)
        return a * scale + bias, logp

    def q_values(qs, obs, a):
        x = jnp.concatenate([obs, a], -1)
        return mlp(qs[0], x)[..., 0], mlp(qs[1], x)[..., 0]

    @jax.jit
    def update_q(qs, target_qs, q_state, actor, log_alpha, batch, key):
        obs, a, r, nobs, term = batch
        na, nlogp = sample(actor, nobs, key)
        tq1, tq2 = q_values(target_qs, nobs, na)
        target = r + gamma * (1 - term) * (jnp.minimum(tq1, tq2) - jnp.exp(log_alpha) * nlogp)

        def loss(qs):
            q1, q2 = q_values(qs, obs, a)
            return ((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean()

        l, g = jax.value_and_grad(loss)(qs)
        upd, q_state = q_opt.update(g, q_state)
        qs = optax.apply_updates(qs, upd)
        target_qs = jax.tree.map(lambda t, s: (1 - tau) * t + tau * s, target_qs, qs)
        return qs, target_qs, q_state, l

    @jax.jit
    def update_actor(actor, actor_state, log_alpha, alpha_state, qs, obs, key):
        def loss(actor):
            a, logp = sample(actor, obs, key)
            q1, q2 = q_values(qs, obs, a)
            return (jnp.exp(log_alpha) * logp - jnp.minimum(q1, q2)).mean(), logp

        (l, logp), g = jax.value_and_grad(loss, has_aux=True)(actor)
        upd, actor_state = actor_opt.update(g, actor_state)
        actor = optax.apply_updates(actor, upd)
        a_loss, ga = jax.value_and_grad(lambda la: (-jnp.exp(la) * (logp + target_entropy)).mean())(log_alpha)
        upd, alpha_state = alpha_opt.update(jax.lax.stop_gradient(ga), alpha_state)
        return actor, actor_state, optax.apply_updates(log_alpha, upd), alpha_state

    act = jax.jit(lambda actor, obs, key: sample(actor, obs, key)[0])
    greedy = jax.jit(lambda actor, obs: jnp.tanh(mlp(actor, obs)[..., :ad]) * scale + bias)

    n = args.num_envs
    size = args.steps * n
    buf = {k: np.zeros((size, d), np.float32) for k, d in [("obs", od), ("a", ad), ("nobs", od)]}
    buf["r"], buf["term"] = np.zeros(size, np.float32), np.zeros(size, np.float32)
    stored, rng = 0, np.random.default_rng(args.seed)
    obs, _ = env.reset(seed=args.seed)
    obs = obs.copy()
    # Next-step autoreset: the step after an end only resets; its transition is not stored.
    after_end = np.zeros(n, bool)
    returns, start = [], time.time()
    for step in range(args.steps):
        if step < args.learning_starts:
            a = rng.uniform(low, high, (n, ad)).astype(np.float32)
        else:
            key, k = jax.random.split(key)
            a = np.asarray(act(actor, obs, k), dtype=np.float32)
        nobs, r, term, trunc, info = env.step(a)
        keep = ~after_end
        m = int(keep.sum())
        for name, x in [("obs", obs), ("a", a), ("nobs", nobs), ("r", r), ("term", term)]:
            buf[name][stored : stored + m] = x[keep]
        stored += m
        after_end = term | trunc
        obs = nobs.copy()
        if "episode" in info:
            returns.extend(info["episode"]["r"][info["_episode"]].tolist())
        if step >= args.learning_starts:
            idx = rng.integers(0, stored, 256)
            batch = tuple(jnp.asarray(buf[k][idx]) for k in ["obs", "a", "r", "nobs", "term"])
            key, k1, k2 = jax.random.split(key, 3)
            qs, target_qs, q_state, _ = update_q(qs, target_qs, q_state, actor, log_alpha, batch, k1)
            if step % 2 == 0:
                for _ in range(2):
                    key, k2 = jax.random.split(key)
                    actor, actor_state, log_alpha, alpha_state = update_actor(
                        actor, actor_state, log_alpha, alpha_state, qs, batch[0], k2
                    )
        if (step + 1) % 2000 == 0 and returns:
            print(f"step {step + 1}: mean return of the last 5 episodes {np.mean(returns[-5:]):.1f} ({time.time() - start:.0f} s)", flush=True)

    ev = wgrl.make_vec("pendulum", 10, backend="cpu", seed=1000 + args.seed)
    obs, _ = ev.reset(seed=1000 + args.seed)
    total, done = np.zeros(10), np.zeros(10, bool)
    while not done.all():
        obs, r, term, trunc, _ = ev.step(np.asarray(greedy(actor, obs), dtype=np.float32))
        total += np.where(done, 0, r)
        done |= term | trunc
    result = {"seed": args.seed, "steps": args.steps, "eval_mean_return": float(total.mean()), "wall_s": time.time() - start}
    print(json.dumps(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f)


if __name__ == "__main__":
    main()
