#!/usr/bin/env bash
# The GPU figures of docs/benchmarks.md in one run of a few minutes, on a machine with a hardware
# GPU: simulation throughput of every env from 1024 to 1 048 576 envs, the update rates of SAC, CQL
# and RLPD on burn's wgpu backend, the online training loop's env steps/s with the bytes it
# reads back per step, and K = 1, 4, 16 SAC agents in one process (train.seeds). Prints one table headed by the GPU's name; the JSON records go to OUT_DIR.
#
#   scripts/gpu-figures.sh [path/to/wgrl] [OUT_DIR]
#
# The binary is built elsewhere (cargo build --release --bin wgrl) and carried; where the machine
# has no Vulkan loader, unpack carried Debian packages of one first (the device README: .gl/*.deb).
set -euo pipefail
cd "$(dirname "$0")/.."
WGRL="${1:-${CARGO_TARGET_DIR:-$HOME/.cache/wgrl-target}/release/wgrl}"
OUT_DIR="${2:-${OUT:-gpu-figures}}"
mkdir -p "$OUT_DIR"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
if ! "$WGRL" info --json > "$OUT_DIR/info.json"; then
    echo "wgrl info failed: no Vulkan loader or driver?" >&2
    exit 1
fi
# The first hardware adapter's name, else the software one's (a dry run on lavapipe).
gpu=$(python3 -c "
import json, sys
adapters = json.load(open(sys.argv[1]))['adapters']
hard = [a for a in adapters if a['type'] != 'Cpu']
print((hard or adapters)[0]['name'] + ('' if hard else ' (software: not a GPU figure)'))" "$OUT_DIR/info.json")
echo "== $gpu"
# A dry run on a software adapter:
#   ENVS=pendulum SIZES=64 LEARNERS=sac TRAIN_STEPS=300 SEEDS="1 2" scripts/gpu-figures.sh
SIZES="${SIZES:-1024,16384,262144,1048576}"
ENVS="${ENVS:-all}"
TRAIN_STEPS="${TRAIN_STEPS:-5000}"
LEARNERS="${LEARNERS:-sac,cql,rlpd}"

# 1. Simulation: every env, four sizes (random actions on the device).
"$WGRL" bench --env "$ENVS" --backend gpu --num-envs "$SIZES" --json "$OUT_DIR/sim.json" \
    | tee "$OUT_DIR/sim.txt"

# 2. Learner updates on burn's wgpu backend, pendulum widths, the learners' defaults.
"$WGRL" bench --env pendulum --backend gpu --learner "$LEARNERS" --json "$OUT_DIR/learners.json" \
    | tee "$OUT_DIR/learners.txt"

# 3. The online loop: SAC on pendulum (RL Zoo's settings), 5000 env steps, one env.
"$WGRL" train --env pendulum --algo sac --backend gpu --config configs/sac-pendulum.toml --steps "$TRAIN_STEPS" \
    --out "$OUT_DIR/sac-run" > "$OUT_DIR/train.txt" 2>&1
cp "$OUT_DIR/sac-run/summary.json" "$OUT_DIR/train-summary.json"

# 4. K agents in one process (train.seeds) against one: SAC on pendulum, TRAIN_STEPS each.
for k in ${SEEDS:-1 4 16}; do
    "$WGRL" train --env pendulum --algo sac --backend gpu --config configs/sac-pendulum.toml --steps "$TRAIN_STEPS" \
        --seeds "$k" --out "$OUT_DIR/seeds-$k" > "$OUT_DIR/seeds-$k.txt" 2>&1
done

python3 - "$OUT_DIR" "$gpu" "$SIZES" "${SEEDS:-1 4 16}" <<'PY'
import json, sys
out, gpu, sizes = sys.argv[1], sys.argv[2], [int(n) for n in sys.argv[3].split(",")]
print(f"\n## GPU figures on {gpu}\n")
print("| env-steps/s | " + " | ".join(f"N = {n}" for n in sizes) + " |")
print("|---|" + "---|" * len(sizes))
rows = {}
for r in json.load(open(f"{out}/sim.json")):
    rows.setdefault(r["env"], {})[r["num_envs"]] = r["env_steps_per_sec"]
for env, by_n in rows.items():
    print(f"| {env} | " + " | ".join(f"{by_n.get(n, float('nan')):.3e}" for n in sizes) + " |")
print("\n| learner | batch | utd | updates/s |")
print("|---|---|---|---|")
for r in json.load(open(f"{out}/learners.json")):
    print(f"| {r['algo']} | {r['batch_size']} | {r['minibatches']} | {r['updates_per_sec']:.1f} |")
s = json.load(open(f"{out}/train-summary.json"))
rb = s["readback_bytes_per_env_step"]
print(f"\nSAC online loop, pendulum: {s['env_steps']} env steps, {s['updates']} updates in {s['wall_seconds']:.1f} s "
      f"= {s['env_steps'] / s['wall_seconds']:.1f} env steps/s, {rb if rb is None else round(rb, 2)} bytes read back per env step")
print("\n| SAC agents in one process (train.seeds) | wall s | × one agent's |")
print("|---|---|---|")
walls = {k: json.load(open(f"{out}/seeds-{k}/summary.json"))["wall_seconds"] for k in sys.argv[4].split()}
one = walls.get("1")
for k, w in walls.items():
    print(f"| {k} | {w:.1f} | {w / one:.2f} |" if one else f"| {k} | {w:.1f} | |")
PY
