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
