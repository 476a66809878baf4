"""Static-overlay masks: pixels that stay put in image space over a run (burned-in text and timestamps, a tether,
vehicle parts) and must be kept out of SfM features and the field's training rays.

File: ``<dataset>/images_mask.png``, one 8-bit grey PNG at the frames' size for every image of the dataset, in
COLMAP's convention (``ImageReaderOptions.camera_mask_path``): **0 = masked** (a static overlay: no features, no
training rays), 255 = use. ``dataset.json`` → ``provenance.mask`` says where it came from (``detected`` |
the ``--mask`` file) and the masked share. Written by ``nvsaug ingest`` (``--mask auto|none|FILE``), copied into
``RECON/dataset/`` by ``nvsaug recon``, read by ``train-field`` and shown by ``nvsaug qa``.

Detection (:func:`detect_static_mask`) on up to ``max_frames`` evenly spaced frames (grey, downscaled to at most
``work_width`` px wide), every threshold in 8-bit grey levels of a 3x3-blurred frame:

1. **static** ``S``: the ``static_percentile`` (90th) percentile over frame pairs ``(k, k + d)``, d = 1, K/3,
   2K/3, of ``|G_a − G_b|`` is below ``max(static_abs, static_rel · median_t G)`` (relative: the lamp/exposure
   drift moves every lit pixel), in the frames as they are or after dividing each by its gain (estimated on the
   static, lit pixels: a lamp-lit vehicle part drifts, burned-in text does not). A textured scene changes at some
   time even when the camera creeps;
2. **stable edges** ``E``: Canny edges (``canny``) found at the pixel (±1 px) in at least ``edge_share`` of the
   frames. Open water, however still it looks, has no edges; the structure's edges move with the camera.
   Static edges of the temporal median image (Canny ``median_canny``, low: it is noise-free) are added for
   step 4 only: they split low-contrast outlines (a grey part against dark water);
3. **seeds** = ``S ∧ E``, components under ``min_seed_px`` dropped, closed with a (2c+1)×(c+1) box
   (c = ``close_frac``·W) so characters of a text line join into one region;
4. **flat interiors**: components of ``S ∧ ¬E`` (a box behind the text, the inside of a vehicle part) are added
   when at least ``enclosed_share`` of their outer boundary is seed, stable edge or image border (components
   are cut at necks narrower than 2·``neck_px`` + 1 px). Open water is not: part of its boundary is the moving
   structure;
5. holes filled (the clock's changing digits inside its box), components under ``min_region_px`` dropped,
   dilated by ``dilate_px`` (at full resolution).

A camera that does not move at all cannot tell an overlay from the scene; the masked share is reported, and a mask
over ``max_share`` of the image is refused with a warning (use ``--mask FILE`` or ``--mask none``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from nvsaug.errors import NvsaugError

MASK_NAME = "images_mask.png"


class MaskError(NvsaugError):
    """A mask file that cannot be used (unreadable, wrong size)."""


@dataclass(frozen=True)
class MaskConfig:
    max_frames: int = 40
    work_width: int = 640
    static_abs: float = 6.0
    static_rel: float = 0.1
    static_percentile: float = 90.0
    canny: tuple[float, float] = (40.0, 100.0)
    edge_share: float = 0.6
    median_canny: tuple[float, float] = (8.0, 24.0)
    min_seed_px: int = 6
    close_frac: float = 0.012
    enclosed_share: float = 0.8
    neck_px: int = 2
    min_region_px: int = 30
    dilate_px: int = 3
    max_share: float = 0.5


def _grey(img: np.ndarray, width: int) -> np.ndarray:
    import cv2

    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    if g.shape[1] > width:
        g = cv2.resize(g, (width, max(1, int(round(g.shape[0] * width / g.shape[1])))), interpolation=cv2.INTER_AREA)
    return g


def _still(F: np.ndarray, shifts: list[int], conf: MaskConfig) -> np.ndarray:
    """Step 1 test: the ``static_percentile`` change over frame pairs ``(k, k + d)``, d in ``shifts``, is below
    ``max(static_abs, static_rel · median_t F)``."""
    diff = np.concatenate([np.abs(F[t:] - F[:-t]) for t in shifts], 0)
    change = np.percentile(diff, conf.static_percentile, axis=0)
    return change < np.maximum(conf.static_abs, conf.static_rel * np.median(F, axis=0))


def _static_pixels(G: np.ndarray, conf: MaskConfig) -> np.ndarray:
    """Step 1: static pixels ``S`` (bool (h, w)) of the blurred grey frames ``G``, raw or gain-normalised."""
    K = G.shape[0]
    s = max(1, K // 3)
    shifts = sorted({1, s, min(2 * s, K - 1)})
    static = _still(G, shifts, conf)
    # a lit vehicle part follows the exposure / lamp drift: estimate the per-frame gain on the static, lit,
    # unsaturated pixels and test once more on gain-normalised frames (burned-in text is static in the raw ones)
    med = np.median(G, axis=0)
    lit = static & (med > 30) & (med < 240)
    if lit.sum() >= 50:
        gain = np.median(G[:, lit] / med[lit], axis=1)
        static |= _still(G / np.clip(gain, 0.5, 2.0)[:, None, None], shifts, conf)
    return static


def _stable_edges(G: np.ndarray, conf: MaskConfig, k3: np.ndarray) -> np.ndarray:
    """Step 2: stable edges ``E``, Canny edges found at the pixel (±1 px) in at least ``edge_share`` of the frames."""
    import cv2

    K, h, w = G.shape
    edges = np.zeros((h, w), np.float32)
    for g in G.astype(np.uint8):
        edges += cv2.dilate(cv2.Canny(g, *conf.canny), k3) > 0
    return edges / K >= conf.edge_share


def _seeds(static: np.ndarray, stable_edge: np.ndarray, conf: MaskConfig) -> np.ndarray:
    """Step 3: seeds ``S ∧ E`` without components under ``min_seed_px``, closed with a (2c+1)×(c+1) box."""
    import cv2
    from scipy import ndimage

    seed = static & stable_edge
    lab, n = ndimage.label(seed, np.ones((3, 3)))
    if n:
        sizes = ndimage.sum(seed, lab, np.arange(1, n + 1))
        seed = np.isin(lab, 1 + np.flatnonzero(sizes >= conf.min_seed_px))
    c = max(1, int(round(conf.close_frac * seed.shape[1])))
    return cv2.morphologyEx(seed.astype(np.uint8), cv2.MORPH_CLOSE,
                            cv2.getStructuringElement(cv2.MORPH_RECT, (2 * c + 1, c + 1))) > 0


def _add_flat_interiors(G: np.ndarray, static: np.ndarray, stable_edge: np.ndarray, seed: np.ndarray,
                        conf: MaskConfig, k3: np.ndarray) -> np.ndarray:
    """Step 4: the seeds plus the components of ``S ∧ ¬E`` whose outer boundary is at least ``enclosed_share``
    seed, stable edge or image border."""
    import cv2
    from scipy import ndimage

    h, w = static.shape
    # flat static regions enclosed by seeds and the image border
    # low-contrast outlines: edges of the (noise-free) temporal median image, where static, split flat regions too
    med_u8 = np.clip(np.round(np.median(G, axis=0)), 0, 255).astype(np.uint8)
    stable_edge = stable_edge | (static & (cv2.dilate(cv2.Canny(med_u8, *conf.median_canny), k3) > 0))
    flat = static & ~stable_edge & ~seed
    rim = np.zeros((h, w), bool)  # Canny finds no edge in the outermost pixels: a corridor there would join regions
    rim[:2], rim[-2:], rim[:, :2], rim[:, -2:] = True, True, True, True
    flat &= ~rim
    # cut narrow necks (a stretch of outline with too little contrast to give a stable edge): label the flat
    # regions eroded by ``neck_px``, then grow the labels back over the flat pixels
    lab, n = ndimage.label(ndimage.binary_erosion(flat, np.ones((3, 3)), iterations=conf.neck_px))
    for _ in range(conf.neck_px + 1):
        lab = np.where((lab == 0) & flat, ndimage.grey_dilation(lab, size=(3, 3)), lab)
    region = seed.copy()
    if n:
        padded_seed = np.pad(seed | stable_edge | rim, 1, constant_values=True)
        padded_lab = np.pad(lab, 1)
        ring = cv2.dilate((padded_lab > 0).astype(np.uint8), k3) > 0
        ring &= padded_lab == 0
        # for every ring pixel: the labels next to it (a ring pixel may touch several components)
        rl = np.zeros_like(padded_lab)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                sh = np.roll(np.roll(padded_lab, dy, 0), dx, 1)
                rl = np.where((rl == 0) & ring & (sh > 0), sh, rl)
        border = np.zeros_like(padded_seed)
        border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
        ok_px = ring & (padded_seed | border)
        tot = np.bincount(rl[ring], minlength=n + 1)
        good = np.bincount(rl[ok_px], minlength=n + 1)
        share = good[1:] / np.maximum(tot[1:], 1)
        region |= np.isin(lab, 1 + np.flatnonzero(share >= conf.enclosed_share))
    return region


def _finish_region(region: np.ndarray, conf: MaskConfig, H: int, W: int) -> np.ndarray:
    """Step 5: holes filled, components under ``min_region_px`` dropped, resized to (H, W) and dilated by
    ``dilate_px``; uint8, 1 = masked."""
    import cv2
    from scipy import ndimage

    h, w = region.shape
    region = ndimage.binary_fill_holes(region)
    lab, n = ndimage.label(region)
    if n:
        sizes = ndimage.sum(region, lab, np.arange(1, n + 1))
        region = np.isin(lab, 1 + np.flatnonzero(sizes >= conf.min_region_px * (w / W) ** 2))
    masked = region.astype(np.uint8)
    if (h, w) != (H, W):
        masked = cv2.resize(masked, (W, H), interpolation=cv2.INTER_NEAREST)
    if conf.dilate_px > 0 and masked.any():
        d = 2 * conf.dilate_px + 1
        masked = cv2.dilate(masked, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d)))
    return masked


def detect_static_mask(frames: list[np.ndarray], conf: MaskConfig = MaskConfig()) -> tuple[np.ndarray, dict]:
    """``(keep, info)``: bool (H, W) at the frames' size, True = use, False = static overlay; ``info`` for reports.

    ``frames``: RGB or grey uint8, all the same size (an evenly spaced subset of the run, see the module doc)."""
    import cv2

    if len(frames) < 3:
        H, W = frames[0].shape[:2] if frames else (0, 0)
        return np.ones((H, W), bool), {"method": "detected", "frames_used": len(frames), "masked_share": 0.0,
                                       "note": "fewer than 3 frames: nothing detected"}
    H, W = frames[0].shape[:2]
    G = np.stack([cv2.blur(_grey(f, conf.work_width), (3, 3)) for f in frames]).astype(np.float32)
    K = G.shape[0]
    static = _static_pixels(G, conf)
    k3 = np.ones((3, 3), np.uint8)
    stable_edge = _stable_edges(G, conf, k3)
    seed = _seeds(static, stable_edge, conf)
    region = _add_flat_interiors(G, static, stable_edge, seed, conf, k3)
    masked = _finish_region(region, conf, H, W)
    keep = masked == 0
    info = {"method": "detected", "frames_used": int(K), "masked_share": float(1.0 - keep.mean()),
            "config": asdict(conf)}
    if info["masked_share"] > conf.max_share:
        info["note"] = (f"detected {info['masked_share']:.0%} of the image as static (> {conf.max_share:.0%}): "
                        "the camera hardly moves; mask not used (pass --mask FILE to give one)")
        info["refused_share"], info["masked_share"] = info["masked_share"], 0.0
        keep = np.ones((H, W), bool)
    return keep, info


def sample_frames(paths: list[Path], n: int) -> list[Path]:
    """At most ``n`` of ``paths``, evenly spaced over the list (first and last included)."""
    if len(paths) <= n:
        return list(paths)
    return [paths[int(round(i))] for i in np.linspace(0, len(paths) - 1, n)]


def write_mask(path: Path | str, keep: np.ndarray) -> Path:
    """Write ``keep`` (True = use) as an 8-bit PNG: 255 = use, 0 = masked (atomic)."""
    from nvsaug.files import atomic_write_bytes
    import cv2

    ok, buf = cv2.imencode(".png", np.where(keep, 255, 0).astype(np.uint8))
    if not ok:
        raise MaskError(f"{path}: could not encode the mask")
    return atomic_write_bytes(path, buf.tobytes())


def read_mask_file(path: Path | str, width: int | None = None, height: int | None = None) -> np.ndarray:
    """``keep`` bool (H, W) from a mask image (grey or colour; 0 = masked, anything else = use), checked against
    the frame size when given."""
    from nvsaug.files import decode_image
    import cv2

    path = Path(path)
    if not path.is_file():
        raise MaskError(f"{path}: mask file not found; pass an 8-bit PNG at the frames' size (0 = masked, 255 = "
                        "use), or --mask auto | none")
    try:
        img = decode_image(path, cv2.IMREAD_GRAYSCALE)
    except NvsaugError:
        raise
    except Exception as e:  # noqa: BLE001 - anything cv2 raises on a bad file
        raise MaskError(f"{path}: not a readable image ({e}); pass an 8-bit PNG (0 = masked, 255 = use)") from None
    if img is None or img.ndim != 2:
        raise MaskError(f"{path}: not a readable image; pass an 8-bit PNG (0 = masked, 255 = use)")
    if width is not None and (img.shape[1], img.shape[0]) != (width, height):
        raise MaskError(f"{path}: mask is {img.shape[1]}x{img.shape[0]} but the frames are {width}x{height}; "
                        "give a mask at the frames' size")
    keep = img > 0
    if not keep.any():
        raise MaskError(f"{path}: masks every pixel (all 0); 0 = masked, 255 = use")
    return keep


def dataset_mask_path(root: Path | str) -> Path | None:
    """``root/images_mask.png`` when the dataset has one, else None."""
    p = Path(root) / MASK_NAME
    return p if p.is_file() else None


def read_dataset_mask(root: Path | str, width: int, height: int) -> np.ndarray | None:
    """The dataset's ``keep`` mask (bool (H, W), True = use) or None when it has none."""
    p = dataset_mask_path(root)
    return None if p is None else read_mask_file(p, width, height)
