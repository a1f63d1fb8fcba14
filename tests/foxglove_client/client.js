// A Foxglove viewer in miniature: the npm @foxglove/ws-protocol FoxgloveClient over `ws`, decoding
// with protobufjs from the advertised schemas alone. Connects with one subprotocol ("default" = the
// library's own, foxglove.websocket.v1), lists the channels, subscribes to TOPIC, decodes its
// messages, then sets PARAM = VALUE and waits for the server to report it. Prints one JSON line.
//   node client.js URL SUBPROTOCOL TOPIC PARAM VALUE [TIMEOUT_MS]
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

const [url, requested, topic, param, value, timeoutMs = "20000"] = process.argv.slice(2);
const subprotocol = requested === "default" ? FoxgloveClient.SUPPORTED_SUBPROTOCOL : requested;
const ws = new WebSocket(url, [subprotocol]);
const schemaTable = new Map(); // foxglove.sdk.v1.1: schemas travel in a table of their own, read first
ws.on("message", (data, isBinary) => {
  if (isBinary) return;
  const msg = JSON.parse(data.toString());
  if (msg.op === "advertise") for (const s of msg.schemas ?? []) schemaTable.set(s.id, s);
});
const client = new FoxgloveClient({ ws });
const out = { offered: subprotocol, subprotocol: null, capabilities: [], channels: [], decoded: [],
              times: [], params: [], statuses: [] };
const types = new Map();        // channel id → protobufjs Type
const subscriptions = new Map(); // subscription id → channel
let asked = false;


function finish(code, error) {
  if (error) out.error = error;
  process.stdout.write(JSON.stringify(out) + "\n");
  client.close();
  process.exit(code);
}
setTimeout(() => finish(1, "timeout"), Number(timeoutMs));

function typeOf(channel) {
  let name = channel.schemaName, data = channel.schema, encoding = channel.schemaEncoding;
  if (data === undefined && channel.schemaId !== undefined) {
    const s = schemaTable.get(channel.schemaId);
    if (!s) return null;
    name = s.name; data = s.data; encoding = s.encoding;
  }
  if (channel.encoding !== "protobuf" || encoding !== "protobuf" || data === undefined) return null;
  const fds = descriptor.FileDescriptorSet.decode(Buffer.from(data, "base64"));
  return protobuf.Root.fromDescriptor(fds).lookupType(name);
}

client.on("open", () => { out.subprotocol = ws.protocol; });
client.on("error", (e) => { out.statuses.push(String(e && e.message || e)); });
client.on("serverInfo", (info) => { out.capabilities = info.capabilities; });
client.on("status", (s) => { out.statuses.push(s.message); });
client.on("time", ({ timestamp }) => { out.times.push(String(timestamp)); check(); });
client.on("advertise", (channels) => {
  for (const channel of channels) {
    const type = typeOf(channel);
    out.channels.push({ topic: channel.topic, encoding: channel.encoding, type: type ? type.fullName.slice(1) : null });
    if (type) types.set(channel.id, type);
    if (channel.topic === topic && type) subscriptions.set(client.subscribe(channel.id), channel);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const channel = subscriptions.get(subscriptionId);
  const msg = types.get(channel.id).decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  const obj = msg.toJSON();
  out.decoded.push({ timestamp: String(timestamp), keys: Object.keys(obj).sort(),
                     columns: msg.column_count, rowStride: msg.row_stride, cellStride: msg.cell_stride,
                     fields: (msg.fields ?? []).map((f) => f.name), bytes: (msg.data ?? []).length });
  if (!asked) {
    asked = true;
    client.subscribeParameterUpdates([param]);
    client.getParameters([param], "get-1");
    client.setParameters([{ name: param, value: Number(value) }], "set-1");
  }
  check();
});
client.on("parameterValues", ({ parameters, id }) => {
  for (const p of parameters) if (p.name === param) out.params.push({ id: id ?? null, value: p.value });
  check();
});

function check() {  // done: the value came back from the server, and messages and time flowed
  const set = out.params.some((p) => p.value === Number(value) && p.id !== "set-1");
  if (set && out.decoded.length >= 2 && out.times.length) finish(0);
}
