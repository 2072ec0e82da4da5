"""Read an .rrd file back with rerun's own Python SDK and summarize it as JSON.

Usage: python3 read_rrd.py FILE.rrd

Prints {"rerun_version": ..., "recordings": [{"name", "application_id", "entities": {PATH:
{"rows", "static_rows", "cycles": {"count", "unique", "min", "max"}}}, "texts": [...]}]}.
Only rerun's reader is used (rerun-sdk from PyPI, the same version as the Rust SDK), so what it
reports is what the viewer would load, independently of the code that wrote the file.
"""

import json
import sys

import rerun
from rerun.experimental import RrdReader


def cycle_values(batch):
    for i, field in enumerate(batch.schema):
        if field.name == "cycle":
            return [v for v in batch.column(i).to_pylist() if v is not None]
    return []


def text_values(batch):
    out = []
    for i, field in enumerate(batch.schema):
        if field.name.endswith("TextLog:text"):
            for v in batch.column(i).to_pylist():
                if isinstance(v, list):
                    out.extend(str(x) for x in v)
                elif v is not None:
                    out.append(str(v))
    return out


def recording_name(batch):
    for i, field in enumerate(batch.schema):
        if field.name.endswith("RecordingInfo:name"):
            for v in batch.column(i).to_pylist():
                if v:
                    return v[0] if isinstance(v, list) else v
    return None


def summarize(reader, store):
    entities = {}
    texts = []
    name = None
    for chunk in reader.stream(store=store):
        path = str(chunk.entity_path)
        if path.startswith("/__properties"):
            name = name or recording_name(chunk.to_record_batch())
            continue
        e = entities.setdefault(path, {"rows": 0, "static_rows": 0, "cycle_list": []})
        if chunk.is_static:
            e["static_rows"] += chunk.num_rows
            continue
        e["rows"] += chunk.num_rows
        batch = chunk.to_record_batch()
        e["cycle_list"].extend(cycle_values(batch))
        if path == "/events" or path == "events":
            texts.extend(text_values(batch))
    for e in entities.values():
        cycles = e.pop("cycle_list")
        e["cycles"] = {
            "count": len(cycles),
            "unique": len(set(cycles)),
            "min": min(cycles) if cycles else None,
            "max": max(cycles) if cycles else None,
        }
    return name, entities, texts


def main():
    path = sys.argv[1]
    reader = RrdReader(path)
    recordings = []
    for store in reader.recordings():
        name, entities, texts = summarize(reader, store)
        recordings.append(
            {
                "name": name,
                "application_id": store.application_id,
                "entities": {k.lstrip("/"): v for k, v in entities.items()},
                "texts": texts,
            }
        )
    print(json.dumps({"rerun_version": rerun.__version__, "recordings": recordings}))


if __name__ == "__main__":
    main()
