"""Log writers for a mapping run in the formats of docs/run_formats.md.

``ros1``  ``RUN/run.bag``  (rosbags.rosbag1, ROS1 Noetic message definitions)
``ros2``  ``RUN/bag/``     (rosbags.rosbag2 sqlite3, version 9, ROS2 Humble definitions)
``mcap``  ``RUN/bag/``     (rosbags.rosbag2 mcap storage)
``csv``   ``RUN/frames/<t_ns>.jpg``, ``camera.json``, ``usbl.csv``, ``altimeter.csv``, ``compass.csv``

Every writer takes messages in increasing receive time: ``frame(t_ns, recv_ns, jpeg)``,
``usbl(t_ns, recv_ns, xyz)``, ``altimeter(t_ns, recv_ns, range)``, ``compass(t_ns, recv_ns, q)``;
``header.stamp`` = the sample time ``t_ns``. Bags also get one ``/tf_static`` message (the camera mounting,
REP-103 frames ``base_link`` → ``camera_link`` → ``camera_optical_frame``, the images' frame_id).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from nvsaug.dataset import Camera
from nvsaug.synth.config import LOG_NAMES, TOPICS

FRAME_IDS = {"image": "camera_optical_frame", "camera_info": "camera_optical_frame", "usbl": "world", "altimeter": "altimeter",
             "compass": "base_link"}
TF_TYPE = "tf2_msgs/msg/TFMessage"
MSGTYPES = {
    "image": "sensor_msgs/msg/CompressedImage",
    "camera_info": "sensor_msgs/msg/CameraInfo",
    "usbl": "geometry_msgs/msg/PointStamped",
    "altimeter": "sensor_msgs/msg/Range",
    "compass": "sensor_msgs/msg/Imu",
}


class LogWriter:
    def frame(self, t_ns: int, recv_ns: int, jpeg: bytes) -> None: ...
    def usbl(self, t_ns: int, recv_ns: int, xyz: np.ndarray) -> None: ...
    def altimeter(self, t_ns: int, recv_ns: int, rng: float) -> None: ...
    def compass(self, t_ns: int, recv_ns: int, q: np.ndarray) -> None: ...
    def close(self) -> None: ...


class BagWriter(LogWriter):
    """ROS1 / ROS2 (sqlite3, mcap) bag with standard messages, serialised by rosbags' typestores."""

    def __init__(self, root: Path, fmt: str, camera: Camera, sensor_sigmas: dict[str, float],
                 T_body_camera: np.ndarray | None = None):
        from rosbags.typesys import Stores, get_typestore, get_types_from_msg

        self.fmt = fmt
        self.ros1 = fmt == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if TF_TYPE not in self.ts.types:  # the Noetic store lacks tf2_msgs
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_TYPE))
        self.T_bc = T_body_camera
        path = root / LOG_NAMES[fmt]
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self.w = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer(path, version=9, storage_plugin=plugin)
        self.w.open()
        self.conns = {k: self.w.add_connection(TOPICS[k], MSGTYPES[k], typestore=self.ts) for k in TOPICS}
        self.tf_conn = self.w.add_connection("/tf_static", TF_TYPE, typestore=self.ts) if T_body_camera is not None \
            else None
        self.seq = {k: 0 for k in TOPICS}
        self.camera = camera
        self.sig = sensor_sigmas
        T = self.ts.types
        self.Time = T["builtin_interfaces/msg/Time"]
        self.Header = T["std_msgs/msg/Header"]
        self.CompressedImage = T["sensor_msgs/msg/CompressedImage"]
        self.CameraInfo = T["sensor_msgs/msg/CameraInfo"]
        self.ROI = T["sensor_msgs/msg/RegionOfInterest"]
        self.PointStamped = T["geometry_msgs/msg/PointStamped"]
        self.Point = T["geometry_msgs/msg/Point"]
        self.Range = T["sensor_msgs/msg/Range"]
        self.Imu = T["sensor_msgs/msg/Imu"]
        self.Quaternion = T["geometry_msgs/msg/Quaternion"]
        self.Vector3 = T["geometry_msgs/msg/Vector3"]

    def _header(self, kind: str, t_ns: int):
        stamp = self.Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
        if self.ros1:
            self.seq[kind] += 1
            return self.Header(seq=self.seq[kind], stamp=stamp, frame_id=FRAME_IDS[kind])
        return self.Header(stamp=stamp, frame_id=FRAME_IDS[kind])

    def _tf_static(self, recv_ns: int) -> None:
        """/tf_static (once, before the first message): base_link → camera_link (lever arm, mounting rotation)
        → camera_optical_frame (REP-103 optical rotation)."""
        from nvsaug.geometry import DEFAULT_T_BODY_CAMERA, matrix_to_quat

        R_LINK_OPTICAL = DEFAULT_T_BODY_CAMERA[:3, :3]  # camera_link (x fwd, y left, z up) → optical axes
        self.tf_conn, conn = None, self.tf_conn
        T = self.ts.types
        R_link = self.T_bc[:3, :3] @ R_LINK_OPTICAL.T
        trs = []
        for parent, child, R, t in (("base_link", "camera_link", R_link, self.T_bc[:3, 3]),
                                    ("camera_link", FRAME_IDS["image"], R_LINK_OPTICAL, np.zeros(3))):
            q = matrix_to_quat(R)
            stamp = self.Time(sec=int(recv_ns // 1_000_000_000), nanosec=int(recv_ns % 1_000_000_000))
            hdr = self.Header(seq=0, stamp=stamp, frame_id=parent) if self.ros1 else self.Header(stamp=stamp,
                                                                                                  frame_id=parent)
            trs.append(T["geometry_msgs/msg/TransformStamped"](
                header=hdr, child_frame_id=child, transform=T["geometry_msgs/msg/Transform"](
                    translation=self.Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                    rotation=self.Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])))))
        msg = T[TF_TYPE](transforms=trs)
        data = self.ts.serialize_ros1(msg, TF_TYPE) if self.ros1 else self.ts.serialize_cdr(msg, TF_TYPE)
        self.w.write(conn, int(recv_ns), data)

    def _write(self, kind: str, recv_ns: int, msg) -> None:
        if self.tf_conn is not None:
            self._tf_static(recv_ns)
        mt = MSGTYPES[kind]
        data = self.ts.serialize_ros1(msg, mt) if self.ros1 else self.ts.serialize_cdr(msg, mt)
        self.w.write(self.conns[kind], int(recv_ns), data)

    def frame(self, t_ns, recv_ns, jpeg):
        img = self.CompressedImage(header=self._header("image", t_ns), format="jpeg",
                                   data=np.frombuffer(jpeg, dtype=np.uint8))
        self._write("image", recv_ns, img)
        c = self.camera
        K = np.array([c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1], np.float64)
        P = np.array([c.fx, 0, c.cx, 0, 0, c.fy, c.cy, 0, 0, 0, 1, 0], np.float64)
        D = np.array(list(c.distortion) + [0.0], np.float64)
        arrays = dict(D=D, K=K, R=np.eye(3).ravel(), P=P)
        if not self.ros1:
            arrays = {k.lower(): v for k, v in arrays.items()}
        info = self.CameraInfo(header=self._header("camera_info", t_ns), height=c.height, width=c.width,
                               distortion_model="plumb_bob", binning_x=0, binning_y=0,
                               roi=self.ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False), **arrays)
        self._write("camera_info", recv_ns, info)

    def usbl(self, t_ns, recv_ns, xyz):
        msg = self.PointStamped(header=self._header("usbl", t_ns),
                                point=self.Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])))
        self._write("usbl", recv_ns, msg)

    def altimeter(self, t_ns, recv_ns, rng):
        msg = self.Range(header=self._header("altimeter", t_ns), radiation_type=0, field_of_view=0.1,
                         min_range=0.1, max_range=50.0, range=float(rng))
        self._write("altimeter", recv_ns, msg)

    def compass(self, t_ns, recv_ns, q):
        s_yaw = np.radians(self.sig["compass_yaw_deg"]) ** 2
        s_tilt = np.radians(self.sig["compass_tilt_deg"]) ** 2
        cov = np.diag([s_tilt, s_tilt, s_yaw]).ravel()
        unk = np.zeros(9)
        unk[0] = -1.0  # "not provided" (REP-145)
        msg = self.Imu(header=self._header("compass", t_ns),
                       orientation=self.Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])),
                       orientation_covariance=cov, angular_velocity=self.Vector3(x=0.0, y=0.0, z=0.0),
                       angular_velocity_covariance=unk.copy(), linear_acceleration=self.Vector3(x=0.0, y=0.0, z=0.0),
                       linear_acceleration_covariance=unk.copy())
        self._write("compass", recv_ns, msg)

    def close(self):
        self.w.close()


class CsvWriter(LogWriter):
    """Folder of frames + CSV logs (docs/run_formats.md §2)."""

    def __init__(self, root: Path, camera: Camera):
        from dataclasses import asdict

        self.root = root
        (root / "frames").mkdir(parents=True, exist_ok=True)
        cam = asdict(camera)
        cam = {k: cam[k] for k in ("width", "height", "fx", "fy", "cx", "cy", "distortion")}
        (root / "camera.json").write_text(json.dumps(cam, indent=2) + "\n")
        self.files, self.w = {}, {}
        for kind, header in (("usbl", ["t_ns", "x", "y", "z"]), ("altimeter", ["t_ns", "range"]),
                             ("compass", ["t_ns", "qw", "qx", "qy", "qz"])):
            f = open(root / f"{kind}.csv", "w", newline="")
            self.files[kind] = f
            self.w[kind] = csv.writer(f, lineterminator="\n")
            self.w[kind].writerow(header)

    def frame(self, t_ns, recv_ns, jpeg):
        (self.root / "frames" / f"{int(t_ns)}.jpg").write_bytes(jpeg)

    def usbl(self, t_ns, recv_ns, xyz):
        self.w["usbl"].writerow([int(t_ns)] + [repr(float(v)) for v in xyz])

    def altimeter(self, t_ns, recv_ns, rng):
        self.w["altimeter"].writerow([int(t_ns), repr(float(rng))])

    def compass(self, t_ns, recv_ns, q):
        self.w["compass"].writerow([int(t_ns)] + [repr(float(v)) for v in q])

    def close(self):
        for f in self.files.values():
            f.close()


def open_writer(root: Path, fmt: str, camera: Camera, sensor_sigmas: dict[str, float],
                T_body_camera: np.ndarray | None = None) -> LogWriter:
    """``T_body_camera`` (bags): written to /tf_static; CSV runs carry it in run.json only."""
    if fmt == "csv":
        return CsvWriter(root, camera)
    return BagWriter(root, fmt, camera, sensor_sigmas, T_body_camera)
