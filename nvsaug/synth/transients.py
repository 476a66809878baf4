"""Transient occluders of a synthetic run (``nvsaug synth --transients``): what RobustNeRF's loss must ignore.

Per frame ``k`` (float image ``I`` in [0, 1], after the water model):

* fish: ``n_fish`` ellipses (semi-axes 4–9 % × 2–4 % of the width, a colour of their own, 0.9 opaque) that
  swim across the image on straight lines, entering at a random frame and leaving after 1–3 s;
* drifting particles: ``n_particles`` bright specks (σ 1–2 px, brightness 0.3–0.6) drifting slowly downwards,
  each alive for a few frames (unlike the water's per-frame marine snow they persist, so they look like
  structure to a photometric loss);
* the tether: a dark cable (3 px, colour (0.12, 0.1, 0.08)) hanging into view from the top edge, swaying
  with the frame: ``x(y) = x₀ + a·sin(2π(y/H)·0.7 + φ_k)``, present in ``tether_share`` of the frames.

The ground truth (``gt_camera_poses.csv``, ``render_true_views``) never contains them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TransientConfig:
    n_fish: int = 3
    n_particles: int = 25
    tether_share: float = 0.5
    fps: float = 10.0


class Transients:
    def __init__(self, width: int, height: int, frames: int, rng: np.random.Generator, conf: TransientConfig):
        self.W, self.H, self.conf = width, height, conf
        self.fish = []
        for _ in range(conf.n_fish * max(1, int(frames / (conf.fps * 4)))):
            life = int(rng.uniform(1.0, 3.0) * conf.fps)
            start = int(rng.integers(0, max(1, frames - 1)))
            p0 = rng.uniform([0, 0.15 * height], [width, 0.85 * height])
            v = rng.normal(0, 1, 2)
            v = v / max(np.linalg.norm(v), 1e-9) * width / life
            self.fish.append((start, life, p0, v, rng.uniform(0.04, 0.09) * width, rng.uniform(0.02, 0.04) * width,
                              rng.uniform(0.2, 0.9, 3)))
        self.particles = []
        for _ in range(conf.n_particles * max(1, frames // int(conf.fps))):
            self.particles.append((int(rng.integers(0, frames)), int(rng.integers(3, 8)),
                                   rng.uniform([0, 0], [width, height]), rng.uniform(1.0, 2.0), rng.uniform(0.3, 0.6)))
        self.tether = rng.random(frames) < conf.tether_share
        self.tether_x0 = rng.uniform(0.6, 0.9) * width
        self.tether_phase = rng.uniform(0, 2 * np.pi, frames)

    def apply(self, img: np.ndarray, k: int) -> np.ndarray:
        """Frame ``k`` with its transients drawn in (float (H,W,3) in [0,1]; a new array)."""
        import cv2

        out = img.copy()
        for start, life, p0, v, a, b, col in self.fish:
            if start <= k < start + life:
                c = p0 + v * (k - start)
                mask = np.zeros((self.H, self.W), np.uint8)
                ang = float(np.degrees(np.arctan2(v[1], v[0])))
                cv2.ellipse(mask, (int(c[0]), int(c[1])), (max(1, int(a)), max(1, int(b))), ang, 0, 360, 1, -1)
                m = mask.astype(bool)
                out[m] = 0.1 * out[m] + 0.9 * col
        yy, xx = np.mgrid[0:self.H, 0:self.W]
        for start, life, p, s, br in self.particles:
            if start <= k < start + life:
                py = p[1] + 1.5 * (k - start)
                out += (br * np.exp(-((xx - p[0]) ** 2 + (yy - py) ** 2) / (2 * s * s)))[..., None]
        if self.tether[k]:
            ys = np.arange(0, int(0.6 * self.H))
            xs = self.tether_x0 + 0.05 * self.W * np.sin(2 * np.pi * ys / self.H * 0.7 + self.tether_phase[k])
            pts = np.stack([xs, ys], -1).astype(np.int32)[:, None, :]
            mask = np.zeros((self.H, self.W), np.uint8)
            cv2.polylines(mask, [pts], False, 1, 3)
            out[mask.astype(bool)] = (0.12, 0.1, 0.08)
        return np.clip(out, 0.0, 1.0)
