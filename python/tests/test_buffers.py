"""Zero copies: the arrays are views of the engine's buffers, actions are read in place, DLPack
consumers see the same memory, and the GIL is released while the envs step."""

import sys
import threading
import time

import numpy as np
import pytest

import wgrl
from wgrl import _actions


def test_outputs_are_views_refilled_in_place():
    env = wgrl.make_vec("pendulum", 32, backend="cpu")
    obs, _ = env.reset(seed=0)
    before = obs.copy()
    obs2, r, term, trunc, _ = env.step(np.ones((32, 1), np.float32))
    assert obs2 is obs and not np.array_equal(obs, before), "obs is not the engine's buffer"
    assert obs.base is not None and not obs.flags.owndata
    # 64-byte aligned, as XLA wants for a zero-copy DLPack import.
    assert all(a.ctypes.data % 64 == 0 for a in (obs, r, term, trunc))
    # The views keep the batch alive after the env object is gone.
    del env
    assert np.isfinite(obs).all() and r.shape == (32,)


def test_copy_true_returns_fresh_arrays():
    env = wgrl.make_vec("pendulum", 4, backend="cpu", copy=True)
    a, _ = env.reset(seed=0)
    b, *_ = env.step(np.zeros((4, 1), np.float32))
    c, *_ = env.step(np.zeros((4, 1), np.float32))
    assert a is not b and b is not c and not np.shares_memory(b, c)
    assert not np.array_equal(b, c)


def test_float32_actions_are_not_copied():
    a = np.zeros((8, 2), np.float32)
    assert _actions(a, (8, 2)) is a
    # Other float types are converted once; a strided view is made contiguous.
    assert _actions(a.astype(np.float64), (8, 2)).dtype == np.float32
    assert _actions(np.zeros((2, 8), np.float32).T, (8, 2)).flags.c_contiguous


def test_dlpack_consumers_see_the_same_memory():
    env = wgrl.make_vec("pendulum", 16, backend="cpu")
    obs, _ = env.reset(seed=1)
    assert hasattr(obs, "__dlpack__")
    view = np.from_dlpack(obs)
    assert view.ctypes.data == obs.ctypes.data
    env.step(np.ones((16, 1), np.float32))
    assert np.array_equal(view, obs), "the DLPack view does not follow the buffer"
    # Where PyTorch or JAX is installed (not in CI's environment), they see the same memory too.
    try:
        import torch

        assert torch.from_dlpack(obs).data_ptr() == obs.ctypes.data
    except ImportError:
        pass
    try:
        import jax

        assert jax.dlpack.from_dlpack(obs).unsafe_buffer_pointer() == obs.ctypes.data
    except ImportError:
        pass


def test_the_gil_is_released_while_the_envs_step():
    n = 1 << 20
    env = wgrl.make_vec("pendulum", n, backend="cpu")
    env.reset(seed=0)
    a = np.zeros((n, 1), np.float32)
    spans, stamps = [], []

    def steps():
        for _ in range(10):
            t0 = time.perf_counter()
            env.step(a)
            spans.append((t0, time.perf_counter()))

    interval = sys.getswitchinterval()
    # A held GIL would let the main thread in only at forced switches, 1 ms each.
    sys.setswitchinterval(0.001)
    try:
        t = threading.Thread(target=steps)
        t.start()
        while t.is_alive():
            stamps.append(time.perf_counter())
        t.join()
    finally:
        sys.setswitchinterval(interval)
    stamps = np.array(stamps)
    # The main thread ran in the middle third of a step: the step did not hold the GIL.
    inside = [((stamps > t0 + (t1 - t0) / 3) & (stamps < t1 - (t1 - t0) / 3)).any() for t0, t1 in spans]
    assert sum(inside) >= 5, f"the main thread ran during {sum(inside)} of 10 steps"
