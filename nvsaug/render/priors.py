"""Geometric priors from the recon: where each training view saw a surface (DS-NeRF-style keypoint depths).

For every observation of a sparse point ``X`` (COLMAP track element) in training image ``j`` at keypoint
``(u, v)`` (source pixels, scaled to the training resolution), the ray of that pixel hit a surface at range
``r = ‖X − c_j‖`` metres; ``t* = r / scale`` in normalised units. Observations whose reprojection error is above
``max_reproj_px`` or whose range is not positive are dropped. Two losses use them
(:mod:`nvsaug.render.losses`): the *depth* term puts the ray's object weight within a band around ``t*``, the
*free-space* term samples points on the open segment ``[near, (1 − m)·t*]`` between the camera and that
surface and penalises any object density there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from nvsaug.dataset import Camera


@dataclass
class DepthObservations:
    image: torch.Tensor      # (M,) long, index into the dataset's images
    u: torch.Tensor          # (M,) float, training-resolution pixel (OpenCV, integer = centre)
    v: torch.Tensor
    t: torch.Tensor          # (M,) float, range along the unit ray, normalised units

    def __len__(self) -> int:
        return int(self.image.numel())


def read_keypoint_depths(sparse_dir: Path, names: list[str], T_wc: np.ndarray, train_camera: Camera,
                         box_centre: np.ndarray, box_scale: float, max_reproj_px: float = 2.0,
                         device="cpu") -> DepthObservations | None:
    """Keypoint depths of the images ``names`` (with world poses ``T_wc``) from a COLMAP model in the world frame;
    None if the folder holds no model or no usable observation."""
    sparse_dir = Path(sparse_dir)
    if not (sparse_dir / "images.bin").is_file() and not (sparse_dir / "images.txt").is_file():
        return None
    import pycolmap

    rec = pycolmap.Reconstruction(str(sparse_dir))
    index = {n: i for i, n in enumerate(names)}
    pts = {pid: (np.asarray(p.xyz), float(p.error)) for pid, p in rec.points3D.items()}
    img_i, us, vs, ts = [], [], [], []
    for im in rec.images.values():
        j = index.get(im.name)
        if j is None:
            continue
        cam = rec.cameras[im.camera_id]
        sx, sy = train_camera.width / cam.width, train_camera.height / cam.height
        c = T_wc[j, :3, 3]
        for p2 in im.points2D:
            if not p2.has_point3D():
                continue
            X, err = pts[p2.point3D_id]
            if err > max_reproj_px:
                continue
            r = float(np.linalg.norm(X - c))
            if not r > 0:
                continue
            xy = np.asarray(p2.xy, dtype=np.float64)
            # COLMAP pixel centres are at +0.5, OpenCV (nvsaug) ones at integers: u = x·s − 0.5
            us.append(xy[0] * sx - 0.5)
            vs.append(xy[1] * sy - 0.5)
            img_i.append(j)
            ts.append(r / box_scale)
    if not img_i:
        return None
    u = np.clip(np.asarray(us), 0, train_camera.width - 1)
    v = np.clip(np.asarray(vs), 0, train_camera.height - 1)
    f = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt, device=device)  # noqa: E731
    return DepthObservations(f(img_i, torch.long), f(u), f(v), f(ts))


def estimate_veiling_light(images: torch.Tensor, obs: DepthObservations | None, far_px_share: float = 0.08,
                           max_images: int = 24) -> np.ndarray:
    """Veiling light ``B∞`` (3,) in [0, 1]: the median colour of open-water pixels, i.e. pixels farther than
    ``far_px_share``·width from every keypoint of their image and in the flattest half of the image (Sobel
    magnitude below its median). Without keypoints: the median colour of the flattest quarter of the pixels."""
    import cv2

    n = images.shape[0]
    pick = np.linspace(0, n - 1, min(n, max_images)).round().astype(int)
    H, W = images.shape[1:3]
    r = max(1, int(far_px_share * W))
    samples = []
    for j in pick:
        im = images[j].cpu().numpy()
        g = cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.float32)
        mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3))
        flat = mag <= np.quantile(mag, 0.5 if obs is not None else 0.25)
        if obs is not None:
            sel = (obs.image == int(j)).cpu().numpy()
            near = np.zeros((H, W), np.uint8)
            for u, v in zip(obs.u.cpu().numpy()[sel], obs.v.cpu().numpy()[sel]):
                cv2.circle(near, (int(round(u)), int(round(v))), r, 1, -1)
            flat &= near == 0
        if flat.any():
            samples.append(im[flat])
    if not samples or sum(len(s) for s in samples) < 0.005 * H * W * len(pick):
        return np.median(images[pick].reshape(-1, 3).cpu().numpy().astype(np.float32), axis=0) / 255.0
    return np.median(np.concatenate(samples).astype(np.float32), axis=0) / 255.0
