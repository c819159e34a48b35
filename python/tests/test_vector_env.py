"""The Gymnasium vector-env contract: spaces, seeding, and the three autoreset modes, checked
against each other transition by transition."""

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import wgrl


def keyed_actions(env: wgrl.VectorEnv) -> np.ndarray:
    """Actions that depend only on (env, episode index, step in the episode), so runs whose
    steps fall differently (next-step's held steps) still apply the same action to the same
    transition."""
    e = env._v["episodes"]
    low, high = env.single_action_space.low, env.single_action_space.high
    i = np.arange(env.num_envs, dtype=np.uint64)[:, None]
    k = np.arange(low.size, dtype=np.uint64)[None, :]
    h = (i * 73856093) ^ (e["index"].astype(np.uint64)[:, None] * 19349663) ^ (e["length"].astype(np.uint64)[:, None] * 83492791) ^ (k * 2654435761)
    u = ((h * 11400714819323198485) >> np.uint64(40)).astype(np.float64) / 2**24
    return (low + (high - low) * u).astype(np.float32)


def transitions(mode, env_name: str, n: int, steps: int, backend: str = "cpu"):
    """Per env, the list of (obs, action, reward, terminated, truncated, next_obs) a run gives,
    with next-step's held steps (and disabled's resets) taken out."""
    env = wgrl.make_vec(env_name, n, backend=backend, seed=3, autoreset_mode=mode, copy=True)
    obs, _ = env.reset()
    out = [[] for _ in range(n)]
    pending = np.zeros(n, bool)
    for _ in range(steps):
        a = keyed_actions(env)
        nxt, r, term, trunc, info = env.step(a)
        for i in range(n):
            if mode == AutoresetMode.NEXT_STEP and pending[i]:
                # The held step: reset observation, no reward, no flags.
                assert r[i] == 0 and not term[i] and not trunc[i]
                continue
            final = info["final_obs"][i] if mode == AutoresetMode.SAME_STEP and (term[i] or trunc[i]) else nxt[i]
            out[i].append((obs[i].copy(), a[i].copy(), r[i], term[i], trunc[i], final.copy()))
        pending = term | trunc
        if mode == AutoresetMode.DISABLED and pending.any():
            nxt, _ = env.reset(options={"reset_mask": pending.copy()})
            pending[:] = False
        obs = nxt
    return out


@pytest.mark.parametrize("env_name,steps", [("pendulum", 450), ("nav", 400)])
def test_the_three_autoreset_modes_give_the_same_transitions(env_name, steps):
    same = transitions(AutoresetMode.SAME_STEP, env_name, 6, steps)
    ends = sum(t[3] or t[4] for e in same for t in e)
    assert ends >= 6, "the run must cover episode ends"
    for mode in (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED):
        other = transitions(mode, env_name, 6, steps)
        for i, (a, b) in enumerate(zip(same, other)):
            k = min(len(a), len(b))
            assert k >= steps - 10, (mode, i, k)
            for t in range(k):
                for x, y, what in zip(a[t], b[t], ["obs", "action", "reward", "terminated", "truncated", "next_obs"]):
                    assert np.array_equal(x, y), f"{mode} env {i} transition {t}: {what} {x} != {y}"


def test_next_step_on_the_gpu_backend_gives_the_cpu_transitions(gpu):
    """Next-step on the GPU backend too: the same transitions as on the CPU within rounding."""
    cpu = transitions(AutoresetMode.NEXT_STEP, "pendulum", 4, 260)
    dev = transitions(AutoresetMode.NEXT_STEP, "pendulum", 4, 260, backend=gpu)
    for a, b in zip(cpu, dev):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert np.allclose(x[5], y[5], atol=1e-4) and x[3:5] == y[3:5]


def test_spaces_come_from_the_spec():
    for name in wgrl.env_names():
        env = wgrl.make_vec(name, 3, backend="cpu")
        spec = env.spec_info
        od, ad = len(spec["obs"]), len(spec["actions"])
        assert env.single_observation_space.shape == (od,)
        assert env.observation_space.shape == (3, od)
        assert env.action_space.shape == (3, ad)
        assert np.array_equal(env.single_action_space.low, np.array(spec["action_low"], np.float32))
        assert np.array_equal(env.single_action_space.high, np.array(spec["action_high"], np.float32))
        assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        obs, info = env.reset(seed=1)
        assert obs in env.observation_space
        assert info["priv_obs"].shape == (3, len(spec["priv_obs"]))
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert obs.dtype == np.float32 and r.shape == (3,) and term.dtype == np.bool_ and trunc.dtype == np.bool_


def rollout(env, steps=30):
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        obs, r, *_ = env.step(rng.uniform(-2, 2, env.action_space.shape).astype(np.float32))
        out.append((obs.copy(), r.copy()))
    return out


def test_seeding_is_reproducible_and_a_seedless_reset_starts_fresh_episodes():
    env = wgrl.make_vec("pendulum", 8, backend="cpu", seed=5)
    first, _ = env.reset()
    first = first.copy()
    a = rollout(env)
    again, _ = env.reset(seed=5)
    assert np.array_equal(again, first), "reset(seed=s) is not make_vec(seed=s)"
    b = rollout(env)
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a, b))
    other, _ = env.reset(seed=6)
    assert not np.array_equal(other, first)
    # Without a seed every env moves on to its next episode: new states, never repeated.
    env.reset(seed=5)
    rollout(env, 3)
    fresh, _ = env.reset()
    assert not np.array_equal(fresh, first)
    assert (env._v["episodes"]["index"] == 1).all() and (env._v["episodes"]["length"] == 0).all()
    # And envs at an episode's start keep it.
    kept, _ = env.reset()
    assert (env._v["episodes"]["index"] == 1).all()


def test_disabled_refuses_to_step_an_ended_env_until_it_is_reset():
    env = wgrl.make_vec("pendulum", 3, backend="cpu", autoreset_mode="Disabled")
    env.reset(seed=0)
    zeros = np.zeros((3, 1), np.float32)
    for _ in range(200):
        obs, r, term, trunc, info = env.step(zeros)
    assert trunc.all()
    terminal = obs.copy()
    state = env.state()
    with pytest.raises(ValueError, match="envs 0, 1, 2 ended and were not reset"):
        env.step(zeros)
    assert np.array_equal(env.state(), state) and np.array_equal(obs, terminal)
    mask = np.array([True, False, True])
    obs, _ = env.reset(options={"reset_mask": mask})
    assert np.array_equal(obs[1], terminal[1]) and not np.array_equal(obs[0], terminal[0])
    with pytest.raises(ValueError, match="envs 1 ended"):
        env.step(zeros)
    env.reset(options={"reset_mask": ~mask})
    env.step(zeros)


def test_env_parameters_by_name_and_reset_free_episodes():
    # nav deployed at a site (docs/envs.md): a robot held still is stuck after `stuck_steps`,
    # and its next episode starts where it stands, with a new goal.
    env = wgrl.make_vec("nav:site_seed=7,deploy=1,stuck_steps=20", 4, seed=0, autoreset_mode="SameStep", copy=True)
    obs, _ = env.reset()
    for _ in range(20):
        nxt, _, term, trunc, info = env.step(np.zeros((4, 2), np.float32))
    assert trunc.all() and not term.any()
    # The same rays: the robot did not move; the goal (in the robot frame) did.
    np.testing.assert_array_equal(nxt[:, :16], info["final_obs"][:, :16])
    assert (nxt[:, 16:18] != info["final_obs"][:, 16:18]).any()
    with pytest.raises(ValueError, match="unknown parameter 'site_sed'"):
        wgrl.make_vec("nav:site_sed=7", 1)
