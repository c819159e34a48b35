"""A JAX reference of RLPD's update (Ball et al. 2023, as ikostrikov/rlpd writes it), to compare with
`wgrl bench --env pendulum --backend cpu --learner rlpd` in the same sitting: the same networks and
batch (10 critics of 2x256 with LayerNorm, a 2x256 tanh-Gaussian actor, batch 256, UTD 20, the
target a min over a random pair of target critics, the actor on the ensemble mean, a learned
temperature with target entropy -|A|/2, Adam 3e-4, tau 0.005). One update = 20 critic steps on 20
minibatches and one actor and temperature step, jitted as one function (the reference jits its
`update` with the UTD loop unrolled inside). Synthetic pendulum-shaped data (observation 3, action 1).

    python scripts/compare/jax_rlpd_updates.py [--seconds 10] [--utd 20]

Prints one JSON line. Needs jax, flax and optax (pip install jax flax optax).
"""

import argparse
import json
import time

import jax
import jax.numpy as jnp
import flax.linen as nn
import optax

OBS, ACT, HIDDEN, BATCH, NUM_QS, NUM_MIN_QS = 3, 1, 256, 256, 10, 2
GAMMA, TAU, LR = 0.99, 0.005, 3e-4


class Critic(nn.Module):
    @nn.compact
    def __call__(self, obs, act):
        x = jnp.concatenate([obs, act], -1)
        for _ in range(2):
            x = nn.relu(nn.LayerNorm()(nn.Dense(HIDDEN)(x)))
        return nn.Dense(1)(x).squeeze(-1)


Ensemble = nn.vmap(Critic, variable_axes={"params": 0}, split_rngs={"params": True},
                   in_axes=None, out_axes=0, axis_size=NUM_QS)


class Actor(nn.Module):
    @nn.compact
    def __call__(self, obs):
        x = obs
        for _ in range(2):
            x = nn.relu(nn.Dense(HIDDEN)(x))
        mean = nn.Dense(ACT)(x)
        log_std = jnp.clip(nn.Dense(ACT)(x), -20.0, 2.0)
        return mean, log_std


def sample(actor_params, obs, key):
    mean, log_std = Actor().apply(actor_params, obs)
    std = jnp.exp(log_std)
    u = mean + std * jax.random.normal(key, mean.shape)
    log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)
    log_prob -= (2 * (jnp.log(2.0) - u - jax.nn.softplus(-2 * u))).sum(-1)
    return jnp.tanh(u), log_prob


def make_update(utd):
    critic_opt, actor_opt, temp_opt = optax.adam(LR), optax.adam(LR), optax.adam(LR)
    target_entropy = -ACT / 2

    def critic_step(state, batch, key):
        k1, k2 = jax.random.split(key)
        next_a, next_lp = sample(state["actor"], batch["next_obs"], k1)
        idx = jax.random.choice(k2, NUM_QS, (NUM_MIN_QS,), replace=False)
        target_params = jax.tree_util.tree_map(lambda p: p[idx], state["target"])
        next_q = nn.vmap(Critic, variable_axes={"params": 0}, split_rngs={"params": True},
                         in_axes=None, out_axes=0, axis_size=NUM_MIN_QS)().apply(
            target_params, batch["next_obs"], next_a).min(0)
        alpha = jnp.exp(state["log_alpha"])
        y = batch["reward"] + GAMMA * batch["mask"] * (next_q - alpha * next_lp)

        def loss(params):
            q = Ensemble().apply(params, batch["obs"], batch["action"])
            return ((q - y) ** 2).mean()

        grads = jax.grad(loss)(state["critic"])
        updates, opt = critic_opt.update(grads, state["critic_opt"])
        critic = optax.apply_updates(state["critic"], updates)
        target = optax.incremental_update(critic, state["target"], TAU)
        return dict(state, critic=critic, critic_opt=opt, target=target)

    def actor_step(state, batch, key):
        alpha = jnp.exp(state["log_alpha"])

        def loss(params):
            a, lp = sample(params, batch["obs"], key)
            q = Ensemble().apply(state["critic"], batch["obs"], a).mean(0)
            return (alpha * lp - q).mean(), lp

        grads, lp = jax.grad(loss, has_aux=True)(state["actor"])
        updates, opt = actor_opt.update(grads, state["actor_opt"])
        actor = optax.apply_updates(state["actor"], updates)
        t_grad = jax.grad(lambda la: -(la * jax.lax.stop_gradient(lp + target_entropy)).mean())(state["log_alpha"])
        t_updates, t_opt = temp_opt.update(t_grad, state["temp_opt"])
        return dict(state, actor=actor, actor_opt=opt, log_alpha=optax.apply_updates(state["log_alpha"], t_updates),
                    temp_opt=t_opt)

    @jax.jit
    def update(state, batch, key):
        keys = jax.random.split(key, utd + 1)
        for i in range(utd):  # unrolled, as the reference's update
            mini = jax.tree_util.tree_map(lambda x: x[i * BATCH:(i + 1) * BATCH], batch)
            state = critic_step(state, mini, keys[i])
        last = jax.tree_util.tree_map(lambda x: x[(utd - 1) * BATCH:], batch)
        return actor_step(state, last, keys[utd])

    def init(key):
        k1, k2 = jax.random.split(key)
        obs, act = jnp.zeros((1, OBS)), jnp.zeros((1, ACT))
        critic = Ensemble().init(k1, obs, act)
        actor = Actor().init(k2, obs)
        log_alpha = jnp.zeros((), jnp.float32)
        return dict(critic=critic, target=critic, actor=actor, log_alpha=log_alpha,
                    critic_opt=critic_opt.init(critic), actor_opt=actor_opt.init(actor),
                    temp_opt=temp_opt.init(log_alpha))

    return init, update


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--utd", type=int, default=20)
    args = p.parse_args()
    init, update = make_update(args.utd)
    key = jax.random.PRNGKey(0)
    state = init(key)
    n_rows = 10_000
    ks = jax.random.split(key, 6)
    data = dict(obs=jax.random.normal(ks[0], (n_rows, OBS)), action=jax.random.uniform(ks[1], (n_rows, ACT), minval=-1, maxval=1),
                reward=jax.random.normal(ks[2], (n_rows,)), mask=jnp.ones(n_rows), next_obs=jax.random.normal(ks[3], (n_rows, OBS)))

    def batch(k):
        idx = jax.random.randint(k, (args.utd * BATCH,), 0, n_rows)
        return jax.tree_util.tree_map(lambda x: x[idx], data)

    t0 = time.perf_counter()
    for _ in range(2):  # compiles (twice if the first call changed a leaf's weak type)
        state = update(state, batch(ks[4]), ks[5])
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < args.seconds or n < 3:
        key, k1, k2 = jax.random.split(key, 3)
        state = update(state, batch(k1), k2)
        jax.block_until_ready(state)
        n += 1
    s = time.perf_counter() - start
    print(json.dumps({"library": f"jax {jax.__version__} (flax, optax), own RLPD reference", "algo": "rlpd", "utd": args.utd,
                      "updates": n, "seconds": round(s, 3), "updates_per_sec": round(n / s, 3),
                      "compile_seconds": round(compile_s, 1), "devices": str(jax.devices())}), flush=True)


if __name__ == "__main__":
    main()
