"""An independent reader of Starling's recordings: the `mcap` package from PyPI.

Prints one JSON object: the `starling` metadata, every channel (topic, schema name,
schema encoding, message encoding, message count from the messages read and from the
summary's statistics), the chunks' compressions (from the summary's chunk indexes; ""
for none), what the per-tick inputs held (`actions` or `states`, and how
many per tick), per episode the drones' positions at its last recorded tick from
the `/tf` transforms (each drone's last transform: one that no longer flies leaves `/tf`
after its final pose) (protobuf, decoded through the file's own FileDescriptorSet), and
per episode the drones' bodies (`/drones`): how many times they were sent, and each
drone's status in the last one (the entity's `status` metadata), with the frame its
sphere is in, whether it is locked to it, and the sphere's position in that frame.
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
        inputs = {"actions": 0, "states": 0, "per_tick": [], "messages": 0}
        last_tf = {}
        bodies = {}
        current = None
        started = None
        # Log-time order, through the file's index (episodes flown in parallel
        # interleave in the file; each has its own range of log times): an episode's
        # start, then each scene's inputs, then its /tf; an episode's first /tf (its
        # start) comes before any of its inputs and is not a final pose.
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            channels[channel.topic]["count"] += 1
            if channel.topic == "/starling/episode":
                current = None
                started = json.loads(message.data)["episode"]
            elif channel.topic == "/drones":
                m = decode.message(schema, channel, message.data)
                b = bodies.setdefault(str(started), {"sent": 0})
                b["sent"] += 1
                b["last"] = {
                    e.id: {
                        "status": {kv.key: kv.value for kv in e.metadata}.get("status"),
                        "frame": e.frame_id,
                        "frame_locked": e.frame_locked,
                        "spheres": len(e.spheres),
                        "at": [
                            [s.pose.position.x, s.pose.position.y, s.pose.position.z]
                            for s in e.spheres
                        ],
                    }
                    for e in m.entities
                }
            elif channel.topic == "/starling/input":
                # The ticks since the previous message, in order.
                batch = decode.message(schema, channel, message.data)
                inputs["messages"] += 1
                for m in batch:
                    current = m["episode"]
                    kind = "actions" if "actions" in m else "states"
                    inputs[kind] += 1
                    n = len(m[kind])
                    if n not in inputs["per_tick"]:
                        inputs["per_tick"].append(n)
            elif channel.topic == "/tf" and current is not None:
                m = decode.message(schema, channel, message.data)
                # A transform holds until the next one of its frame (a drone that no
                # longer flies leaves /tf after its final pose).
                last_tf.setdefault(current, {}).update({
                    t.child_frame_id: [t.translation.x, t.translation.y, t.translation.z]
                    for t in m.transforms
                })
        summary = reader.get_summary()
        compressions = sorted({c.compression for c in summary.chunk_indexes})
        print(json.dumps({
            "metadata": meta,
            "compressions": compressions,
            "channels": channels,
            "inputs": inputs,
            "final_tf": {str(k): v for k, v in last_tf.items()},
            "bodies": bodies,
        }))


if __name__ == "__main__":
    main(sys.argv[1])
