"""wgrl: batched robot-learning environments as Gymnasium vector envs.

``wgrl.make_vec(env, num_envs)`` returns a :class:`VectorEnv` (a ``gymnasium.vector.VectorEnv``)
over wgrl's engine: the native CPU backend, or a GPU (wgpu) one. Observations, rewards and the
flag arrays it returns are NumPy views of the engine's own output buffers, refilled in place by
every step: they are valid until the next ``step`` or ``reset``. Pass ``copy=True`` to get fresh
arrays instead.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from . import datasets
from ._core import Batch, env_names

__all__ = ["make_vec", "make", "render", "VectorEnv", "Env", "env_names", "datasets"]

# EpisodeCounters of the engine, one record per env.
_EPISODE_DTYPE = np.dtype(
    [
        ("index", "<u4"),
        ("length", "<u4"),
        ("ret", "<f4"),
        ("final_length", "<u4"),
        ("final_return", "<f4"),
        ("successes", "<u4"),
    ]
)


class _Buffer:
    """Hands NumPy one of the batch's buffers; the array's base, it keeps the batch alive."""

    def __init__(self, owner: Batch, addr: int, shape: tuple, typestr: str):
        self._owner = owner
        self.__array_interface__ = {"data": (addr, False), "shape": shape, "typestr": typestr, "version": 3}


def _views(batch: Batch) -> dict[str, np.ndarray]:
    views = {}
    for name, (addr, rows, cols, typestr) in batch.buffers().items():
        shape = (rows,) if cols == 1 and name != "actions" else (rows, cols)
        views[name] = np.asarray(_Buffer(batch, addr, shape, typestr))
    views["episodes"] = views["episodes"].view(_EPISODE_DTYPE).reshape(-1)
    return views


def _mode(autoreset_mode: str | AutoresetMode) -> AutoresetMode:
    if isinstance(autoreset_mode, AutoresetMode):
        return autoreset_mode
    try:
        return AutoresetMode(autoreset_mode)
    except ValueError:
        raise ValueError(
            f"autoreset_mode {autoreset_mode!r} is not one of {[m.value for m in AutoresetMode]}"
        ) from None


def _actions(actions: Any, shape: tuple) -> np.ndarray:
    """The caller's actions as a C-ordered float32 array of `shape`: the same array when it is
    one already (no copy), a converted copy of another float array, an error otherwise."""
    a = actions if isinstance(actions, np.ndarray) else np.asarray(actions)
    if a.dtype != np.float32:
        if a.dtype.kind != "f":
            raise TypeError(f"actions must be floating point (float32), got dtype {a.dtype}")
        a = a.astype(np.float32)
    if a.shape != shape:
        raise ValueError(f"actions have shape {a.shape}, expected {shape} (num_envs, action_dim)")
    return np.ascontiguousarray(a)


class VectorEnv(gym.vector.VectorEnv):
    """``num_envs`` wgrl envs of one kind as a Gymnasium vector env (see :func:`make_vec`)."""

    def __init__(
        self,
        env: str,
        num_envs: int,
        *,
        backend: str = "auto",
        seed: int = 0,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        copy: bool = False,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (256, 256),
        camera: str = "third",
    ):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: wgrl renders 'rgb_array' only")
        mode = _mode(autoreset_mode)
        self._batch = Batch(env, int(num_envs), int(seed), backend, mode.value)
        spec = self._batch.spec()
        self.spec_info = spec
        self.num_envs = int(num_envs)
        self.autoreset_mode = mode
        self.copy = copy
        self.render_mode = render_mode
        self.render_size = tuple(render_size)
        self.camera = camera
        self.metadata = {"autoreset_mode": mode, "render_modes": ["rgb_array"]}
        low = np.asarray(spec["action_low"], dtype=np.float32)
        high = np.asarray(spec["action_high"], dtype=np.float32)
        od = len(spec["obs"])
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (od,), np.float32)
        self.single_action_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._v = _views(self._batch)
        self._shape = (self.num_envs, len(low))
        # All-true masks of the keys every env has at every step.
        self._everyone = np.ones(self.num_envs, dtype=bool)

    @property
    def backend(self) -> str:
        """``cpu`` or ``gpu``, and the adapter: where this batch steps."""
        return f"{self.spec_info['backend']} ({self.spec_info['adapter']})"

    def _out(self, a: np.ndarray) -> np.ndarray:
        return a.copy() if self.copy else a

    def _info(self, ended: int) -> dict[str, Any]:
        v = self._v
        info = {"priv_obs": self._out(v["priv_obs"]), "_priv_obs": self._everyone}
        if ended:
            done = self._out(v["done"])
            stats = {
                "episode_return": v["episodes"]["final_return"],
                "episode_length": v["episodes"]["final_length"],
                "success": v["success"],
            }
            for k, x in stats.items():
                info[k] = self._out(x)
                info["_" + k] = done
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                info["final_obs"] = self._out(v["final_obs"])
                info["_final_obs"] = done
                info["final_info"] = {"priv_obs": self._out(v["final_priv_obs"]), "_priv_obs": done}
                info["_final_info"] = done
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """``seed`` restarts every env at episode 0 under it (reproducibly); without one, every
        env (or those of ``options['reset_mask']``) starts a fresh episode, the next of its own
        sequence. An env at the start of an episode keeps it."""
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)} (wgrl takes reset_mask)")
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise TypeError(
                f"seed must be an int or None, got {type(seed).__name__}: one seed keys every env's episodes"
            )
        if seed is not None and not 0 <= seed < 2**32:
            raise ValueError(f"seed {seed} is out of range: 0 to {2**32 - 1}")
        if mask is not None:
            if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_:
                raise TypeError(f"options['reset_mask'] must be a NumPy bool array, got {type(mask).__name__}")
            if mask.shape != (self.num_envs,):
                raise ValueError(f"options['reset_mask'] has shape {mask.shape}, expected ({self.num_envs},)")
            if seed is not None:
                raise ValueError("reset(seed=...) restarts the whole batch: it cannot take a reset_mask")
        super().reset(seed=seed)
        if seed is not None:
            self._batch.reset_seed(int(seed))
        elif mask is not None:
            mask = np.ascontiguousarray(mask)
            self._batch.reset_envs(mask.ctypes.data, mask.size)
        else:
            self._batch.reset_envs(0, 0)
        return self._out(self._v["obs"]), self._info(0)

    def step(self, actions):
        a = _actions(actions, self._shape)
        ended = self._batch.step(a.ctypes.data, a.size)
        v = self._v
        return (
            self._out(v["obs"]),
            self._out(v["reward"]),
            self._out(v["terminated"]),
            self._out(v["truncated"]),
            self._info(ended),
        )

    def render(self) -> np.ndarray | None:
        """Every env's frame, ``[N, H, W, 3]`` uint8 (``render_mode='rgb_array'``)."""
        if self.render_mode is None:
            return None
        return self.frames(self.camera, *self.render_size)

    def frames(self, camera: str = "third", width: int = 256, height: int = 256) -> np.ndarray:
        """Every env's current frame through ``camera``: ``[N, height, width, 3]`` uint8,
        rendered offscreen on the GPU adapter (lavapipe where there is no GPU)."""
        rgb = self._batch.render(camera, int(width), int(height))
        return np.frombuffer(rgb, dtype=np.uint8).reshape(self.num_envs, height, width, 3)

    def state(self) -> np.ndarray:
        """Every env's state as 4-byte words, ``[N, state_words]`` uint32 (a copy)."""
        return np.frombuffer(self._batch.state_words(), dtype="<u4").reshape(self.num_envs, -1).copy()

    def set_state(self, words: np.ndarray) -> None:
        """Sets every env's state from :meth:`state`'s words and recomputes the observations."""
        self._batch.set_state_words(np.ascontiguousarray(words, dtype="<u4").tobytes())

    def close_extras(self, **kwargs):
        self._batch = None
        self._v = {}


def make_vec(env: str, num_envs: int, **kwargs) -> VectorEnv:
    """``num_envs`` envs of ``env`` (one of :func:`env_names`) as a Gymnasium vector env.

    Keywords, all optional: ``backend`` (``cpu``, ``gpu`` or ``auto``: a hardware GPU if there
    is one, else the CPU); ``seed`` (every env's episodes are drawn from (seed, env index,
    episode index)); ``autoreset_mode`` (Gymnasium's ``NEXT_STEP``, its default; ``SAME_STEP``,
    wgrl's native mode with ``info['final_obs']``; or ``DISABLED``, with
    ``reset(options={'reset_mask': m})``); ``copy`` (fresh arrays instead of views of the
    engine's buffers); ``render_mode``, ``render_size`` and ``camera`` (see :class:`VectorEnv`).
    """
    return VectorEnv(env, num_envs, **kwargs)


def render(env: VectorEnv, camera: str = "third", width: int = 256, height: int = 256) -> np.ndarray:
    """Every env's current frame: ``[N, height, width, 3]`` uint8 (see :meth:`VectorEnv.frames`)."""
    return env.unwrapped.frames(camera, width, height)


class Env(gym.Env):
    """One wgrl env as a plain ``gymnasium.Env`` (for checkers and single-env tools; batches
    are :func:`make_vec`'s job). Returns copies."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, env: str, *, backend: str = "cpu", seed: int = 0, render_mode: str | None = None):
        self._vec = VectorEnv(
            env, 1, backend=backend, seed=seed, autoreset_mode=AutoresetMode.DISABLED, render_mode=render_mode
        )
        self.render_mode = render_mode
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        obs, info = self._vec.reset(seed=seed, options=options)
        return obs[0].copy(), {"priv_obs": info["priv_obs"][0].copy()}

    def step(self, action):
        a = _actions(action, self._vec.single_action_space.shape)
        obs, reward, terminated, truncated, info = self._vec.step(a[None])
        return (
            obs[0].copy(),
            float(reward[0]),
            bool(terminated[0]),
            bool(truncated[0]),
            {"priv_obs": info["priv_obs"][0].copy()},
        )

    def render(self):
        frames = self._vec.render()
        return None if frames is None else frames[0]


def make(env: str, **kwargs) -> Env:
    """One env of ``env`` as a ``gymnasium.Env`` (see :class:`Env`)."""
    return Env(env, **kwargs)
