#!/usr/bin/env python3
"""A Foxglove WebSocket client for the live-view tests, written from the protocol's
specification (github.com/foxglove/ws-protocol, docs/spec.md) with the `websockets`
package; independent of the Rust code.

It connects to ws://127.0.0.1:PORT offering the subprotocol foxglove.websocket.v1
(retrying until --connect-timeout-s), reads serverInfo and advertise, subscribes to every
advertised channel (subscription id 100 + channel id) and then:

- --mode read: reads every message until the server closes the connection, decoding
  each binary Message Data frame (opcode 1, u32 subscription id, u64 log time in ns,
  little-endian, then the JSON payload), and writes a JSON summary to --out: the
  advertised channels, message counts per topic, the distinct (episode, tick) pairs
  seen on /starling/input, whether /world held obstacles, the last /tf pose of drone_0.
- --mode stall: never reads again (a viewer that froze); its socket's receive buffer
  is made small so the server's sends back up quickly. Runs until killed.
- --mode noproto: connects without the subprotocol and records the HTTP status the
  server refused it with.

Prints CONNECTED on stderr once subscribed.
"""

import argparse
import base64
import json
import socket
import struct
import sys
import time

from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from starling_mcap import Decoder, schema_record

SUBPROTOCOL = "foxglove.websocket.v1"


def open_ws(port, deadline, small_buffer, subprotocols):
    last = None
    while time.monotonic() < deadline:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if small_buffer:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        try:
            sock.connect(("127.0.0.1", port))
        except OSError as e:
            last = e
            sock.close()
            time.sleep(0.05)
            continue
        return connect(
            f"ws://127.0.0.1:{port}",
            sock=sock,
            subprotocols=subprotocols,
            max_queue=4 if small_buffer else 1024,
            max_size=None,
            open_timeout=10,
        )
    raise SystemExit(f"no server on 127.0.0.1:{port}: {last}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--mode", choices=["read", "stall", "noproto"], required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--connect-timeout-s", type=float, default=60.0)
    a = ap.parse_args()
    deadline = time.monotonic() + a.connect_timeout_s

    if a.mode == "noproto":
        while True:
            try:
                ws = open_ws(a.port, deadline, False, None)
            except InvalidStatus as e:
                with open(a.out, "w") as f:
                    json.dump({"refused": True, "status": e.response.status_code}, f)
                return
            ws.close()
            with open(a.out, "w") as f:
                json.dump({"refused": False}, f)
            return

    ws = open_ws(a.port, deadline, a.mode == "stall", [SUBPROTOCOL])
    assert ws.subprotocol == SUBPROTOCOL, ws.subprotocol
    info = json.loads(ws.recv(timeout=10))
    assert info["op"] == "serverInfo", info
    adv = json.loads(ws.recv(timeout=10))
    assert adv["op"] == "advertise", adv
    channels = {c["id"]: c for c in adv["channels"]}
    # Protobuf channels carry their FileDescriptorSet in base64 (the protocol's rule).
    schemas = {
        cid: schema_record(
            cid,
            c["schemaName"],
            c["schemaEncoding"],
            base64.b64decode(c["schema"]) if c["schemaEncoding"] == "protobuf"
            else c["schema"].encode(),
        )
        for cid, c in channels.items()
    }
    decode = Decoder()
    subs = [{"id": 100 + cid, "channelId": cid} for cid in channels]
    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    print("CONNECTED", file=sys.stderr, flush=True)

    if a.mode == "stall":
        while True:
            time.sleep(1.0)

    counts = {}
    ticks = set()
    world_obstacles = False
    last_tf = None
    bad = []
    times = {}
    while True:
        try:
            m = ws.recv()
        except ConnectionClosed:
            break
        if isinstance(m, str):
            d = json.loads(m)
            if d.get("op") == "status":
                bad.append(d["message"])
            continue
        op, sub, t_ns = struct.unpack_from("<BIQ", m, 0)
        if op != 1 or sub - 100 not in channels:
            bad.append(f"opcode {op}, subscription {sub}")
            continue
        cid = sub - 100
        topic = channels[cid]["topic"]
        payload = decode(schemas[cid], channels[cid]["encoding"], m[13:], cid)
        counts[topic] = counts.get(topic, 0) + 1
        if t_ns < times.get(topic, 0):
            bad.append(f"{topic}: time went back")
        times[topic] = t_ns
        if topic == "/starling/input":
            ticks.add((payload["episode"], payload["tick"]))
        elif topic == "/world":
            for e in payload.entities:
                if e.id == "obstacles" and (len(e.cylinders) or len(e.cubes)):
                    world_obstacles = True
        elif topic == "/tf":
            for tr in payload.transforms:
                if tr.child_frame_id == "drone_0":
                    last_tf = {k: getattr(tr.translation, k) for k in "xyz"}
    with open(a.out, "w") as f:
        json.dump(
            {
                "channels": sorted(
                    [c["topic"], c["schemaName"], c["encoding"]] for c in channels.values()
                ),
                "counts": counts,
                "ticks": sorted(ticks),
                "world_obstacles": world_obstacles,
                "last_tf_drone_0": last_tf,
                "bad": bad,
            },
            f,
        )


if __name__ == "__main__":
    main()
