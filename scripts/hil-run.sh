#!/usr/bin/env bash
# The HIL path by hand: N agents -> Zenoh -> N bridge-mavlink -> MAVLink 2/UDP -> the
# sim-server's simulated PX4-style vehicles, real time, on 127.0.0.1; then the same
# scenario and seed over Zenoh directly (lockstep, spawned agents) for comparison.
#   scripts/hil-run.sh [SCENARIO] [EPISODES] [SEED] [CONTROLLER] [PROFILE]
# PROFILE is release (default) or debug. Outputs under out/hil/ and out/hil-direct/.
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:-configs/scenarios/obstacles-5.toml}
episodes=${2:-5}
seed=${3:-11}
controller=${4:-vasarhelyi}
profile=${5:-release}
if [ "$profile" = release ]; then
  cargo build --release -q --workspace --bins
else
  cargo build -q --workspace --bins
fi
bin=target/$profile
n=$(grep -E '^agents *=' "$scenario" | head -1 | sed 's/[^0-9]//g')
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
ep="tcp/127.0.0.1:$port"
base=$((24000 + RANDOM % 20000))
mkdir -p out/hil
pids=()
cleanup() { kill "${pids[@]}" 2>/dev/null || true; }
trap cleanup EXIT
# The sim-server is the Zenoh router; agents and bridges are its clients (they must
# hear each other, and a peer does not route for other peers).
$bin/sim-server --scenario "$scenario" --mode router --listen "$ep" --mavlink-base-port "$base" \
  --episodes "$episodes" --seed "$seed" --json --out out/hil >out/hil/summary.stdout 2>out/hil/sim.stderr &
sim=$!
for ((i = 0; i < n; i++)); do
  $bin/agent --id "$i" --controller "$controller" --mode client --connect "$ep" 2>"out/hil/agent-$i.stderr" &
  pids+=($!)
  $bin/bridge-mavlink --uav "$i" --mavlink "udpin:127.0.0.1:$((base + i))" --arm --takeoff-alt 5 \
    --mode client --connect "$ep" >"out/hil/bridge-$i.stdout" 2>"out/hil/bridge-$i.stderr" &
  pids+=($!)
done
wait "$sim"
sleep 1
cleanup
$bin/sim-server --scenario "$scenario" --spawn-agents --controller "$controller" \
  --episodes "$episodes" --seed "$seed" --json --out out/hil-direct >out/hil-direct.stdout 2>/dev/null
python3 - "$episodes" "$seed" <<'PY'
import json, sys
h = json.load(open("out/hil/summary.stdout"))
d = json.load(open("out/hil-direct.stdout"))
keys = ["success_rate", "collision_rate", "deconfliction_rate", "min_separation_m",
        "mean_separation_m", "order_parameter", "corridor_conformance", "mean_time_to_goal_s",
        "path_efficiency", "failsafe_events"]
print(f"| metric | HIL (bridges + simulated PX4 vehicles, real time) | direct Zenoh (lockstep) |")
print("|---|---|---|")
for k in keys:
    f = lambda v: "n/a" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))
    print(f"| {k} | {f(h.get(k))} | {f(d.get(k))} |")
print(f"\n({h['scenario']}, {h['agents']} drones, {sys.argv[1]} episodes, seed {sys.argv[2]}, {h['controller']})")
PY
for f in out/hil/bridge-*.stdout; do cat "$f"; done
