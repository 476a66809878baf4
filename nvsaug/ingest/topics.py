"""Find the topics of each sensor in a bag by message type.

A sensor's topic is the one topic whose type is one of :data:`SENSOR_TYPES`; with several candidates
the camera_info topic that shares the image topic's namespace wins, otherwise an :class:`IngestError`
lists the candidates and the flag to pass. An explicit topic must exist and have an accepted type.
"""

from __future__ import annotations

from .config import IngestError
from .navmsgs import DEPTH_TYPES, POSITION_TYPES

SENSOR_TYPES: dict[str, tuple[str, ...]] = {
    "image": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "usbl": POSITION_TYPES,
    "altimeter": ("sensor_msgs/msg/Range",),
    "compass": ("sensor_msgs/msg/Imu",),
    "depth": ("sensor_msgs/msg/FluidPressure",),
}
#: types accepted only when the topic is named explicitly (too common to find by type)
EXPLICIT_TYPES: dict[str, tuple[str, ...]] = {"depth": DEPTH_TYPES}
FLAGS = {s: f"--{s.replace('_', '-')}-topic" for s in SENSOR_TYPES}


def _namespace(topic: str) -> str:
    return topic.rsplit("/", 1)[0]


def find_topics(bag: str, topic_types: dict[str, str], explicit: dict[str, str | None],
                need: tuple[str, ...] = ("image", "camera_info", "usbl", "altimeter", "compass")) -> dict[str, str]:
    """Map each sensor in ``need`` to a topic. ``topic_types``: topic → message type (from the bag)."""
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(topic_types.items())) or "none"
    out: dict[str, str] = {}
    for sensor in need:
        types = SENSOR_TYPES[sensor]
        flag = FLAGS[sensor]
        want = explicit.get(sensor)
        if want:
            if want not in topic_types:
                raise IngestError(f"{bag}: topic {want!r} given by {flag} is not in the bag; topics: {listing}")
            ok_types = EXPLICIT_TYPES.get(sensor, types)
            if topic_types[want] not in ok_types:
                raise IngestError(f"{bag}: topic {want!r} ({flag}) has type {topic_types[want]}, expected one of "
                                  f"{', '.join(ok_types)}")
            out[sensor] = want
            continue
        cands = sorted(t for t, m in topic_types.items() if m in types)
        if sensor == "camera_info" and len(cands) > 1 and "image" in out:
            near = [c for c in cands if out["image"].startswith(_namespace(c) + "/")]
            if len(near) == 1:
                cands = near
        if not cands:
            raise IngestError(f"{bag}: no {sensor} topic (message type {' or '.join(types)}); topics in the bag: "
                              f"{listing}. Record it, or pass {flag} TOPIC"
                              + (" or --intrinsics camera.json" if sensor == "camera_info" else ""))
        if len(cands) > 1:
            raise IngestError(f"{bag}: several {sensor} topics: {', '.join(cands)}; choose one with {flag} TOPIC")
        out[sensor] = cands[0]
    return out
