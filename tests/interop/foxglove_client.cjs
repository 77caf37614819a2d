// An independent Foxglove WebSocket client (the TypeScript @foxglove/ws-protocol client over
// `ws`), used by tests/test_livestream.py and the live benchmark.
//
//   node foxglove_client.cjs ws://127.0.0.1:PORT SECONDS [--count]
//
// Connects with the subprotocol foxglove.sdk.v1 (retrying until the server is up), subscribes
// to every channel advertised, and stops at the first /hsa/event trial_end or after SECONDS.
// Prints (also when stopped with SIGTERM) one JSON object: the channels advertised, the number of messages per topic and (unless
// --count) every /hsa/tick and /hsa/event message as received (its JSON text), with its log
// time (ns, as a string).
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, secondsArg, ...flags] = process.argv.slice(2);
const seconds = Number(secondsArg || 60);
const countOnly = flags.includes("--count");
const SUBPROTOCOL = "foxglove.sdk.v1";
const decoder = new TextDecoder();

const result = { subprotocol: null, channels: [], counts: {}, ticks: [], events: [] };
const bySubscription = new Map();
let finished = false;

function finish(code) {
  if (finished) return;
  finished = true;
  process.stdout.write(JSON.stringify(result) + "\n", () => process.exit(code));
}

function connect(deadline) {
  const ws = new WebSocket(url, [SUBPROTOCOL]);
  ws.on("error", () => {});
  ws.on("unexpected-response", () => {});
  ws.on("close", () => {
    if (result.subprotocol === null && Date.now() < deadline) {
      setTimeout(() => connect(deadline), 100);
    } else {
      finish(result.subprotocol === null ? 2 : 0);
    }
  });
  const client = new FoxgloveClient({ ws });
  client.on("open", () => {
    result.subprotocol = ws.protocol;
  });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      result.channels.push({
        topic: ch.topic,
        encoding: ch.encoding,
        schemaName: ch.schemaName,
        schemaEncoding: ch.schemaEncoding,
      });
      const id = client.subscribe(ch.id);
      bySubscription.set(id, ch.topic);
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const topic = bySubscription.get(subscriptionId);
    result.counts[topic] = (result.counts[topic] || 0) + 1;
    if (countOnly || (topic !== "/hsa/tick" && topic !== "/hsa/event")) return;
    const text = decoder.decode(data);
    const msg = JSON.parse(text);
    const row = { log_time: timestamp.toString(), raw: text };
    if (topic === "/hsa/tick") result.ticks.push(row);
    else {
      result.events.push(row);
      if (msg.kind === "trial_end") setTimeout(() => finish(0), 200);
    }
  });
}

process.on("SIGTERM", () => finish(result.subprotocol === null ? 2 : 0));
const deadline = Date.now() + seconds * 1000;
setTimeout(() => finish(result.subprotocol === null ? 2 : 0), seconds * 1000);
connect(deadline);
