"""Read a Trident run's MCAP file back with the `mcap` libraries (PyPI: mcap,
mcap-protobuf-support, foxglove-schemas-protobuf) and print what it holds as JSON.

    python read_mcap.py RUN.mcap [--csv samples.csv]

A complete file is read through its summary (SeekingReader); a file without one (cut by a
crash) is read record by record from the start (NonSeekingReader), up to the first record
that is not whole. Printed: whether the summary was there, per channel its encoding, schema
and message count (and the summary's own counts), the state channel's sequence numbers, the
event texts (decoded with the schema in the file, and again with the official
foxglove-schemas-protobuf class), the scene's entity ids, the metadata records and the
attachments' names. With --csv, every state message is compared with the CSV row of the same
cycle, field by field.
"""

import csv
import json
import math
import sys

import mcap
from mcap.reader import NonSeekingReader, SeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

STATE = "/trident/state"


def same(csv_text, value):
    """A CSV field and a JSON value hold the same number or text (NaN: "NaN" and null)."""
    if value is None:
        return csv_text == "NaN"
    if isinstance(value, str):
        return csv_text == value
    parsed = float(csv_text)
    if math.isnan(parsed):
        return False
    return parsed == float(value)


def main():
    args = sys.argv[1:]
    path = args[0]
    csv_path = args[args.index("--csv") + 1] if "--csv" in args else None
    out = {
        "mcap_version": getattr(mcap, "__version__", None),
        "summary": False,
        "channels": {},
        "state": {"first": None, "last": None, "count": 0, "gaps": 0},
        "states_by_topic": {},
        "events": [],
        "events_official": [],
        "scene_entities": [],
        "metadata": {},
        "attachments": [],
        "cut_short": None,
    }
    with open(path, "rb") as f:
        try:
            summary = SeekingReader(f).get_summary()
        except Exception as e:  # a file cut by a crash has no footer to find the summary by
            summary = None
            out["summary_error"] = type(e).__name__
        f.seek(0)
        if summary is not None:
            out["summary"] = True
            out["summary_message_count"] = summary.statistics.message_count
            out["summary_channel_counts"] = {
                summary.channels[cid].topic: n
                for cid, n in summary.statistics.channel_message_counts.items()
            }
            reader = SeekingReader(f, validate_crcs=True)
        else:
            reader = NonSeekingReader(f, validate_crcs=True)
        decoders = DecoderFactory()
        decoder_for = {}
        states = []
        # In file order (the order the recorder wrote, which is cycle order): in log-time
        # order a reader without the summary would hold every message until the file's end.
        messages = reader.iter_messages(log_time_order=False)
        try:
            for schema, channel, message in messages:
                c = out["channels"].setdefault(
                    channel.topic,
                    {
                        "encoding": channel.message_encoding,
                        "schema": schema.name if schema else None,
                        "schema_encoding": schema.encoding if schema else None,
                        "count": 0,
                    },
                )
                c["count"] += 1
                if channel.topic.endswith(STATE):
                    s = json.loads(message.data)
                    per = out["states_by_topic"].setdefault(
                        channel.topic, {"count": 0, "gaps": 0, "last_seq": None, "last_t": None, "max_abs_ex": 0.0}
                    )
                    if per["last_seq"] is not None and s["seq"] != per["last_seq"] + 1:
                        per["gaps"] += 1
                    per["count"] += 1
                    per["last_seq"], per["last_t"] = s["seq"], s["t"]
                    per["max_abs_ex"] = max(per["max_abs_ex"], abs(s["ex"] or 0.0))
                    if channel.topic != STATE:
                        continue
                    st = out["state"]
                    if st["last"] is not None and s["seq"] != st["last"] + 1:
                        st["gaps"] += 1
                    if st["first"] is None:
                        st["first"] = s["seq"]
                    st["last"] = s["seq"]
                    st["count"] += 1
                    if st.get("first_fault_seq") is None and s.get("fault") not in (None, "none"):
                        st["first_fault_seq"], st["first_fault_t"] = s["seq"], s["t"]
                        st["first_t"] = states[0]["t"] if states else s["t"]
                    states.append(s)
                elif channel.message_encoding == "protobuf":
                    decode = decoder_for.get(schema.id)
                    if decode is None:
                        decode = decoders.decoder_for("protobuf", schema)
                        decoder_for[schema.id] = decode
                    decoded = decode(message.data)
                    if schema.name == "foxglove.Log":
                        out["events"].append(decoded.message)
                        out["events_official"].append(Log.FromString(message.data).message)
                    elif schema.name == "foxglove.SceneUpdate":
                        for e in SceneUpdate.FromString(message.data).entities:
                            if e.id not in out["scene_entities"]:
                                out["scene_entities"].append(e.id)
        except Exception as e:  # the record a crash cut short
            out["cut_short"] = f"{type(e).__name__}: {e}"
    # The library's default way in: make_reader, messages in log-time order (which, without
    # a summary, holds every message until the file ends and yields nothing if it ends badly).
    with open(path, "rb") as f:
        default = {"count": 0, "error": None}
        try:
            for _ in make_reader(f).iter_messages():
                default["count"] += 1
        except Exception as e:
            default["error"] = type(e).__name__
        out["default_order"] = default
    # Metadata and attachments: through the summary's index, or scanned from the start.
    with open(path, "rb") as f:
        reader = SeekingReader(f) if summary is not None else NonSeekingReader(f)
        try:
            for m in reader.iter_metadata():
                out["metadata"][m.name] = dict(m.metadata)
        except Exception:
            pass
    with open(path, "rb") as f:
        reader = SeekingReader(f) if summary is not None else NonSeekingReader(f)
        try:
            for a in reader.iter_attachments():
                out["attachments"].append(
                    {"name": a.name, "media_type": a.media_type, "text": a.data.decode("utf-8", "replace")}
                )
        except Exception:
            pass
    if csv_path:
        with open(csv_path, newline="") as f:
            rows = list(csv.DictReader(f))
        by_seq = {int(r["seq"]): r for r in rows}
        mismatches = []
        for s in states:
            row = by_seq.get(s["seq"])
            if row is None:
                mismatches.append({"seq": s["seq"], "field": "(no CSV row)"})
                continue
            for field, value in s.items():
                if not same(row[field], value):
                    mismatches.append({"seq": s["seq"], "field": field, "csv": row[field], "mcap": value})
        out["csv"] = {"rows": len(rows), "compared": len(states), "mismatches": len(mismatches), "first_mismatches": mismatches[:5]}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
