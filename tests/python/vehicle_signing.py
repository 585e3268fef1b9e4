"""MAVLink 2 signing against a sim-server vehicle started with --mavlink-signing-key.

Listens on udpin:127.0.0.1:PORT. First without a key: an unsigned ARM must get no ACK
(the vehicle drops unsigned frames). Then with the key (pymavlink's own signing code):
a heartbeat that pymavlink verifies as signed, and a signed ARM that is ACKed (result 0).
Prints one JSON object.

Usage: MAVLINK20=1 python vehicle_signing.py PORT KEYFILE
"""

import json
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

PORT = int(sys.argv[1])
KEY = open(sys.argv[2], "rb").read()
m = mavutil.mavlink_connection(
    f"udpin:127.0.0.1:{PORT}", source_system=245, source_component=190
)
L = mavutil.mavlink
out = {}


def wait(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is not None and msg.get_srcSystem() == 1 and pred(msg):
            return msg
    return None


hb = wait(lambda x: x.get_type() == "HEARTBEAT", 10.0)
out["heartbeat_unverified"] = hb is not None
# MAVLink 2 incompat_flags (byte 2) bit 0: MAVLINK_IFLAG_SIGNED.
out["heartbeat_signed_flag"] = bool(hb is not None and hb.get_msgbuf()[2] & 1)
m.mav.command_long_send(1, 1, L.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
ack = wait(lambda x: x.get_type() == "COMMAND_ACK", 1.5)
out["unsigned_arm_acked"] = ack is not None

m.setup_signing(KEY, sign_outgoing=True)
hb = wait(lambda x: x.get_type() == "HEARTBEAT", 3.0)
out["heartbeat_verified"] = bool(hb is not None and hb.get_signed())
m.mav.command_long_send(1, 1, L.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
ack = wait(
    lambda x: x.get_type() == "COMMAND_ACK"
    and x.command == L.MAV_CMD_COMPONENT_ARM_DISARM,
    1.5,
)
out["signed_arm_result"] = None if ack is None else ack.result
print(json.dumps(out))
