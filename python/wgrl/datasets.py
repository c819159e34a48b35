"""Reading wgrl's episode datasets (MCAP files) as NumPy arrays, without Minari.

``wgrl.datasets.read(path)`` yields one dict per complete episode, in file order, in the layout
of ``wgrl dataset export --format npz``: ``observations`` and ``priv_observations`` have
``length + 1`` rows (the terminal observation last), ``actions``, ``rewards``, ``terminations``,
``truncations`` and ``success`` have ``length`` rows; ``env_index`` and ``index`` name the
episode. ``wgrl.datasets.info(path)`` gives what the file says about the run that made it
(env, widths, seed, policy, noise, and ``damage`` when the file is truncated or corrupt: the
episodes before the damage are still read).
"""

from __future__ import annotations

import os
from typing import Any, Iterator

import numpy as np

from ._core import DatasetFile

__all__ = ["read", "info", "load"]


def _open(path: str | os.PathLike) -> DatasetFile:
    return DatasetFile(os.fspath(path))


def info(path: str | os.PathLike) -> dict[str, Any]:
    """The file's run info and how many complete episodes it holds."""
    f = _open(path)
    d = f.info()
    d["episodes"] = len(f)
    return d


def _episode(f: DatasetFile, k: int, dims: tuple[int, int, int]) -> dict[str, Any]:
    od, pd, ad = dims
    e = f.episode(k)
    n = e["length"]

    def f32(name: str, rows: int, cols: int) -> np.ndarray:
        return np.frombuffer(e[name], dtype="<f4").reshape(rows, cols)

    def flags(name: str) -> np.ndarray:
        return np.frombuffer(e[name], dtype=np.uint8).astype(bool)

    return {
        "observations": f32("observations", n + 1, od),
        "priv_observations": f32("priv_observations", n + 1, pd),
        "actions": f32("actions", n, ad),
        "rewards": np.frombuffer(e["rewards"], dtype="<f4"),
        "terminations": flags("terminations"),
        "truncations": flags("truncations"),
        "success": flags("success"),
        "length": n,
        "env_index": e["env_index"],
        "index": e["index"],
    }


def read(path: str | os.PathLike) -> Iterator[dict[str, Any]]:
    """Every complete episode of the file, in file order (the file is read once, up front)."""
    f = _open(path)
    i = f.info()
    dims = (i["obs_dim"], i["priv_dim"], i["action_dim"])
    for k in range(len(f)):
        yield _episode(f, k, dims)


def load(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The whole file as the npz export's flat arrays: per-step arrays concatenated over the
    episodes, ``observations`` with each episode's terminal row, and ``episode_lengths``."""
    eps = list(read(path))
    cat = lambda k, empty: np.concatenate([e[k] for e in eps]) if eps else empty  # noqa: E731
    return {
        "observations": cat("observations", np.zeros((0, 0), np.float32)),
        "priv_observations": cat("priv_observations", np.zeros((0, 0), np.float32)),
        "actions": cat("actions", np.zeros((0, 0), np.float32)),
        "rewards": cat("rewards", np.zeros(0, np.float32)),
        "terminations": cat("terminations", np.zeros(0, bool)),
        "truncations": cat("truncations", np.zeros(0, bool)),
        "success": cat("success", np.zeros(0, bool)),
        "episode_lengths": np.array([e["length"] for e in eps], dtype=np.int64),
        "episode_env_index": np.array([e["env_index"] for e in eps], dtype=np.int64),
        "episode_index": np.array([e["index"] for e in eps], dtype=np.int64),
    }
