"""Plausibility of camera intrinsics, checked in a millisecond before any heavy work (ingest, recon).

Intrinsics in dataset.json's convention (OpenCV: pixel centres at integer coordinates, distortion
``[k1, k2, p1, p2]`` on normalised coordinates). A camera is implausible when:

* its size differs from the frames';
* the horizontal field of view ``2·atan(w / 2fx)`` is outside [15°, 170°] (a fisheye's ``2·θ(w / 2fx)``: outside
  [60°, 240°]), or ``fy / fx`` outside [0.5, 2];
* the principal point lies outside the image;
* the distortion folds over inside the image (the radial map ``r ↦ r·(1 + k1 r² + k2 r⁴)`` stops increasing
  before the image corner), or moves a corner by more than half the half-diagonal.

:func:`prior_camera` is COLMAP's prior for an unknown camera: ``f = 1.2·max(w, h)``, principal point at
the image centre, no distortion.
"""

from __future__ import annotations

import numpy as np

from nvsaug.dataset import Camera

FOV_RANGE_DEG = (15.0, 170.0)
FISHEYE_FOV_RANGE_DEG = (60.0, 240.0)
PRIOR_FOCAL_FACTOR = 1.2


def hfov_deg(cam: Camera) -> float:
    """Horizontal field of view: ``2·atan(w / 2fx)``, a fisheye's ``2·θ`` of its image edge (``θ_d = w / 2fx``)."""
    if cam.is_fisheye:
        return float(np.degrees(2 * _fisheye_theta(cam, cam.width / (2 * cam.fx))))
    return float(np.degrees(2 * np.arctan(cam.width / (2 * cam.fx))))


def _fisheye_theta(cam: Camera, theta_d: float) -> float:
    """θ with ``θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸) = θ_d`` on the monotonic branch (θ_d itself if it has none)."""
    th = np.linspace(0.0, np.pi, 2001)
    thd = cam.fisheye_theta_d(th)
    inc = np.flatnonzero(np.diff(thd) <= 0)
    end = int(inc[0]) + 1 if len(inc) else len(th)
    if theta_d > thd[end - 1]:
        return float(theta_d)
    return float(np.interp(theta_d, thd[:end], th[:end]))


def _corner_shift(cam: Camera) -> tuple[float, float]:
    """(largest corner displacement / half-diagonal, smallest slope of the radial map up to the corners); a fisheye:
    (0, smallest slope of ``θ ↦ θ_d`` up to the corners' θ)."""
    if cam.is_fisheye:
        k = (list(cam.distortion) + [0.0] * 4)[:4]
        r_d = max(np.hypot((np.array([0.0, cam.width - 1.0]) - cam.cx) / cam.fx,
                           (np.array([0.0, cam.height - 1.0]) - cam.cy)[:, None] / cam.fy).ravel())
        th = np.linspace(0.0, min(r_d, np.pi), 200)
        t2 = th * th
        slope = 1 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
        return 0.0, float(slope.min())
    k1, k2 = (list(cam.distortion) + [0.0] * 4)[:2]
    xs = (np.array([0.0, cam.width - 1.0]) - cam.cx) / cam.fx
    ys = (np.array([0.0, cam.height - 1.0]) - cam.cy) / cam.fy
    x, y = np.meshgrid(xs, ys)
    x, y = x.ravel(), y.ravel()
    r2 = x * x + y * y
    u, v = cam.normalized_to_pixel(x, y)                   # the OPENCV map of dataset.Camera
    shift = np.hypot(u - (cam.fx * x + cam.cx), v - (cam.fy * y + cam.cy)).max()
    r = np.linspace(0, np.sqrt(r2.max()), 200)
    slope = 1 + 3 * k1 * r ** 2 + 5 * k2 * r ** 4
    return float(shift / (0.5 * np.hypot(cam.width, cam.height))), float(slope.min())


def problems(cam: Camera, frame_size: tuple[int, int] | None = None) -> list[str]:
    """What is implausible about ``cam`` (empty when nothing); each item names the value."""
    out = []
    if frame_size is not None and tuple(frame_size) != (cam.width, cam.height):
        w, h = frame_size
        s = w / cam.width
        hint = (f" (same aspect: scale fx, fy, cx+0.5, cy+0.5 by {s:.4g})" if abs(h / cam.height - s) < 1e-3
                else "")
        out.append(f"frame is {w}x{h} but the intrinsics are for {cam.width}x{cam.height}{hint}")
    fov = hfov_deg(cam)
    lo, hi = FISHEYE_FOV_RANGE_DEG if cam.is_fisheye else FOV_RANGE_DEG
    if not lo <= fov <= hi:
        out.append(f"fx={cam.fx:.6g} px on {cam.width}-px frames = {fov:.1f}° horizontal field of view "
                   f"(plausible {lo:g}–{hi:g}°; COLMAP's prior would be fx={PRIOR_FOCAL_FACTOR * max(cam.width, cam.height):.0f})")
    if not 0.5 <= cam.fy / cam.fx <= 2.0:
        out.append(f"fy/fx = {cam.fy:.6g}/{cam.fx:.6g} = {cam.fy / cam.fx:.3g} (plausible 0.5–2)")
    if not (0 <= cam.cx <= cam.width - 1 and 0 <= cam.cy <= cam.height - 1):
        out.append(f"principal point (cx, cy) = ({cam.cx:.6g}, {cam.cy:.6g}) px is outside the "
                   f"{cam.width}x{cam.height} image")
    if any(cam.distortion) and not out:
        shift, slope = _corner_shift(cam)
        names = ("k1", "k2", "k3", "k4") if cam.is_fisheye else ("k1", "k2", "p1", "p2")
        d = ", ".join(f"{n}={v:.4g}" for n, v in zip(names, cam.distortion))
        if slope <= 0:
            out.append(f"distortion {d} folds over inside the image (the radial map is not monotonic out to the "
                       "corners): a calibration of another resolution or model")
        elif shift > 0.5:
            out.append(f"distortion {d} moves the image corners by {100 * shift:.0f} % of the half-diagonal "
                       "(plausible up to 50 %)")
    return out


def prior_camera(width: int, height: int) -> Camera:
    """COLMAP's prior for an unknown camera (module docstring), in dataset.json's pixel convention."""
    f = PRIOR_FOCAL_FACTOR * max(width, height)
    return Camera(int(width), int(height), f, f, width / 2 - 0.5, height / 2 - 0.5, [0.0] * 4, "PINHOLE")
