"""A vlma session folder read as the messages a rig would record, for the bag writers of the
tests (write_ros1_bag.py with Debian's python3-rosbag, write_db3.py with python's sqlite3).
Plain Python: no vlma code. Frames: world 'odom', lidar 'velodyne', camera 'camera', body
'base_link' (0.3 m behind and 0.2 m below the lidar, for tf chains)."""
import math
import os
import struct

from PIL import Image as PILImage


def ns_from_seconds(text):
    sec, _, frac = text.partition(".")
    return int(sec) * 1_000_000_000 + int((frac + "000000000")[:9])


def quat_to_matrix(qx, qy, qz, qw):
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


def matrix_to_quat(R):
    t = R[0][0] + R[1][1] + R[2][2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return ((R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s, 0.25 * s)
    if R[0][0] > R[1][1] and R[0][0] > R[2][2]:
        s = math.sqrt(1.0 + R[0][0] - R[1][1] - R[2][2]) * 2
        return (0.25 * s, (R[0][1] + R[1][0]) / s, (R[0][2] + R[2][0]) / s, (R[2][1] - R[1][2]) / s)
    if R[1][1] > R[2][2]:
        s = math.sqrt(1.0 + R[1][1] - R[0][0] - R[2][2]) * 2
        return ((R[0][1] + R[1][0]) / s, 0.25 * s, (R[1][2] + R[2][1]) / s, (R[0][2] - R[2][0]) / s)
    s = math.sqrt(1.0 + R[2][2] - R[0][0] - R[1][1]) * 2
    return ((R[0][2] + R[2][0]) / s, (R[1][2] + R[2][1]) / s, 0.25 * s, (R[1][0] - R[0][1]) / s)


class Pose:
    """Rigid transform: R (3x3 rows), t (3)."""

    def __init__(self, R, t):
        self.R, self.t = R, t

    @staticmethod
    def from_quat(t, q):
        return Pose(quat_to_matrix(*q), list(t))

    def __mul__(self, o):
        R = [[sum(self.R[i][k] * o.R[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
        t = [sum(self.R[i][k] * o.t[k] for k in range(3)) + self.t[i] for i in range(3)]
        return Pose(R, t)

    def inverse(self):
        Rt = [[self.R[j][i] for j in range(3)] for i in range(3)]
        return Pose(Rt, [-sum(Rt[i][k] * self.t[k] for k in range(3)) for i in range(3)])

    def apply(self, p):
        return [sum(self.R[i][k] * p[k] for k in range(3)) + self.t[i] for i in range(3)]

    def quat(self):
        return matrix_to_quat(self.R)


# base_link -> velodyne: the lidar 0.3 m ahead of and 0.2 m above the body frame, yawed 5 deg.
_c, _s = math.cos(math.radians(5)), math.sin(math.radians(5))
T_BASE_LIDAR = Pose([[_c, -_s, 0], [_s, _c, 0], [0, 0, 1]], [0.3, 0.0, 0.2])


def read_opencv_yaml_matrix(text, key):
    """The data list of `key: !!opencv-matrix` in an OpenCV FileStorage file."""
    at = text.index(key + ":")
    data_at = text.index("data:", at)
    values = text[text.index("[", data_at) + 1:text.index("]", data_at)]
    return [float(v) for v in values.replace("\n", " ").split(",") if v.strip()]


class Session:
    def __init__(self, folder):
        self.folder = folder
        self.poses = []  # (ns, Pose T_world_lidar)
        with open(os.path.join(folder, "trajectory.tum")) as f:
            for line in f:
                if not line.strip() or line.startswith("#"):
                    continue
                c = line.split()
                self.poses.append((ns_from_seconds(c[0]), Pose.from_quat([float(v) for v in c[1:4]],
                                                                         [float(v) for v in c[4:8]])))
        self.images = sorted((int(n.split(".")[0]), os.path.join(folder, "images", n))
                             for n in os.listdir(os.path.join(folder, "images")))
        self.scans = sorted((int(n.split(".")[0]), os.path.join(folder, "scans", n))
                            for n in os.listdir(os.path.join(folder, "scans")))
        text = open(os.path.join(folder, "calibration.yaml")).read()
        self.K = read_opencv_yaml_matrix(text, "camera_matrix")
        self.D = read_opencv_yaml_matrix(text, "distortion_coefficients")
        T = read_opencv_yaml_matrix(text, "T_lidar_camera")
        self.T_lidar_camera = Pose([T[0:3], T[4:7], T[8:11]], [T[3], T[7], T[11]])
        self.width = int(text.split("image_width:")[1].split()[0])
        self.height = int(text.split("image_height:")[1].split()[0])

    def pose_at(self, ns):
        """T_world_lidar at a trajectory stamp (scans are at trajectory stamps)."""
        for t, p in self.poses:
            if t == ns:
                return p
        raise KeyError(ns)

    @staticmethod
    def points(path):
        data = open(path, "rb").read()
        return [struct.unpack_from("<4f", data, i) for i in range(0, len(data), 16)]

    @staticmethod
    def pixels(path, encoding):
        """(bytes, step) of the image in a ROS encoding."""
        img = PILImage.open(path)
        if encoding == "mono8":
            g = img.convert("L")
            return g.tobytes(), g.width
        if encoding in ("rgb8", "bgr8"):
            rgb = img.convert("RGB")
            if encoding == "bgr8":
                r, g, b = rgb.split()
                rgb = PILImage.merge("RGB", (b, g, r))
            return rgb.tobytes(), img.width * 3
        raise ValueError(encoding)
