"""Learner update rates of wgrl against d3rlpy (CQL, Cal-QL, IQL, TD3+BC, BC) and a JAX RLPD
reference, in one sitting on one machine, alternating the two sides `--rounds` times (shared VMs
drift): prints a Markdown table of updates/s, ranges over the rounds, and the ratio of medians.

    python scripts/compare/learner_speed.py [--wgrl PATH] [--rounds 2] [--seconds 5]

Run it with a Python that has d3rlpy, jax, flax and optax (pip install d3rlpy jax flax optax), e.g.
a virtual environment outside the checkout.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
D3RLPY = ["cql", "calql", "iql", "td3bc", "bc"]


def wgrl_rates(wgrl, algos, seconds):
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "learners.json")
        # --steps unset: as many updates as fit in about 5 seconds
        subprocess.run([wgrl, "bench", "--env", "pendulum", "--backend", "cpu", "--learner", ",".join(algos),
                        "--json", path], check=True, stdout=subprocess.DEVNULL)
        return {r["algo"]: r["updates_per_sec"] for r in json.load(open(path))}


def script_rates(script, args):
    out = subprocess.run([sys.executable, os.path.join(HERE, script)] + args, check=True, capture_output=True, text=True)
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    return {r["algo"]: r["updates_per_sec"] for r in rows}, rows[0]["library"]


def main():
    p = argparse.ArgumentParser()
    default = os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.expanduser("~/.cache/wgrl-target")), "release", "wgrl")
    p.add_argument("--wgrl", default=default)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--seconds", type=float, default=5.0)
    args = p.parse_args()
    ours, theirs, libs = {}, {}, {}
    for _ in range(args.rounds):
        for algo, rate in wgrl_rates(args.wgrl, D3RLPY + ["rlpd"], args.seconds).items():
            ours.setdefault(algo, []).append(rate)
        rates, libs["d3rlpy"] = script_rates("d3rlpy_updates.py", ["--seconds", str(args.seconds), "--algos", ",".join(D3RLPY)])
        for algo, rate in rates.items():
            theirs.setdefault(algo, []).append(rate)
        rates, libs["rlpd"] = script_rates("jax_rlpd_updates.py", ["--seconds", str(2 * args.seconds)])
        theirs.setdefault("rlpd", []).append(rates["rlpd"])
    span = lambda xs: f"{min(xs):.2f}" if len(xs) == 1 else f"{min(xs):.2f}–{max(xs):.2f}"
    print(f"| learner | wgrl updates/s | other updates/s | other | ratio (medians) |")
    print("|---|---|---|---|---|")
    for algo in D3RLPY + ["rlpd"]:
        lib = libs["rlpd"] if algo == "rlpd" else libs["d3rlpy"]
        ratio = statistics.median(ours[algo]) / statistics.median(theirs[algo])
        print(f"| {algo} | {span(ours[algo])} | {span(theirs[algo])} | {lib} | {ratio:.2f}× |")


if __name__ == "__main__":
    main()
