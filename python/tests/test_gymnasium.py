"""Gymnasium's own tools on wgrl: its env checker, its vector wrappers, and its Pendulum-v1."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers.vector import ClipAction, NormalizeObservation, RecordEpisodeStatistics

import wgrl


@pytest.mark.parametrize("name", wgrl.env_names())
def test_gymnasiums_env_checker_passes_on_every_env(name):
    check_env(wgrl.make(name), skip_render_check=True)


def test_gymnasiums_vector_wrappers_run_over_next_step():
    env = wgrl.make_vec("pendulum", 16, backend="cpu", seed=2)
    stats = RecordEpisodeStatistics(NormalizeObservation(ClipAction(env)))
    stats.reset(seed=2)
    rng = np.random.default_rng(1)
    seen = 0
    for _ in range(450):
        # Beyond the bounds: ClipAction brings them in.
        a = rng.uniform(-5, 5, (16, 1)).astype(np.float32)
        obs, r, term, trunc, info = stats.step(a)
        assert np.isfinite(obs).all()
        if "episode" in info:
            done = info["_episode"]
            # Gymnasium's statistics agree with wgrl's own episode counters.
            assert np.allclose(info["episode"]["r"][done], info["episode_return"][done], rtol=1e-4)
            assert np.array_equal(info["episode"]["l"][done], info["episode_length"][done])
            seen += done.sum()
    assert seen == 32 and len(stats.return_queue) == 32


def test_pendulum_matches_gymnasiums_pendulum_v1_from_the_same_states():
    n = 64
    env = wgrl.make_vec("pendulum", n, backend="cpu", seed=4)
    env.reset(seed=4)
    rng = np.random.default_rng(3)
    states = env.state().view(np.float32)  # theta, theta_dot
    states[:, 0] = rng.uniform(-np.pi, np.pi, n)
    states[:, 1] = rng.uniform(-8, 8, n)
    env.set_state(states.view(np.uint32))
    refs = []
    for i in range(n):
        g = gym.make("Pendulum-v1").unwrapped
        g.reset(seed=0)
        g.state = states[i].astype(np.float64)
        refs.append(g)
    for t in range(50):
        a = rng.uniform(-2, 2, (n, 1)).astype(np.float32)
        obs, r, *_ = env.step(a)
        for i, g in enumerate(refs):
            o, rg, *_ = g.step(a[i])
            assert np.allclose(obs[i], o, atol=2e-4), (t, i, obs[i], o)
            assert abs(r[i] - rg) <= 2e-4 * max(1, abs(rg)), (t, i, r[i], rg)


def test_render_mode_rgb_array(gpu):
    env = wgrl.make_vec("insert-top", 3, backend="cpu", render_mode="rgb_array", render_size=(64, 48))
    env.reset(seed=0)
    frames = env.render()
    assert frames.shape == (3, 48, 64, 3) and frames.dtype == np.uint8
    assert frames.std() > 5, "a blank frame"
    assert np.array_equal(wgrl.render(env, "third", 64, 48), frames)
    assert wgrl.render(env, "wrist", 32, 32).shape == (3, 32, 32, 3)
    single = wgrl.make("insert-top", render_mode="rgb_array")
    single.reset(seed=0)
    assert single.render().shape == (256, 256, 3)
    # The frames of the same states are the same on either backend.
    on_gpu = wgrl.make_vec("insert-top", 3, backend=gpu, render_size=(64, 48))
    on_gpu.reset(seed=0)
    assert np.abs(on_gpu.frames("third", 64, 48).astype(int) - frames).max() <= 2
    with pytest.raises(ValueError, match="camera"):
        env.frames("top")
