"""A small analytic underwater scene for QA tests and the screenshot benchmark (no field, no COLMAP).

Structure: a textured vertical wall ``y = wall_y`` over ``x ∈ [−6, 6]``, ``z ∈ [−8, −2]`` (ENU), seen
through water: ``c = tex·e^{−k·r} + water·(1 − e^{−k·r})`` at range ``r``. :class:`AnalyticScene` renders it
exactly at any pose (ray–plane intersection), and :class:`FakeRenderer` implements the field protocol
``render(T_wc, camera) -> RenderOutput(rgb, depth, accumulation, depth_std)`` with optional blur and a
brightness offset, so fidelity numbers have a known answer.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nvsaug.dataset import Camera, DatasetMeta, Poses, write_dataset_files, write_image, write_splits
from nvsaug.files import atomic_write_json
from nvsaug.geometry import T_to_pose, look_at
from nvsaug.qa.inputs import write_ply_points
from nvsaug.render.api import RenderOutput


class AnalyticScene:
    def __init__(self, wall_y: float = 4.0, x_range=(-6.0, 6.0), z_range=(-8.0, -2.0), attenuation: float = 0.12,
                 water=(0.05, 0.22, 0.30)):
        self.wall_y, self.x_range, self.z_range = wall_y, x_range, z_range
        self.k, self.water = attenuation, np.array(water, np.float32)

    def texture(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        r = 0.5 + 0.25 * np.sin(3.1 * x) * np.cos(2.3 * z) + 0.2 * (((np.floor(x * 1.5) + np.floor(z * 1.5)) % 2) - 0.5)
        g = 0.45 + 0.3 * np.sin(1.7 * x + 0.5 * z) + 0.1 * np.cos(7.0 * x)
        b = 0.4 + 0.25 * np.cos(2.9 * z - 1.1 * x) + 0.1 * np.sin(9.0 * z)
        return np.clip(np.stack([r, g, b], axis=-1), 0, 1).astype(np.float32)

    def render(self, T_wc: np.ndarray, camera: Camera) -> RenderOutput:
        H, W = camera.height, camera.width
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        dc = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
        R, o = T_wc[:3, :3], T_wc[:3, 3]
        dw = dc @ R.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.wall_y - o[1]) / dw[..., 1]           # z-depth, since the camera-frame ray has z = 1
        hit = o + t[..., None] * dw
        inside = (np.isfinite(t) & (t > 0) & (hit[..., 0] >= self.x_range[0]) & (hit[..., 0] <= self.x_range[1])
                  & (hit[..., 2] >= self.z_range[0]) & (hit[..., 2] <= self.z_range[1]))
        rng = np.where(inside, t * np.linalg.norm(dc, axis=-1), np.inf)
        tex = self.texture(hit[..., 0], hit[..., 2])
        a = np.exp(-self.k * np.where(inside, rng, 0.0))[..., None].astype(np.float32)
        rgb = np.where(inside[..., None], tex * a + self.water * (1 - a), self.water)
        depth = np.where(inside, t, 0.0).astype(np.float32)
        acc = inside.astype(np.float32)
        return RenderOutput(rgb.astype(np.float32), depth, acc, np.zeros_like(depth))

    def points(self, n: int = 6000, seed: int = 0) -> np.ndarray:
        rs = np.random.default_rng(seed)
        x = rs.uniform(*self.x_range, n)
        z = rs.uniform(*self.z_range, n)
        return np.stack([x, np.full(n, self.wall_y), z], axis=1)


class FakeRenderer:
    """Field stand-in: the exact scene, Gaussian-blurred by ``blur_sigma`` px and offset in brightness."""

    def __init__(self, scene: AnalyticScene, blur_sigma: float = 1.0, brightness: float = 0.0):
        self.scene, self.blur_sigma, self.brightness = scene, blur_sigma, brightness
        self.calls = 0

    def render(self, T_wc: np.ndarray, camera: Camera) -> RenderOutput:
        import cv2

        self.calls += 1
        out = self.scene.render(T_wc, camera)
        rgb = out.rgb
        if self.blur_sigma > 0:
            rgb = cv2.GaussianBlur(rgb, (0, 0), self.blur_sigma)
        rgb = np.clip(rgb + self.brightness, 0, 1).astype(np.float32)
        return RenderOutput(rgb, out.depth, out.accumulation, out.depth_std)


def _poses_looking_north(xs, ys, zs, wall_y: float, t0: int = 1_700_000_000_000_000_000, dt_ns: int = 200_000_000):
    Ts = [look_at(np.array([x, y, z]), np.array([x, wall_y, z])) for x, y, z in zip(xs, ys, zs)]
    pos, q = T_to_pose(np.stack(Ts))
    return np.stack(Ts), pos, q, t0 + dt_ns * np.arange(len(Ts), dtype=np.int64)


def make_selftest(root: Path | str, n_real: int = 30, n_gen: int = 24, width: int = 160, height: int = 120,
                  seed: int = 0) -> dict[str, Path]:
    """Write ``root/real`` (camera), ``root/gen`` (nvs), ``root/recon`` with planted problems; return the paths.

    Generated sets mimic ``render-views`` (poses.csv columns confidence, accumulation, depth_spread,
    low_confidence; depth/<stem>.png uint16 mm; accumulation/<stem>.png uint8).
    Planted: real frame 7 blurred; generated frame 2 low confidence (0.1, low_confidence=1), frame 5
    near-empty (looks away, accumulation 0), frame 9 a copy of frame 8's image (duplicate), frame 14 a
    floater (blob 0.6 m ahead in image and depth map); recon: frame 11 is a 1.5 m
    outlier, the last frame is unregistered. Generated views span x ∈ [−4.5, 4.5] and real ones x ∈ [−2, 2],
    so part of the wall is seen only by generated views.
    """
    root = Path(root)
    rs = np.random.default_rng(seed)
    scene = AnalyticScene()
    cam = Camera(width, height, 0.75 * width, 0.75 * width, (width - 1) / 2, (height - 1) / 2)
    real = root / "real"
    names, pos, q, t = _write_real_dataset(real, scene, cam, n_real, rs)
    gen = root / "gen"
    _write_generated_dataset(gen, scene, cam, n_gen, names, real)
    recon = root / "recon"
    _write_recon(recon, scene, cam, names, pos, q, t, rs)
    (root / "selftest.json").write_text(json.dumps({"real": str(real), "gen": str(gen), "recon": str(recon)}))
    return {"real": real, "gen": gen, "recon": recon, "scene": scene}


def _write_real_dataset(real: Path, scene: AnalyticScene, cam: Camera, n_real: int, rs: np.random.Generator):
    """The camera dataset (noisy exact renders, frame 7 blurred, every 5th frame a test frame); → names, pos, q, t."""
    import cv2

    xs = np.linspace(-2, 2, n_real)
    T, pos, q, t = _poses_looking_north(xs, np.zeros(n_real) + 0.2 * np.sin(xs), np.full(n_real, -5.0), scene.wall_y)
    names = [f"{int(ti)}.jpg" for ti in t]
    for i, n in enumerate(names):
        img = scene.render(T[i], cam).rgb
        img = np.clip(img + rs.normal(0, 0.01, img.shape), 0, 1).astype(np.float32)
        if i == 7:
            img = cv2.GaussianBlur(img, (0, 0), 3.0)
        write_image(real / "images" / n, (img * 255 + 0.5).astype(np.uint8))
    meta = DatasetMeta(name="real", kind="camera", camera=cam, provenance={"source_run": "qa selftest"})
    poses = Poses(names, t, pos, q)
    write_dataset_files(real, meta, poses)
    write_splits(real, {"train": [n for i, n in enumerate(names) if i % 5], "test": names[::5]})
    return names, pos, q, t


def _write_generated_dataset(gen: Path, scene: AnalyticScene, cam: Camera, n_gen: int, names: list[str],
                             real: Path) -> None:
    """The nvs dataset in render-views' layout, rendered by a FakeRenderer, with the planted generated-set problems."""
    import cv2

    width, height, n_real = cam.width, cam.height, len(names)
    gx = np.linspace(-4.5, 4.5, n_gen)
    gy = np.where(np.arange(n_gen) % 2, -0.8, 0.8)
    gz = np.where(np.arange(n_gen) % 3 == 0, -4.0, -6.0)
    Tg, gpos, gq, gt = _poses_looking_north(gx, gy, gz, scene.wall_y, t0=0, dt_ns=1)
    # frame 5 looks south, away from the wall: a near-empty render
    Tg[5] = look_at(np.array([gx[5], gy[5], gz[5]]), np.array([gx[5], -10.0, gz[5]]))
    gpos[5], gq[5] = T_to_pose(Tg[5])
    gnames = [f"{i:06d}.png" for i in range(n_gen)]
    fake = FakeRenderer(scene, blur_sigma=0.8, brightness=0.04)
    confs, accs, spread, lowc = [], [], [], []
    for i, n in enumerate(gnames):
        r = fake.render(Tg[i], cam)
        rgb, depth, acc = r.rgb.copy(), r.depth.copy(), r.accumulation
        if i == 14:  # a floater: an opaque blob 0.6 m in front of the camera
            yy, xx = np.mgrid[0:height, 0:width]
            blob = (xx - width * 0.3) ** 2 + (yy - height * 0.4) ** 2 < (0.12 * width) ** 2
            rgb[blob] = (0.85, 0.85, 0.8)
            depth[blob] = 0.6
        img = (rgb * 255 + 0.5).astype(np.uint8)
        if i == 9:
            img = cv2.cvtColor(cv2.imread(str(gen / "images" / gnames[8])), cv2.COLOR_BGR2RGB)
        write_image(gen / "images" / n, img)
        stem = Path(n).stem
        valid = acc >= 0.5
        (gen / "depth").mkdir(exist_ok=True)
        ok, buf = cv2.imencode(".png", np.where(valid, np.round(depth * 1000), 0).astype(np.uint16))
        (gen / "depth" / f"{stem}.png").write_bytes(buf.tobytes())
        ok, buf = cv2.imencode(".png", (acc * 255 + 0.5).astype(np.uint8))
        (gen / "accumulation").mkdir(exist_ok=True)
        (gen / "accumulation" / f"{stem}.png").write_bytes(buf.tobytes())
        a = float(acc.mean())
        accs.append(round(a, 4))
        confs.append(0.1 if i == 2 else round(0.6 + 0.4 * a, 4))
        lowc.append(1 if i == 2 else 0)
        spread.append(0.01 if valid.any() else "")
    gmeta = DatasetMeta(name="gen", kind="nvs", camera=cam,
                        provenance={"source_dataset": str(real), "field_checkpoint_digest": "selftest"})
    write_dataset_files(gen, gmeta, Poses(gnames, gt, gpos, gq),
                        extra_columns={"source_image": [names[min(i, n_real - 1)] for i in range(n_gen)],
                                       "confidence": confs, "accumulation": accs, "depth_spread": spread,
                                       "low_confidence": lowc})


def _write_recon(recon: Path, scene: AnalyticScene, cam: Camera, names: list[str], pos: np.ndarray, q: np.ndarray,
                 t: np.ndarray, rs: np.random.Generator) -> None:
    """A recon folder: noisy aligned poses (frame 11 a 1.5 m outlier, the last frame unregistered), its report,
    alignment and the wall's points."""
    n_real = len(names)
    keep = np.arange(n_real - 1)                      # last frame unregistered
    rpos = pos[keep] + rs.normal(0, 0.03, (len(keep), 3))
    rpos[11] += np.array([1.5, 0.0, 0.0])
    rmeta = DatasetMeta(name="real-aligned", kind="camera", camera=cam, provenance={"source_run": "qa selftest"})
    write_dataset_files(recon / "dataset", rmeta, Poses([names[i] for i in keep], t[keep], rpos, q[keep]))
    atomic_write_json(recon / "report.json", {"images_in": n_real, "images_registered": int(len(keep)),
                                              "mean_reprojection_error_px": 0.42, "models": 1})
    d = np.linalg.norm(rpos - pos[keep], axis=1)
    atomic_write_json(recon / "alignment.json", {
        "scale": 1.0, "rotation": np.eye(3).tolist(), "translation": [0.0, 0.0, 0.0], "num_inliers": int(len(keep) - 1),
        "residual_rmse_m": float(np.sqrt(np.mean(np.delete(d, 11) ** 2))),
        "residual_median_m": float(np.median(d)), "residual_max_m": float(d.max())})
    write_ply_points(recon / "points3D.ply", scene.points())
