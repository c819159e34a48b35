#!/usr/bin/env python3
"""Runs an expanded wgrl sweep on a Ray cluster: a Ray task per trial, each one
`wgrl sweep run ROOT --index I` on a node with the resources asked for. Trials that are done
are not submitted. A task whose node is lost is retried by Ray, and the trial resumes from its
checkpoint; Ctrl-C stops the running trials the way a scheduler does (they checkpoint).

    wgrl sweep expand SWEEP.toml --out ROOT
    python scripts/ray_sweep.py ROOT [--address HOST:PORT] [--cpus-per-trial 2]
        [--gpus-per-trial 0] [--max-parallel K] [--backend cpu] [--wgrl PATH]

ROOT must be on storage every node sees. Without --address (or RAY_ADDRESS) it starts a
local Ray. No Rust binding to Ray: wgrl stays a command line.
"""

import argparse
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys

import ray


def trials(root):
    return [json.loads(line) for line in (root / "trials.jsonl").read_text().splitlines()]


def done(root, trial):
    """A finished trial: its summary.json exists and was not written by an interrupted run."""
    try:
        summary = json.loads((root / trial["id"] / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return not summary.get("interrupted", False)


@ray.remote(max_retries=3)
def run_trial(wgrl, root, index, backend, cpus):
    """One trial, by `wgrl sweep run`; its threads follow the CPUs Ray gave it."""
    env = dict(os.environ, WGRL_THREADS=str(cpus))
    cmd = [wgrl, "sweep", "run", root, "--index", str(index), "--backend", backend]
    child = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    try:
        _, err = child.communicate()
    except BaseException:
        # ray.cancel, or the worker stopping: let the trial checkpoint before going.
        child.send_signal(signal.SIGTERM)
        child.wait()
        raise
    lines = err.strip().splitlines()
    return index, child.returncode, lines[-1] if lines else ""


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root", type=pathlib.Path)
    p.add_argument("--address", default=os.environ.get("RAY_ADDRESS"))
    p.add_argument("--cpus-per-trial", type=int, default=2)
    p.add_argument("--gpus-per-trial", type=float, default=0)
    p.add_argument("--max-parallel", type=int, default=None)
    p.add_argument("--backend", default="cpu", choices=["cpu", "gpu", "auto"])
    p.add_argument("--wgrl", default=shutil.which("wgrl") or "wgrl")
    a = p.parse_args()
    if a.gpus_per_trial > 0 and a.backend == "cpu":
        sys.exit("--gpus-per-trial with --backend cpu would run nothing on the GPUs; give --backend gpu")
    root = a.root.resolve()
    todo = [t for t in trials(root) if not done(root, t)]
    print(f"{len(todo)} trials to run of {len(trials(root))} in {root}", flush=True)
    ray.init(address=a.address, log_to_driver=False)
    task = run_trial.options(num_cpus=a.cpus_per_trial, num_gpus=a.gpus_per_trial)
    limit = a.max_parallel or len(todo) or 1
    pending, failed = [], []
    queue = list(todo)
    try:
        while queue or pending:
            while queue and len(pending) < limit:
                t = queue.pop(0)
                pending.append(task.remote(a.wgrl, str(root), t["index"], a.backend, a.cpus_per_trial))
            ready, pending = ray.wait(pending, num_returns=1)
            index, code, last = ray.get(ready[0])
            print(f"trial {index}: " + ("done" if code == 0 else f"exit {code}: {last}"), flush=True)
            if code != 0:
                failed.append(index)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)
        sys.exit("interrupted: the running trials checkpoint; run again to go on")
    if failed:
        sys.exit(f"{len(failed)} of {len(todo)} trials failed: {failed} (see wgrl sweep status)")


if __name__ == "__main__":
    main()
