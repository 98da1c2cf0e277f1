// The ROS 2 bridge's samples as a ROS 2 node on rmw_zenoh gets them, read with Foxglove's CDR
// reader and Jazzy's message definitions; gids checked with hash-wasm's XXH3-128. Run by
// tests/cli/test_interop.py, which captures the bus (tokens, samples, the tracks put on it) into
// the JSON file named by SWARMTRACK_ROS2_CAPTURE.
import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { test } from "node:test";

import msgsCommon from "@foxglove/rosmsg-msgs-common"; // CommonJS: no named exports under ESM
import rosmsg2 from "@foxglove/rosmsg2-serialization";
import { xxhash128 } from "hash-wasm";

const { ros2jazzy } = msgsCommon;
const { MessageReader } = rosmsg2;
const capture = JSON.parse(readFileSync(process.env.SWARMTRACK_ROS2_CAPTURE ?? "", "utf8"));

function reader(type) {
  return new MessageReader([ros2jazzy[type], ...Object.values(ros2jazzy)]);
}

// rmw_zenoh's attachment: int64 sequence number, int64 source timestamp, then the gid as
// zenoh-ext serialises 16 bytes (LEB128 length 16, the bytes)
function parseAttachment(bytes) {
  assert.equal(bytes.length, 33);
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.length);
  assert.equal(bytes[16], 16);
  return { seq: view.getBigInt64(0, true), stamp: view.getBigInt64(8, true), gid: bytes.subarray(17) };
}

function samplesOf(type) {
  return capture.samples.filter((s) => s.key.includes(`/${type.replace("/msg/", "::msg::dds_::")}_/`));
}

function position(p) {
  return [p.x, p.y, p.z];
}

test("every sample carries its publisher's gid: XXH3-128 of its token, low then high 64 bits, little-endian", async () => {
  assert.equal(capture.samples.length, 4);
  const seen = new Map();
  for (const sample of capture.samples) {
    const topic = "%" + sample.key.split("/").slice(1, -2).join("%");
    const token = capture.tokens.find((t) => t.includes(`/MP/%/%/swarmtrack_bridge/${topic}/`));
    assert.ok(token, `no publisher token for ${sample.key}`);
    assert.ok(token.endsWith("/::,10:,:,:,,"), token); // reliable, volatile, keep-last 10
    const { seq, gid } = parseAttachment(Buffer.from(sample.attachment, "base64"));
    const canonical = Buffer.from(await xxhash128(token), "hex"); // big-endian, high64 first
    assert.deepEqual(Buffer.from(gid), Buffer.from(canonical).reverse());
    seen.set(sample.key, [...(seen.get(sample.key) ?? []), seq]);
  }
  assert.deepEqual([...seen.values()], [[1n, 2n], [1n, 2n]]);
});

test("PoseArray: one pose per track at its position, in frame world at the capture time", () => {
  const decode = reader("geometry_msgs/PoseArray");
  const arrays = samplesOf("geometry_msgs/msg/PoseArray").map((s) => decode.readMessage(Buffer.from(s.payload, "base64")));
  assert.equal(arrays.length, capture.tracks.length);
  arrays.forEach((poses, i) => {
    const bus = capture.tracks[i];
    assert.equal(poses.header.frame_id, "world");
    assert.equal(poses.header.stamp.sec + poses.header.stamp.nanosec * 1e-9, bus.capture_time_s);
    assert.deepEqual(poses.poses.map((p) => position(p.position)), bus.tracks.map((t) => t.position));
  });
});

test("MarkerArray: DELETEALL, then per track a sphere at its position and its id as text", () => {
  const decode = reader("visualization_msgs/MarkerArray");
  const arrays = samplesOf("visualization_msgs/msg/MarkerArray").map((s) => decode.readMessage(Buffer.from(s.payload, "base64")));
  assert.equal(arrays.length, capture.tracks.length);
  arrays.forEach(({ markers }, i) => {
    const bus = capture.tracks[i];
    assert.equal(markers[0].action, 3); // DELETEALL
    const spheres = markers.filter((m) => m.ns === "tracks");
    assert.deepEqual(spheres.map((m) => m.id), bus.tracks.map((t) => t.id));
    assert.deepEqual(spheres.map((m) => position(m.pose.position)), bus.tracks.map((t) => t.position));
    assert.ok(spheres.every((m) => m.type === 2 && m.header.frame_id === "world")); // SPHERE
    assert.deepEqual(markers.filter((m) => m.ns === "labels").map((m) => m.text), bus.tracks.map((t) => `#${t.id}`));
  });
});
