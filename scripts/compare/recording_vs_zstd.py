"""Recorded bytes per CPU-second of `wgrl collect` against zstd alone on the same bytes.

For each env: `wgrl collect` (CPU backend, CDR steps, random policy) records a file, timed by
the CPU it takes (user + sys, simulation included); the file's chunks are decompressed with
the zstd CLI into the bytes the recorder compressed; `zstd -b` compresses those bytes on one
thread at the writer's level. The ratio (zstd MB/s over wgrl's uncompressed MB per CPU-second)
is what issue 17 holds to at most 1.5 for the envs whose step costs less than compressing it.

    python3 scripts/compare/recording_vs_zstd.py [--wgrl PATH] [--envs nav,pendulum] [--rounds 2]

Needs only the Python standard library and the `zstd` command.
"""

import argparse
import os
import re
import resource
import struct
import subprocess
import tempfile
import time

LEVEL = -3  # data/src/mcap_writer.rs LEVEL
CHUNK_OP = 0x06
EPISODES = {"pendulum": 16384, "nav": 8192, "insert-top": 4096, "insert-side": 4096, "drawer": 4096,
            "handover": 4096, "quadruped": 16384, "quadruped-nav": 16384, "belt": 1024}


def chunks(path):
    """Yields (compression, uncompressed size, records) of every chunk record of an MCAP file."""
    with open(path, "rb") as f:
        data = f.read()
    pos = 8  # magic
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        body = pos + 9
        if op == CHUNK_OP:
            _, _, size, _ = struct.unpack_from("<QQQI", data, body)
            p = body + 28
            (n,) = struct.unpack_from("<I", data, p)
            compression = data[p + 4:p + 4 + n].decode()
            p += 4 + n
            (m,) = struct.unpack_from("<Q", data, p)
            yield compression, size, data[p + 8:p + 8 + m]
        pos = body + length


def collect(wgrl, env, out):
    """Runs `wgrl collect` and returns its CPU seconds (user + sys) and wall seconds."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([wgrl, "collect", "--env", env, "--policy", "random", "--num-envs", "1024",
                    "--episodes", str(EPISODES.get(env, 2048)), "--encoding", "cdr", "--backend", "cpu",
                    "--out", out], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), wall


def raw_bytes(path, out):
    """Writes the uncompressed records of every chunk to `out`; returns their size."""
    total = 0
    with open(out, "wb") as raw:
        for compression, size, records in chunks(path):
            if compression == "zstd":
                records = subprocess.run(["zstd", "-d", "-q", "-c"], input=records, check=True,
                                         stdout=subprocess.PIPE).stdout
            assert len(records) == size, (len(records), size)
            raw.write(records)
            total += size
    return total


def zstd_mb_per_s(path):
    """zstd's own compression speed on `path`, one thread, the writer's level (MB/s)."""
    level = f"--fast={-LEVEL}" if LEVEL < 0 else f"-{LEVEL}"
    out = subprocess.run(["zstd", "-b", level, "-T1", "-i3", path], check=True, capture_output=True, text=True)
    text = out.stdout + out.stderr
    # "... (x2.34), 894.0 MB/s, 2100.0 MB/s": compression, then decompression; the last is final.
    speeds = re.findall(r"\(x[0-9.]+\), +([0-9.]+) MB/s", text)
    if not speeds:
        raise SystemExit(f"cannot read zstd -b's output: {text!r}")
    return float(speeds[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--wgrl", default=os.environ.get("WGRL_BIN", "wgrl"))
    ap.add_argument("--envs", default="pendulum,nav,insert-top,drawer,handover,quadruped,belt")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    print("| env | round | wgrl collect: uncompressed MB per CPU-s | zstd alone MB/s (1 thread) | ratio | "
          "compressed/raw | CPU-s |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for env in args.envs.split(","):
                path = os.path.join(tmp, f"{env}.mcap")
                cpu, _ = collect(args.wgrl, env, path)
                raw = os.path.join(tmp, f"{env}.raw")
                size = raw_bytes(path, raw)
                compressed = os.path.getsize(path)
                ours = size / cpu / 1e6
                theirs = zstd_mb_per_s(raw)
                print(f"| {env} | {r} | {ours:.0f} | {theirs:.0f} | {theirs / ours:.2f} | "
                      f"{compressed / size:.2f} | {cpu:.1f} |", flush=True)
                os.remove(path)
                os.remove(raw)


if __name__ == "__main__":
    main()
