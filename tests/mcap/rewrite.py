"""Rewrite a Trident run's MCAP file with the PyPI `mcap` library (an independent writer), for
the replay tests: every schema, channel, message, attachment and metadata record copied in
order, with one change.

    python rewrite.py IN.mcap OUT.mcap flip CYCLE WORD BIT
        flips bit BIT of 64-bit word WORD of the /trident/loop_input message of cycle CYCLE
        (its first word); prints {"flipped": true, "cycle": CYCLE} as JSON
    python rewrite.py IN.mcap OUT.mcap build COMMIT
        the replay record as if another build (git commit COMMIT) had written it
    python rewrite.py IN.mcap OUT.mcap strip
        leaves out the replay record (the `replay` metadata, the loop_state/sim_state/plant
        attachments and the /trident/loop_* channels): a run as recorded before replay

A torn input (cut by a crash) is copied up to its last whole record.
"""

import json
import struct
import sys

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

REPLAY_TOPICS = {"/trident/loop_input", "/trident/loop_output", "/trident/loop_payload"}
REPLAY_ATTACHMENTS = {"loop_state.cbor", "sim_state.cbor", "plant.toml"}


def main():
    src, dst, mode = sys.argv[1], sys.argv[2], sys.argv[3]
    strip = mode == "strip"
    other_build = sys.argv[4] if mode == "build" else None
    cycle = word = bit = None
    if mode == "flip":
        cycle, word, bit = (int(a) for a in sys.argv[4:7])
    flipped = False
    schemas, channels = {}, {}
    with open(src, "rb") as f, open(dst, "wb") as out:
        # Uncompressed chunks: the reader under test decompresses LZ4 only (and none).
        w = Writer(out, compression=CompressionType.NONE)
        w.start(profile="", library="rewrite.py")
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    if strip and record.topic in REPLAY_TOPICS:
                        continue
                    schema_id = 0
                    if record.schema_id:
                        s = schemas[record.schema_id]
                        schema_id = w.register_schema(s.name, s.encoding, s.data)
                    channels[record.id] = (
                        w.register_channel(
                            record.topic, record.message_encoding, schema_id, record.metadata
                        ),
                        record.topic,
                    )
                elif isinstance(record, Message):
                    if record.channel_id not in channels:
                        continue
                    new_id, topic = channels[record.channel_id]
                    data = bytes(record.data)
                    if (
                        topic == "/trident/loop_input"
                        and cycle is not None
                        and struct.unpack_from("<Q", data, 0)[0] == cycle
                    ):
                        value = struct.unpack_from("<Q", data, 8 * word)[0] ^ (1 << bit)
                        data = data[: 8 * word] + struct.pack("<Q", value) + data[8 * word + 8 :]
                        flipped = True
                    w.add_message(
                        new_id, record.log_time, data, record.publish_time, record.sequence
                    )
                elif isinstance(record, Attachment):
                    if strip and record.name in REPLAY_ATTACHMENTS:
                        continue
                    w.add_attachment(
                        record.create_time, record.log_time, record.name, record.media_type,
                        record.data,
                    )
                elif isinstance(record, Metadata):
                    if strip and record.name == "replay":
                        continue
                    metadata = dict(record.metadata)
                    if other_build and record.name == "replay":
                        metadata["build_commit"] = other_build
                    w.add_metadata(record.name, metadata)
        except (McapError, EOFError, struct.error):
            pass  # a torn file: what was whole is copied
        w.finish()
    print(json.dumps({"flipped": flipped, "cycle": cycle}))


if __name__ == "__main__":
    main()
