"""Image-quality numbers used by the QA report.

All functions take RGB images as uint8 ``(H, W, 3)`` or float ``[0, 1]``; they are converted with
:func:`to_float`.

- PSNR  ``10·log10(1 / MSE)`` on ``[0, 1]`` data (= ``skimage.metrics.peak_signal_noise_ratio`` with
  ``data_range=1``); an exact match (MSE = 0) returns the cap (``inf`` is not JSON).
- SSIM  ``skimage.metrics.structural_similarity`` (Gaussian-free 7×7 window, ``channel_axis=-1``,
  ``data_range=1``).
- LPIPS (Zhang et al. 2018) only with user-given weights (:mod:`nvsaug.qa.lpips`).
- brightness = mean of luma ``Y = 0.299 R + 0.587 G + 0.114 B``; contrast = RMS contrast ``std(Y)``;
  colour cast = mean CIE-L*a*b* ``a*`` (green−/red+) and ``b*`` (blue−/yellow+) and its magnitude
  ``√(a*² + b*²)``; sharpness = variance of the Laplacian of ``255·Y`` (3×3 kernel, ``cv2.Laplacian``);
  clipped = fraction of pixels with ``Y < 2/255`` or ``Y > 253/255``.
- noise = Immerkær's (1996) estimate of the noise σ of ``255·Y``: ``σ = √(π/2)·Σ|Y ∗ N| / (6 (W − 2)(H − 2))`` with
  ``N = [[1, −2, 1], [−2, 4, −2], [1, −2, 1]]`` (the Laplacian difference that cancels smooth structure);
- blockiness = mean absolute luma step across the 8-pixel JPEG block boundaries over the mean step inside the
  blocks (rows and columns; about 1 without block artefacts, above 1 with them);
- perceptual hash (pHash): 8×8 low-frequency block of the 2-D DCT of the 32×32 grey image, each bit
  = coefficient > median of the 63 AC coefficients; distance = Hamming distance of the 64 bits.
"""

from __future__ import annotations

import numpy as np

LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)
PSNR_CAP_DB = 100.0


def to_float(img: np.ndarray) -> np.ndarray:
    """RGB float32 in ``[0, 1]`` (uint8 is divided by 255; floats are clipped)."""
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=-1)
    if a.ndim != 3 or a.shape[-1] < 3:
        raise ValueError(f"expected an RGB image (H, W, 3), got shape {a.shape}")
    a = a[..., :3]
    if a.dtype == np.uint8:
        return a.astype(np.float32) / 255.0
    if a.dtype == np.uint16:
        return a.astype(np.float32) / 65535.0
    return np.clip(a.astype(np.float32), 0.0, 1.0)


def to_uint8(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype == np.uint8:
        return a
    return (np.clip(to_float(a), 0, 1) * 255.0 + 0.5).astype(np.uint8)


def resize(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area-resample to ``width × height`` (no-op when the size already matches)."""
    import cv2

    if img.shape[1] == width and img.shape[0] == height:
        return img
    return cv2.resize(img, (int(width), int(height)), interpolation=cv2.INTER_AREA)


def _check_pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = to_float(a), to_float(b)
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {a.shape} vs {b.shape}")
    return a, b


def psnr_from_mse(mse: float, cap_db: float = PSNR_CAP_DB) -> float:
    """``10·log10(1/MSE)`` for images in [0, 1], at most ``cap_db`` (the value of identical images): the one PSNR."""
    mse = float(mse)
    return float(cap_db) if mse <= 0.0 else float(min(cap_db, 10.0 * np.log10(1.0 / mse)))


def psnr(a: np.ndarray, b: np.ndarray, cap_db: float = PSNR_CAP_DB) -> float:
    """``10·log10(1/MSE)`` over all pixels and channels; ``cap_db`` when the images are identical."""
    a, b = _check_pair(a, b)
    return psnr_from_mse(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2), cap_db)


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Mean SSIM over the image (scikit-image, 7×7 window, shrunk for tiny images)."""
    from skimage.metrics import structural_similarity

    a, b = _check_pair(a, b)
    side = min(a.shape[0], a.shape[1])
    win = min(7, side if side % 2 == 1 else side - 1)
    if win < 3:
        raise ValueError(f"image too small for SSIM: {a.shape}")
    return float(structural_similarity(a, b, channel_axis=-1, data_range=1.0, win_size=win))


def luma(img: np.ndarray) -> np.ndarray:
    return to_float(img) @ LUMA


def noise_sigma(y: np.ndarray) -> float:
    """Immerkær's noise σ of a grey image ``y`` (any scale; module doc); NaN below 3×3."""
    import cv2

    y = np.asarray(y, np.float64)
    if y.ndim != 2 or y.shape[0] < 3 or y.shape[1] < 3:
        return float("nan")
    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float64)
    conv = cv2.filter2D(y, cv2.CV_64F, k, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    return float(np.sqrt(np.pi / 2) * np.abs(conv).sum() / (6.0 * conv.shape[0] * conv.shape[1]))


def blockiness(img: np.ndarray, block: int = 8) -> float:
    """Mean |luma step| across ``block``-pixel boundaries / mean |step| inside the blocks (module doc)."""
    y = 255.0 * luma(img).astype(np.float64)
    steps = []
    for d in (np.abs(np.diff(y, axis=1)), np.abs(np.diff(y, axis=0)).T):
        at = (np.arange(d.shape[1]) % block) == block - 1  # step between pixel 8k+7 and 8k+8
        if at.any() and (~at).any():
            steps.append((d[:, at].mean(), d[:, ~at].mean()))
    if not steps:
        return float("nan")
    across, inside = np.sum(steps, axis=0)
    return float(across / inside) if inside > 0 else float("nan")


def image_stats(img: np.ndarray) -> dict[str, float]:
    """brightness, contrast, colour cast (a*, b*, magnitude), sharpness, clipped fraction (module doc)."""
    import cv2

    f = to_float(img)
    y = f @ LUMA
    lab = cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2LAB)  # float32 input: L 0..100, a/b ±127
    a_mean, b_mean = float(lab[..., 1].mean()), float(lab[..., 2].mean())
    lap = cv2.Laplacian((y * 255.0).astype(np.float64), cv2.CV_64F, ksize=1)
    return {
        "brightness": float(y.mean()),
        "contrast": float(y.std()),
        "cast_a": a_mean,
        "cast_b": b_mean,
        "cast": float(np.hypot(a_mean, b_mean)),
        "sharpness": float(lap.var()),
        "clipped": float(np.mean((y < 2 / 255) | (y > 253 / 255))),
        "mean_r": float(f[..., 0].mean()),
        "mean_g": float(f[..., 1].mean()),
        "mean_b": float(f[..., 2].mean()),
    }


def phash(img: np.ndarray) -> int:
    """64-bit perceptual hash (module doc) as a Python int."""
    import cv2

    y = luma(img).astype(np.float32)
    small = cv2.resize(y, (32, 32), interpolation=cv2.INTER_AREA)
    d = cv2.dct(small)[:8, :8].reshape(-1)
    med = np.median(d[1:])
    bits = d > med
    return int(sum(1 << i for i, b in enumerate(bits) if b))


def thumbnail(img: np.ndarray, size: tuple[int, int] = (32, 24)) -> np.ndarray:
    """Luma resampled (area) to ``size`` (w, h), uint8: the pixel-level check behind a pHash match."""
    import cv2

    y = luma(img).astype(np.float32) * 255.0                       # luma is in [0, 1]
    return cv2.resize(y, size, interpolation=cv2.INTER_AREA).clip(0, 255).round().astype(np.uint8)


def hamming(a: int, b: int) -> int:
    return int(bin(int(a) ^ int(b)).count("1"))


def hash_bits(hashes: list[int]) -> np.ndarray:
    """(N, 64) uint8 bit matrix of 64-bit hashes."""
    h = np.array([int(x) & ((1 << 64) - 1) for x in hashes], dtype=np.uint64)
    return ((h[:, None] >> np.arange(64, dtype=np.uint64)[None, :]) & np.uint64(1)).astype(np.uint8)


def near_duplicates(hashes: list[int], max_distance: int, chunk: int = 2048) -> list[tuple[int, int, int]]:
    """Pairs ``(i, j, d)`` with ``i < j`` and Hamming distance ``d ≤ max_distance``.

    Distances via a matrix product of ±1 bit vectors, ``d = (64 − B·Bᵀ)/2``, in row chunks.
    """
    n = len(hashes)
    if n < 2:
        return []
    s = hash_bits(hashes).astype(np.float32) * 2.0 - 1.0
    out: list[tuple[int, int, int]] = []
    for lo in range(0, n, chunk):
        blk = s[lo:lo + chunk]
        d = np.rint((64.0 - blk @ s.T) / 2.0).astype(np.int32)
        ii, jj = np.nonzero(d <= max_distance)
        for i, j in zip(ii + lo, jj):
            if i < j:
                out.append((int(i), int(j), int(d[i - lo, j])))
    return out


def error_map(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-pixel mean absolute error over the channels, ``(H, W)`` in ``[0, 1]``."""
    a, b = _check_pair(a, b)
    return np.abs(a - b).mean(axis=-1)


def summarize(values) -> dict[str, float | int | None]:
    """count, mean, std, min, p5, median, p95, max of the finite values (None when there are none)."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"count": 0, "mean": None, "std": None, "min": None, "p5": None, "median": None,
                "p95": None, "max": None}
    return {
        "count": int(v.size), "mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()),
        "p5": float(np.percentile(v, 5)), "median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }
