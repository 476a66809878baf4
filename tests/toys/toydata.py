"""A cheap pose-dependent image dataset for tests and CPU benchmarks (no renderer needed).

Scene: ``n_points`` coloured spheres scattered in a box around ``(0, 0, -1.5)`` (ENU, metres) in front
of a vertical backdrop. Cameras sit on an arc of radius ``radius`` (≈ the d of the d-loss) around the
structure at height ``z = -depth``, looking at the structure centre with a little yaw/pitch noise.
Each image is drawn with OpenCV: the spheres are projected with the dataset's pinhole camera and drawn
far-to-near as discs of radius ``f·r/Z``; the backdrop is a vertical gradient. So the pixels depend on
the full 6-DoF pose, and the dataset has the shared layout (``dataset.json``, ``images/``, ``poses.csv``,
``splits/``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nvsaug.dataset import Camera, DatasetMeta, Poses, random_splits, write_dataset_files, write_image, write_splits
from nvsaug.geometry import T_to_pose, invert_T, look_at, make_T, quat_from_rotvec, quat_to_matrix

CENTER = np.array([0.0, 0.0, -1.5])


def scene_points(n_points: int = 60, seed: int = 1234) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (n,3), colours (n,3) uint8, radii (n,)) — fixed for a given seed (the 'structure')."""
    rng = np.random.default_rng(seed)
    pts = CENTER + rng.uniform([-1.2, -0.6, -1.2], [1.2, 0.6, 1.2], size=(n_points, 3))
    cols = rng.integers(30, 256, size=(n_points, 3)).astype(np.uint8)
    radii = rng.uniform(0.05, 0.15, size=n_points)
    return pts, cols, radii


def render(T_wc: np.ndarray, cam: Camera, pts, cols, radii, brightness: float = 1.0) -> np.ndarray:
    """RGB uint8 (H, W, 3) view of the sphere scene from camera-to-world ``T_wc`` (OpenCV axes)."""
    import cv2

    H, W = cam.height, cam.width
    # backdrop: vertical gradient that depends on the camera pitch (horizon position)
    R = T_wc[:3, :3]
    v = np.arange(H, dtype=np.float64)
    ray_up = -((v - cam.cy) / cam.fy)  # camera-y down → world up component of the ray (approx.)
    pitch = np.arcsin(np.clip(R[2, 2], -1, 1))
    g = np.clip(0.5 + 0.4 * np.tanh(ray_up + np.tan(pitch)), 0, 1)
    img = np.empty((H, W, 3), np.float64)
    img[...] = (g[:, None, None] * np.array([40.0, 110.0, 140.0]) + 20.0)
    T_cw = invert_T(T_wc)
    pc = pts @ T_cw[:3, :3].T + T_cw[:3, 3]
    order = np.argsort(-pc[:, 2])
    img = img.astype(np.uint8)
    for i in order:
        X, Y, Z = pc[i]
        if Z <= 0.05:
            continue
        u = cam.fx * X / Z + cam.cx
        vv = cam.fy * Y / Z + cam.cy
        r = cam.fx * radii[i] / Z
        if -r < u < W + r and -r < vv < H + r:
            shade = np.clip(cols[i].astype(np.float64) * brightness * min(1.0, 2.5 / Z), 0, 255)
            cv2.circle(img, (int(round(u * 16)), int(round(vv * 16))), max(1, int(round(r * 16))),
                       tuple(int(c) for c in shade), -1, lineType=cv2.LINE_AA, shift=4)
    return img


def toy_poses(n: int, depth: float, radius: float = 3.0, arc_deg: float = 60.0, seed: int = 0,
              height_jitter: float = 0.1, angle_noise_deg: float = 4.0) -> np.ndarray:
    """(n, 4, 4) camera-to-world poses on an arc around the structure at ``z ≈ -depth``."""
    rng = np.random.default_rng(seed)
    az = np.radians(rng.uniform(-arc_deg / 2, arc_deg / 2, n)) - np.pi / 2  # arc south of the structure
    rr = radius + rng.uniform(-0.3, 0.3, n)
    z = -depth + rng.uniform(-height_jitter, height_jitter, n)
    Ts = []
    for k in range(n):
        c = np.array([CENTER[0] + rr[k] * np.cos(az[k]), CENTER[1] + rr[k] * np.sin(az[k]), z[k]])
        T = look_at(c, CENTER)
        dq = quat_from_rotvec(np.radians(rng.normal(0, angle_noise_deg, 3)))
        Ts.append(make_T(T[:3, :3] @ quat_to_matrix(dq), c))
    return np.stack(Ts)


def make_toy_dataset(root: Path | str, n: int = 40, depth: float = 1.5, width: int = 96, height: int = 72,
                     seed: int = 0, name: str | None = None, scene_seed: int = 1234,
                     fractions=(0.6, 0.2, 0.2), brightness: float = 1.0, **pose_kw) -> Path:
    """Write a toy dataset (``n`` PNG frames) at ``root``; returns ``root``. Skips if already complete."""
    root = Path(root)
    if (root / "dataset.json").is_file() and (root / "splits" / "test.txt").is_file():
        return root
    cam = Camera(width, height, fx=0.9 * width, fy=0.9 * width, cx=(width - 1) / 2, cy=(height - 1) / 2)
    pts, cols, radii = scene_points(seed=scene_seed)
    Ts = toy_poses(n, depth, seed=seed, **pose_kw)
    names = [f"{k:06d}.png" for k in range(n)]
    for nm, T in zip(names, Ts):
        write_image(root / "images" / nm, render(T, cam, pts, cols, radii, brightness))
    pos, quats = T_to_pose(Ts)
    poses = Poses(names, np.arange(n, dtype=np.int64) * 200_000_000 + 1_700_000_000_000_000_000, pos, quats)
    meta = DatasetMeta(name=name or root.name, kind="camera", camera=cam,
                       provenance={"source": "tests.toys.toydata", "depth": depth, "seed": seed})
    write_splits(root, random_splits(names, fractions, seed=seed))
    write_dataset_files(root, meta, poses)
    return root
