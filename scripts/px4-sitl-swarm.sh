#!/usr/bin/env bash
# A swarm on real autopilots, one command: N autopilot SITL instances (PX4 SIH, ArduCopter,
# or Starling's simulated PX4-style vehicles), one bridge-mavlink and one agent per vehicle,
# and sim-server --vehicles external serving the virtual world (mission, clock, scans of the
# scenario's virtual obstacles) and measuring the flight. Prints the metrics table (or, with
# --json, exactly one JSON object: the world server's) and stops every process it started,
# also on Ctrl-C.
#
#   PX4_DIR=/path/to/PX4-Autopilot scripts/px4-sitl-swarm.sh --scenario F --agents N \
#     --episodes E --seed S --controller C [--out DIR] [--json] \
#     [--autopilot px4|ardupilot|sim] [--spawn-seed K] [--profile release|debug] [--no-netns]
#     [--px4-params FILE] [--record FILE.mcap]
#
# --record FILE.mcap records the flight (the world server's view: every tick's observed
#   states, scans, events, the scene) for Foxglove and `trainer replay` (README, Recordings),
#   and each bridge's own view as FILE-uavI.mcap (the vehicle's states, setpoints and log; open
#   them with FILE.mcap in Foxglove) and its raw MAVLink traffic as FILE-uavI.tlog (FILE
#   without .mcap; bridge-mavlink --record).
# --autopilot px4 (default) needs PX4_DIR with `make px4_sitl_default` built; instance i runs
#   SIH quadx (PX4_SIM_MODEL=sihsim_quadx, autostart 10040) with `-i i`, system id i + 1, and
#   sends its offboard link to udp 127.0.0.1:14540+i, as PX4's own multi-vehicle scripts do.
#   --px4-params FILE sets PX4 parameters on every instance before its bridge starts (lines
#   `NAME VALUE`, # comments; set with PX4's own `px4-param --instance i set`, each read back):
#   configs/px4/sih-quadx-model.params gives PX4's velocity loop the response of the model
#   the policies were trained on.
# --autopilot ardupilot needs ARDUPILOT_DIR with `./waf copter` built; instance i is
#   `arducopter -I i` serving MAVLink on tcp 127.0.0.1:5760+10*i (its EKF needs ~40 s).
# --autopilot sim flies Starling's own simulated PX4-style vehicles (sim-server --vehicles
#   sitl, one process) instead: no PX4 needed.
# Vehicle i spawns on the ground at a scattered point behind the start area (seeded by
#   --spawn-seed, default = --seed); each autopilot's local origin is its spawn point, so its
#   bridge gets --origin-enu at that point. Only 127.0.0.1 is used. As root, the script runs
#   itself inside a new loopback-only network namespace (SITL binaries listen on all
#   interfaces), unless --no-netns.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
. "$root/scripts/lib/px4-params.sh"

scenario=configs/scenarios/obstacles-5.toml agents="" episodes=3 seed=0 controller=vasarhelyi
out="" json=0 autopilot=px4 spawn_seed="" profile=release netns=1 px4_params="" record=""
while [ $# -gt 0 ]; do
  case "$1" in
    --scenario) scenario=$2; shift 2 ;;
    --agents) agents=$2; shift 2 ;;
    --episodes) episodes=$2; shift 2 ;;
    --seed) seed=$2; shift 2 ;;
    --controller) controller=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --json) json=1; shift ;;
    --autopilot) autopilot=$2; shift 2 ;;
    --spawn-seed) spawn_seed=$2; shift 2 ;;
    --profile) profile=$2; shift 2 ;;
    --no-netns) netns=0; shift ;;
    --px4-params) px4_params=$2; shift 2 ;;
    --record) record=$(realpath -m "$2"); shift 2 ;;
    -h|--help) sed -n '2,31p' "$0"; exit 0 ;;
    *) echo "px4-sitl-swarm.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
case "$autopilot" in px4|ardupilot|sim) ;; *) echo "--autopilot must be px4, ardupilot or sim" >&2; exit 2 ;; esac
[ -f "$scenario" ] || { echo "--scenario $scenario: no such file" >&2; exit 2; }
[ -n "$agents" ] || agents=$(grep -E '^agents *=' "$scenario" | head -1 | sed 's/[^0-9]//g')
[ -n "$spawn_seed" ] || spawn_seed=$seed
[ -n "$out" ] || out=out/sitl-$autopilot
if [ "$autopilot" = px4 ]; then
  : "${PX4_DIR:?set PX4_DIR to a PX4-Autopilot tree built with make px4_sitl_default}"
  [ -x "$PX4_DIR/build/px4_sitl_default/bin/px4" ] || { echo "no $PX4_DIR/build/px4_sitl_default/bin/px4: build it with make px4_sitl_default" >&2; exit 2; }
fi
if [ -n "$px4_params" ]; then
  [ "$autopilot" = px4 ] || { echo "--px4-params needs --autopilot px4" >&2; exit 2; }
  px4_params_check "$px4_params"
  px4_params=$(realpath "$px4_params")
fi
if [ "$autopilot" = ardupilot ]; then
  : "${ARDUPILOT_DIR:?set ARDUPILOT_DIR to an ArduPilot tree built with ./waf copter}"
  [ -x "$ARDUPILOT_DIR/build/sitl/bin/arducopter" ] || { echo "no $ARDUPILOT_DIR/build/sitl/bin/arducopter: build it with ./waf configure --board sitl && ./waf copter" >&2; exit 2; }
fi

# Own loopback-only network namespace (root only; the SITL binaries bind 0.0.0.0).
if [ "$netns" = 1 ] && [ "$autopilot" != sim ] && [ "$(id -u)" = 0 ] && [ -z "${STARLING_IN_NETNS:-}" ]; then
  exec env STARLING_IN_NETNS=1 unshare --net --pid --fork --kill-child --mount-proc \
    bash -c 'ip link set lo up && exec "$0" "$@"' "$0" --scenario "$scenario" --agents "$agents" \
    --episodes "$episodes" --seed "$seed" --controller "$controller" --out "$out" \
    --autopilot "$autopilot" --spawn-seed "$spawn_seed" --profile "$profile" \
    $([ "$json" = 1 ] && echo --json) ${px4_params:+--px4-params "$px4_params"} \
    ${record:+--record "$record"}
fi

log() { if [ "$json" = 1 ]; then echo "$*" >&2; else echo "$*"; fi; }
if [ "$profile" = release ]; then
  cargo build --release -q -p sim-server -p agent -p bridge-mavlink >&2
else
  cargo build -q -p sim-server -p agent -p bridge-mavlink >&2
fi
bin=$root/target/$profile
mkdir -p "$out/logs"
out=$(cd "$out" && pwd)
logs=$out/logs

# Spawn points: scattered on the ground behind the start area (x from -4 m back by 10 m per
# 15 vehicles, y in [-8, 8]), at least 3 m apart, seeded.
mapfile -t spawns < <(python3 - "$agents" "$spawn_seed" <<'PY'
import random, sys
n, seed = int(sys.argv[1]), int(sys.argv[2])
rng = random.Random(seed)
depth = 10.0 * ((n + 14) // 15)  # 10 m of depth per 15 vehicles
pts = []
for _ in range(100000):
    if len(pts) == n:
        break
    x, y = rng.uniform(-4.0 - depth, -4.0), rng.uniform(-8.0, 8.0)
    if all((x - a) ** 2 + (y - b) ** 2 >= 9.0 for a, b in pts):
        pts.append((x, y))
if len(pts) < n:
    raise SystemExit(f"cannot place {n} spawn points 3 m apart in the {depth:.0f} m x 16 m spawn area")
for x, y in pts:
    print(f"{x:.2f},{y:.2f},0")
PY
)

pids=()
cleanup() {
  trap - EXIT INT TERM
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  sleep 1
  for p in "${pids[@]}"; do kill -KILL "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT
trap 'cleanup; exit 130' INT TERM

port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
ep="tcp/127.0.0.1:$port"
log "== $agents vehicles ($autopilot), $scenario, $episodes episode(s), seed $seed, $controller; logs in $logs"

# The vehicles.
case "$autopilot" in
  px4)
    for ((i = 0; i < agents; i++)); do
      mkdir -p "$out/px4/$i"
      (cd "$PX4_DIR" && PX4_SYS_AUTOSTART=10040 PX4_SIMULATOR=sihsim PX4_SIM_MODEL=sihsim_quadx \
        exec build/px4_sitl_default/bin/px4 -d -i "$i" -w "$out/px4/$i" "$PX4_DIR/build/px4_sitl_default/etc" \
        >"$logs/px4-$i.log" 2>&1) &
      pids+=($!)
    done
    if [ -n "$px4_params" ]; then
      p4=$PX4_DIR/build/px4_sitl_default/bin
      for ((i = 0; i < agents; i++)); do
        px4_params_set "$p4" "$i" "$logs/px4-$i.log" "$px4_params"
      done
      log "PX4 parameters from $px4_params set on $agents instance(s)"
    fi
    ;;
  ardupilot)
    for ((i = 0; i < agents; i++)); do
      mkdir -p "$out/ardupilot/$i"
      (cd "$out/ardupilot/$i" && exec "$ARDUPILOT_DIR/build/sitl/bin/arducopter" --model + --speedup 1 \
        --defaults "$ARDUPILOT_DIR/Tools/autotest/default_params/copter.parm" -I"$i" \
        >"$logs/arducopter-$i.log" 2>&1) &
      pids+=($!)
    done
    ;;
  sim)
    spawn_args=()
    for s in "${spawns[@]}"; do spawn_args+=("--spawn-enu=$s"); done
    "$bin/sim-server" --vehicles sitl --scenario "$scenario" --agents "$agents" \
      --mavlink-base-port 14540 "${spawn_args[@]}" --truth "$out/truth.csv" \
      >"$logs/vehicles.log" 2>&1 &
    pids+=($!)
    ;;
esac

# The world server (the Zenoh router), then one bridge and one agent per vehicle.
json_flag=()
[ "$json" = 1 ] && json_flag=(--json)
[ -n "$record" ] && json_flag+=(--record "$record")
"$bin/sim-server" --vehicles external --scenario "$scenario" --agents "$agents" \
  --episodes "$episodes" --seed "$seed" --controller "$controller" --mode router --listen "$ep" \
  --out "$out" "${json_flag[@]}" >"$out/world.stdout" 2>"$logs/world.log" &
world=$!
pids+=($world)
for ((i = 0; i < agents; i++)); do
  case "$autopilot" in
    px4|sim) link=(--mavlink "udpin:127.0.0.1:$((14540 + i))") ;;
    ardupilot) link=(--autopilot ardupilot --mavlink "tcpout:127.0.0.1:$((5760 + 10 * i))") ;;
  esac
  tlog=()
  [ -n "$record" ] && tlog=(--record "${record%.mcap}-uav$i.mcap")
  "$bin/bridge-mavlink" --uav "$i" "${link[@]}" "--origin-enu=${spawns[$i]}" --arm --takeoff-alt 5 \
    "${tlog[@]}" --mode client --connect "$ep" --swarm swarm >"$logs/bridge-$i.stdout" 2>"$logs/bridge-$i.log" &
  pids+=($!)
  "$bin/agent" --id "$i" --controller "$controller" --mode client --connect "$ep" --swarm swarm \
    >"$logs/agent-$i.log" 2>&1 &
  pids+=($!)
done

set +e
wait "$world"
rc=$?
set -e
# The bridges land their vehicles on the world server's shutdown clock; give them time.
for ((t = 0; t < 45; t++)); do
  alive=0
  for p in "${pids[@]}"; do
    if [ "$(ps -o comm= -p "$p" 2>/dev/null)" = bridge-mavlink ]; then alive=1; fi
  done
  [ "$alive" = 0 ] && break
  sleep 1
done
cat "$out/world.stdout"
if [ "$rc" != 0 ]; then
  echo "px4-sitl-swarm.sh: the world server failed (exit $rc); its log: $logs/world.log" >&2
  tail -n 20 "$logs/world.log" >&2
  exit "$rc"
fi
