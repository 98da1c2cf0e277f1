// @foxglove/ws-protocol's FoxgloveClient against `swarmtrack foxglove`, over `ws`, offering only
// the ws-protocol spec's subprotocol name (as older Lichtblick and Foxglove Studio do). Run by
// tests/cli/test_interop.py, which starts the bridge and puts the same tracks message on the bus
// again and again; it passes the URL, the tracks channel's and scene's topics and that message's
// JSON in env.
import assert from "node:assert/strict";
import { test } from "node:test";

import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: no named exports under ESM
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const {
  SWARMTRACK_FOXGLOVE_URL: url,
  SWARMTRACK_TRACKS_TOPIC: tracksTopic,
  SWARMTRACK_SCENE_TOPIC: sceneTopic,
  SWARMTRACK_TRACKS_JSON: tracksJson,
} = process.env;

test("FoxgloveClient gets the advertised channels and a tracks message equal to the bus's", async () => {
  assert.ok(url && tracksTopic && sceneTopic && tracksJson, "run by tests/cli/test_interop.py");
  const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  const channels = new Map();
  const subscriptions = new Map();
  try {
    const { channel, data } = await new Promise((resolve, reject) => {
      const timer = setTimeout(() => reject(new Error("no tracks message within 10 s")), 10_000);
      client.on("error", (error) => { clearTimeout(timer); reject(error); });
      client.on("advertise", (advertised) => {
        for (const channel of advertised) {
          channels.set(channel.topic, channel);
          if (channel.topic === tracksTopic) subscriptions.set(client.subscribe(channel.id), channel);
        }
      });
      client.on("message", ({ subscriptionId, data }) => {
        if (subscriptions.has(subscriptionId)) {
          clearTimeout(timer);
          resolve({ channel: subscriptions.get(subscriptionId), data });
        }
      });
    });
    assert.equal(ws.protocol, "foxglove.websocket.v1");
    assert.equal(channel.encoding, "json");
    assert.equal(channel.schemaEncoding, "jsonschema");
    assert.equal(JSON.parse(channel.schema).type, "object");
    assert.equal(channels.get(sceneTopic)?.schemaName, "foxglove.SceneUpdate");
    assert.deepEqual(JSON.parse(new TextDecoder().decode(data)), JSON.parse(tracksJson));
  } finally {
    client.close();
  }
});
