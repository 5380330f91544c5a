// A Foxglove WebSocket client that is not ours: FoxgloveClient of Foxglove's npm package
// @foxglove/ws-protocol, under node. It subscribes to every channel the server advertises,
// decodes each message by its channel's encoding (JSON, or protobuf with the schema the
// server sent), and writes one line per message: {"topic", "rx_ns", "msg"}.
//
// Usage: node foxglove_listen.mjs --url ws://127.0.0.1:8765 --out FILE [--idle-s 2] [--max-s 120]
// Prints "subscribed N" once every advertised channel is subscribed. Connecting is retried
// until the server answers; it stops --idle-s after the last message.
import fs from "node:fs";
import wsProtocol from "@foxglove/ws-protocol";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import { WebSocket } from "ws";

const { FoxgloveClient } = wsProtocol;

const args = Object.fromEntries(
  process.argv.slice(2).reduce((acc, a, i, all) => {
    if (a.startsWith("--")) acc.push([a.slice(2), all[i + 1]]);
    return acc;
  }, []),
);
const url = args.url ?? "ws://127.0.0.1:8765";
const idleMs = 1000 * Number(args["idle-s"] ?? 2);
const maxMs = 1000 * Number(args["max-s"] ?? 120);
const t0 = Date.now();
const lines = [];
let last = null;

function decoderOf(ch) {
  if (ch.encoding === "json") {
    const text = new TextDecoder();
    return (bytes) => JSON.parse(text.decode(bytes));
  }
  if (ch.encoding === "protobuf" && ch.schemaEncoding === "protobuf") {
    const fds = descriptor.FileDescriptorSet.decode(Buffer.from(ch.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(fds).lookupType(ch.schemaName);
    return (bytes) => type.toObject(type.decode(bytes), { longs: Number, defaults: true });
  }
  return () => ({ undecoded: ch.encoding });
}

function connect() {
  // The SDK's server speaks `foxglove.sdk.v1`, the ws-protocol spec under its current name.
  const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
  const client = new FoxgloveClient({ ws });
  const subs = new Map();
  client.on("error", () => {});
  client.on("close", () => {
    if (subs.size === 0 && Date.now() - t0 < maxMs) setTimeout(connect, 100);
  });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      const id = client.subscribe(ch.id);
      subs.set(id, { topic: ch.topic, decode: decoderOf(ch) });
    }
    console.log(`subscribed ${subs.size}`);
  });
  client.on("message", ({ subscriptionId, data }) => {
    const s = subs.get(subscriptionId);
    if (!s) return;
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    const rx_ns = process.hrtime.bigint().toString();
    lines.push(JSON.stringify({ topic: s.topic, rx_ns, msg: s.decode(bytes) }));
    last = Date.now();
  });
  return client;
}

connect();
const timer = setInterval(() => {
  const now = Date.now();
  if ((last !== null && now - last > idleMs) || now - t0 > maxMs) {
    clearInterval(timer);
    fs.writeFileSync(args.out, lines.join("\n") + (lines.length ? "\n" : ""));
    console.log(`received ${lines.length}`);
    process.exit(0);
  }
}, 50);
