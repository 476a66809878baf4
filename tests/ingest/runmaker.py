"""Small mapping runs for ingest tests, written without nvsaug.synth (no rendering: textured noise frames).

``make_run()`` returns the streams as plain arrays (tests mutate them to inject faults), and
``write_run(streams, path, fmt)`` writes them literally as ROS1 / ROS2 sqlite3 / ROS2 mcap / CSV folder.
Truth: body moves at ~0.3 m/s on a gentle curve at z ≈ −3 m; the camera pose is
``T_wb · DEFAULT_T_BODY_CAMERA``. Sensor noise: USBL σ 0.05 m/axis, altimeter σ 0.01 m, compass ≈0.3°.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import cv2
import numpy as np

from nvsaug.geometry import (DEFAULT_T_BODY_CAMERA, T_to_pose, body_to_camera_pose, pose_to_T, quat_multiply,
                             yaw_pitch_roll_to_quat)

T0 = 1_700_000_000_000_000_000
SEABED_Z = -6.0
TOPICS = {"image": "/camera/image/compressed", "camera_info": "/camera/camera_info", "usbl": "/usbl/position",
          "altimeter": "/altimeter", "compass": "/compass/imu"}
USBL_SIGMA, ALT_SIGMA, COMPASS_SIGMA_DEG = 0.05, 0.01, 0.3


def truth(t_s: np.ndarray):
    x = 0.3 * t_s
    y = 0.5 * np.sin(0.2 * t_s)
    z = -3.0 + 0.1 * np.sin(0.5 * t_s)
    yaw = 0.1 * np.cos(0.2 * t_s)
    q = yaw_pitch_roll_to_quat(yaw, 0.05 * np.sin(0.3 * t_s), 0.02 * np.cos(0.4 * t_s))
    return np.column_stack([x, y, z]), q


def _stamps(rate, seconds, phase):
    n = int(np.floor((seconds - phase) * rate)) + 1
    return T0 + int(phase * 1e9) + np.arange(n, dtype=np.int64) * int(round(1e9 / rate))


def make_run(seconds=6.0, camera_hz=10.0, usbl_hz=2.0, seed=0, outliers=(), width=64, height=48):
    rng = np.random.default_rng(seed)
    s = {}
    t = _stamps(camera_hz, seconds, 0.05)
    frames = []
    base = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    for i in range(len(t)):
        img = np.roll(base, i, axis=1)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        frames.append(buf.tobytes())
    s["image"] = {"t": t, "data": frames}
    p, q = truth((t - T0) / 1e9)
    T_wc = body_to_camera_pose(pose_to_T(p, q), DEFAULT_T_BODY_CAMERA)
    s["gt"] = dict(zip(("t", "pos", "quat"), (t, *T_to_pose(T_wc))))
    s["camera"] = {"width": width, "height": height, "fx": 50.0, "fy": 51.0, "cx": 31.5, "cy": 23.5,
                   "distortion": [0.01, -0.002, 0.0005, 0.0001]}
    tu = _stamps(usbl_hz, seconds + 0.2, 0.0)  # sensors outlast the camera a little
    pu, _ = truth((tu - T0) / 1e9)
    xy = pu[:, :2] + rng.normal(0, USBL_SIGMA, (len(tu), 2))
    for i in outliers:
        xy[i] += [4.0, -3.0]
    s["usbl"] = {"t": tu, "xy": xy}
    ta = _stamps(10.0, seconds + 0.2, 0.02)
    pa, _ = truth((ta - T0) / 1e9)
    s["altimeter"] = {"t": ta, "range": pa[:, 2] - SEABED_Z + rng.normal(0, ALT_SIGMA, len(ta))}
    tc = _stamps(20.0, seconds + 0.2, 0.01)
    _, qc = truth((tc - T0) / 1e9)
    d = np.radians(COMPASS_SIGMA_DEG)
    dq = yaw_pitch_roll_to_quat(*(rng.normal(0, d, len(tc)) for _ in range(3)))
    s["compass"] = {"t": tc, "q": quat_multiply(qc, dq)}
    s["run_json"] = {"seabed_z": SEABED_Z, "T_body_camera": DEFAULT_T_BODY_CAMERA.tolist()}
    s["topics"] = dict(TOPICS)
    s["raw_image"] = False
    return s


def clone(s):
    return copy.deepcopy(s)


# ------------------------------------------------------------------------------------------------
# writers
# ------------------------------------------------------------------------------------------------


class _Msgs:
    def __init__(self, ros1: bool):
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        self.T = self.ts.types

    def header(self, t_ns, frame="rov"):
        Time = self.T["builtin_interfaces/msg/Time"]
        st = Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
        H = self.T["std_msgs/msg/Header"]
        return H(seq=0, stamp=st, frame_id=frame) if self.ros1 else H(stamp=st, frame_id=frame)

    def compressed(self, t, data, frame="rov"):
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(t, frame), format="jpeg",
                                                          data=np.frombuffer(data, np.uint8))

    def tf(self, t, edges):
        """TFMessage of ``(parent, child, xyz, q_wxyz)`` edges."""
        from rosbags.typesys import get_types_from_msg

        if "tf2_msgs/msg/TFMessage" not in self.T:
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        V, Q = self.T["geometry_msgs/msg/Vector3"], self.T["geometry_msgs/msg/Quaternion"]
        trs = [self.T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, parent), child_frame_id=child, transform=self.T["geometry_msgs/msg/Transform"](
                translation=V(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                rotation=Q(w=float(q[0]), x=float(q[1]), y=float(q[2]), z=float(q[3]))))
            for parent, child, xyz, q in edges]
        return self.T["tf2_msgs/msg/TFMessage"](transforms=trs)

    def _cov6(self, std):
        c = np.zeros(36)
        c[0], c[7], c[14] = std[0] ** 2, std[1] ** 2, 0.01
        return c

    def posecov(self, t, x, y, std, q=(1.0, 0.0, 0.0, 0.0)):
        P, Q = self.T["geometry_msgs/msg/Point"], self.T["geometry_msgs/msg/Quaternion"]
        pose = self.T["geometry_msgs/msg/Pose"](position=P(x=float(x), y=float(y), z=0.0),
                                                orientation=Q(w=q[0], x=q[1], y=q[2], z=q[3]))
        pc = self.T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=self._cov6(std))
        return self.T["geometry_msgs/msg/PoseWithCovarianceStamped"](header=self.header(t, "map"), pose=pc)

    def odom(self, t, x, y, std, child):
        pc = self.posecov(t, x, y, std).pose
        V = self.T["geometry_msgs/msg/Vector3"]
        tw = self.T["geometry_msgs/msg/TwistWithCovariance"](
            twist=self.T["geometry_msgs/msg/Twist"](linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        return self.T["nav_msgs/msg/Odometry"](header=self.header(t, "odom"), child_frame_id=child, pose=pc, twist=tw)

    def navsat(self, t, lat, lon, alt, std, status=0):
        st = self.T["sensor_msgs/msg/NavSatStatus"](status=status, service=1)
        cov = np.diag([std[0] ** 2, std[1] ** 2, 1.0]).reshape(-1)
        return self.T["sensor_msgs/msg/NavSatFix"](header=self.header(t, "gps"), status=st, latitude=float(lat),
                                                   longitude=float(lon), altitude=float(alt), position_covariance=cov,
                                                   position_covariance_type=2)

    def pressure(self, t, pa):
        return self.T["sensor_msgs/msg/FluidPressure"](header=self.header(t, "depth"), fluid_pressure=float(pa),
                                                       variance=0.0)

    def image(self, t, rgb):
        h, w = rgb.shape[:2]
        return self.T["sensor_msgs/msg/Image"](header=self.header(t), height=h, width=w, encoding="rgb8",
                                                is_bigendian=0, step=w * 3, data=rgb.reshape(-1).copy())

    def camera_info(self, t, c):
        K = np.array([c["fx"], 0, c["cx"], 0, c["fy"], c["cy"], 0, 0, 1.0])
        D = np.array(list(c["distortion"]) + [0.0])
        R = np.eye(3).reshape(-1)
        P = np.array([c["fx"], 0, c["cx"], 0, 0, c["fy"], c["cy"], 0, 0, 0, 1.0, 0])
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                          do_rectify=False)
        kw = dict(header=self.header(t), height=c["height"], width=c["width"], distortion_model="plumb_bob",
                  binning_x=0, binning_y=0, roi=roi)
        kw.update(dict(D=D, K=K, R=R, P=P) if self.ros1 else dict(d=D, k=K, r=R, p=P))
        return self.T["sensor_msgs/msg/CameraInfo"](**kw)

    def point(self, t, x, y):
        P = self.T["geometry_msgs/msg/Point"]
        return self.T["geometry_msgs/msg/PointStamped"](header=self.header(t), point=P(x=float(x), y=float(y), z=0.0))

    def pose(self, t, x, y):
        P, Q = self.T["geometry_msgs/msg/Point"], self.T["geometry_msgs/msg/Quaternion"]
        pose = self.T["geometry_msgs/msg/Pose"](position=P(x=float(x), y=float(y), z=0.0),
                                                orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0))
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(t), pose=pose)

    def range(self, t, r):
        return self.T["sensor_msgs/msg/Range"](header=self.header(t), radiation_type=1, field_of_view=0.1,
                                                min_range=0.1, max_range=50.0, range=float(r))

    def imu(self, t, q):
        Q, V = self.T["geometry_msgs/msg/Quaternion"], self.T["geometry_msgs/msg/Vector3"]
        z = np.zeros(9)
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(t), orientation=Q(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])),
            orientation_covariance=z.copy(), angular_velocity=V(x=0.0, y=0.0, z=0.0),
            angular_velocity_covariance=z.copy(), linear_acceleration=V(x=0.0, y=0.0, z=0.0),
            linear_acceleration_covariance=z.copy())


def _messages(s, m: _Msgs):
    """(bag_time, topic, msgtype, msg) sorted by bag time.

    Receive order per topic is always increasing (sorted stamps + 5 ms): swapping two header stamps in
    a stream models a driver that stamps out of order.
    """
    out = []
    lat = 5_000_000

    def recv(t):
        return np.sort(np.asarray(t, dtype=np.int64)) + lat

    tp = s["topics"]
    img = s["image"]
    if s.get("tf_static"):
        out.append((int(img["t"][0]) - 1, "/tf_static", "tf2_msgs/msg/TFMessage", m.tf(int(img["t"][0]), s["tf_static"])))
    for bt, t, d in zip(recv(img["t"]), img["t"], img["data"]):
        if s["raw_image"]:
            rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            out.append((bt, tp["image"], "sensor_msgs/msg/Image", m.image(t, rgb)))
        else:
            out.append((bt, tp["image"], "sensor_msgs/msg/CompressedImage",
                        m.compressed(t, d, s.get("image_frame", "rov"))))
    if tp.get("camera_info"):
        for t in img["t"][::10]:
            out.append((t + lat, tp["camera_info"], "sensor_msgs/msg/CameraInfo", m.camera_info(t, s["camera"])))
    kind = s.get("usbl_msg", "pose" if s.get("usbl_pose") else "point")
    u = s["usbl"]
    std = u.get("std", np.full((len(u["t"]), 2), 0.05))
    for i, (bt, t, (x, y)) in enumerate(zip(recv(u["t"]), u["t"], u["xy"])):
        if kind == "pose":
            out.append((bt, tp["usbl"], "geometry_msgs/msg/PoseStamped", m.pose(t, x, y)))
        elif kind == "posecov":
            out.append((bt, tp["usbl"], "geometry_msgs/msg/PoseWithCovarianceStamped", m.posecov(t, x, y, std[i])))
        elif kind == "odom":
            out.append((bt, tp["usbl"], "nav_msgs/msg/Odometry", m.odom(t, x, y, std[i], s.get("odom_child", "base_link"))))
        elif kind == "navsat":
            lat, lon = u["latlon"][i]
            out.append((bt, tp["usbl"], "sensor_msgs/msg/NavSatFix", m.navsat(t, lat, lon, 0.0, std[i])))
        else:
            out.append((bt, tp["usbl"], "geometry_msgs/msg/PointStamped", m.point(t, x, y)))
    if tp.get("altimeter"):
        for bt, t, r in zip(recv(s["altimeter"]["t"]), s["altimeter"]["t"], s["altimeter"]["range"]):
            out.append((bt, tp["altimeter"], "sensor_msgs/msg/Range", m.range(t, r)))
    if s.get("pressure"):
        for bt, t, pa in zip(recv(s["pressure"]["t"]), s["pressure"]["t"], s["pressure"]["pa"]):
            out.append((bt, "/depth/pressure", "sensor_msgs/msg/FluidPressure", m.pressure(t, pa)))
    for bt, t, q in zip(recv(s["compass"]["t"]), s["compass"]["t"], s["compass"]["q"]):
        out.append((bt, tp["compass"], "sensor_msgs/msg/Imu", m.imu(t, q)))
    for extra in s.get("extra_topics", []):  # (topic, sensor) duplicates of a stream on another topic
        topic, sensor = extra
        out += [(bt, topic, ty, msg) for bt, tpc, ty, msg in list(out) if tpc == tp[sensor]]
    out.sort(key=lambda r: (r[0], r[1]))
    return out


def write_run(s, path: Path, fmt: str) -> Path:
    """Write the run folder ``path`` (run.json + the log); returns the folder."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    if s.get("run_json") is not None:
        (path / "run.json").write_text(json.dumps(s["run_json"]))
    if fmt == "csv":
        _write_csv(s, path)
        return path
    m = _Msgs(ros1=fmt == "ros1")
    msgs = _messages(s, m)
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        with Writer(path / "run.bag") as w:
            conns = {}
            for bt, topic, ty, msg in msgs:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, ty, typestore=m.ts)
                w.write(conns[topic], int(bt), m.ts.serialize_ros1(msg, ty))
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
    with Writer(path / "bag", version=9, storage_plugin=plugin) as w:
        conns = {}
        for bt, topic, ty, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, ty, typestore=m.ts)
            w.write(conns[topic], int(bt), m.ts.serialize_cdr(msg, ty))
    return path


def _write_csv(s, path: Path):
    (path / "frames").mkdir(exist_ok=True)
    for t, d in zip(s["image"]["t"], s["image"]["data"]):
        (path / "frames" / f"{int(t)}.jpg").write_bytes(d)
    (path / "camera.json").write_text(json.dumps(s["camera"]))

    def rows(name, header, cols):
        lines = [",".join(header)] + [",".join([str(int(r[0]))] + [repr(float(v)) for v in r[1:]])
                                      for r in zip(*cols)]
        (path / name).write_text("\n".join(lines) + "\n")

    u, a, c = s["usbl"], s["altimeter"], s["compass"]
    rows("usbl.csv", ["t_ns", "x", "y"], [u["t"], u["xy"][:, 0], u["xy"][:, 1]])
    rows("altimeter.csv", ["t_ns", "range"], [a["t"], a["range"]])
    rows("compass.csv", ["t_ns", "qw", "qx", "qy", "qz"], [c["t"], *c["q"].T])
