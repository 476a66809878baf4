"""A real lens for synthetic runs: frames with radial distortion, and the calibration file a user gets with them.

``LENSES[name]`` = ``(model, distortion)`` in dataset.json's lens models (:class:`nvsaug.dataset.Camera`).
``barrel`` is a wide-angle ROV camera behind a flat port, OPENCV ``[k1, k2, p1, p2]`` (the pool walls curve at the
edges: image corners move ≈ 18 % of the half-diagonal at 70° horizontal FOV); ``fisheye`` an equidistant lens,
OPENCV_FISHEYE ``[k1, k2, k3, k4]`` (at the same focal length it sees ≈ 80° across instead of 70°).

Rendering: the pinhole renderer draws a larger canvas (same focal length, principal point shifted by the
padding) that covers the undistorted field of the distorted frame; :class:`Distorter` then resamples it,
output pixel ``u`` ← canvas pixel ``K_canvas · (x, y, 1)`` with ``(x, y)`` = :meth:`Camera.pixel_to_normalized` of ``u``.
Irradiance is resampled bilinearly, range with the nearest sample (it may be inf).

:func:`mismatched_calibration` writes what the issue's pool run shipped with: an OpenCV FileStorage YAML
whose focal length is ``focal_factor`` × too long and whose distortion is zero.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from nvsaug.dataset import Camera

LENSES = {"barrel": ("OPENCV", [-0.30, 0.09, 0.0, 0.0]),
          "fisheye": ("OPENCV_FISHEYE", [0.04, -0.01, 0.002, 0.0])}


class Distorter:
    """Pinhole canvas → distorted frame of camera ``cam`` (``cam.distortion`` = the lens)."""

    def __init__(self, cam: Camera):
        self.cam = cam
        u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
        x, y = cam.pixel_to_normalized(u, v)
        und = np.stack([cam.fx * x + cam.cx, cam.fy * y + cam.cy], -1)
        pad_x = int(np.ceil(max(0.0, -und[..., 0].min(), und[..., 0].max() - (cam.width - 1)))) + 2
        pad_y = int(np.ceil(max(0.0, -und[..., 1].min(), und[..., 1].max() - (cam.height - 1)))) + 2
        self.canvas = replace(cam, width=cam.width + 2 * pad_x, height=cam.height + 2 * pad_y, cx=cam.cx + pad_x,
                              cy=cam.cy + pad_y, distortion=[0.0] * 4, model="PINHOLE")
        self.map_x = (und[..., 0] + pad_x).astype(np.float32)
        self.map_y = (und[..., 1] + pad_y).astype(np.float32)

    def __call__(self, J: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        Jd = cv2.remap(np.ascontiguousarray(J, dtype=np.float32), self.map_x, self.map_y, cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
        zf = np.where(np.isfinite(z), z, 1e9).astype(np.float32)
        zd = cv2.remap(zf, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        return Jd, np.where(zd >= 1e8, np.inf, zd).astype(z.dtype)


def mismatched_calibration(path: Path, cam: Camera, focal_factor: float = 10.0) -> Path:
    """Write an OpenCV FileStorage calibration of ``cam`` with fx, fy × ``focal_factor`` and no distortion."""
    K = cam.K() * np.array([[focal_factor, 1, 1], [1, focal_factor, 1], [1, 1, 1]])
    mat = lambda M: ("!!opencv-matrix\n   rows: %d\n   cols: %d\n   dt: d\n   data: [ %s ]\n"  # noqa: E731
                     % (M.shape[0], M.shape[1], ", ".join(repr(float(v)) for v in M.ravel())))
    text = (f"%YAML:1.0\n---\nimage_width: {cam.width}\nimage_height: {cam.height}\n"
            f"camera_matrix: {mat(K)}dist_coeff: {mat(np.zeros((1, 5)))}")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path
