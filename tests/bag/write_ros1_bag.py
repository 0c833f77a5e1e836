#!/usr/bin/python3
"""Writes a vlma session folder as a ROS 1 bag with Debian's python3-rosbag (+ the python3
message packages): the test bags of vlma's bag import, in variants.

usage: write_ros1_bag.py SESSION_DIR OUT.bag [--compression none|bz2|lz4]
         [--images raw|compressed|none] [--encoding mono8|rgb8|bgr8]
         [--pose odometry|posestamped|tf|camera] [--cloud plain|extra|organized|float64]
         [--world-clouds] [--no-tf-static] [--short-cloud N] [--unclosed N] [--repeat N]
--unclosed N: stop after N messages without closing the bag (an unindexed bag, as a killed
recorder leaves it). --repeat N: the session N times in a row, each shifted by its duration
(large bags for the benchmark from a short simulation)."""
import argparse
import os
import struct
import sys

sys.dont_write_bytecode = True  # no __pycache__ in the source tree
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import genpy  # noqa: E402
import rosbag  # noqa: E402
from geometry_msgs.msg import PoseStamped, TransformStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from session_source import T_BASE_LIDAR, Session  # noqa: E402


def stamp(ns):
    return genpy.Time(ns // 1_000_000_000, ns % 1_000_000_000)


def set_pose(msg_pose, T):
    msg_pose.position.x, msg_pose.position.y, msg_pose.position.z = T.t
    q = T.quat()
    msg_pose.orientation.x, msg_pose.orientation.y, msg_pose.orientation.z, msg_pose.orientation.w = q


def transform(ns, parent, child, T):
    m = TransformStamped()
    m.header.stamp, m.header.frame_id, m.child_frame_id = stamp(ns), parent, child
    m.transform.translation.x, m.transform.translation.y, m.transform.translation.z = T.t
    q = T.quat()
    m.transform.rotation.x, m.transform.rotation.y, m.transform.rotation.z, m.transform.rotation.w = q
    return m


def cloud(ns, frame, points, layout):
    """PointCloud2 in one of the test layouts (points: x, y, z, intensity)."""
    m = PointCloud2()
    m.header.stamp, m.header.frame_id = stamp(ns), frame
    F = PointField
    if layout == "plain":
        m.fields = [F("x", 0, F.FLOAT32, 1), F("y", 4, F.FLOAT32, 1), F("z", 8, F.FLOAT32, 1),
                    F("intensity", 12, F.FLOAT32, 1)]
        m.point_step, fmt, pad = 16, "<4f", None
    elif layout == "float64":
        m.fields = [F("x", 0, F.FLOAT64, 1), F("y", 8, F.FLOAT64, 1), F("z", 16, F.FLOAT64, 1),
                    F("intensity", 24, F.FLOAT32, 1)]
        m.point_step, fmt, pad = 32, "<3df4x", None
    else:  # extra / organized: the Velodyne driver's layout (padding, ring, time)
        m.fields = [F("x", 0, F.FLOAT32, 1), F("y", 4, F.FLOAT32, 1), F("z", 8, F.FLOAT32, 1),
                    F("intensity", 16, F.FLOAT32, 1), F("ring", 20, F.UINT16, 1), F("time", 24, F.FLOAT32, 1)]
        m.point_step, fmt, pad = 32, "<3f4xfH2xf4x", None
    rows = 4 if layout == "organized" else 1
    width = (len(points) + rows - 1) // rows
    nan = float("nan")
    row_pad = 8 if layout == "organized" else 0
    out = bytearray()
    for r in range(rows):
        for c in range(width):
            i = r * width + c
            x, y, z, inten = points[i] if i < len(points) else (nan, nan, nan, 0.0)
            if layout in ("plain",):
                out += struct.pack(fmt, x, y, z, inten)
            elif layout == "float64":
                out += struct.pack(fmt, x, y, z, inten)
            else:
                out += struct.pack(fmt, x, y, z, inten, i % 16, 0.0001 * c)
        out += b"\0" * row_pad
    m.height, m.width = rows, width
    m.row_step = width * m.point_step + row_pad
    m.is_bigendian, m.is_dense = False, layout != "organized"
    m.data = bytes(out)
    return m


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("session")
    ap.add_argument("out")
    ap.add_argument("--compression", default="none", choices=["none", "bz2", "lz4"])
    ap.add_argument("--images", default="raw", choices=["raw", "compressed", "none"])
    ap.add_argument("--encoding", default="rgb8", choices=["mono8", "rgb8", "bgr8"])
    ap.add_argument("--pose", default="odometry", choices=["odometry", "posestamped", "tf", "camera"])
    ap.add_argument("--cloud", default="plain", choices=["plain", "extra", "organized", "float64"])
    ap.add_argument("--world-clouds", action="store_true")
    ap.add_argument("--no-tf-static", action="store_true")
    ap.add_argument("--short-cloud", type=int, default=-1)
    ap.add_argument("--unclosed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    s = Session(a.session)
    bag = rosbag.Bag(a.out, "w", compression=a.compression, chunk_threshold=256 * 1024)
    written = 0

    def write(topic, msg, ns):
        nonlocal written
        bag.write(topic, msg, stamp(ns))
        written += 1
        if a.unclosed and written >= a.unclosed:
            bag._file.flush()
            os._exit(0)  # a killed recorder: no index, no closing header

    t0 = min(s.poses[0][0], s.images[0][0] if s.images else s.poses[0][0])
    if not a.no_tf_static:
        # The lidar-camera extrinsic as a chain through base_link.
        T_base_camera = T_BASE_LIDAR * s.T_lidar_camera
        msg = TFMessage([transform(t0, "base_link", "velodyne", T_BASE_LIDAR),
                         transform(t0, "base_link", "camera", T_base_camera)])
        write("/tf_static", msg, t0)
    events = [(ns, 0, "scan", path) for ns, path in s.scans]
    if a.images != "none":
        events += [(ns, 1, "image", path) for ns, path in s.images]
    events += [(ns, 2, "pose", T) for ns, T in s.poses]
    events.sort(key=lambda e: (e[0], e[1]))
    period = events[-1][0] - events[0][0] + 100_000_000
    events = [(ns + k * period, order, kind, item) for k in range(a.repeat) for ns, order, kind, item in events]
    pixel_cache = {}
    scan_index = 0
    for ns, _, kind, item in events:
        if kind == "pose":
            T_world_lidar = item
            if a.pose == "odometry":
                m = Odometry()
                m.header.stamp, m.header.frame_id, m.child_frame_id = stamp(ns), "odom", "velodyne"
                set_pose(m.pose.pose, T_world_lidar)
                write("/odom", m, ns)
            elif a.pose in ("posestamped", "camera"):
                m = PoseStamped()
                m.header.stamp, m.header.frame_id = stamp(ns), "odom"
                set_pose(m.pose, T_world_lidar * s.T_lidar_camera if a.pose == "camera" else T_world_lidar)
                write("/camera_pose" if a.pose == "camera" else "/pose", m, ns)
            else:  # tf: odom -> base_link
                write("/tf", TFMessage([transform(ns, "odom", "base_link", T_world_lidar * T_BASE_LIDAR.inverse())]), ns)
        elif kind == "scan":
            pts = Session.points(item)
            if a.world_clouds:
                T = s.pose_at(ns - (ns - s.scans[0][0]) // period * period)
                pts = [tuple(T.apply(p[:3])) + (p[3],) for p in pts]
            m = cloud(ns, "odom" if a.world_clouds else "velodyne", pts, a.cloud)
            if scan_index == a.short_cloud:
                m.data = m.data[: len(m.data) // 2]
            scan_index += 1
            write("/velodyne_points", m, ns)
        else:
            info = CameraInfo()
            info.header.stamp, info.header.frame_id = stamp(ns), "camera"
            info.width, info.height, info.distortion_model = s.width, s.height, "plumb_bob"
            info.D, info.K = s.D, s.K
            info.R = [1, 0, 0, 0, 1, 0, 0, 0, 1]
            info.P = [s.K[0], 0, s.K[2], 0, 0, s.K[4], s.K[5], 0, 0, 0, 1, 0]
            write("/camera/camera_info", info, ns)
            if a.images == "compressed":
                m = CompressedImage()
                m.header.stamp, m.header.frame_id, m.format = stamp(ns), "camera", "jpeg"
                m.data = open(item, "rb").read()
                write("/camera/image_raw/compressed", m, ns)
            else:
                m = Image()
                m.header.stamp, m.header.frame_id = stamp(ns), "camera"
                if item not in pixel_cache:
                    pixel_cache[item] = Session.pixels(item, a.encoding)
                m.data, m.step = pixel_cache[item]
                m.width, m.height, m.encoding, m.is_bigendian = s.width, s.height, a.encoding, 0
                write("/camera/image_raw", m, ns)
    bag.close()


if __name__ == "__main__":
    main()
