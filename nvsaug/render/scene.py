"""Scene normalisation, camera rays and the sparse-point reader.

Normalised coordinates: ``x_n = (x_w − centre) / scale`` so that the scene box (robust bounds of the
sparse points ∪ camera centres, grown by ``bounds_margin``) is ``[−1, 1]³``. Distances along rays are in
normalised units inside the field; ``t_m = t_n · scale`` metres.

Rays: pixel ``(u, v)`` (integer = pixel centre) of a pinhole camera has the camera-frame direction
``((u − cx)/fx, (v − cy)/fy, 1)`` (OpenCV axes); a distorted lens (OPENCV or OPENCV_FISHEYE) is inverted by
:meth:`nvsaug.dataset.Camera.pixel_to_normalized`. Directions are unit vectors in the world frame; ``z_scale = 1/‖d_cam‖`` converts
a distance along the ray to depth along the optical axis.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from nvsaug.dataset import Camera


@dataclass
class SceneBox:
    centre: np.ndarray   # (3,) world metres
    scale: float         # metres per normalised unit

    def to_dict(self) -> dict:
        return {"centre": [float(v) for v in self.centre], "scale": float(self.scale)}

    @staticmethod
    def from_dict(d: dict) -> "SceneBox":
        return SceneBox(np.asarray(d["centre"], dtype=np.float64), float(d["scale"]))


def read_ply_points(path: Path | str) -> np.ndarray:
    """Finite vertex positions (N,3) of a PLY (:func:`nvsaug.ply.read_ply`, the one PLY reader)."""
    from nvsaug.ply import read_ply

    pts = read_ply(path)[0]
    return pts[np.all(np.isfinite(pts), axis=1)]


def scene_box(cam_centres: np.ndarray, points: np.ndarray | None, percentile: float = 1.0,
              margin: float = 0.1, default_far_m: float = 5.0, camera_margin_m: float = 0.0) -> SceneBox:
    """Cube around the robust bounds of ``points`` (``percentile`` cut per side) and the camera centres grown by
    ``camera_margin_m`` (so that views moved off the run's path stay in the uncontracted box).

    Without points the cameras' bounding box is grown by ``default_far_m`` on every side.
    """
    cams = np.asarray(cam_centres, dtype=np.float64).reshape(-1, 3)
    if points is not None and len(points) >= 8:
        lo = np.percentile(points, percentile, axis=0)
        hi = np.percentile(points, 100 - percentile, axis=0)
        lo = np.minimum(lo, cams.min(0) - camera_margin_m)
        hi = np.maximum(hi, cams.max(0) + camera_margin_m)
    else:
        lo, hi = cams.min(0) - default_far_m, cams.max(0) + default_far_m
    centre = (lo + hi) / 2
    half = float(np.max(hi - lo) / 2) * (1 + margin)
    return SceneBox(centre, max(half, 1e-3))


def camera_dirs(camera: Camera, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Camera-frame (unnormalised, z = 1) directions of pixels ``(u, v)``; inverts the lens model
    (:meth:`nvsaug.dataset.Camera.pixel_to_normalized`: OPENCV or OPENCV_FISHEYE)."""
    xn, yn = camera.pixel_to_normalized(u, v)
    return np.stack([xn, yn, np.ones_like(xn)], axis=-1)


def camera_dirs_grid(camera: Camera) -> np.ndarray:
    """(H, W, 3) camera-frame directions (z = 1) of every pixel centre."""
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    return camera_dirs(camera, u, v)


def world_rays(T_wc: np.ndarray, dirs_cam: np.ndarray, box: SceneBox) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origins_n, unit dirs_w, z_scale) for camera-frame directions ``dirs_cam`` (…,3) in normalised space."""
    T_wc = np.asarray(T_wc, dtype=np.float64)
    norm = np.linalg.norm(dirs_cam, axis=-1, keepdims=True)
    d = (dirs_cam / norm) @ T_wc[:3, :3].T
    o = np.broadcast_to((T_wc[:3, 3] - box.centre) / box.scale, d.shape)
    return o.astype(np.float32), d.astype(np.float32), (1.0 / norm[..., 0]).astype(np.float32)


__all__ = ["SceneBox", "read_ply_points", "scene_box", "camera_dirs", "camera_dirs_grid", "world_rays", "asdict"]
