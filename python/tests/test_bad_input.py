"""Bad input raises the stated exception, names what was wrong, and changes nothing."""

import numpy as np
import pytest

import wgrl


@pytest.fixture
def env():
    e = wgrl.make_vec("nav", 4, backend="cpu", seed=1)
    e.reset(seed=1)
    e.step(np.zeros((4, 2), np.float32))
    return e


def unchanged(env, call):
    state, obs = env.state(), env._v["obs"].copy()
    episodes = env._v["episodes"].copy()
    call()
    assert np.array_equal(env.state(), state) and np.array_equal(env._v["obs"], obs)
    assert np.array_equal(env._v["episodes"], episodes)


@pytest.mark.parametrize(
    "actions,error,match",
    [
        (np.zeros((4, 3), np.float32), ValueError, r"shape \(4, 3\), expected \(4, 2\)"),
        (np.zeros((3, 2), np.float32), ValueError, r"shape \(3, 2\)"),
        (np.zeros(8, np.float32), ValueError, r"shape \(8,\)"),
        (np.zeros((4, 2), np.int64), TypeError, "floating point"),
        (np.array([["a", "b"]] * 4), TypeError, "floating point"),
    ],
)
def test_wrong_actions(env, actions, error, match):
    unchanged(env, lambda: pytest.raises(error, env.step, actions).match(match))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_name_the_env(env, bad):
    a = np.zeros((4, 2), np.float32)
    a[2, 1] = bad
    unchanged(env, lambda: pytest.raises(ValueError, env.step, a).match("env 2, action index 1"))


def test_unknown_env_backend_and_mode():
    with pytest.raises(ValueError, match="unknown env 'pendulum-v9'.*known: pendulum, nav"):
        wgrl.make_vec("pendulum-v9", 2)
    with pytest.raises(ValueError, match="unknown backend 'tpu'"):
        wgrl.make_vec("pendulum", 2, backend="tpu")
    with pytest.raises(ValueError, match="autoreset_mode 'sometimes'"):
        wgrl.make_vec("pendulum", 2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="num_envs"):
        wgrl.make_vec("pendulum", 0)
    with pytest.raises(ValueError, match="seed .* out of range"):
        wgrl.make_vec("pendulum", 2, seed=2**32)


def test_bad_reset_masks_and_seeds(env):
    for mask, error, match in [
        (np.ones(3, bool), ValueError, r"shape \(3,\), expected \(4,\)"),
        (np.ones(4, np.int8), TypeError, "bool array"),
        ([True] * 4, TypeError, "bool array"),
    ]:
        unchanged(env, lambda: pytest.raises(error, env.reset, options={"reset_mask": mask}).match(match))
    unchanged(env, lambda: pytest.raises(TypeError, env.reset, seed=[1, 2, 3, 4]).match("one seed keys every env"))
    unchanged(env, lambda: pytest.raises(ValueError, env.reset, seed=-1).match("out of range"))
    unchanged(env, lambda: pytest.raises(ValueError, env.reset, options={"shuffle": 1}).match("unknown reset options"))
    unchanged(
        env,
        lambda: pytest.raises(ValueError, env.reset, seed=1, options={"reset_mask": np.ones(4, bool)}).match(
            "cannot take a reset_mask"
        ),
    )
