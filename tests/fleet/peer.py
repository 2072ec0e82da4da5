"""An independent Zenoh peer for the fleet tests: the PyPI package eclipse-zenoh (the same
major version as the crate Trident links), never Trident's own code.

It opens a session (a router listening on --listen, or a client of --connect), subscribes to
trident/** and to the robots' liveliness, and answers one JSON line per command read from
standard input:

  alive ROBOT SECONDS         wait until ROBOT's liveliness token is there
  gone ROBOT SECONDS          wait until it is gone; says how long that took
  query KEY                   a get on KEY (target all); the replies' JSON payloads
  command KEY TOKEN           a get on KEY with {"token": TOKEN} (target all)
  summary ROBOT               what arrived from ROBOT: cycles (count, seq gaps), status
                              (count, rate), events, latency of cycles
  quit

Multicast scouting is off: only loopback traffic is allowed in the tests.
"""

import argparse
import importlib.metadata
import json
import struct
import sys
import threading
import time

import zenoh

HEADER = struct.Struct("<4sHHIIQQ")


class Robot:
    def __init__(self):
        self.seqs = []
        self.rows = 0
        self.lost_before = 0
        self.bad_batches = 0
        self.batches = 0
        self.latency_ms = []
        self.status = []
        self.events = []
        self.alive_at = None
        self.gone_at = None
        self.last_row = None


robots = {}
lock = threading.Lock()


def robot(name):
    r = robots.get(name)
    if r is None:
        r = robots[name] = Robot()
    return r


def name_of(key):
    parts = str(key).split("/")
    return parts[1] if len(parts) > 1 and parts[0] == "trident" else None


def on_sample(sample):
    key = str(sample.key_expr)
    name = name_of(key)
    if name is None:
        return
    payload = sample.payload.to_bytes()
    now_ns = time.time_ns()
    with lock:
        r = robot(name)
        if key.endswith("/cycles"):
            r.batches += 1
            if len(payload) < HEADER.size:
                r.bad_batches += 1
                return
            magic, version, columns, rows, lost, anchor, _published = HEADER.unpack_from(payload)
            if magic != b"TRCY" or version != 1 or len(payload) != HEADER.size + rows * columns * 8:
                r.bad_batches += 1
                return
            r.lost_before += lost
            values = struct.unpack_from("<%dd" % (rows * columns), payload, HEADER.size)
            for k in range(rows):
                row = values[k * columns:(k + 1) * columns]
                r.seqs.append(int(row[0]))
                r.last_row = row
                if anchor:
                    r.latency_ms.append((now_ns - (anchor + row[1] * 1e9)) / 1e6)
            r.rows += rows
        elif key.endswith("/status"):
            r.status.append((time.monotonic(), json.loads(payload)))
        elif key.endswith("/events"):
            r.events.append(json.loads(payload))


def on_liveliness(sample):
    name = name_of(sample.key_expr)
    if name is None:
        return
    with lock:
        r = robot(name)
        if sample.kind == zenoh.SampleKind.PUT:
            r.alive_at, r.gone_at = time.monotonic(), None
        else:
            r.gone_at = time.monotonic()


def wait_for(pred, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        with lock:
            if pred():
                return True
        time.sleep(0.01)
    return False


def get(session, key, payload=None):
    kwargs = {"target": zenoh.QueryTarget.ALL, "timeout": 3.0}
    if payload is not None:
        kwargs["payload"] = payload
    replies = []
    for reply in session.get(key, **kwargs):
        if reply.ok is not None:
            replies.append({"key": str(reply.ok.key_expr), "body": json.loads(reply.ok.payload.to_bytes())})
        else:
            replies.append({"error": reply.err.payload.to_string()})
    return replies


def percentile(values, q):
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def summary(name):
    with lock:
        r = robot(name)
        seqs = list(r.seqs)
        gaps = sum(1 for a, b in zip(seqs, seqs[1:]) if b != a + 1)
        missing = sum(b - a - 1 for a, b in zip(seqs, seqs[1:]) if b > a + 1)
        times = [t for t, _ in r.status]
        rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 else None
        # The robot's own clock between statuses: a stall of this machine shifts a few
        # intervals, not the median.
        control = [st["t"] for _, st in r.status]
        steps = sorted(b - a for a, b in zip(control, control[1:]))
        dt_median = steps[len(steps) // 2] if steps else None
        return {
            "cycles": r.rows,
            "first_seq": seqs[0] if seqs else None,
            "last_seq": seqs[-1] if seqs else None,
            "gaps": gaps,
            "missing": missing,
            "lost_before": r.lost_before,
            "bad_batches": r.bad_batches,
            "batches": r.batches,
            "latency_ms": {"p50": percentile(r.latency_ms, 0.5), "p99": percentile(r.latency_ms, 0.99)},
            "status_count": len(r.status),
            "status_hz": rate,
            "status_dt_median_s": dt_median,
            "last_status": r.status[-1][1] if r.status else None,
            "events": r.events,
            "alive": r.alive_at is not None and r.gone_at is None,
        }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--connect", action="append", default=[])
    args = ap.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router" if args.listen else "client"))
    conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    subs = [
        session.declare_subscriber("trident/**", on_sample),
        session.liveliness().declare_subscriber("trident/*", on_liveliness, history=True),
    ]
    out = sys.stdout
    out.write(json.dumps({"ready": True, "zenoh": importlib.metadata.version("eclipse-zenoh")}) + "\n")
    out.flush()
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        cmd, rest = words[0], words[1:]
        if cmd == "alive":
            ok = wait_for(lambda: robot(rest[0]).alive_at is not None and robot(rest[0]).gone_at is None, float(rest[1]))
            answer = {"alive": ok}
        elif cmd == "gone":
            start = time.monotonic()
            ok = wait_for(lambda: robot(rest[0]).gone_at is not None, float(rest[1]))
            answer = {"gone": ok, "after_s": time.monotonic() - start}
        elif cmd == "query":
            answer = {"replies": get(session, rest[0])}
        elif cmd == "command":
            answer = {"replies": get(session, rest[0], json.dumps({"token": rest[1]}))}
        elif cmd == "summary":
            answer = summary(rest[0])
        elif cmd == "quit":
            break
        else:
            answer = {"error": "unknown command " + cmd}
        out.write(json.dumps(answer) + "\n")
        out.flush()
    del subs
    session.close()


if __name__ == "__main__":
    main()
