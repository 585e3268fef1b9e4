#!/usr/bin/env python3
"""Subscribes to a running sim-server's state batches and views; decodes them with `struct`.

An independent peer for tests/tests/zenoh_interop.rs: it uses the eclipse-zenoh Python
package (1.x) and decodes StateBatchMsg payloads from the byte layout documented in
wire/src/codec/mod.rs (written from that documentation, not from the Rust code):

    header      "<2sBB"          magic b"ST", version 2, kind (1 = StateBatchMsg)
    batch       "<2sBBIQdiiI"    header, episode u32, tick u64, time_s f64,
                                 cell cx i32, cell cy i32, n u32      (36 bytes)
    n x drone   "<IB3d3d4d3dd"   id u32, flying u8, position_enu_m 3 f64,
                                 velocity_enu_m_s 3 f64, attitude_wxyz 4 f64,
                                 angular_velocity_flu_rad_s 3 f64,
                                 stamp_s f64 (UNIX time, s)            (117 bytes)
    view        "<2sBBIQdIiiI"   header (kind 8 = ViewMsg), episode u32, tick u64,
                                 time_s f64, id u32, cell cx i32, cy i32, n u32
                                 (40 bytes), n x drone (as above), then "<I" m and
                                 m x f64 rays_m

It connects as a peer to exactly one endpoint (multicast scouting and gossip off, listening
on nothing), waits until the sim-server's liveliness token is visible (so its own
subscription reaches the server), declares one subscriber on everything under the swarm's
prefix and keeps the state batches and the drones' views, prints `READY` on stderr, and
collects the batches and views of episode 0 for ticks 0 .. --ticks-1. One subscriber, not
one per key family: zenoh-python runs each subscriber's callback on its own thread, so two
subscribers' streams drift apart by any number of ticks on a loaded machine, while one
subscriber hears one link's samples in the order the server put them (a tick's batches,
then its views, then the next tick's). So it stops at the first batch of a later tick:
whatever of the earlier ticks is missing by then never came. It prints one JSON object on
stdout:

    {"encodings": [...], "batches": [{"key", "episode", "tick", "time_s", "cell",
      "states": [{"id", "flying", "position_enu_m", "velocity_enu_m_s",
                  "attitude_wxyz", "angular_velocity_flu_rad_s", "stamp_s"}]}],
     "views": [{"key", "episode", "tick", "time_s", "id", "cell", "states": [...],
                "rays_m": [...]}]}

Exit status 0 on success, 2 on a timeout, 3 on a payload that does not decode.
"""

import argparse
import json
import queue
import struct
import sys
import time

import zenoh

BATCH = struct.Struct("<2sBBIQdiiI")
VIEW = struct.Struct("<2sBBIQdIiiI")
DRONE = struct.Struct("<IB3d3d4d3dd")
COUNT = struct.Struct("<I")
MAGIC = b"ST"
VERSION = 2
KIND_STATE_BATCH = 1
KIND_VIEW = 8


class DecodeFailure(Exception):
    """A payload that does not follow the documented layout."""


def decode_batch(buf: bytes) -> dict:
    """Decodes one StateBatchMsg payload; raises DecodeFailure if it is malformed."""
    if len(buf) < BATCH.size:
        raise DecodeFailure(f"{len(buf)} bytes, shorter than the {BATCH.size}-byte batch header")
    magic, version, kind, episode, tick, time_s, cx, cy, n = BATCH.unpack_from(buf, 0)
    if magic != MAGIC or version != VERSION or kind != KIND_STATE_BATCH:
        raise DecodeFailure(f"header {magic!r} v{version} kind {kind}")
    if len(buf) != BATCH.size + n * DRONE.size:
        raise DecodeFailure(f"{len(buf)} bytes for {n} drones")
    return {
        "episode": episode,
        "tick": tick,
        "time_s": time_s,
        "cell": [cx, cy],
        "states": decode_drones(buf, BATCH.size, n),
    }


def decode_drones(buf: bytes, at: int, n: int) -> list:
    """Decodes n drones of 117 bytes each from offset `at` (the caller checked the length)."""
    states = []
    for i in range(n):
        d = DRONE.unpack_from(buf, at + i * DRONE.size)
        if d[1] not in (0, 1):
            raise DecodeFailure(f"flying byte {d[1]}")
        states.append(
            {
                "id": d[0],
                "flying": bool(d[1]),
                "position_enu_m": list(d[2:5]),
                "velocity_enu_m_s": list(d[5:8]),
                "attitude_wxyz": list(d[8:12]),
                "angular_velocity_flu_rad_s": list(d[12:15]),
                "stamp_s": d[15],
            }
        )
    return states


def decode_view(buf: bytes) -> dict:
    """Decodes one ViewMsg payload; raises DecodeFailure if it is malformed."""
    if len(buf) < VIEW.size:
        raise DecodeFailure(f"{len(buf)} bytes, shorter than the {VIEW.size}-byte view header")
    magic, version, kind, episode, tick, time_s, uav, cx, cy, n = VIEW.unpack_from(buf, 0)
    if magic != MAGIC or version != VERSION or kind != KIND_VIEW:
        raise DecodeFailure(f"header {magic!r} v{version} kind {kind}")
    rays_at = VIEW.size + n * DRONE.size
    if len(buf) < rays_at + COUNT.size:
        raise DecodeFailure(f"{len(buf)} bytes for {n} drones and a ray count")
    (m,) = COUNT.unpack_from(buf, rays_at)
    if len(buf) != rays_at + COUNT.size + 8 * m:
        raise DecodeFailure(f"{len(buf)} bytes for {n} drones and {m} rays")
    return {
        "episode": episode,
        "tick": tick,
        "time_s": time_s,
        "id": uav,
        "cell": [cx, cy],
        "states": decode_drones(buf, VIEW.size, n),
        "rays_m": list(struct.unpack_from(f"<{m}d", buf, rays_at + COUNT.size)),
    }


def config(endpoint: str) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return c


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", required=True, help="the sim-server's endpoint, tcp/127.0.0.1:PORT")
    ap.add_argument("--prefix", default="starling")
    ap.add_argument("--swarm", default="swarm")
    ap.add_argument("--ticks", type=int, default=20, help="collect ticks 0 .. TICKS-1")
    ap.add_argument("--timeout-s", type=float, default=60.0)
    a = ap.parse_args()
    deadline = time.monotonic() + a.timeout_s
    base = f"{a.prefix}/{a.swarm}"

    session = zenoh.open(config(a.connect))
    try:
        # The server's token is visible once the link is up and declarations flow.
        while True:
            replies = session.liveliness().get(f"{base}/alive/sim/*", timeout=1.0)
            if any(r.ok is not None for r in replies):
                break
            if time.monotonic() > deadline:
                print("decode_states: no sim-server liveliness token", file=sys.stderr)
                return 2
            time.sleep(0.05)

        inbox: "queue.Queue[tuple[str, str, bytes]]" = queue.Queue()

        def kind(key: str) -> "str | None":
            parts = key[len(base) + 1 :].split("/")
            if len(parts) == 4 and parts[0] == "cell" and parts[3] == "state":
                return "batch"
            if len(parts) == 3 and parts[0] == "uav" and parts[2] == "view":
                return "view"
            return None

        def on_sample(s: zenoh.Sample) -> None:
            key = str(s.key_expr)
            if kind(key) is not None:
                inbox.put((key, str(s.encoding), s.payload.to_bytes()))

        sub = session.declare_subscriber(f"{base}/**", on_sample)
        print("READY", file=sys.stderr, flush=True)

        encodings: set = set()
        batches = []
        views = []
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                print(
                    f"decode_states: timed out with {len(batches)} batches",
                    file=sys.stderr,
                )
                return 2
            try:
                key, enc, payload = inbox.get(timeout=left)
            except queue.Empty:
                continue
            is_view = kind(key) == "view"
            try:
                b = decode_view(payload) if is_view else decode_batch(payload)
            except DecodeFailure as e:
                print(f"decode_states: {key}: {e}", file=sys.stderr)
                return 3
            if b["episode"] != 0:
                continue
            if b["tick"] >= a.ticks:
                if is_view:
                    continue
                break
            b["key"] = key
            encodings.add(enc)
            (views if is_view else batches).append(b)
        sub.undeclare()
        json.dump(
            {"encodings": sorted(encodings), "batches": batches, "views": views}, sys.stdout
        )
        sys.stdout.write("\n")
        sys.stdout.flush()
        return 0
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
