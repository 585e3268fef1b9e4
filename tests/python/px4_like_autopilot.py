#!/usr/bin/env python3
"""A PX4-like autopilot on 127.0.0.1 for the bridge-mavlink tests (pymavlink, MAVLink 2).

Independent of the Rust code: written from PX4's documented and observed behaviour
(ECOSYSTEM.md) and the MAVLink common dialect as pymavlink ships it.

- Sends from its own UDP socket to the bridge's udpin port (like PX4 SITL, which sends its
  offboard link from 14580+i to 14540+i): HEARTBEAT at 1 Hz (type 2 quadrotor, autopilot 12
  PX4, PX4 custom_mode main << 16 | sub << 24, base_mode with the armed flag), LOCAL_POSITION_NED
  and ATTITUDE_QUATERNION at 50 Hz, EXTENDED_SYS_STATE at 5 Hz. Starts disarmed in AUTO.LOITER.
- Answers COMMAND_LONG with COMMAND_ACK like PX4: ARM accepted (the first --reject-arms are
  TEMPORARILY_REJECTED); DO_SET_MODE(1, 6) (OFFBOARD) accepted only after > 1 s of
  SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET at > 2 Hz, else TEMPORARILY_REJECTED;
  NAV_LAND accepted (AUTO.LAND: descends at 1 m/s and disarms on the ground);
  SET_MESSAGE_INTERVAL accepted; anything else UNSUPPORTED.
- In OFFBOARD and armed it flies velocity setpoints (position += v dt, NED), and position
  setpoints (velocity ignored, position used) as v = (p_sp − p) · 1 s⁻¹, at most 1 m/s.
- Records every frame it receives as one JSON line (flushed) in --out: time (`t`, Unix
  seconds), message type (`msg`), source system/component, whether it was signed, the fields; for a
  COMMAND_LONG also the result it answered. Frames failing signature checks are recorded as
  {"msg": "BAD_SIGNATURE"}.
- --silent-at S --silent-for D: sends nothing from S to S + D seconds (link loss).
- --sent-out FILE: also records every frame it sends, in order, as one JSON line
  (`msg`, `seq`), to check the bridge's telemetry log against.
- Prints READY on stderr once its socket is open.
"""

import argparse
import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

OFFBOARD = 6 << 16
LOITER = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True, help="the bridge's udpin port")
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--out", required=True)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--reject-arms", type=int, default=0)
    ap.add_argument("--signing-key", help="32-byte key file")
    ap.add_argument("--start-ned", default="0,0,0", help="start position x,y,z (NED, m)")
    ap.add_argument("--yaw-deg", type=float, default=0.0, help="yaw (NED, clockwise from north)")
    ap.add_argument("--silent-at", type=float, default=-1.0)
    ap.add_argument("--silent-for", type=float, default=0.0)
    ap.add_argument("--sent-out", help="record every frame sent here (JSON lines)")
    a = ap.parse_args()

    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{a.port}", source_system=a.sysid, source_component=1, dialect="common"
    )
    if a.signing_key:
        with open(a.signing_key, "rb") as f:
            key = f.read()
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None, link_id=7)
    out = open(a.out, "w", buffering=1)
    if a.sent_out:
        sent = open(a.sent_out, "w", buffering=1)
        conn.mav.set_send_callback(
            lambda m: sent.write(json.dumps({"msg": m.get_type(), "seq": m.get_seq()}) + "\n")
        )
    print("READY", file=sys.stderr, flush=True)

    pos = [float(x) for x in a.start_ned.split(",")]
    vel = [0.0, 0.0, 0.0]
    armed = False
    mode = LOITER
    rejects_left = a.reject_arms
    sp_times = []  # arrival times of setpoints (for the OFFBOARD rule)
    last_velocity = [0.0, 0.0, 0.0]
    t0 = time.monotonic()
    boot = t0
    next_hb = t0
    next_state = t0
    next_ess = t0
    last_step = t0
    half = math.radians(a.yaw_deg) / 2.0
    q = [math.cos(half), 0.0, 0.0, math.sin(half)]

    def ms():
        return int((time.monotonic() - boot) * 1000) & 0xFFFFFFFF

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None  # NaN parameters (NAV_LAND) are not JSON
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    def record(d):
        d = {k: clean(v) for k, v in d.items()}
        d["t"] = time.time()
        out.write(json.dumps(d) + "\n")

    def streaming_ok(now):
        # PX4: setpoints at > 2 Hz for > 1 s: no gap over 0.5 s in the last second, the
        # continuous run started more than 1 s ago, the last one within 0.5 s.
        if not sp_times or now - sp_times[-1] > 0.5:
            return False
        start = sp_times[-1]
        for t in reversed(sp_times[:-1]):
            if start - t > 0.5:
                break
            start = t
        return sp_times[-1] - start > 1.0

    def ack(cmd, result):
        conn.mav.command_ack_send(cmd, result, 0, 0, src_sys, src_comp)

    while time.monotonic() - t0 < a.duration_s:
        now = time.monotonic()
        el = now - t0
        silent = a.silent_at >= 0 and a.silent_at <= el < a.silent_at + a.silent_for
        # Physics.
        dt = now - last_step
        last_step = now
        if armed and mode == OFFBOARD:
            vel = list(last_velocity)
        elif armed and mode == LAND:
            vel = [0.0, 0.0, 1.0]
        else:
            vel = [0.0, 0.0, 0.0]
        for i in range(3):
            pos[i] += vel[i] * dt
        if armed and mode == LAND and pos[2] >= 0.0:
            pos[2] = 0.0
            armed = False
            mode = LOITER
            record({"msg": "LANDED_DISARMED"})
        if not silent:
            if now >= next_hb:
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                if mode != OFFBOARD:
                    base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                if armed:
                    base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                conn.mav.heartbeat_send(2, 12, base, mode, 4)
                next_hb += 1.0
            if now >= next_state:
                conn.mav.attitude_quaternion_send(ms(), q[0], q[1], q[2], q[3], 0.1, 0.2, 0.3)
                conn.mav.local_position_ned_send(ms(), pos[0], pos[1], pos[2], vel[0], vel[1], vel[2])
                next_state += 0.02
            if now >= next_ess:
                landed = mavlink.MAV_LANDED_STATE_IN_AIR if armed and pos[2] < -0.2 else mavlink.MAV_LANDED_STATE_ON_GROUND
                conn.mav.extended_sys_state_send(0, landed)
                next_ess += 0.2
        # Receive everything pending.
        while True:
            try:
                m = conn.recv_match(blocking=False)
            except Exception as e:  # pymavlink raises on a bad signature
                record({"msg": "BAD_SIGNATURE", "error": str(e)})
                continue
            if m is None:
                break
            kind = m.get_type()
            if kind == "BAD_DATA":
                if "signature" in str(getattr(m, "reason", "")).lower():
                    record({"msg": "BAD_SIGNATURE"})
                continue
            src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
            d = m.to_dict()
            d["msg"] = kind
            d["src_sys"], d["src_comp"] = src_sys, src_comp
            d["seq"] = m.get_seq()
            d["signed"] = bool(getattr(m, "_signed", False))
            if silent:
                d["during_silence"] = True
            if kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"):
                sp_times.append(now)
                if len(sp_times) > 500:
                    del sp_times[:250]
                if kind == "SET_POSITION_TARGET_LOCAL_NED" and (m.type_mask & 0x38) == 0:
                    last_velocity = [m.vx, m.vy, m.vz]
                elif kind == "SET_POSITION_TARGET_LOCAL_NED" and (m.type_mask & 0x07) == 0:
                    err = [m.x - pos[0], m.y - pos[1], m.z - pos[2]]
                    n = max(1.0, sum(c * c for c in err) ** 0.5)
                    last_velocity = [c / n for c in err]
            if kind == "COMMAND_LONG":
                c = m.command
                if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    if m.param1 == 1.0 and rejects_left > 0:
                        rejects_left -= 1
                        result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                    else:
                        armed = m.param1 == 1.0
                        result = mavlink.MAV_RESULT_ACCEPTED
                elif c == mavlink.MAV_CMD_DO_SET_MODE:
                    want = (int(m.param2) << 16) | (int(m.param3) << 24)
                    if int(m.param1) & 1 and want == OFFBOARD and not streaming_ok(now):
                        result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                    else:
                        mode = want
                        result = mavlink.MAV_RESULT_ACCEPTED
                elif c == mavlink.MAV_CMD_NAV_LAND:
                    mode = LAND
                    result = mavlink.MAV_RESULT_ACCEPTED
                elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                    result = mavlink.MAV_RESULT_ACCEPTED
                else:
                    result = mavlink.MAV_RESULT_UNSUPPORTED
                d["answered"] = result
                if not silent:
                    ack(c, result)
            record(d)
        time.sleep(0.002)
    out.close()


if __name__ == "__main__":
    main()
