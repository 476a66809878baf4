"""Underwater image formation (Akkaynak–Treibitz revised model, one range per pixel).

    I_c = J_c · exp(-β_D,c · z) + B∞_c · (1 − exp(-β_B,c · z))        c ∈ {R, G, B}

J = the lit scene colour at the object (linear, [0, 1]), z = camera-to-point range in metres (from the
depth buffer: ``z = depth · ‖K⁻¹ [u, v, 1]ᵀ‖``), β_D = direct-signal attenuation, β_B = backscatter
coefficient, B∞ = veiling light. Pixels that hit nothing (z = ∞) get I = B∞.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from nvsaug.errors import ConfigError


@dataclass(frozen=True)
class Water:
    """Per-channel (R, G, B) coefficients in 1/m and the veiling light B∞ in [0, 1]."""

    name: str
    beta_D: tuple[float, float, float]
    beta_B: tuple[float, float, float]
    B_inf: tuple[float, float, float]
    #: diffuse attenuation of daylight with depth, 1/m: ambient light ∝ exp(-Kd · depth)
    Kd: float
    #: lamp-lit suspended particles ("marine snow"), specks per 10⁴ pixels per frame
    snow: float = 0.0

    def to_json(self) -> dict:
        return asdict(self)


#: clear fresh water (test basin) and turbid coastal sea water (the at-sea pillar)
WATERS = {
    "clear": Water("clear", beta_D=(0.32, 0.07, 0.09), beta_B=(0.06, 0.08, 0.09), B_inf=(0.06, 0.26, 0.30), Kd=0.12, snow=0.0),
    "sea": Water("sea", beta_D=(0.60, 0.32, 0.40), beta_B=(0.40, 0.45, 0.48), B_inf=(0.09, 0.30, 0.26), Kd=0.35, snow=5.0),
}


def get_water(name: str) -> Water:
    if name not in WATERS:
        raise ConfigError(f"unknown turbidity {name!r}; choose one of {tuple(WATERS)}")
    return WATERS[name]


def ray_norms(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """‖K⁻¹ [u, v, 1]ᵀ‖ per pixel (H, W), OpenCV pixel centres at integer (u, v)."""
    u = (np.arange(width, dtype=np.float32) - cx) / fx
    v = (np.arange(height, dtype=np.float32) - cy) / fy
    return np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2)


def range_from_depth(depth: np.ndarray, norms: np.ndarray) -> np.ndarray:
    """Range (m) from a z-depth buffer; 0 in the buffer (no hit) becomes +inf."""
    r = depth.astype(np.float32) * norms
    return np.where(depth > 0, r, np.inf).astype(np.float32)


def apply_water(J: np.ndarray, z: np.ndarray, water: Water) -> np.ndarray:
    """``I = J·e^{-β_D z} + B∞(1 − e^{-β_B z})`` for J (H,W,3) float in [0,1] and range z (H,W) in m."""
    zz = np.asarray(z, np.float32)[..., None]
    hit = np.isfinite(zz)
    z0 = np.where(hit, zz, 0.0)
    bD = np.asarray(water.beta_D, np.float32)
    bB = np.asarray(water.beta_B, np.float32)
    Binf = np.asarray(water.B_inf, np.float32)
    direct = np.where(hit, np.asarray(J, np.float32) * np.exp(-bD * z0), 0.0)
    t_B = np.where(hit, np.exp(-bB * z0), np.where(bB > 0, 0.0, 1.0))  # e^{-β_B·∞} = 0 unless β_B = 0
    return (direct + Binf * (1.0 - t_B)).astype(np.float32)


def marine_snow(height: int, width: int, water: Water, rng: np.random.Generator) -> np.ndarray:
    """Additive (H, W, 1) image of lamp-lit particles: Gaussian specks of σ 0.5–1.5 px, brightness 0.1–0.5."""
    import cv2

    n = rng.poisson(water.snow * height * width / 1e4)
    img = np.zeros((height, width), np.float32)
    if n:
        ys = rng.integers(0, height, n)
        xs = rng.integers(0, width, n)
        np.add.at(img, (ys, xs), rng.uniform(0.1, 0.5, n).astype(np.float32) * 8.0)
        img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return img[..., None]
