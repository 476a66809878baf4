"""Write ingest's files (frames, JSON) into the stage's build folder (:mod:`nvsaug.stage` stages and swaps it in)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nvsaug.dataset import write_image
from nvsaug.files import confined_path

from .streams import FramePayload

REPORT = "ingest_report.json"




def write_frame(tmp: Path, t_ns: int, p: FramePayload) -> str:
    """Write a frame as ``images/<t_ns>.jpg`` / ``.png``; encoded input is copied byte for byte.

    Plain writes (no per-file fsync): the whole folder is the unit of atomicity (renamed at the end).
    """
    if p.fmt in ("jpg", "png"):
        name = f"{int(t_ns)}.{p.fmt}"
        confined_path(tmp / "images", name).write_bytes(bytes(p.data))
    else:
        name = f"{int(t_ns)}.png"
        write_image(confined_path(tmp / "images", name), p.data)
    return name










def to_jsonable(o):
    if isinstance(o, dict):
        return {str(k): to_jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [to_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    return o
