#!/usr/bin/env bash
# How well a bridge hold holds, against one real PX4 SITL (SIH quadx) instance:
# bridge-mavlink --arm with no agent and no world server climbs to 5 m, hears no agent and
# holds position; pymavlink (the GCS link, udp 14550) records LOCAL_POSITION_NED (the EKF
# estimate) and HIL_STATE_QUATERNION (SIH's ground truth) and prints the largest deviation
# from the hold point over 30 s.
#   PX4_DIR=/path/to/PX4-Autopilot scripts/px4-hold-drift.sh [--profile release|debug]
#     [--px4-params FILE] [--autopilot px4|ardupilot]
# --autopilot ardupilot (with ARDUPILOT_DIR, built with ./waf copter) holds an ArduCopter
# SITL instance instead (GUIDED; its EKF needs ~40 s before it arms): the bridge on tcp
# 5760, pymavlink on tcp 5762, ground truth from SIMSTATE (horizontal only).
# --px4-params FILE sets PX4 parameters after PX4's startup script, as px4-sitl-swarm.sh does
# (configs/px4/sih-quadx-model.params: the model's gains and an EKF tuned to SIH's noise).
# Needs a Python with pymavlink ($STARLING_PYTHON or .venv/bin/python, as the tests). Runs
# itself in a loopback-only network namespace as root.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
. "$root/scripts/lib/px4-params.sh"
profile=release px4_params="" autopilot=px4
while [ $# -gt 0 ]; do
  case "$1" in
    --profile) profile=$2; shift 2 ;;
    --autopilot) autopilot=$2; shift 2 ;;
    --px4-params) px4_params=$(realpath "$2"); px4_params_check "$px4_params"; shift 2 ;;
    *) echo "unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
  esac
done
case "$autopilot" in
  px4) : "${PX4_DIR:?set PX4_DIR to a PX4-Autopilot tree built with make px4_sitl_default}" ;;
  ardupilot)
    : "${ARDUPILOT_DIR:?set ARDUPILOT_DIR to an ArduPilot tree built with ./waf copter}"
    [ -z "$px4_params" ] || { echo "--px4-params needs --autopilot px4" >&2; exit 2; } ;;
  *) echo "--autopilot $autopilot: expected px4 or ardupilot" >&2; exit 2 ;;
esac
py=${STARLING_PYTHON:-$root/.venv/bin/python}
"$py" -c 'import pymavlink' || { echo "$py cannot import pymavlink (see tests/python/requirements.txt)" >&2; exit 2; }
if [ "$(id -u)" = 0 ] && [ -z "${STARLING_IN_NETNS:-}" ]; then
  exec env STARLING_IN_NETNS=1 STARLING_PYTHON="$py" unshare --net --pid --fork --kill-child --mount-proc \
    bash -c 'ip link set lo up && exec "$0" "$@"' "$0" --profile "$profile" --autopilot "$autopilot" ${px4_params:+--px4-params "$px4_params"}
fi
if [ "$profile" = release ]; then cargo build --release -q -p bridge-mavlink >&2; else cargo build -q -p bridge-mavlink >&2; fi
out=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true' EXIT
if [ "$autopilot" = px4 ]; then
  (cd "$PX4_DIR" && PX4_SYS_AUTOSTART=10040 PX4_SIMULATOR=sihsim PX4_SIM_MODEL=sihsim_quadx \
    exec build/px4_sitl_default/bin/px4 -d -i 0 -w "$out/px4" "$PX4_DIR/build/px4_sitl_default/etc" >"$out/px4.log" 2>&1) &
  if [ -n "$px4_params" ]; then
    px4_params_set "$PX4_DIR/build/px4_sitl_default/bin" 0 "$out/px4.log" "$px4_params"
    echo "PX4 parameters from $px4_params set" >&2
  else
    sleep 3
  fi
  link=(--mavlink udpin:127.0.0.1:14540) gcs=udpin:127.0.0.1:14550
else
  mkdir -p "$out/ardupilot"
  (cd "$out/ardupilot" && exec "$ARDUPILOT_DIR/build/sitl/bin/arducopter" --model + --speedup 1 \
    --defaults "$ARDUPILOT_DIR/Tools/autotest/default_params/copter.parm" -I0 >"$out/arducopter.log" 2>&1) &
  sleep 3
  link=(--autopilot ardupilot --mavlink tcpout:127.0.0.1:5760) gcs=tcp:127.0.0.1:5762
fi
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$root/target/$profile/bridge-mavlink" --uav 0 "${link[@]}" --arm --takeoff-alt 5 \
  --agent-land-s 60 --listen "tcp/127.0.0.1:$port" >"$out/bridge.stdout" 2>"$out/bridge.log" &
GCS=$gcs AUTOPILOT=$autopilot MAVLINK20=1 "$py" - <<'PY'
import math, os, time
from pymavlink import mavutil
px4 = os.environ["AUTOPILOT"] == "px4"
m = mavutil.mavlink_connection(os.environ["GCS"], source_system=250)
m.wait_heartbeat(timeout=30)
# Ground truth at 50 Hz: PX4 fills HIL_STATE_QUATERNION (115) from SIH's; ArduPilot's SITL
# sends SIMSTATE (164). ArduPilot also streams nothing unasked: LOCAL_POSITION_NED (32) too.
for _ in range(3):
    for msg in ([115] if px4 else [164, 32]):
        m.mav.command_long_send(m.target_system, 1, 511, 0, msg, 20000, 0, 0, 0, 0, 0)
    time.sleep(0.2)
truth = "HIL_STATE_QUATERNION" if px4 else "SIMSTATE"
t0 = time.time(); est = []; gt = []; th = None
# Until 32 s after the hold's start (ArduPilot's EKF takes ~40 s before it arms).
while time.time() - t0 < 150 and (th is None or time.time() < th + 32):
    x = m.recv_match(type=["LOCAL_POSITION_NED", truth], blocking=True, timeout=1)
    if x is None:
        continue
    if x.get_type() == "LOCAL_POSITION_NED":
        est.append((time.time(), x.x, x.y, x.z))
        if th is None and -x.z >= 4.7:
            th = est[-1][0]
    elif px4:
        gt.append((time.time(), x.lat * 1e-7, x.lon * 1e-7, x.alt * 1e-3))
    else:
        gt.append((time.time(), x.lat * 1e-7, x.lng * 1e-7, float("nan")))
up = [r for r in est if -r[3] >= 4.7]  # the climb ends at 5 m - 0.3 m: the hold begins
if not up:
    raise SystemExit("the vehicle never reached 4.7 m")
th = up[0][0]
def report(name, rows):
    h = min(rows, key=lambda r: abs(r[0] - th))
    w = [r for r in rows if th <= r[0] <= th + 30]
    hor = max(math.hypot(r[1] - h[1], r[2] - h[2]) for r in w)
    ver = max((abs(r[3] - h[3]) for r in w if not math.isnan(r[3])), default=float("nan"))
    print(f"{name}: over 30 s from the hold's start ({len(w)} samples): max horizontal {hor:.3f} m, max vertical {ver:.3f} m")
report("estimate (LOCAL_POSITION_NED)", est)
if gt:
    R, (lat0, lon0) = 6371000.0, gt[0][1:3]
    report(f"ground truth ({truth})", [(t, math.radians(a - lat0) * R,
           math.radians(o - lon0) * R * math.cos(math.radians(lat0)), -z) for t, a, o, z in gt])
PY
