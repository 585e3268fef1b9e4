#!/usr/bin/env bash
# The HIL path without PX4: N agents -> Zenoh -> N bridge-mavlink -> MAVLink 2/UDP -> the
# simulated PX4-style vehicles (sim-server --vehicles sitl, on the ground at scattered
# spawn points), with the world served and measured by sim-server --vehicles external, in
# real time on 127.0.0.1 (scripts/px4-sitl-swarm.sh --autopilot sim); then the same
# scenario and seed over Zenoh directly (lockstep, spawned agents, the model's own physics)
# for comparison, side by side.
#   scripts/hil-run.sh [SCENARIO] [EPISODES] [SEED] [CONTROLLER] [PROFILE]
# PROFILE is release (default) or debug. Outputs under out/hil/ and out/hil-direct/.
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:-configs/scenarios/obstacles-5.toml}
episodes=${2:-3}
seed=${3:-1}
controller=${4:-vasarhelyi}
profile=${5:-release}
mkdir -p out
scripts/px4-sitl-swarm.sh --autopilot sim --scenario "$scenario" --episodes "$episodes" \
  --seed "$seed" --controller "$controller" --profile "$profile" --out out/hil --json >out/hil.json
target/$profile/sim-server --scenario "$scenario" --spawn-agents --controller "$controller" \
  --episodes "$episodes" --seed "$seed" --json --out out/hil-direct >out/hil-direct.json 2>/dev/null
python3 - "$episodes" "$seed" <<'PY'
import json, sys
h = json.load(open("out/hil.json"))
d = json.load(open("out/hil-direct.json"))
keys = ["success_rate", "collision_rate", "deconfliction_rate", "min_separation_m",
        "mean_separation_m", "order_parameter", "corridor_conformance", "mean_time_to_goal_s",
        "path_efficiency", "failsafe_events"]
print("| metric | HIL (bridges + simulated PX4 vehicles + external world, real time) | direct Zenoh (lockstep) |")
print("|---|---|---|")
for k in keys:
    f = lambda v: "n/a" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))
    print(f"| {k} | {f(h.get(k))} | {f(d.get(k))} |")
print(f"\n({h['scenario']}, {h['agents']} drones, {sys.argv[1]} episodes, seed {sys.argv[2]}, {h['controller']}; "
      f"not ready: {len(h.get('not_ready', []))})")
PY
