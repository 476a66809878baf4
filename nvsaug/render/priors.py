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
    point: torch.Tensor | None = None   # (M,) long, the sparse point (track) each observation belongs to

    def __len__(self) -> int:
        return int(self.image.numel())

    def select(self, keep: torch.Tensor) -> "DepthObservations":
        return DepthObservations(self.image[keep], self.u[keep], self.v[keep], self.t[keep],
                                 None if self.point is None else self.point[keep])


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
    img_i, us, vs, ts, pids = [], [], [], [], []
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
            pids.append(int(p2.point3D_id))
    if not img_i:
        return None
    u = np.clip(np.asarray(us), 0, train_camera.width - 1)
    v = np.clip(np.asarray(vs), 0, train_camera.height - 1)
    f = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt, device=device)  # noqa: E731
    return DepthObservations(f(img_i, torch.long), f(u), f(v), f(ts), f(pids, torch.long))


#: the lamp-share estimate needs this many track observations (of tracks with ≥ 3) and this spread of their
#: log-ranges about each track's mean, else it says nothing
LAMP_MIN_OBS = 300
LAMP_MIN_LOG_RANGE_SPREAD = 0.01


def estimate_lamp_share(images: torch.Tensor, obs: DepthObservations | None, scale: float, gamma: float = 2.2,
                        iters: int = 30) -> dict | None:
    """How much of the keypoints' light comes from a lamp at the camera, from how their brightness changes with
    range along their tracks; None without tracks that vary in range.

    Two-way fixed-effects fit of the grey level (3×3 mean, encoded) of observation (p, j):
    ``log I_pj = α_p + β_j + k·log r_pj`` (α per sparse point: its albedo; β per image: its exposure; Huber weights).
    A lamp gives ``L ∝ 1 − m + m·(r_ref/r)²`` in linear light, so ``d log I / d log r = −2m/γ`` at ``r_ref`` and
    ``m ≈ −k·γ/2`` is the share at the tracks' typical range. A nearer point also sits nearer the beam's centre
    and faces the lamp more squarely, so the fit overstates m where a lamp lights the scene; what it tells reliably
    is whether one does (synthetic pillar, 100 frames: m ≈ 2.6 with the lamp, −0.07 with the lamps off; basin 1.7;
    turbid basin 0.74)."""
    if obs is None or obs.point is None or len(obs) < LAMP_MIN_OBS:
        return None
    import cv2

    img = obs.image.cpu().numpy()
    u = obs.u.round().long().cpu().numpy()
    v = obs.v.round().long().cpu().numpy()
    grey = np.empty(len(img), np.float64)
    for j in np.unique(img):
        g = cv2.blur(images[int(j)].cpu().numpy().mean(-1, dtype=np.float32), (3, 3))
        sel = img == j
        grey[sel] = g[v[sel], u[sel]]
    ok = (grey > 3) & (grey < 250)                                        # not black, not clipped
    _, pt = np.unique(obs.point.cpu().numpy()[ok], return_inverse=True)
    n_pt = np.bincount(pt)
    keep = n_pt[pt] >= 3
    if keep.sum() < LAMP_MIN_OBS:
        return None
    _, p = np.unique(pt[keep], return_inverse=True)
    _, f = np.unique(img[ok][keep], return_inverse=True)
    y = np.log(grey[ok][keep] / 255.0)
    x = np.log(np.maximum(obs.t.cpu().numpy()[ok][keep].astype(np.float64) * scale, 1e-6))
    cp, cf = np.bincount(p).astype(float), np.bincount(f).astype(float)

    def within(a: np.ndarray) -> np.ndarray:       # remove both fixed effects (alternating projections)
        a = a.copy()
        for _ in range(iters):
            a -= (np.bincount(p, a) / cp)[p]
            a -= (np.bincount(f, a) / cf)[f]
        return a

    yw, xw = within(y), within(x)
    spread = float(xw.std())
    if spread < LAMP_MIN_LOG_RANGE_SPREAD:
        return None
    w = np.ones_like(yw)
    for _ in range(6):
        k = float((w * xw * yw).sum() / (w * xw * xw).sum())
        r = np.abs(yw - k * xw)
        sig = 1.4826 * np.median(r) + 1e-12
        w = np.minimum(1.0, 1.345 * sig / np.maximum(r, 1e-12))
    return {"slope": k, "share": -k * gamma / 2.0, "observations": int(keep.sum()), "tracks": int(p.max() + 1),
            "log_range_spread": spread}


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
