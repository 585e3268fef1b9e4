#!/usr/bin/env python3
"""Reads a telemetry log (.tlog) with pymavlink's own reader (mavutil.mavlogfile) and prints
one JSON line per frame: its log time (`t`, Unix seconds), message type, source system and
component, sequence number, whether it was signed; BAD_DATA lines for anything pymavlink
could not parse (or, with --signing-key, whose signature does not verify).

Independent of the Rust code: pymavlink reads the 8-byte big-endian microsecond stamp and
the frame after it, as it does for MAVProxy's and QGroundControl's logs.
"""

import argparse
import json
import os
import sys

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("tlog")
    ap.add_argument("--signing-key", help="32-byte key file: verify every signature")
    a = ap.parse_args()
    log = mavutil.mavlink_connection(a.tlog, dialect="common", robust_parsing=True)
    assert isinstance(log, mavutil.mavlogfile), type(log)
    if a.signing_key:
        with open(a.signing_key, "rb") as f:
            key = f.read()
        log.setup_signing(key, sign_outgoing=False, allow_unsigned_callback=lambda *_: False)
    while True:
        m = log.recv_msg()
        if m is None:
            break
        kind = m.get_type()
        if kind == "BAD_DATA":
            print(json.dumps({"msg": "BAD_DATA", "reason": str(getattr(m, "reason", ""))}))
            continue
        print(
            json.dumps(
                {
                    "t": m._timestamp,
                    "msg": kind,
                    "src_sys": m.get_srcSystem(),
                    "src_comp": m.get_srcComponent(),
                    "seq": m.get_seq(),
                    "signed": bool(getattr(m, "_signed", False)),
                }
            )
        )
    sys.stdout.flush()


if __name__ == "__main__":
    main()
