"""An independent reader of Starling's recordings: the `mcap` package from PyPI.

Prints one JSON object: the `starling` metadata, every channel (topic, schema name,
schema encoding, message encoding, message count from the messages read and from the
summary's statistics), and per episode the drones' positions at its last recorded tick
from `/starling/input` and from the `/tf` transforms of that tick.
"""

import json
import sys

import cbor2
from mcap.reader import make_reader


def decode(channel, data):
    """A message by its channel's encoding (`json`, or `cbor` for the per-tick inputs)."""
    if channel.message_encoding == "cbor":
        return cbor2.loads(data)
    return json.loads(data)


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        meta = {}
        for m in reader.iter_metadata():
            if m.name == "starling":
                meta = dict(m.metadata)
        channels = {}
        for cid, ch in summary.channels.items():
            sc = summary.schemas.get(ch.schema_id)
            channels[ch.topic] = {
                "schema": sc.name if sc else None,
                "schema_encoding": sc.encoding if sc else None,
                "message_encoding": ch.message_encoding,
                "summary_count": summary.statistics.channel_message_counts.get(cid, 0),
                "count": 0,
                "metadata": dict(ch.metadata),
            }
        last_input = {}
        last_tf = {}
        current = None
        # File order: each tick's /starling/input, then its /tf; an episode's first
        # /tf (its start) comes before any of its inputs and is not a final pose.
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            channels[channel.topic]["count"] += 1
            if channel.topic == "/starling/episode":
                current = None
            elif channel.topic == "/starling/input":
                m = decode(channel, message.data)
                current = m["episode"]
                last_input[current] = [s["p"] if s else None for s in m["states"]]
            elif channel.topic == "/tf" and current is not None:
                m = json.loads(message.data)
                last_tf[current] = {
                    t["child_frame_id"]: [t["translation"][k] for k in "xyz"]
                    for t in m["transforms"]
                }
        print(json.dumps({
            "metadata": meta,
            "channels": channels,
            "final_positions": {str(k): v for k, v in last_input.items()},
            "final_tf": {str(k): v for k, v in last_tf.items()},
        }))


if __name__ == "__main__":
    main(sys.argv[1])
