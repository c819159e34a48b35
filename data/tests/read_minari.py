"""Reads a wgrl Minari export back and prints its episodes as JSON (for tests/dataset.rs).

Usage: read_minari.py DATASET_DIR/data. Uses Minari itself where installed, else h5py alone.
"""
import json
import sys

data = sys.argv[1]
try:
    import minari
except ImportError:
    minari = None
if minari is not None:
    # Once Minari is installed, any failure of it to read the export fails the test.
    ds = minari.MinariDataset(data)
    eps = [
        dict(observations=e.observations, actions=e.actions, rewards=e.rewards, terminations=e.terminations,
             truncations=e.truncations, priv_obs=e.infos["priv_obs"], success=e.infos["success"])
        for e in ds.iterate_episodes()
    ]
    assert ds.total_episodes == len(eps), (ds.total_episodes, len(eps))
    # wgrl's envs are not Gymnasium envs: no env_spec, and Minari says so instead of guessing.
    assert ds.env_spec is None
    try:
        ds.recover_environment()
        raise AssertionError("recover_environment() should refuse")
    except ValueError:
        pass
    meta = list(ds.storage.get_episode_metadata(range(len(eps))))
    reader = f"minari {minari.__version__}, action space {ds.action_space}"
else:
    import h5py

    f = h5py.File(f"{data}/main_data.hdf5", "r")
    groups = [f[f"episode_{i}"] for i in range(len(f))]
    keys = ["observations", "actions", "rewards", "terminations", "truncations"]
    eps = [{k: g[k][()] for k in keys} | {"priv_obs": g["infos/priv_obs"][()], "success": g["infos/success"][()]}
           for g in groups]
    meta = [dict(g.attrs) for g in groups]
    reader = "h5py"
assert all(e["terminations"].dtype == bool and e["observations"].dtype == "float32" for e in eps)
print(json.dumps({
    "reader": reader,
    "episodes": [{k: v.tolist() for k, v in e.items()} for e in eps],
    "meta": [{k: int(v) for k, v in m.items()} for m in meta],
}))
