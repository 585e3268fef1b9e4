#!/usr/bin/env python3
"""Reads a vehicle's recording (bridge-mavlink --record FILE.mcap) with the `mcap` package
and prints one JSON object: the `starling` metadata, each channel (topic -> schema name,
schema encoding, message encoding, count from the summary, count read), every
/starling/vehicle/state and /starling/vehicle/setpoint message as decoded, the
/bridge/log messages (level, message) and the last /tf transform.

Independent of the Rust code: the mcap package's reader, json, and Google's protobuf
for Foxglove's channels (through the file's own FileDescriptorSet).
"""

import json
import sys

from mcap.reader import make_reader

from starling_mcap import Decoder, describe


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta, channels = describe(reader)
        decode = Decoder()
        states, setpoints, logs, last_tf = [], [], [], None
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            channels[channel.topic]["count"] += 1
            m = decode.message(schema, channel, message.data)
            if channel.topic == "/starling/vehicle/state":
                states.append(m)
            elif channel.topic == "/starling/vehicle/setpoint":
                setpoints.append(m)
            elif channel.topic == "/bridge/log":
                logs.append({"level": m.level, "message": m.message, "name": m.name})
            elif channel.topic == "/tf":
                t = m.transforms[-1]
                last_tf = {
                    "parent_frame_id": t.parent_frame_id,
                    "child_frame_id": t.child_frame_id,
                    "translation": {k: getattr(t.translation, k) for k in "xyz"},
                    "rotation": {k: getattr(t.rotation, k) for k in "xyzw"},
                }
        print(json.dumps({
            "metadata": meta,
            "channels": channels,
            "states": states,
            "setpoints": setpoints,
            "logs": logs,
            "last_tf": last_tf,
        }))


if __name__ == "__main__":
    main(sys.argv[1])
