"""Python against the CLI: the same states and actions give `wgrl replay`'s outputs, and
`wgrl.datasets` reads a collected file as `wgrl dataset export --format npz` writes it."""

import json

import numpy as np

import wgrl
from conftest import run


def test_python_steps_as_wgrl_replay_does(wgrl_bin, tmp_path):
    n, steps = 5, 320  # past nav's time limit: ends and fresh episodes included
    env = wgrl.make_vec("nav", n, backend="cpu", seed=3, autoreset_mode="SameStep")
    env.reset(seed=3)
    fields = env.spec_info["state"]
    words = env.state()
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (steps, n, 2)).astype(np.float32)
    obs, ends = [], []
    for t in range(steps):
        o, r, term, trunc, info = env.step(actions[t])
        shown = np.where((term | trunc)[:, None], info.get("final_obs", o), o) if (term | trunc).any() else o
        obs.append(shown.copy())
        ends.append(term | trunc)
    cases = []
    for i in range(n):
        state, at = {}, 0
        for name, kind, length in fields:
            w = words[i, at : at + length]
            vals = (w.view(np.float32) if kind == "f32" else w).tolist()
            state[name] = vals if length > 1 else vals[0]
            at += length
        cases.append({"state": state, "actions": actions[:, i].tolist()})
    (tmp_path / "in.json").write_text(json.dumps(cases))
    run(wgrl_bin, "replay", "--env", "nav", "--backend", "cpu", "--seed", "3", "--input", str(tmp_path / "in.json"), "--json", str(tmp_path / "out.json"))
    out = json.loads((tmp_path / "out.json").read_text())
    assert sum(e.sum() for e in ends) >= n
    for i in range(n):
        got = np.array(out[i]["obs"], np.float32)
        want = np.array([o[i] for o in obs])
        assert np.array_equal(got, want), f"env {i}: Python and wgrl replay differ"


def test_datasets_read_as_the_npz_export(wgrl_bin, tmp_path):
    path, npz = tmp_path / "d.mcap", tmp_path / "d.npz"
    run(wgrl_bin, "collect", "--env", "drawer", "--policy", "expert", "--noise", "0.3", "--episodes", "12", "--num-envs", "4", "--backend", "cpu", "--out", str(path))
    run(wgrl_bin, "dataset", "export", str(path), "--format", "npz", "--out", str(npz))
    info = wgrl.datasets.info(path)
    assert info["env"] == "drawer" and info["episodes"] == 12 and info["damage"] is None
    eps = list(wgrl.datasets.read(path))
    assert len(eps) == 12 and eps[0]["observations"].shape == (eps[0]["length"] + 1, info["obs_dim"])
    flat, ref = wgrl.datasets.load(path), np.load(npz)
    for k in ref.files:
        want = ref[k].reshape(-1) if k == "rewards" else ref[k]
        assert np.array_equal(flat[k], want), k
