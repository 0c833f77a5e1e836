#!/usr/bin/python3
"""Acceptance tests of `vlma import bag` and `vlma inspect` on bags written by tools nobody
here wrote: ROS 1 bags by Debian's python3-rosbag (write_ros1_bag.py), ROS 2 MCAP files by
npm's @mcap/core + @foxglove/rosmsg2-serialization (write_ros2.js), rosbag2 .db3 by python's
sqlite3 with the npm serializer's CDR (write_db3.py).

Each imported session must hold the folder session's image and scan counts and align against
the folder reference with the folder target's ATE (within 1 mm). Bad bags must fail with one
clear message and leave nothing at --out.

usage: bag_import_test.py BIN_DIR WORK_DIR ros1|ros2|bad|upload
Exit 0 pass, 1 fail, 77 skip (a writer's tools are missing)."""
import fcntl
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
NPM_PACKAGES = ["@mcap/core@2.2.2", "@foxglove/rosmsg@5.0.5", "@foxglove/rosmsg2-serialization@3.1.0",
                "@foxglove/rosmsg-msgs-common@3.2.3", "@foxglove/wasm-zstd@1.0.1", "lz4js@0.2.0", "jpeg-js@0.4.4"]
SKIP = 77


def run(cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, **kw)


def check(cond, what):
    if not cond:
        print("FAIL:", what)
        sys.exit(1)


class Fixture:
    """Two simulated 8 s bridge sessions and the folder alignment's ATE, made once per build
    tree (a lock keeps parallel scenarios from simulating twice)."""

    def __init__(self, bin_dir, work):
        self.bin, self.work = bin_dir, work
        self.sim = os.path.join(work, "sim")
        os.makedirs(work, exist_ok=True)
        with open(os.path.join(work, ".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not os.path.exists(os.path.join(work, "baseline.json")):
                shutil.rmtree(self.sim, ignore_errors=True)
                r = run([f"{bin_dir}/vlma-sim", "--scene", "bridge", "--seed", "3", "--sessions", "2", "--duration", "8",
                         "--quiet", "--out", self.sim])
                check(r.returncode == 0, f"vlma-sim: {r.stderr}")
                ate = self.align(os.path.join(self.sim, "session_1"), os.path.join(work, "folder_alignment"))
                json.dump({"ate_rmse_m": ate}, open(os.path.join(work, "baseline.json"), "w"))
        self.baseline = json.load(open(os.path.join(work, "baseline.json")))["ate_rmse_m"]
        self.target = os.path.join(self.sim, "session_1")

    def align(self, target, out):
        ref = os.path.join(self.sim, "session_0")
        r = run([f"{self.bin}/vlma", "align", "--reference", ref, "--target", target, "--out", out, "--quiet", "--no-map"])
        check(r.returncode == 0, f"vlma align {target}: exit {r.returncode}\n{r.stdout}\n{r.stderr}")
        r = run([f"{self.bin}/vlma", "evaluate", "--reference", ref, "--target", target, "--alignment", out, "--no-maps", "--json"])
        check(r.returncode == 0, f"vlma evaluate: {r.stderr}")
        return json.loads(r.stdout.strip().splitlines()[-1])["ate_rmse_m"]

    def count(self, session, sub):
        return len(os.listdir(os.path.join(session, sub)))


def npm_modules(work):
    """The pinned npm packages in a test-only folder of the build tree (never committed)."""
    prefix = os.path.join(work, "npm")
    modules = os.path.join(prefix, "node_modules")
    with open(os.path.join(work, ".npm.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not os.path.exists(os.path.join(modules, ".vlma-complete")):
            if not shutil.which("npm") or not shutil.which("node"):
                return None
            r = run(["npm", "install", "--no-audit", "--no-fund", "--prefix", prefix, *NPM_PACKAGES], timeout=600)
            if r.returncode != 0:
                print("npm install failed:", r.stderr[-2000:])
                return None
            open(os.path.join(modules, ".vlma-complete"), "w").close()
    return modules


def import_bag(fx, bag, out, *flags):
    shutil.rmtree(out, ignore_errors=True)
    return run([f"{fx.bin}/vlma", "import", "bag", bag, "--out", out, "--quiet", *flags])


def check_variant(fx, name, bag, *flags):
    out = os.path.join(fx.work, "imported", name)
    r = import_bag(fx, bag, out, *flags)
    check(r.returncode == 0, f"{name}: vlma import bag: exit {r.returncode}\n{r.stdout}\n{r.stderr}")
    for sub in ("images", "scans"):
        check(fx.count(out, sub) == fx.count(fx.target, sub),
              f"{name}: {sub}: {fx.count(out, sub)} files, the folder session has {fx.count(fx.target, sub)}")
    shutil.copy(os.path.join(fx.target, "ground_truth.tum"), out)  # the simulator's truth is not in a bag
    ate = fx.align(out, os.path.join(fx.work, "alignment", name))
    print(f"{name}: ATE {ate * 1000:.2f} mm (folder session {fx.baseline * 1000:.2f} mm)")
    check(abs(ate - fx.baseline) <= 0.001, f"{name}: ATE {ate} m differs from the folder session's {fx.baseline} m by > 1 mm")


def ros1_bag(fx, name, *writer_flags):
    bag = os.path.join(fx.work, "bags", name + ".bag")
    os.makedirs(os.path.dirname(bag), exist_ok=True)
    r = run(["/usr/bin/python3", os.path.join(HERE, "write_ros1_bag.py"), fx.target, bag, *writer_flags])
    check(r.returncode == 0, f"write_ros1_bag {name}: {r.stderr}")
    return bag


def ros2_file(fx, modules, name, *writer_flags):
    out = os.path.join(fx.work, "bags", name)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    r = run(["node", os.path.join(HERE, "write_ros2.js"), fx.target, out, *writer_flags], env={**os.environ, "NODE_PATH": modules})
    check(r.returncode == 0, f"write_ros2.js {name}: {r.stderr}")
    return out


def have_rosbag():
    return run(["/usr/bin/python3", "-c", "import rosbag, PIL, sensor_msgs.msg, nav_msgs.msg, tf2_msgs.msg"]).returncode == 0


def scenario_ros1(fx):
    if not have_rosbag():
        print("skip: python3-rosbag, python3-pil or the python3 message packages are not installed")
        return SKIP
    check_variant(fx, "ros1_raw_lz4_odometry_extra", ros1_bag(fx, "a", "--compression", "lz4", "--encoding", "rgb8", "--cloud", "extra"))
    check_variant(fx, "ros1_compressed_bz2_tf_organized",
                  ros1_bag(fx, "b", "--compression", "bz2", "--images", "compressed", "--pose", "tf", "--cloud", "organized"))
    check_variant(fx, "ros1_mono8_posestamped_world_clouds",
                  ros1_bag(fx, "c", "--encoding", "mono8", "--pose", "posestamped", "--world-clouds"), "--clouds-in-world",
                  "--trajectory-frame", "velodyne")
    check_variant(fx, "ros1_bgr8_camera_trajectory_float64",
                  ros1_bag(fx, "d", "--encoding", "bgr8", "--pose", "camera", "--cloud", "float64"), "--trajectory-frame", "camera")
    r = run([f"{fx.bin}/vlma", "inspect", os.path.join(fx.work, "bags", "b.bag")])
    check(r.returncode == 0, f"vlma inspect: {r.stderr}")
    for word in ("ROS 1 bag v2.0", "/velodyne_points", "sensor_msgs/CompressedImage", "base_link -> velodyne (static)",
                 "odom -> base_link (dynamic", "vlma import bag", "--pose-topic /tf"):
        check(word in r.stdout, f"vlma inspect output lacks '{word}':\n{r.stdout}")
    return 0


def scenario_ros2(fx):
    modules = npm_modules(fx.work)
    if modules is None:
        print("skip: npm/node unavailable or the npm registry unreachable")
        return SKIP
    check_variant(fx, "mcap_zstd_compressed_odometry", ros2_file(fx, modules, "e.mcap", "--compression", "zstd"))
    check_variant(fx, "mcap_lz4_raw_tf_extra_unindexed",
                  ros2_file(fx, modules, "f.mcap", "--compression", "lz4", "--images", "raw", "--pose", "tf", "--cloud", "extra",
                            "--no-index"))
    dump = ros2_file(fx, modules, "g.cdr", "--images", "raw", "--cdr-dump")
    db3 = os.path.join(fx.work, "bags", "g_db3")
    shutil.rmtree(db3, ignore_errors=True)
    r = run(["/usr/bin/python3", os.path.join(HERE, "write_db3.py"), dump, db3])
    check(r.returncode == 0, f"write_db3: {r.stderr}")
    check_variant(fx, "db3_raw_odometry", db3)
    r = run([f"{fx.bin}/vlma", "inspect", os.path.join(fx.work, "bags", "e.mcap")])
    check(r.returncode == 0 and "MCAP (indexed, zstd chunks)" in r.stdout, f"vlma inspect e.mcap:\n{r.stdout}{r.stderr}")
    return 0


def expect_error(fx, name, bag, needles, *flags):
    out = os.path.join(fx.work, "bad_out", name)
    shutil.rmtree(os.path.dirname(out), ignore_errors=True)
    r = import_bag(fx, bag, out, *flags)
    msg = r.stderr.strip()
    check(r.returncode == 2, f"{name}: exit {r.returncode} (expected 2)\n{r.stdout}\n{msg}")
    for n in needles:
        check(n in msg, f"{name}: the message lacks '{n}':\n{msg}")
    check(not os.path.exists(out), f"{name}: {out} was written")
    left = os.listdir(os.path.dirname(out)) if os.path.isdir(os.path.dirname(out)) else []
    check(not left, f"{name}: left behind {left}")
    print(f"{name}: {msg.splitlines()[0]}")


def with_u32(bag, op, at, value):
    """The ROS 1 bag with the u32 at byte `at` of the data of its first top-level record of
    `op` set to `value`. Records: <u32 header_len><header fields><u32 data_len><data>."""
    out = bytearray(bag)
    pos = 13
    while pos + 8 <= len(out):
        header_len = struct.unpack_from("<I", out, pos)[0]
        header = bytes(out[pos + 4: pos + 4 + header_len])
        data_at = pos + 8 + header_len
        data_len = struct.unpack_from("<I", out, data_at - 4)[0]
        if b"op=" + bytes([op]) in header and data_len >= at + 4:
            struct.pack_into("<I", out, data_at + at, value)
            return bytes(out)
        pos = data_at + data_len
    raise AssertionError(f"no record of op {op} in the bag")


def scenario_bad(fx):
    if not have_rosbag():
        print("skip: python3-rosbag is not installed")
        return SKIP
    good = ros1_bag(fx, "bad_base", "--images", "compressed")
    expect_error(fx, "wrong_type", good, ["--image-topic /velodyne_points", "is sensor_msgs/PointCloud2"],
                 "--image-topic", "/velodyne_points")
    expect_error(fx, "missing_topic", good, ["--cloud-topic /lidar/points", "no such topic", "/velodyne_points"],
                 "--cloud-topic", "/lidar/points")
    expect_error(fx, "unindexed", ros1_bag(fx, "unindexed", "--images", "none", "--unclosed", "60"),
                 ["unindexed", "rosbag reindex"])
    expect_error(fx, "no_tf", ros1_bag(fx, "no_tf", "--images", "compressed", "--no-tf-static"),
                 ["T_lidar_camera", "'velodyne'", "'camera'", "/camera/image_raw/compressed"])
    expect_error(fx, "short_cloud", ros1_bag(fx, "short", "--images", "none", "--short-cloud", "3"),
                 ["/velodyne_points", "message 3", "shorter than"])
    truncated = os.path.join(fx.work, "bags", "truncated.bag")
    data = open(good, "rb").read()
    open(truncated, "wb").write(data[: len(data) * 2 // 3])
    expect_error(fx, "truncated_ros1", truncated, ["truncated.bag is truncated", "offset"])
    # An index entry pointing past its chunk: rosbag_storage read out of bounds (SEGV, libFuzzer).
    bad_index = os.path.join(fx.work, "bags", "bad_index.bag")
    open(bad_index, "wb").write(with_u32(data, 0x04, 8, 0xFFFFFF00))  # index entry 0: u32 sec, nsec, offset
    expect_error(fx, "index_past_chunk", bad_index, ["bad_index.bag is corrupt", "index entry 0", "past the chunk's end"])
    # A connection whose header field claims more bytes than its data: ros::Header::parse read past it.
    bad_connection = os.path.join(fx.work, "bags", "bad_connection.bag")
    open(bad_connection, "wb").write(with_u32(data, 0x07, 0, 900000))
    expect_error(fx, "connection_field_too_long", bad_connection, ["bad_connection.bag is corrupt", "connection with a bad header"])
    modules = npm_modules(fx.work)
    if modules is None:
        print("npm unavailable: MCAP bad bags skipped")
        return 0
    mcap = ros2_file(fx, modules, "bad.mcap", "--empty-topic")
    expect_error(fx, "empty_topic", mcap, ["--image-topic /empty/image", "has no messages"], "--image-topic", "/empty/image")
    truncated = os.path.join(fx.work, "bags", "truncated.mcap")
    data = open(mcap, "rb").read()
    open(truncated, "wb").write(data[: len(data) // 2])
    expect_error(fx, "truncated_mcap", truncated, ["truncated MCAP file", "no footer"])
    return 0


def scenario_upload(fx):
    """`vlma upload BAG` converts on the fly: the server ingests the session the bag holds."""
    if not have_rosbag():
        print("skip: python3-rosbag is not installed")
        return SKIP
    bag = ros1_bag(fx, "upload", "--images", "compressed", "--compression", "lz4")
    data = tempfile.mkdtemp(prefix="vlma-bag-upload-")
    server = subprocess.Popen([f"{fx.bin}/vlma-server", "--data-dir", data, "--grpc", "127.0.0.1:0", "--http", "127.0.0.1:0"],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        addr, deadline = None, time.time() + 120
        while addr is None and time.time() < deadline:
            line = server.stdout.readline()
            check(line or server.poll() is None, "vlma-server exited before listening")
            m = re.search(r"grpc=(\S+)", line or "")
            addr = m.group(1) if m else None
        check(addr is not None, "vlma-server did not print its listening line")
        # The server needs tokens (its default): an admin creates the asset, an uploader uploads.
        tokens = {}
        for role in ("admin", "uploader"):
            t = run([f"{fx.bin}/vlma-server", "token", "create", "--data-dir", data, "--role", role, "--name", role])
            check(t.returncode == 0, f"vlma-server token create: exit {t.returncode}\n{t.stdout}\n{t.stderr}")
            tokens[role] = t.stdout.strip().splitlines()[-1]

        def cli(*a, role="uploader"):
            env = dict(os.environ, VLMA_TOKEN=tokens[role])
            return run([f"{fx.bin}/vlma", "--server", addr, "--timeout", "120", *a], env=env)

        r = cli("create-asset", "bridge", role="admin")
        check(r.returncode == 0, f"create-asset: {r.stderr}")
        r = cli("upload", bag, "--asset", "bridge", "--json")
        check(r.returncode == 0, f"vlma upload BAG: exit {r.returncode}\n{r.stdout}\n{r.stderr}")
        session = json.loads(r.stdout)
        for key, sub in (("imageCount", "images"), ("scanCount", "scans")):
            check(int(session.get(key, 0)) == fx.count(fx.target, sub), f"uploaded session {key} {session.get(key)}")
        check(session.get("name") == "upload", f"session name {session.get('name')} (the bag's name expected)")
        r = cli("upload", bag, "--asset", "bridge", "--cloud-topic", "/nope")
        check(r.returncode == 2 and "no such topic" in r.stderr, f"bad flag: exit {r.returncode} {r.stderr}")
        print(f"upload: session {session.get('sessionId')} with {session.get('imageCount')} images, "
              f"{session.get('scanCount')} scans, {session.get('poseCount')} poses")
    finally:
        server.terminate()
        server.wait(timeout=60)
        shutil.rmtree(data, ignore_errors=True)
    return 0


def main():
    bin_dir, work, scenario = sys.argv[1], sys.argv[2], sys.argv[3]
    fx = Fixture(bin_dir, work)
    rc = {"ros1": scenario_ros1, "ros2": scenario_ros2, "bad": scenario_bad, "upload": scenario_upload}[scenario](fx)
    if rc == 0:
        print(f"{scenario}: passed")
    sys.exit(rc)


if __name__ == "__main__":
    main()
