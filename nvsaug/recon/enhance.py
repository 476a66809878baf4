"""Underwater pre-enhancement of images used for feature extraction only (never for outputs).

- ``clahe``: contrast-limited adaptive histogram equalisation of the L channel of CIE L*a*b*
  (OpenCV ``createCLAHE``); chroma is kept, so colour casts stay but local contrast returns.
- ``grayworld``: gray-world white balance, each channel scaled by ``g_c = mean(all) / mean(c)``,
  which removes the blue-green cast of water.
"""

from __future__ import annotations

import numpy as np
from nvsaug.errors import ConfigError

METHODS = ("none", "clahe", "grayworld")


def clahe_luminance(rgb: np.ndarray, clip_limit: float = 2.0, tiles: int = 8) -> np.ndarray:
    """CLAHE on L* of an RGB uint8 image; returns RGB uint8 of the same shape."""
    import cv2

    lab = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2LAB)
    clahe = cv2.createCLAHE(clipLimit=float(clip_limit), tileGridSize=(int(tiles), int(tiles)))
    lab[..., 0] = clahe.apply(lab[..., 0])
    return cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)


def gray_world(rgb: np.ndarray) -> np.ndarray:
    """Gray-world white balance: channel c scaled by ``mean(all channels) / mean(c)``, clipped to uint8."""
    x = np.asarray(rgb, dtype=np.float32)
    means = x.reshape(-1, 3).mean(axis=0)
    gain = means.mean() / np.maximum(means, 1e-3)
    return np.clip(x * gain, 0, 255).round().astype(np.uint8)


def enhance(rgb: np.ndarray, method: str, clip_limit: float = 2.0, tiles: int = 8) -> np.ndarray:
    """Apply one of :data:`METHODS` (``none`` returns the input)."""
    if method == "none":
        return rgb
    if method == "clahe":
        return clahe_luminance(rgb, clip_limit, tiles)
    if method == "grayworld":
        return gray_world(rgb)
    raise ConfigError(f"enhance must be one of {METHODS}, got {method!r}")
