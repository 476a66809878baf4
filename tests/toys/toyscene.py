"""A tiny analytic scene for tests and smoke runs: the inside of a textured box ("basin") with a sphere.

Exact ray casting (no rasteriser): the basin is ``[−2,2]×[−2,2]×[−1.5,0.5]`` m (ENU), the sphere has
radius 0.5 at ``(0.3, −0.2, −1.0)``. Colours are smooth procedural textures of the hit point, so the true
image and depth (along the optical axis) of any pose are known exactly.

Open water (``water=(β, B∞)``): the sphere alone in water, no basin. A ray that misses it sees open water, and
every colour is seen through the medium, ``I = J e^{−β r} + B∞ (1 − e^{−β r})`` at range r (the synthetic runs' image
formation with β_D = β_B, :mod:`nvsaug.synth.water`); a miss has I = B∞ and depth 0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nvsaug.dataset import Camera, DatasetMeta, Poses, write_dataset_files, write_image
from nvsaug.geometry import T_to_pose, look_at

BOX_LO = np.array([-2.0, -2.0, -1.5])
BOX_HI = np.array([2.0, 2.0, 0.5])
SPHERE_C = np.array([0.3, -0.2, -1.0])
SPHERE_R = 0.5


def _texture(p: np.ndarray, on_sphere: np.ndarray) -> np.ndarray:
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    wall = np.stack([0.5 + 0.35 * np.sin(2.5 * x + 1.3 * z), 0.5 + 0.35 * np.sin(2.1 * y + 0.7),
                     0.5 + 0.3 * np.cos(1.7 * (x + y) + 2.0 * z)], -1)
    sph = np.stack([0.85 + 0.1 * np.sin(6 * z), 0.35 + 0.2 * np.sin(5 * x), 0.2 + 0.1 * np.cos(5 * y)], -1)
    return np.where(on_sphere[..., None], sph, wall)


def cast(origins: np.ndarray, dirs: np.ndarray, open_water: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(colour (…,3), distance along ``dirs`` (…)) of rays from inside the box; ``open_water``: the sphere alone
    (a miss has distance ∞)."""
    d = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
    t_hi = (BOX_HI - origins) / d
    t_lo = (BOX_LO - origins) / d
    t_box = np.maximum(t_hi, t_lo).min(-1)              # exit distance of the box (inside)
    oc = origins - SPHERE_C
    b = (oc * dirs).sum(-1)
    cc = (oc * oc).sum(-1) - SPHERE_R**2
    disc = b * b - cc
    t_s = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t_s = np.where(t_s > 1e-6, t_s, np.inf)
    if open_water:
        t_box = np.full_like(t_box, np.inf)
    hit_s = t_s < t_box
    t = np.where(hit_s, t_s, t_box)
    colour = _texture(origins + dirs * np.where(np.isfinite(t), t, 0.0)[..., None], hit_s)
    return (np.where(hit_s[..., None], colour, 0.0) if open_water else colour), t


def render_pose(T_wc: np.ndarray, camera: Camera, lamp: tuple[float, float] | None = None,
                water: tuple[float, tuple[float, float, float]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """True (rgb float (H,W,3), depth along the optical axis (H,W); 0 = open water) of a pose.

    ``lamp = (a, b)``: lit by ambient light plus a lamp at the camera, colour × ``(a + b / r²)`` at range r (m).
    ``water = (β, B∞)``: the sphere alone in water (module doc)."""
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    dc = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
    n = np.linalg.norm(dc, axis=-1, keepdims=True)
    dw = (dc / n) @ T_wc[:3, :3].T
    o = np.broadcast_to(T_wc[:3, 3], dw.shape)
    rgb, t = cast(o, dw, open_water=water is not None)
    if lamp is not None:
        rgb = rgb * (lamp[0] + lamp[1] / np.maximum(t, 0.05) ** 2)[..., None]
    if water is not None:
        tr = np.exp(-float(water[0]) * t)[..., None]                       # 0 for a miss (t = ∞)
        rgb = rgb * tr + np.asarray(water[1], np.float64) * (1.0 - tr)
        t = np.where(np.isfinite(t), t, 0.0)
    return rgb.astype(np.float32), (t / n[..., 0]).astype(np.float32)


def orbit_poses(n: int, radius: float = 1.2, height: float = -0.4, phase: float = 0.0) -> list[np.ndarray]:
    out = []
    for k in range(n):
        a = phase + 2 * np.pi * k / n
        pos = np.array([radius * np.cos(a), radius * np.sin(a), height + 0.15 * np.sin(3 * a)])
        tgt = SPHERE_C + np.array([0.4 * np.cos(a + 2.0), 0.4 * np.sin(a + 2.0), 0.0])
        out.append(look_at(pos, tgt))
    return out


def write_toy_dataset(root: Path | str, n: int = 12, width: int = 32, height: int = 24, fov_deg: float = 70.0,
                      transients: bool = False, seed: int = 0, with_points: bool = True,
                      lamp: tuple[float, float] | None = None, poses: list[np.ndarray] | None = None,
                      water: tuple[float, tuple[float, float, float]] | None = None,
                      gains: list[float] | None = None) -> Path:
    """Write the toy scene as a dataset (+ ``points3D.ply`` beside it when ``with_points``).

    ``transients``: every image gets a random magenta square (¼ of the width), a stand-in for fish
    and tether that RobustNeRF should ignore; its mask is saved as ``masks/<name>.npy``. ``lamp``: see
    :func:`render_pose`; ``poses``: camera-to-world poses instead of the default orbit; ``water``: the sphere
    alone in water (module doc; the points are then on the sphere); ``gains``: image k is scaled by ``gains[k]``
    (a camera's exposure or a lamp's drift, like ``nvsaug synth``'s brightness drift).
    """
    root = Path(root)
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    cam = Camera(width, height, f, f, (width - 1) / 2, (height - 1) / 2)
    rng = np.random.default_rng(seed)
    names, pos, quats = [], [], []
    poses = orbit_poses(n) if poses is None else poses
    n = len(poses)
    for k, T in enumerate(poses):
        rgb, _ = render_pose(T, cam, lamp, water)
        if gains is not None:
            rgb = rgb * float(gains[k])
        img = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
        name = f"{k:04d}.png"
        if transients:
            s = max(2, width // 4)
            v0, u0 = rng.integers(0, height - s), rng.integers(0, width - s)
            m = np.zeros((height, width), bool)
            m[v0:v0 + s, u0:u0 + s] = True
            img[m] = (255, 0, 255)
            (root / "masks").mkdir(parents=True, exist_ok=True)
            np.save(root / "masks" / f"{name}.npy", m)
        write_image(root / "images" / name, img)
        c, q = T_to_pose(T)
        names.append(name)
        pos.append(c)
        quats.append(q)
    meta = DatasetMeta(name="toy_basin", kind="camera", camera=cam, provenance={"source": "tests.toys.toyscene"})
    write_dataset_files(root, meta, Poses(names, np.arange(n) * 100_000_000, np.array(pos), np.array(quats)))
    if with_points:
        pts = rng.uniform(BOX_LO, BOX_HI, (400, 3))
        ax = rng.integers(0, 3, 400)
        side = rng.integers(0, 2, 400)
        pts[np.arange(400), ax] = np.where(side == 1, BOX_HI[ax], BOX_LO[ax])
        if water is not None:
            u = rng.normal(size=(400, 3))
            pts = SPHERE_C + SPHERE_R * u / np.linalg.norm(u, axis=1, keepdims=True)
        lines = ["ply", "format ascii 1.0", f"element vertex {len(pts)}", "property float x", "property float y",
                 "property float z", "end_header"] + [f"{p[0]:.5f} {p[1]:.5f} {p[2]:.5f}" for p in pts]
        (root / "points3D.ply").write_text("\n".join(lines) + "\n")
    return root
