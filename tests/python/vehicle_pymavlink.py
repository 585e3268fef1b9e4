"""Checks a sim-server MAVLink vehicle with pymavlink (an independent MAVLink 2 stack).

Listens on udpin:127.0.0.1:PORT like a companion computer of PX4 SITL and prints one JSON
object with what it observed; the Rust test (tests/tests/mavlink_vehicle.rs) judges it:

1. heartbeats and stream rates while idle (3 s);
2. ACKs: DO_SET_MODE(OFFBOARD) without setpoints, an unsupported command (DO_SET_SERVO),
   SET_MESSAGE_INTERVAL(ODOMETRY, 10 Hz) and the ODOMETRY rate after it, OFFBOARD after
   only 0.5 s of 20 Hz setpoints;
3. after 1.5 s of setpoints: ARM and OFFBOARD (with their ACK latencies), the heartbeat in
   flight;
4. the setpoints stop: when STATUSTEXT "Failsafe activated" comes and the mode leaves
   OFFBOARD, then when AUTO.LAND begins.

Usage: MAVLINK20=1 python vehicle_pymavlink.py PORT [SYSID]
"""

import json
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

PORT = int(sys.argv[1])
SYSID = int(sys.argv[2]) if len(sys.argv) > 2 else 1
m = mavutil.mavlink_connection(
    f"udpin:127.0.0.1:{PORT}", source_system=245, source_component=190
)
L = mavutil.mavlink
T0 = time.monotonic()
log = []  # (t, type, msg)
streaming = {"on": False, "north": 0.0, "next": 0.0}
VEL_MASK = 0x05C7


def now():
    return time.monotonic() - T0


def send_setpoint():
    m.mav.set_position_target_local_ned_send(
        0, SYSID, 1, L.MAV_FRAME_LOCAL_NED, VEL_MASK,
        0, 0, 0, streaming["north"], 0, 0, 0, 0, 0, 0, 0,
    )


def pump(duration, until=None):
    """Receives for `duration` s (streaming setpoints at 20 Hz if on); returns the first
    message for which until(msg) is true, or None."""
    end = now() + duration
    while now() < end:
        if streaming["on"] and now() >= streaming["next"]:
            send_setpoint()
            streaming["next"] = now() + 0.05
        msg = m.recv_match(blocking=True, timeout=0.01)
        if msg is None or msg.get_srcSystem() != SYSID:
            continue
        t = now()
        log.append((t, msg.get_type(), msg))
        if until is not None and until(msg):
            return msg
    return None


def command(cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    t = now()
    m.mav.command_long_send(SYSID, 1, cmd, 0, *p)
    ack = pump(2.0, lambda x: x.get_type() == "COMMAND_ACK" and x.command == cmd)
    return {
        "command": cmd,
        "result": None if ack is None else ack.result,
        "latency_s": None if ack is None else now() - t,
    }


def count(kind, t_from, t_to):
    return sum(1 for (t, k, _) in log if k == kind and t_from <= t < t_to)


def heartbeat_fields(msg):
    return {
        "type": msg.type,
        "autopilot": msg.autopilot,
        "base_mode": msg.base_mode,
        "custom_mode": msg.custom_mode,
        "system_status": msg.system_status,
        "mavlink_version": msg.mavlink_version,
    }


out = {}
first = pump(10.0, lambda x: x.get_type() == "HEARTBEAT")
if first is None:
    print(json.dumps({"error": "no heartbeat within 10 s"}))
    sys.exit(1)
out["mavlink2"] = bool(first.get_msgbuf()[0] == 0xFD)
out["heartbeat_idle"] = heartbeat_fields(first)
t_a = now()
pump(3.0)
t_b = now()
hb_times = [t for (t, k, _) in log if k == "HEARTBEAT"]
out["heartbeat_intervals_s"] = [b - a for a, b in zip(hb_times, hb_times[1:])]
out["rates_hz"] = {
    k: count(k, t_a, t_b) / (t_b - t_a)
    for k in [
        "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY",
        "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE",
    ]
}
landed = [x for (_, k, x) in log if k == "EXTENDED_SYS_STATE"]
out["landed_state_idle"] = landed[-1].landed_state if landed else None

acks = {}
acks["offboard_without_setpoints"] = command(L.MAV_CMD_DO_SET_MODE, 1, 6)
acks["unsupported_do_set_servo"] = command(L.MAV_CMD_DO_SET_SERVO, 1, 1500)
acks["set_message_interval"] = command(L.MAV_CMD_SET_MESSAGE_INTERVAL, 331, 100000)
t_a = now()
pump(2.0)
out["odometry_hz_after_interval"] = count("ODOMETRY", t_a, now()) / (now() - t_a)
acks["request_autopilot_version"] = command(L.MAV_CMD_REQUEST_MESSAGE, 148)

streaming["on"] = True
streaming["next"] = now()
pump(0.5)
acks["offboard_after_0_5_s"] = command(L.MAV_CMD_DO_SET_MODE, 1, 6)
pump(1.2)
acks["arm"] = command(L.MAV_CMD_COMPONENT_ARM_DISARM, 1)
acks["offboard_after_1_7_s"] = command(L.MAV_CMD_DO_SET_MODE, 1, 6)
out["acks"] = acks

# Fly north at 1 m/s for 2 s, then look at the heartbeat in flight.
streaming["north"] = 1.0
t_a = len(log)
pump(2.2)
hbs = [x for (_, k, x) in log[t_a:] if k == "HEARTBEAT"]
out["heartbeat_flying"] = heartbeat_fields(hbs[-1]) if hbs else None
landed = [x for (_, k, x) in log[t_a:] if k == "EXTENDED_SYS_STATE"]
out["landed_state_flying"] = landed[-1].landed_state if landed else None

# Stop the setpoints: failsafe after 1.0 s, then AUTO.LAND.
streaming["on"] = False
t_stop = now()
fs = pump(3.0, lambda x: x.get_type() == "STATUSTEXT" and "Failsafe" in x.text)
out["failsafe_text_after_s"] = None if fs is None else now() - t_stop
out["failsafe_text"] = None if fs is None else fs.text
hb = pump(2.0, lambda x: x.get_type() == "HEARTBEAT" and x.custom_mode != 0x00060000)
out["mode_after_failsafe"] = None if hb is None else hb.custom_mode
out["mode_left_offboard_after_s"] = None if hb is None else now() - t_stop
land = pump(
    8.0, lambda x: x.get_type() == "HEARTBEAT" and x.custom_mode == 0x06040000
)
out["land_after_s"] = None if land is None else now() - t_stop
out["autopilot_version_received"] = any(k == "AUTOPILOT_VERSION" for (_, k, _) in log)
print(json.dumps(out))
