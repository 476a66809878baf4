"""Check one camera frame before it enters a dataset.

JPEG: must start with SOI ``FFD8`` and end with EOI ``FFD9`` (trailing zero padding allowed) — a
truncated frame fails here even though OpenCV would decode it with a grey tail — and must decode.
PNG: must decode. Raw frames are already pixel arrays. A frame whose size differs from the
intrinsics is an error (wrong calibration for this run), not a skip.
"""

from __future__ import annotations

import numpy as np

from nvsaug.dataset import Camera
from nvsaug.files import ImageError, check_header

from .config import IngestError
from .streams import FramePayload


def check_frame(p: FramePayload, camera: Camera) -> str | None:
    """None if usable, else the reason it is corrupt. Raises :class:`IngestError` on a size mismatch."""
    import cv2

    if p.fmt == "bad":
        return str(p.data)
    if p.fmt == "raw":
        h, w = p.data.shape[:2]
    else:
        data = bytes(p.data)
        if p.fmt == "jpg":
            if data[:2] != b"\xff\xd8":
                return "not a JPEG (no FFD8 start marker)"
            if data.rstrip(b"\x00")[-2:] != b"\xff\xd9":
                return "truncated JPEG (no FFD9 end marker)"
        try:
            check_header(data, p.where)  # the decoded-size limit, from the header, before decoding
        except ImageError as e:
            return e.reason if e.oversize else f"cannot decode {p.fmt.upper()}"
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            return f"cannot decode {p.fmt.upper()}"
        h, w = img.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise IngestError(f"{p.where}: frame is {w}x{h} but the intrinsics are for {camera.width}x{camera.height}; "
                          "pass --intrinsics camera.json calibrated at this resolution")
    return None


def frame_size(p: FramePayload) -> tuple[int, int] | None:
    """(width, height) of a frame, None when it does not decode."""
    import cv2

    if p.fmt == "raw":
        return int(p.data.shape[1]), int(p.data.shape[0])
    if p.fmt == "bad":
        return None
    img = cv2.imdecode(np.frombuffer(bytes(p.data), np.uint8), cv2.IMREAD_UNCHANGED)
    return None if img is None else (int(img.shape[1]), int(img.shape[0]))


def first_frame_size(frames, tries: int = 5) -> tuple[int, int] | None:
    """Size of the first decodable frame among the first ``tries`` of a :class:`FrameSource`."""
    n = min(tries, len(frames.t_ns))
    got = dict(frames.fetch(set(range(n))))
    for k in range(n):
        if k in got:
            sz = frame_size(got[k])
            if sz is not None:
                return sz
    return None
