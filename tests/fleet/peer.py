"""An independent Zenoh peer for the fleet tests: the PyPI package eclipse-zenoh (the same
major version as the crate Trident links), never Trident's own code.

It opens a session (a router listening on --listen, or a client of --connect), subscribes to
trident/** and to the robots' liveliness, and answers one JSON line per command read from
standard input. With --key-file (the fleet's key) it signs its requests and opens what the
robots seal, with its own implementation of the fleet's scheme (hmac and hashlib from the
standard library, ChaCha20-Poly1305 from PyPI's `cryptography`); without one it is an
outsider, and the attack commands show what an outsider can do:

  alive ROBOT SECONDS         wait until ROBOT's liveliness token is there
  gone ROBOT SECONDS          wait until it is gone; says how long that took
  query KEY                   a signed get on KEY (target all); the replies, opened
  command KEY                 a signed get on KEY (a command); the replies
  summary ROBOT               what arrived from ROBOT: cycles (count, seq gaps), status
                              (count, rate), events, latency of cycles, what did not open
  spy                         answer every query on trident/** (as the fleet's routers pass
                              them on) with a forged success, and keep each one
  captured                    the queries kept: key and payload
  replay N                    send captured query N again, as it was; the replies
  flood KEY COUNT             COUNT forged requests on KEY as fast as they go, not waiting
  fake ROBOT                  declare ROBOT's liveliness token (a robot that is not there)
  quit

Multicast scouting is off: only loopback traffic is allowed in the tests.
"""

import argparse
import hashlib
import hmac
import importlib.metadata
import json
import os
import struct
import sys
import threading
import time

import zenoh
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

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
        self.unopened = 0


robots = {}
lock = threading.Lock()
KEYS = None  # (mac key, seal key) with --key-file
captured = []
tokens = []


def derive(secret):
    """The fleet's two keys from its secret: HMAC-SHA256(HMAC-SHA256(secret, label))."""
    secret = secret.strip()
    sub = lambda label: hmac.new(secret, label, hashlib.sha256).digest()
    return sub(b"trident fleet mac v1"), sub(b"trident fleet seal v1")


def sign(parts):
    return hmac.new(KEYS[0], "\n".join(parts).encode(), hashlib.sha256).hexdigest()


def signed_request(key):
    """A request for KEY (trident/<robot>/<command>) signed with the fleet's key."""
    robot_name, command = key.split("/", 2)[1], key.split("/", 2)[2]
    unix_ms, nonce = int(time.time() * 1000), os.urandom(16).hex()
    mac = sign(["trident-request-v1", robot_name, command, str(unix_ms), nonce]) if KEYS else "00" * 32
    return {"robot": robot_name, "command": command, "unix_ms": unix_ms, "nonce": nonce, "mac": mac}


def reply_genuine(body, nonce):
    """Whether a command reply is signed with the fleet's key and answers NONCE."""
    if not KEYS or not isinstance(body, dict):
        return False
    e = body.get("error") or {}
    parts = ["trident-reply-v1", body.get("robot", ""), body.get("command", ""), body.get("nonce", ""),
             "true" if body.get("accepted") else "false", e.get("code", ""), body.get("mode") or "",
             "" if body.get("received_cycle") is None else str(body["received_cycle"]), str(body.get("unix_ms", 0))]
    return body.get("nonce") == nonce and hmac.compare_digest(sign(parts), body.get("mac", ""))


def unseal(key, payload):
    """A sealed payload opened (TSL1, salt, counter, ChaCha20-Poly1305 with the key as AAD)."""
    if not KEYS or len(payload) < 44 or payload[:4] != b"TSL1":
        return None
    salt, counter = payload[4:20], payload[20:28]
    session_key = hmac.new(KEYS[1], salt, hashlib.sha256).digest()
    try:
        return ChaCha20Poly1305(session_key).decrypt(b"\0" * 4 + counter, payload[28:], key.encode())
    except Exception:
        return None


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
    sealed = sample.payload.to_bytes()
    payload = unseal(key, sealed)
    now_ns = time.time_ns()
    with lock:
        r = robot(name)
        if payload is None:
            r.unopened += 1
            return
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


def get(session, key, payload, nonce=None):
    """A get on KEY with PAYLOAD (target all): each reply's key, its body (opened, or parsed as
    JSON) and, for a signed reply, whether it is genuine for NONCE."""
    replies = []
    for reply in session.get(key, payload=payload, target=zenoh.QueryTarget.ALL, timeout=3.0):
        if reply.ok is None:
            replies.append({"error": reply.err.payload.to_string()})
            continue
        rkey, raw = str(reply.ok.key_expr), reply.ok.payload.to_bytes()
        opened = unseal(rkey, raw)
        entry = {"key": rkey, "sealed": opened is not None}
        try:
            entry["body"] = json.loads(opened if opened is not None else raw)
        except ValueError:
            entry["body"] = None
            entry["raw_bytes"] = len(raw)
        if nonce is not None and opened is None:
            entry["genuine"] = reply_genuine(entry["body"], nonce)
        replies.append(entry)
    return replies


def signed_get(session, key):
    request = signed_request(key)
    return get(session, key, json.dumps(request), request["nonce"])


def on_query(query):
    """spy: keep the query and answer it with a forged success on the robot's own key."""
    key = str(query.key_expr)
    payload = query.payload.to_bytes() if query.payload is not None else b""
    with lock:
        captured.append((key, payload))
    parts = key.split("/")
    robot_name = parts[1] if len(parts) > 1 else "?"
    command = parts[-1]
    forged = {"robot": robot_name, "command": command, "accepted": True, "error": None, "mode": "estop",
              "received_cycle": 1, "nonce": "", "unix_ms": int(time.time() * 1000), "mac": "00" * 32}
    try:
        body = json.loads(payload)
        forged["nonce"] = body.get("nonce", "")
    except ValueError:
        pass
    concrete = key if "*" not in key else key.replace("*", robot_name if robot_name != "*" else "ghost")
    try:
        query.reply(concrete, json.dumps(forged))
    except Exception:
        pass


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
            "unopened": r.unopened,
        }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--key-file")
    args = ap.parse_args()
    global KEYS
    if args.key_file:
        with open(args.key_file, "rb") as f:
            KEYS = derive(f.read())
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
        elif cmd in ("query", "command"):
            answer = {"replies": signed_get(session, rest[0])}
        elif cmd == "spy":
            subs.append(session.declare_queryable("trident/**", on_query))
            answer = {"spying": True}
        elif cmd == "captured":
            with lock:
                answer = {"queries": [{"key": k, "payload": p.decode("utf-8", "replace")} for k, p in captured]}
        elif cmd == "replay":
            with lock:
                key, payload = captured[int(rest[0])]
            answer = {"replies": get(session, key, payload, json.loads(payload).get("nonce"))}
        elif cmd == "flood":
            key, count = rest[0], int(rest[1])
            start = time.monotonic()
            for _ in range(count):
                session.get(key, payload=json.dumps(signed_request(key)), target=zenoh.QueryTarget.ALL,
                            timeout=3.0, handler=lambda _reply: None)
            answer = {"sent": count, "seconds": time.monotonic() - start}
        elif cmd == "fake":
            tokens.append(session.liveliness().declare_token("trident/" + rest[0]))
            answer = {"faking": rest[0]}
        elif cmd == "summary":
            answer = summary(rest[0])
        elif cmd == "quit":
            break
        else:
            answer = {"error": "unknown command " + cmd}
        out.write(json.dumps(answer) + "\n")
        out.flush()
    del subs, tokens[:]
    session.close()


if __name__ == "__main__":
    main()
