#!/usr/bin/env node
// Writes a vlma session folder as ROS 2 messages (CDR by @foxglove/rosmsg2-serialization,
// definitions of ROS 2 Humble from @foxglove/rosmsg-msgs-common): an MCAP file by @mcap/core
// (chunks zstd by @foxglove/wasm-zstd or lz4 by lz4js), or, with --cdr-dump, the messages
// for write_db3.py. Nothing here is vlma code. Frames as in session_source.py.
//
// usage: write_ros2.js SESSION_DIR OUT [--compression zstd|lz4|none] [--images raw|compressed]
//          [--pose odometry|tf] [--cloud plain|extra] [--no-index] [--empty-topic] [--cdr-dump]
"use strict";
const fs = require("fs");
const path = require("path");
const { McapWriter } = require("@mcap/core");
const { MessageWriter } = require("@foxglove/rosmsg2-serialization");
const { ros2humble } = require("@foxglove/rosmsg-msgs-common");
const zstd = require("@foxglove/wasm-zstd");
const lz4js = require("lz4js");
const jpeg = require("jpeg-js");

const args = process.argv.slice(2);
const opt = (name, def) => (args.includes(name) ? args[args.indexOf(name) + 1] : def);
const flag = (name) => args.includes(name);
const [sessionDir, out] = args;

function nsFromSeconds(text) {
  const [sec, frac = ""] = text.split(".");
  return BigInt(sec) * 1000000000n + BigInt((frac + "000000000").slice(0, 9));
}
const stampOf = (ns) => ({ sec: Number(ns / 1000000000n), nanosec: Number(ns % 1000000000n) });

function quatToMatrix([x, y, z, w]) {
  const n = Math.hypot(x, y, z, w);
  [x, y, z, w] = [x / n, y / n, z / n, w / n];
  return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]];
}
function matrixToQuat(R) {
  const t = R[0][0] + R[1][1] + R[2][2];
  if (t > 0) { const s = Math.sqrt(t + 1) * 2; return [(R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s, 0.25 * s]; }
  if (R[0][0] > R[1][1] && R[0][0] > R[2][2]) { const s = Math.sqrt(1 + R[0][0] - R[1][1] - R[2][2]) * 2; return [0.25 * s, (R[0][1] + R[1][0]) / s, (R[0][2] + R[2][0]) / s, (R[2][1] - R[1][2]) / s]; }
  if (R[1][1] > R[2][2]) { const s = Math.sqrt(1 + R[1][1] - R[0][0] - R[2][2]) * 2; return [(R[0][1] + R[1][0]) / s, 0.25 * s, (R[1][2] + R[2][1]) / s, (R[0][2] - R[2][0]) / s]; }
  const s = Math.sqrt(1 + R[2][2] - R[0][0] - R[1][1]) * 2; return [(R[0][2] + R[2][0]) / s, (R[1][2] + R[2][1]) / s, 0.25 * s, (R[1][0] - R[0][1]) / s];
}
const mul = (A, B) => ({ R: A.R.map((r) => [0, 1, 2].map((j) => r[0] * B.R[0][j] + r[1] * B.R[1][j] + r[2] * B.R[2][j])),
  t: A.R.map((r, i) => r[0] * B.t[0] + r[1] * B.t[1] + r[2] * B.t[2] + A.t[i]) });
const inv = (A) => { const Rt = [0, 1, 2].map((i) => [0, 1, 2].map((j) => A.R[j][i])); return { R: Rt, t: Rt.map((r) => -(r[0] * A.t[0] + r[1] * A.t[1] + r[2] * A.t[2])) }; };
const c5 = Math.cos((5 * Math.PI) / 180), s5 = Math.sin((5 * Math.PI) / 180);
const T_BASE_LIDAR = { R: [[c5, -s5, 0], [s5, c5, 0], [0, 0, 1]], t: [0.3, 0, 0.2] };
const rosTransform = (T) => { const q = matrixToQuat(T.R); return { translation: { x: T.t[0], y: T.t[1], z: T.t[2] }, rotation: { x: q[0], y: q[1], z: q[2], w: q[3] } }; };
const rosPose = (T) => { const q = matrixToQuat(T.R); return { position: { x: T.t[0], y: T.t[1], z: T.t[2] }, orientation: { x: q[0], y: q[1], z: q[2], w: q[3] } }; };

function matrixOf(text, key) {
  const at = text.indexOf(key + ":"), d = text.indexOf("data:", at);
  return text.slice(text.indexOf("[", d) + 1, text.indexOf("]", d)).split(",").filter((v) => v.trim()).map(Number);
}

// --- the session
const poses = fs.readFileSync(path.join(sessionDir, "trajectory.tum"), "utf8").split("\n")
  .filter((l) => l.trim() && !l.startsWith("#")).map((l) => { const c = l.trim().split(/\s+/); return [nsFromSeconds(c[0]), { R: quatToMatrix(c.slice(4, 8).map(Number)), t: c.slice(1, 4).map(Number) }]; });
const files = (dir) => fs.readdirSync(path.join(sessionDir, dir)).map((n) => [BigInt(n.split(".")[0]), path.join(sessionDir, dir, n)]).sort((a, b) => (a[0] < b[0] ? -1 : 1));
const images = files("images"), scans = files("scans");
const calib = fs.readFileSync(path.join(sessionDir, "calibration.yaml"), "utf8");
const K = matrixOf(calib, "camera_matrix"), D = matrixOf(calib, "distortion_coefficients"), Tlc = matrixOf(calib, "T_lidar_camera");
const T_lidar_camera = { R: [Tlc.slice(0, 3), Tlc.slice(4, 7), Tlc.slice(8, 11)], t: [Tlc[3], Tlc[7], Tlc[11]] };
const width = Number(calib.split("image_width:")[1].trim().split(/\s/)[0]), height = Number(calib.split("image_height:")[1].trim().split(/\s/)[0]);

// --- ROS 2 definitions (root first, then every complex type it uses)
function definitions(type, seen = new Set()) {
  const def = ros2humble[type];
  if (!def) throw new Error("no definition of " + type);
  seen.add(type);
  const out = [def];
  for (const f of def.definitions) if (f.isComplex && !seen.has(f.type)) out.push(...definitions(f.type, seen).map((d, i) => (i === 0 ? d : d)));
  return out.filter((d, i, all) => all.findIndex((e) => e.name === d.name) === i);
}
const writers = {};
const serialize = (type, msg) => (writers[type] ||= new MessageWriter(definitions(type))).writeMessage(msg);

function cloudMsg(ns, pts, layout) {
  const F32 = 7, U16 = 4;
  const fields = layout === "plain"
    ? [["x", 0, F32], ["y", 4, F32], ["z", 8, F32], ["intensity", 12, F32]]
    : [["x", 0, F32], ["y", 4, F32], ["z", 8, F32], ["intensity", 16, F32], ["ring", 20, U16], ["time", 24, F32]];
  const step = layout === "plain" ? 16 : 32, n = pts.length / 4;
  const data = new Uint8Array(n * step), dv = new DataView(data.buffer);
  for (let i = 0; i < n; ++i) {
    const o = i * step;
    dv.setFloat32(o, pts[4 * i], true); dv.setFloat32(o + 4, pts[4 * i + 1], true); dv.setFloat32(o + 8, pts[4 * i + 2], true);
    if (layout === "plain") dv.setFloat32(o + 12, pts[4 * i + 3], true);
    else { dv.setFloat32(o + 16, pts[4 * i + 3], true); dv.setUint16(o + 20, i % 16, true); dv.setFloat32(o + 24, 1e-4 * i, true); }
  }
  return { header: { stamp: stampOf(ns), frame_id: "velodyne" }, height: 1, width: n,
    fields: fields.map(([name, offset, datatype]) => ({ name, offset, datatype, count: 1 })),
    is_bigendian: false, point_step: step, row_step: n * step, data, is_dense: true };
}

async function main() {
  await zstd.isLoaded;
  const compression = opt("--compression", "zstd"), imagesMode = opt("--images", "compressed");
  const poseMode = opt("--pose", "odometry"), layout = opt("--cloud", "plain");
  const messages = [];  // [ns, topic, type, msg]
  const t0 = poses[0][0];
  messages.push([t0, "/tf_static", "tf2_msgs/TFMessage", { transforms: [
    { header: { stamp: stampOf(t0), frame_id: "base_link" }, child_frame_id: "velodyne", transform: rosTransform(T_BASE_LIDAR) },
    { header: { stamp: stampOf(t0), frame_id: "base_link" }, child_frame_id: "camera", transform: rosTransform(mul(T_BASE_LIDAR, T_lidar_camera)) }] }]);
  for (const [ns, T] of poses) {
    if (poseMode === "tf") {
      messages.push([ns, "/tf", "tf2_msgs/TFMessage", { transforms: [{ header: { stamp: stampOf(ns), frame_id: "odom" }, child_frame_id: "base_link", transform: rosTransform(mul(T, inv(T_BASE_LIDAR))) }] }]);
    } else {
      messages.push([ns, "/odom", "nav_msgs/Odometry", { header: { stamp: stampOf(ns), frame_id: "odom" }, child_frame_id: "velodyne",
        pose: { pose: rosPose(T), covariance: new Array(36).fill(0) }, twist: { twist: { linear: { x: 0, y: 0, z: 0 }, angular: { x: 0, y: 0, z: 0 } }, covariance: new Array(36).fill(0) } }]);
    }
  }
  for (const [ns, file] of scans) {
    const buf = fs.readFileSync(file);
    messages.push([ns, "/velodyne_points", "sensor_msgs/PointCloud2", cloudMsg(ns, new Float32Array(buf.buffer, buf.byteOffset, buf.length / 4), layout)]);
  }
  for (const [ns, file] of images) {
    const header = { stamp: stampOf(ns), frame_id: "camera" };
    messages.push([ns, "/camera/camera_info", "sensor_msgs/CameraInfo", { header, height, width, distortion_model: "plumb_bob", d: D, k: K,
      r: [1, 0, 0, 0, 1, 0, 0, 0, 1], p: [K[0], 0, K[2], 0, 0, K[4], K[5], 0, 0, 0, 1, 0], binning_x: 0, binning_y: 0,
      roi: { x_offset: 0, y_offset: 0, height: 0, width: 0, do_rectify: false } }]);
    const bytes = fs.readFileSync(file);
    if (imagesMode === "compressed") {
      messages.push([ns, "/camera/image_raw/compressed", "sensor_msgs/CompressedImage", { header, format: "jpeg", data: new Uint8Array(bytes) }]);
    } else {
      const img = jpeg.decode(bytes, { useTArray: true, formatAsRGBA: false });  // 3 channels
      const gray = new Uint8Array(img.width * img.height);
      for (let i = 0; i < gray.length; ++i) gray[i] = img.data[3 * i];  // a grey JPEG: R = G = B
      messages.push([ns, "/camera/image_raw", "sensor_msgs/Image", { header, height: img.height, width: img.width, encoding: "mono8", is_bigendian: 0, step: img.width, data: gray }]);
    }
  }
  messages.sort((a, b) => (a[0] < b[0] ? -1 : a[0] > b[0] ? 1 : 0));

  if (flag("--cdr-dump")) {  // [u32 topic len][topic][u32 type len][type][u64 ns][u32 len][cdr]
    const fd = fs.openSync(out, "w");
    for (const [ns, topic, type, msg] of messages) {
      const cdr = serialize(type, msg), t = Buffer.from(topic), ty = Buffer.from(type.replace("/", "/msg/"));
      const head = Buffer.alloc(4 + t.length + 4 + ty.length + 8 + 4);
      let o = head.writeUInt32LE(t.length, 0); t.copy(head, o); o += t.length;
      o = head.writeUInt32LE(ty.length, o); ty.copy(head, o); o += ty.length;
      o = head.writeBigUInt64LE(ns, o); head.writeUInt32LE(cdr.length, o);
      fs.writeSync(fd, head); fs.writeSync(fd, cdr);
    }
    fs.closeSync(fd);
    return;
  }
  const fd = fs.openSync(out, "w");
  let pos = 0n;
  const writable = { write: async (b) => { fs.writeSync(fd, b); pos += BigInt(b.length); }, position: () => pos };
  const compressChunk = compression === "none" ? undefined : (data) => (compression === "zstd"
    ? { compression: "zstd", compressedData: zstd.compress(data, 3) }
    : { compression: "lz4", compressedData: new Uint8Array(lz4js.compress(data)) });
  const writer = new McapWriter({ writable, useChunks: true, chunkSize: 1 << 20, compressChunk,
    useChunkIndex: !flag("--no-index"), useMessageIndex: !flag("--no-index"), useSummaryOffsets: !flag("--no-index"),
    useStatistics: !flag("--no-index"), repeatSchemas: !flag("--no-index"), repeatChannels: !flag("--no-index") });
  await writer.start({ profile: "ros2", library: "vlma tests (@mcap/core)" });
  const channels = {};
  for (const [, topic, type] of messages) {
    if (channels[topic]) continue;
    const defs = definitions(type);
    const text = defs.map((d, i) => (i === 0 ? "" : "================================================================================\nMSG: " + d.name.replace("/", "/msg/") + "\n") +
      d.definitions.map((f) => `${f.isComplex ? f.type.replace("/", "/msg/") : f.type}${f.isArray ? (f.arrayLength ? `[${f.arrayLength}]` : "[]") : ""} ${f.name}`).join("\n")).join("\n");
    const schemaId = await writer.registerSchema({ name: type.replace("/", "/msg/"), encoding: "ros2msg", data: new TextEncoder().encode(text) });
    channels[topic] = await writer.registerChannel({ topic, schemaId, messageEncoding: "cdr", metadata: new Map() });
  }
  if (flag("--empty-topic")) {
    const schemaId = await writer.registerSchema({ name: "sensor_msgs/msg/Image", encoding: "ros2msg", data: new Uint8Array() });
    await writer.registerChannel({ topic: "/empty/image", schemaId, messageEncoding: "cdr", metadata: new Map() });
  }
  let seq = 0;
  for (const [ns, topic, type, msg] of messages) {
    await writer.addMessage({ channelId: channels[topic], sequence: seq++, logTime: ns, publishTime: ns, data: serialize(type, msg) });
  }
  await writer.end();
  fs.closeSync(fd);
}

main().catch((e) => { console.error(e); process.exit(1); });
