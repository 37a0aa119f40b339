// An independent Foxglove client (@foxglove/ws-protocol, over the `ws` package): connect to URL with the
// subprotocol foxglove.websocket.v1, subscribe to every advertised channel, and print one JSON line:
// the server's name, the subprotocol agreed, every channel's topic with its schema name, and how many
// messages arrived per topic, once every topic in WANT (comma-separated) has a message or SECONDS pass.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, seconds = "30", want = ""] = process.argv.slice(2);
const wanted = want.split(",").filter(Boolean);
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const channels = new Map();
const subs = new Map();
const counts = {};
let server = null;
const done = (code) => {
  const out = { server, protocol: ws.protocol, channels: [...channels.values()].map((c) => ({ topic: c.topic,
    schemaName: c.schemaName, encoding: c.encoding })), counts };
  process.stdout.write(JSON.stringify(out) + "\n");
  ws.close();
  process.exit(code);
};
client.on("serverInfo", (info) => { server = info.name; });
client.on("advertise", (list) => {
  for (const c of list) {
    channels.set(c.id, c);
    subs.set(client.subscribe(c.id), c.topic);
  }
});
client.on("message", ({ subscriptionId }) => {
  const topic = subs.get(subscriptionId);
  counts[topic] = (counts[topic] ?? 0) + 1;
  if (wanted.length && wanted.every((t) => counts[t] > 0)) done(0);
});
client.on("error", (e) => { process.stderr.write(`error: ${e}\n`); });
ws.on("close", () => done(2));
setTimeout(() => done(wanted.length ? 1 : 0), Number(seconds) * 1000);
