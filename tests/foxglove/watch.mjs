// Watch a live `trident serve` through its Foxglove WebSocket server with the protocol's own
// client (@foxglove/ws-protocol's FoxgloveClient over `ws`, subprotocol foxglove.sdk.v1).
//
//   node watch.mjs ws://127.0.0.1:PORT SECONDS [CLIENTS] [--stall-last]
//
// CLIENTS clients connect at once (2 by default) and subscribe to every channel advertised;
// with --stall-last the last one stops reading from its socket 0.3 s after subscribing (a
// client that stops reading). After SECONDS, or at SIGTERM (whichever comes first: a test ends
// the watch when the run it watches is over), each prints what it saw, as one JSON object:
// channels (topic, encoding, schema name and encoding), message counts per topic, the state's
// sequence numbers (first, last, gaps), the event texts (decoded with the advertised
// foxglove.Log schema), the last scene's entities (decoded with foxglove.SceneUpdate's), the
// robot message, and the latency from each cycle's log time to its arrival (p50, p99, max).
import WebSocket from "ws";
import wsProtocol from "@foxglove/ws-protocol";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const args = process.argv.slice(2);
const stallLast = args.includes("--stall-last");
const [url, secondsArg, clientsArg] = args.filter((a) => !a.startsWith("--"));
const seconds = Number(secondsArg ?? 8);
const clients = Number(clientsArg ?? 2);
if (!url || !(seconds > 0)) {
  console.error("usage: node watch.mjs ws://HOST:PORT SECONDS [CLIENTS] [--stall-last]");
  process.exit(2);
}
const { FoxgloveClient } = wsProtocol;
const text = new TextDecoder();
const finishers = [];
process.on("SIGTERM", () => finishers.forEach((finish) => finish()));

function protobufType(channel) {
  const bytes = Buffer.from(channel.schema, "base64");
  const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(bytes));
  return root.lookupType(channel.schemaName);
}

function quantile(sorted, q) {
  return sorted.length ? sorted[Math.min(sorted.length - 1, Math.floor(q * sorted.length))] : null;
}

function watch(name, stall) {
  return new Promise((resolve) => {
    const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
    const client = new FoxgloveClient({ ws });
    const out = {
      name,
      stalled: stall,
      protocol: null,
      server: null,
      channels: [],
      counts: {},
      state: { first: null, last: null, count: 0, gaps: 0, missing: 0, modes: {} },
      events: [],
      scene: null,
      robot: null,
      errors: [],
    };
    const latencies = [];
    const subscriptions = new Map();
    client.on("open", () => {
      out.protocol = ws.protocol;
    });
    client.on("error", (e) => out.errors.push(String(e?.message ?? e)));
    client.on("serverInfo", (info) => {
      out.server = { name: info.name, capabilities: info.capabilities };
    });
    client.on("advertise", (channels) => {
      for (const c of channels) {
        out.channels.push({
          topic: c.topic,
          encoding: c.encoding,
          schemaName: c.schemaName,
          schemaEncoding: c.schemaEncoding,
        });
        const type = c.encoding === "protobuf" ? protobufType(c) : null;
        subscriptions.set(client.subscribe(c.id), { topic: c.topic, type });
      }
      if (stall) setTimeout(() => ws._socket?.pause(), 300);
    });
    client.on("message", ({ subscriptionId, timestamp, data }) => {
      const arrived_ms = performance.timeOrigin + performance.now();
      const sub = subscriptions.get(subscriptionId);
      if (!sub) return;
      out.counts[sub.topic] = (out.counts[sub.topic] ?? 0) + 1;
      const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
      if (sub.topic === "/trident/state") {
        const s = JSON.parse(text.decode(bytes));
        const st = out.state;
        if (st.last !== null && s.seq !== st.last + 1) {
          st.gaps += 1;
          st.missing += Math.max(0, s.seq - st.last - 1);
        }
        if (st.first === null) st.first = s.seq;
        st.last = s.seq;
        st.count += 1;
        st.modes[s.mode] = (st.modes[s.mode] ?? 0) + 1;
        latencies.push(arrived_ms - Number(timestamp) / 1e6);
      } else if (sub.topic === "/trident/events") {
        const log = sub.type.toObject(sub.type.decode(bytes), { enums: String });
        out.events.push({ level: log.level, message: log.message, name: log.name });
      } else if (sub.topic === "/trident/scene") {
        const update = sub.type.toObject(sub.type.decode(bytes), { defaults: true });
        for (const e of update.entities) {
          out.scene ??= {};
          out.scene[e.id] = { lines: e.lines.length, spheres: e.spheres.length, frame: e.frameId ?? e.frame_id };
        }
      } else if (sub.topic === "/trident/robot") {
        out.robot = JSON.parse(text.decode(bytes));
      }
    });
    let done = false;
    const finish = () => {
      if (done) return;
      done = true;
      latencies.sort((a, b) => a - b);
      out.latency_ms = {
        n: latencies.length,
        p50: quantile(latencies, 0.5),
        p99: quantile(latencies, 0.99),
        max: latencies.at(-1) ?? null,
      };
      ws.terminate();
      resolve(out);
    };
    finishers.push(finish);
    setTimeout(finish, seconds * 1000);
  });
}

const watchers = [];
for (let k = 0; k < clients; k++) {
  watchers.push(watch(`client-${k + 1}`, stallLast && k === clients - 1));
}
console.log(JSON.stringify(await Promise.all(watchers)));
process.exit(0);
