"""Flies a sim-server MAVLink vehicle with MAVSDK-Python 4.x (the native binding), as one
would fly a PX4 SITL instance: connect on udpin://127.0.0.1:PORT, wait for the autopilot,
arm, set an initial velocity setpoint, start offboard, fly north for SECONDS, hold, and
print one JSON object with what MAVSDK reported (autopilot type, position/velocity NED,
flight mode, armed, in-air).

Usage: python mavsdk_offboard.py PORT [NORTH_M_S] [SECONDS]
"""

import asyncio
import json
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

PORT = int(sys.argv[1])
NORTH = float(sys.argv[2]) if len(sys.argv) > 2 else 2.0
SECONDS = float(sys.argv[3]) if len(sys.argv) > 3 else 4.0


def pv(p):
    return {
        "north_m": p.position.north_m,
        "east_m": p.position.east_m,
        "down_m": p.position.down_m,
        "vn_m_s": p.velocity.north_m_s,
        "ve_m_s": p.velocity.east_m_s,
        "vd_m_s": p.velocity.down_m_s,
    }


async def main():
    out = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{PORT}")
        system = await mavsdk.first_autopilot(timeout_s=15.0)
        if system is None:
            print(json.dumps({"error": "no autopilot within 15 s"}))
            return 1
        out["system_id"] = await system.get_system_id()
        out["autopilot"] = (await system.autopilot_type()).name
        action = ActionAsync(system)
        offboard = OffboardAsync(system)
        telemetry = TelemetryAsync(system)
        # Telemetry needs a moment after discovery.
        await asyncio.sleep(1.0)
        out["flight_mode_idle"] = (await telemetry.flight_mode()).name
        out["start"] = pv(await telemetry.position_velocity_ned())
        await action.arm()
        out["armed_after_arm"] = bool(await telemetry.armed())
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        # PX4 wants > 1 s of setpoints (MAVSDK streams them at 20 Hz) before OFFBOARD.
        await asyncio.sleep(1.5)
        await offboard.start()
        out["offboard_active"] = bool(await offboard.is_active())
        await asyncio.sleep(0.3)
        out["flight_mode_offboard"] = (await telemetry.flight_mode()).name
        out["in_air"] = bool(await telemetry.in_air())
        t0 = time.monotonic()
        out["before_north"] = pv(await telemetry.position_velocity_ned())
        await offboard.set_velocity_ned(VelocityNedYaw(NORTH, 0.0, 0.0, 0.0))
        samples = []
        while time.monotonic() - t0 < SECONDS:
            await asyncio.sleep(0.25)
            s = pv(await telemetry.position_velocity_ned())
            s["t_s"] = time.monotonic() - t0
            samples.append(s)
        out["commanded_s"] = time.monotonic() - t0
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        out["after_north"] = pv(await telemetry.position_velocity_ned())
        out["samples"] = samples
        out["flight_mode_end"] = (await telemetry.flight_mode()).name
        out["armed_end"] = bool(await telemetry.armed())
        out["in_air_end"] = bool(await telemetry.in_air())
        await offboard.stop()
    print(json.dumps(out))
    return 0


sys.exit(asyncio.run(main()))
