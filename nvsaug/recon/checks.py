"""Input checks that run before SfM: image size vs intrinsics, blank (all-black / uniform) frames,
duplicated frames.

A frame is *blank* when the standard deviation of its grey thumbnail is below ``blank_max_std``
grey levels (all-black: mean below 8 as well). Two frames are *duplicates* when their decoded
pixels are identical (hash), or when consecutive frames' 64x48 grey thumbnails differ by a mean
absolute difference below ``duplicate_max_mad`` grey levels (a frozen camera stream).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
import numpy as np

from nvsaug.dataset import Dataset, DatasetError

THUMB = (64, 48)


@dataclass
class FrameCheck:
    blank: dict[str, str] = field(default_factory=dict)          # name -> "all-black" | "uniform"
    duplicates: list[tuple[str, str]] = field(default_factory=list)  # (kept earlier frame, duplicate)

    def bad_names(self) -> set[str]:
        return set(self.blank) | {b for _, b in self.duplicates}

    def describe(self, limit: int = 8) -> str:
        parts = []
        if self.blank:
            items = [f"{n} ({why})" for n, why in list(self.blank.items())[:limit]]
            more = f" and {len(self.blank) - limit} more" if len(self.blank) > limit else ""
            parts.append(f"{len(self.blank)} blank frame(s): {', '.join(items)}{more}")
        if self.duplicates:
            items = [f"{b} = {a}" for a, b in self.duplicates[:limit]]
            more = f" and {len(self.duplicates) - limit} more" if len(self.duplicates) > limit else ""
            parts.append(f"{len(self.duplicates)} duplicated frame(s): {', '.join(items)}{more}")
        return "; ".join(parts)


def check_frames(dataset: Dataset, names: list[str], blank_max_std: float = 2.0,
                 duplicate_max_mad: float = 0.5, progress=None) -> FrameCheck:
    """Decode every frame in ``names`` (in run order) and find blank and duplicated ones.

    Also checks that each image's size equals the camera's ``width × height`` in dataset.json
    (a mismatch means the intrinsics belong to another resolution) and raises :class:`DatasetError`.
    """
    import cv2

    from nvsaug.files import decode_image

    cam = dataset.meta.camera
    res = FrameCheck()
    seen: dict[str, str] = {}
    prev_name, prev_thumb = None, None
    for name in names:
        path = dataset.image_path(name)
        img = decode_image(path)  # ImageError (a DatasetError) names the file: oversized, truncated, corrupt
        h, w = img.shape[:2]
        if (w, h) != (cam.width, cam.height):
            raise DatasetError(dataset.root / "dataset.json",
                               f"image {name} is {w}x{h} but the camera is {cam.width}x{cam.height}: the "
                               "intrinsics are for another resolution; scale fx, fy, cx, cy to the image size "
                               "(nvsaug.dataset.Camera.scaled) or re-export the images", column="camera")
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        thumb = cv2.resize(gray, THUMB, interpolation=cv2.INTER_AREA).astype(np.float32)
        if float(gray.std()) < blank_max_std:
            res.blank[name] = "all-black" if float(gray.mean()) < 8 else "uniform"
        else:
            digest = hashlib.blake2b(img.tobytes(), digest_size=16).hexdigest()
            if digest in seen:
                res.duplicates.append((seen[digest], name))
            elif prev_thumb is not None and float(np.abs(thumb - prev_thumb).mean()) < duplicate_max_mad:
                res.duplicates.append((prev_name, name))
            else:
                seen[digest] = name
            prev_name, prev_thumb = name, thumb
        if progress is not None:
            progress()
    return res

