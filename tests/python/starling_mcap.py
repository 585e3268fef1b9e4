"""Decoding of Starling's recorded messages by their channel's encoding, with readers
independent of the Rust code: `json`, `cbor2`, and protobuf through the schema record's
FileDescriptorSet (mcap-protobuf-support builds the message classes with Google's
`protobuf` package). Shared by the recording readers and the live-view client.
"""

import json

import cbor2
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory


class Decoder:
    """Decodes a message of a channel: JSON to dicts, CBOR to dicts, protobuf to
    message objects (fields as attributes)."""

    def __init__(self):
        self._pb = DecoderFactory()
        self._fns = {}

    def __call__(self, schema, encoding, data, key):
        if encoding == "json":
            return json.loads(data)
        if encoding == "cbor":
            return cbor2.loads(data)
        if encoding == "protobuf":
            f = self._fns.get(key)
            if f is None:
                f = self._pb.decoder_for(encoding, schema)
                if f is None:
                    raise ValueError(f"{key}: a protobuf channel without a protobuf schema")
                self._fns[key] = f
            return f(data)
        raise ValueError(f"{key}: unknown message encoding {encoding!r}")

    def message(self, schema, channel, data):
        """A message read from an MCAP file."""
        return self(schema, channel.message_encoding, data, channel.id)


def schema_record(channel_id, name, encoding, data):
    """An MCAP schema record for a channel advertised over the WebSocket protocol."""
    return Schema(id=channel_id, name=name, encoding=encoding, data=data)


def describe(reader):
    """A file's `starling` metadata and its channels by topic: schema name and encoding,
    message encoding, channel metadata, the summary's message count, and `count` (0, for
    the caller to count the messages it reads)."""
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
    return meta, channels
