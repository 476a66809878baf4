"""Read a ROS1 ``.bag`` or a ROS2 (sqlite3 / mcap) bag folder with ``rosbags.highlevel.AnyReader``.

Message fields used (``docs/run_formats.md``): image ``header.stamp`` + data; CameraInfo ``width, height,
k, d`` (ROS1 ``K, D``); USBL ``point`` / ``pose.position`` x, y; Range ``range`` (with ``min_range`` /
``max_range`` validity); Imu ``orientation`` (``orientation_covariance[0] == -1`` = none).
Time of a message = ``header.stamp``; the bag receive time when the stamp is zero (counted).

Two passes over the image topic: the first reads stamps only, :meth:`FrameSource.fetch` re-reads just
the frames that sampling asks for, so a long run is never held in memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from nvsaug.dataset import Camera

from .calib import lens_model
from .config import IngestConfig, IngestError
from .streams import FramePayload, FrameSource, RunInput, Stream, make_stream, order_stamps
from .navmsgs import depth_value, geodetic_to_enu, navsat_alt, position_row
from .tf import TfTree, transform_to_T
from .topics import SENSOR_TYPES, find_topics

TF_TYPE = "tf2_msgs/msg/TFMessage"

_REPAIR = {"ros1": "`rosbag reindex FILE` (or re-record/re-export the bag)",
           "ros2-sqlite3": "`sqlite3 FILE.db3 .recover` then `ros2 bag reindex DIR` (or re-export the bag)",
           "ros2-mcap": "`mcap recover FILE.mcap -o fixed.mcap` (or re-export the bag)"}


def _fix(kind: str) -> str:
    return f"the bag may be truncated (recording interrupted) or is not a bag; repair it with {_REPAIR[kind]}"


def bag_kind(path: Path) -> str:
    """"ros1" for a ``.bag`` file; "ros2-sqlite3" / "ros2-mcap" for a folder with ``metadata.yaml``."""
    if path.is_file() and path.suffix == ".bag":
        return "ros1"
    meta = path / "metadata.yaml"
    if path.is_dir() and meta.is_file():
        text = meta.read_text(errors="replace")
        return "ros2-mcap" if "mcap" in text else "ros2-sqlite3"
    raise IngestError(f"{path}: not a ROS1 .bag file nor a ROS2 bag folder (with metadata.yaml)")


def _stamp_ns(msg) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _field(msg, *names):
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(names[0])


class _Bag:
    """Context manager around AnyReader that turns reader failures into :class:`IngestError`."""

    def __init__(self, path: Path, kind: str):
        self.path, self.kind = path, kind

    def __enter__(self):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS1_NOETIC if self.kind == "ros1" else Stores.ROS2_HUMBLE)
        try:
            self.reader = AnyReader([self.path], default_typestore=store)
            self.reader.open()
        except IngestError:
            raise
        except Exception as e:  # rosbags raises several types (ReaderError, sqlite3, struct, KeyError ...)
            raise IngestError(f"{self.path}: cannot open bag ({type(e).__name__}: {e}); {_fix(self.kind)}") from None
        return self.reader

    def __exit__(self, *exc):
        try:
            self.reader.close()
        except Exception:
            pass
        return False


def _messages(reader, path: Path, topic: str, kind: str):
    """Yield (ordinal, bag_time_ns, message) of one topic; decode failures name the topic and ordinal."""
    conns = [c for c in reader.connections if c.topic == topic]
    i = -1
    try:
        for conn, bag_t, raw in reader.messages(connections=conns):
            i += 1
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as e:
                raise IngestError(f"{path}: topic {topic}, message #{i}: cannot decode {conn.msgtype} "
                                  f"({type(e).__name__}: {e}); {_fix(kind)}") from None
            yield i, int(bag_t), msg
    except IngestError:
        raise
    except Exception as e:
        raise IngestError(f"{path}: topic {topic}: reading failed after {i + 1} messages "
                          f"({type(e).__name__}: {e}); {_fix(kind)}") from None


def _camera_from_info(msg, where: str, warnings: list[str]) -> Camera:
    K = np.asarray(_field(msg, "k", "K"), dtype=np.float64).reshape(-1)
    D = [float(v) for v in _field(msg, "d", "D")]
    model = str(msg.distortion_model or "").strip()
    if K.size != 9 or not np.all(np.isfinite(K)) or K[0] <= 0 or K[4] <= 0:
        raise IngestError(f"{where}: field k = {K.tolist()} is not a calibrated camera matrix (fx, fy must be > 0); "
                          "calibrate the camera or pass --intrinsics camera.json")
    if int(msg.width) <= 0 or int(msg.height) <= 0:
        raise IngestError(f"{where}: width/height are {msg.width}x{msg.height}; pass --intrinsics camera.json")
    if model not in ("", "plumb_bob", "rational_polynomial", "equidistant"):
        raise IngestError(f"{where}: distortion_model {model!r} is not supported (plumb_bob, rational_polynomial, "
                          "equidistant); undistort the images or pass --intrinsics camera.json")
    fisheye = model == "equidistant"
    dist = (D + [0.0] * 4)[:4]
    if any(abs(v) > 1e-12 for v in D[4:]):
        warnings.append(f"{where}: distortion terms beyond {'k1..k4' if fisheye else 'k1,k2,p1,p2'} ({D[4:]}) are "
                        "ignored")
    return Camera(int(msg.width), int(msg.height), float(K[0]), float(K[4]), float(K[2]), float(K[5]), dist,
                  lens_model(dist, fisheye))


def _image_payload(msg, msgtype: str, where: str) -> FramePayload:
    if msgtype.endswith("CompressedImage"):
        data = bytes(msg.data)
        if data[:2] == b"\xff\xd8":
            return FramePayload("jpg", data, where)
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            return FramePayload("png", data, where)
        return FramePayload("bad", f"data is neither JPEG nor PNG (format field {msg.format!r})", where)
    enc = str(msg.encoding).lower()
    ch = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}.get(enc)
    if ch is None:
        raise IngestError(f"{where}: sensor_msgs/Image encoding {msg.encoding!r} is not supported; record "
                          "rgb8, bgr8, mono8 (or rgba8/bgra8) images or compressed JPEG")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * ch or buf.size < h * step:
        return FramePayload("bad", f"data has {buf.size} bytes, expected height*step = {h}*{step}", where)
    img = buf[: h * step].reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    if ch == 1:
        img = np.repeat(img, 3, axis=2)
    elif enc.startswith("bgr"):
        img = img[:, :, [2, 1, 0]]
    else:
        img = img[:, :, :3]
    return FramePayload("raw", np.ascontiguousarray(img), where)


def _z_kind(conf: IngestConfig, topic_types: dict[str, str]) -> str:
    """"altimeter" or "depth": the sensor world z comes from (``conf.z_source``; auto prefers an altimeter)."""
    if conf.z_source != "auto":
        return conf.z_source
    types = set(topic_types.values())
    if conf.altimeter_topic or "sensor_msgs/msg/Range" in types:
        return "altimeter"
    if conf.depth_topic or "sensor_msgs/msg/FluidPressure" in types:
        return "depth"
    return "altimeter"


def _read_tf(reader, path: Path, kind: str, topic_types: dict[str, str]) -> TfTree | None:
    tf_topics = sorted(t for t, m in topic_types.items() if m == TF_TYPE)
    if not tf_topics:
        return None
    tree = TfTree()
    for topic in tf_topics:
        static = topic.rstrip("/").endswith("tf_static")
        for i, _bt, msg in _messages(reader, path, topic, kind):
            for j, tr in enumerate(msg.transforms):
                try:
                    T = transform_to_T(tr.transform)
                except ValueError as e:
                    raise IngestError(f"{path}: topic {topic}, message #{i}, transform {j} "
                                      f"({tr.header.frame_id} → {tr.child_frame_id}): {e}; fix the tf publisher") \
                        from None
                tree.add(tr.header.frame_id, tr.child_frame_id, T, static, topic)
    return tree


def _geo_origin(conf: IngestConfig, run_meta: dict, rows: list, alts: list, ok: list, where: str):
    if conf.geo_origin is not None:
        return tuple(float(v) for v in conf.geo_origin), "--geo-origin"
    if "geo_origin" in run_meta:
        o = run_meta["geo_origin"]
        try:
            o = [float(v) for v in o] + [0.0] * (3 - len(o))
        except (TypeError, ValueError):
            o = []
        if len(o) != 3:
            raise IngestError(f"run.json, field 'geo_origin': expected [lat, lon] or [lat, lon, alt], got "
                              f"{run_meta['geo_origin']!r}")
        return tuple(o), "run.json"
    for r, a, good in zip(rows, alts, ok):
        if good and np.isfinite(r[0]) and np.isfinite(r[1]):
            return (float(r[0]), float(r[1]), float(a)), "first fix"
    raise IngestError(f"{where}: no NavSatFix with a fix (status >= 0); pass --usbl-topic with another position "
                      "topic")


_EMPTY_COLS = {"usbl": 4, "altimeter": 1, "depth": 1, "compass": 4}


@dataclass
class _SensorRows:
    """Per-message fields of one sensor topic as read: stamps, bag times, value rows, flags, NavSatFix altitudes."""

    t: list = field(default_factory=list)
    bag_t: list = field(default_factory=list)
    rows: list = field(default_factory=list)
    extra: list = field(default_factory=list)
    alts: list = field(default_factory=list)
    frame: str | None = None  # first position frame_id (usbl)


def _read_sensor_rows(reader, path: Path, kind: str, sensor: str, topic: str, mt: str,
                      conf: IngestConfig) -> _SensorRows:
    """Read the fields of ``sensor`` from every message of ``topic`` (message type ``mt``)."""
    out = _SensorRows()
    t, bag_t, rows, extra, alts = out.t, out.bag_t, out.rows, out.extra, out.alts
    for i, bt, msg in _messages(reader, path, topic, kind):
        try:
            t.append(_stamp_ns(msg) if hasattr(msg, "header") else 0)
            bag_t.append(bt)
            if sensor == "usbl":
                row, frame, ok = position_row(msg, mt)
                rows.append(row)
                extra.append(not ok)
                if frame and out.frame is None:
                    out.frame = frame
                if mt.endswith("NavSatFix"):
                    alts.append(navsat_alt(msg))
            elif sensor == "depth":
                rows.append((depth_value(msg, mt, conf.surface_pressure_pa, conf.water_density),))
            elif sensor == "altimeter":
                rows.append((msg.range,))
                lo, hi = float(msg.min_range), float(msg.max_range)
                r = float(msg.range)
                extra.append(hi > lo and np.isfinite(r) and not (lo <= r <= hi))
            elif sensor == "compass":
                o = msg.orientation
                rows.append((o.w, o.x, o.y, o.z))
                extra.append(float(msg.orientation_covariance[0]) == -1.0)
        except AttributeError as e:
            raise IngestError(f"{path}: topic {topic}, message #{i}: missing field {e}; "
                              f"expected {', '.join(SENSOR_TYPES[sensor])}") from None
    return out


def _collect(reader, path: Path, kind: str, sensor: str, topic: str, mt: str, conf: IngestConfig,
             run_meta: dict) -> tuple[Stream, str | None, dict]:
    """The stream of one sensor topic, its first position frame_id (usbl) and the geodetic origin used (NavSatFix)."""
    raw = _read_sensor_rows(reader, path, kind, sensor, topic, mt, conf)
    rows, extra, alts = raw.rows, raw.extra, raw.alts
    geo: dict = {}
    t = np.asarray(raw.t, dtype=np.int64)
    zero = t == 0
    t[zero] = np.asarray(raw.bag_t, dtype=np.int64)[zero] if len(t) else t[zero]
    vals = np.asarray(rows, dtype=np.float64).reshape(len(t), -1 if rows else _EMPTY_COLS[sensor])
    invalid = {}
    if sensor == "usbl":
        invalid["no_fix"] = np.asarray(extra, dtype=bool)
        if mt.endswith("NavSatFix") and len(vals):
            origin, src = _geo_origin(conf, run_meta, rows, alts, [not e for e in extra], f"{path}:{topic}")
            geo.update(origin=origin, source=src)
            vals[:, :2] = geodetic_to_enu(vals[:, 0], vals[:, 1], alts, origin)[:, :2]
    if sensor == "altimeter":
        invalid["out_of_range"] = np.asarray(extra, dtype=bool)
    if sensor == "compass":
        invalid["no_orientation"] = np.asarray(extra, dtype=bool)
    st = make_stream(sensor, f"{path}:{topic}", t, vals, strict=False, invalid=invalid,
                     quat_tol=conf.max_quat_norm_error)
    if zero.any():
        st.notes["stamp_from_bag_time"] = int(zero.sum())
    if len(st.t_ns) == 0:
        raise IngestError(f"{path}: topic {topic} has no usable {sensor} samples "
                          f"({st.read} read, skipped {st.skipped or 'none'})")
    return st, raw.frame, geo


def _read_camera(reader, path: Path, kind: str, topic: str, warnings: list[str]) -> Camera:
    """The camera of the first CameraInfo message of ``topic``."""
    camera = None
    for i, _bt, msg in _messages(reader, path, topic, kind):
        camera = _camera_from_info(msg, f"{path}: topic {topic}, message #{i}", warnings)
        break
    if camera is None:
        raise IngestError(f"{path}: topic {topic} has no messages; pass --intrinsics camera.json")
    return camera


def _image_stamps(reader, path: Path, kind: str, img_topic: str) -> tuple[list, list, str | None]:
    """First pass over the image topic: header stamps, bag times and the first camera frame_id."""
    stamps, bag_ts, cam_frames = [], [], []
    for _i, bt, msg in _messages(reader, path, img_topic, kind):
        stamps.append(_stamp_ns(msg))
        bag_ts.append(bt)
        if not cam_frames and msg.header.frame_id:
            cam_frames.append(str(msg.header.frame_id))
    return stamps, bag_ts, cam_frames[0] if cam_frames else None


def _frame_source(path: Path, kind: str, img_topic: str, img_type: str, stamps: list, bag_ts: list) -> FrameSource:
    """Frames in time order; :meth:`FrameSource.fetch` re-opens the bag and decodes only the requested frames."""
    t = np.asarray(stamps, dtype=np.int64)
    zero = t == 0
    if zero.any():
        t[zero] = np.asarray(bag_ts, dtype=np.int64)[zero]
    notes: dict[str, int] = {}
    order = order_stamps(t, f"{path}:{img_topic}", strict=False, counts=notes)
    if zero.any():
        notes["stamp_from_bag_time"] = int(zero.sum())
    ordinal_of = order  # frame index k ↔ message ordinal order[k]

    def fetch(indices: set[int]) -> Iterator[tuple[int, FramePayload]]:
        want = {int(ordinal_of[k]): k for k in indices}
        if not want:
            return
        with _Bag(path, kind) as rd:
            for i, _bt, msg in _messages(rd, path, img_topic, kind):
                k = want.pop(i, None)
                if k is not None:
                    yield k, _image_payload(msg, img_type, f"{path}: topic {img_topic}, message #{i} "
                                            f"(t_ns={t[ordinal_of[k]]})")
                if not want:
                    break

    frames = FrameSource(f"{path}:{img_topic}", t[order], fetch, read=len(t), notes=notes)
    if len(frames.t_ns) == 0:
        raise IngestError(f"{path}: image topic {img_topic} has no messages")
    return frames


def read_bag(path: Path, conf: IngestConfig, run_meta: dict) -> RunInput:
    kind = bag_kind(path)
    explicit = {"image": conf.image_topic, "camera_info": conf.camera_info_topic, "usbl": conf.usbl_topic,
                "altimeter": conf.altimeter_topic, "compass": conf.compass_topic, "depth": conf.depth_topic}
    warnings: list[str] = []
    with _Bag(path, kind) as reader:
        topic_types = {name: info.msgtype for name, info in reader.topics.items() if info.msgtype}
        z_kind = _z_kind(conf, topic_types)
        need = tuple(["image"] + ([] if conf.intrinsics else ["camera_info"]) + ["usbl", z_kind, "compass"])
        topics = find_topics(str(path), topic_types, explicit, need)
        tree = _read_tf(reader, path, kind, topic_types)

        def collect(sensor: str):
            return _collect(reader, path, kind, sensor, topics[sensor], topic_types[topics[sensor]], conf, run_meta)

        (usbl, pos_frame, geo), (alt, _, _), (comp, _, _) = collect("usbl"), collect(z_kind), collect("compass")

        camera = None
        if "camera_info" in topics:
            camera = _read_camera(reader, path, kind, topics["camera_info"], warnings)

        img_topic = topics["image"]
        img_type = topic_types[img_topic]
        stamps, bag_ts, cam_frame = _image_stamps(reader, path, kind, img_topic)
    frames = _frame_source(path, kind, img_topic, img_type, stamps, bag_ts)
    return RunInput(kind, str(path), frames, camera, usbl, alt, comp, run_meta, topics, warnings, z_kind=z_kind,
                    position_type=topic_types[topics["usbl"]], position_frame=pos_frame,
                    camera_frame=cam_frame, tf=tree, geo_origin=geo.get("origin"),
                    geo_origin_source=geo.get("source"))
