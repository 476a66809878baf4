"""QA numbers on hand-made images: PSNR/SSIM against scikit-image, statistics, hashes, LPIPS."""

import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from nvsaug import metrics as M


def _texture(h=64, w=80, seed=0):
    rs = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([0.5 + 0.4 * np.sin(x / 5.0), 0.5 + 0.3 * np.cos(y / 4.0), 0.4 + 0.2 * np.sin((x + y) / 7.0)], -1)
    return np.clip(img + rs.normal(0, 0.02, img.shape), 0, 1).astype(np.float32)


def test_psnr_identical_is_capped():
    a = _texture()
    assert M.psnr(a, a) == M.PSNR_CAP_DB
    assert M.psnr(a, a, cap_db=60.0) == 60.0
    u = (a * 255).astype(np.uint8)
    assert M.psnr(u, u.copy()) == M.PSNR_CAP_DB


def test_psnr_and_ssim_match_skimage_on_corrupted_copy():
    a = _texture()
    rs = np.random.default_rng(1)
    b = np.clip(a + rs.normal(0, 0.05, a.shape), 0, 1).astype(np.float32)
    assert M.psnr(a, b) == pytest.approx(peak_signal_noise_ratio(a, b, data_range=1.0), abs=1e-6)
    assert M.ssim(a, b) == pytest.approx(structural_similarity(a, b, channel_axis=-1, data_range=1.0), abs=1e-6)
    # uint8 input is scaled to [0, 1]; the same numbers as skimage on uint8 with data_range 255
    ua, ub = (a * 255).astype(np.uint8), (b * 255).astype(np.uint8)
    assert M.psnr(ua, ub) == pytest.approx(peak_signal_noise_ratio(ua, ub, data_range=255), abs=1e-6)
    # known MSE: a constant offset of 0.1 gives exactly 20 dB
    c = np.full((8, 8, 3), 0.3, np.float32)
    assert M.psnr(c, c + 0.1) == pytest.approx(20.0, abs=1e-4)
    assert M.ssim(a, a) == pytest.approx(1.0)
    assert M.ssim(a, b) < 0.95
    with pytest.raises(ValueError, match="shape"):
        M.psnr(a, a[:10])


def test_image_stats_on_hand_made_images():
    grey = np.full((40, 60, 3), 128, np.uint8)
    s = M.image_stats(grey)
    assert s["brightness"] == pytest.approx(128 / 255, abs=1e-4)
    assert s["contrast"] == pytest.approx(0.0, abs=1e-6)
    assert s["sharpness"] == pytest.approx(0.0, abs=1e-9)
    assert s["cast"] < 0.5 and s["clipped"] == 0.0
    half = np.zeros((40, 60, 3), np.uint8)
    half[:, 30:] = 255
    s = M.image_stats(half)
    assert s["brightness"] == pytest.approx(0.5, abs=1e-3)
    assert s["contrast"] == pytest.approx(0.5, abs=1e-3)
    assert s["clipped"] == 1.0
    red = grey.copy()
    red[..., 0] = 200
    blue = grey.copy()
    blue[..., 2] = 220
    assert M.image_stats(red)["cast_a"] > 10            # red → a* positive
    assert M.image_stats(blue)["cast_b"] < -10          # blue → b* negative
    # sharpness = variance of the Laplacian: a checkerboard is sharper than its blurred copy
    import cv2

    y, x = np.mgrid[0:64, 0:64]
    cb = (((x // 4 + y // 4) % 2) * 255).astype(np.uint8)
    cb3 = np.repeat(cb[..., None], 3, -1)
    blur = cv2.GaussianBlur(cb3, (0, 0), 2.0)
    lap = cv2.Laplacian(cb.astype(np.float64) * (0.299 + 0.587 + 0.114), cv2.CV_64F, ksize=1).var()
    assert M.image_stats(cb3)["sharpness"] == pytest.approx(lap, rel=1e-3)
    assert M.image_stats(blur)["sharpness"] < 0.2 * M.image_stats(cb3)["sharpness"]


def test_summarize_ignores_nan_and_none():
    s = M.summarize([1.0, 2.0, float("nan"), None, 3.0])
    assert s["count"] == 3 and s["median"] == 2.0 and s["max"] == 3.0
    assert M.summarize([])["median"] is None


def test_phash_and_near_duplicates():
    a = (_texture(seed=0) * 255).astype(np.uint8)
    b = np.clip(a.astype(int) + 3, 0, 255).astype(np.uint8)         # slightly brighter copy
    c = (_texture(seed=0)[::-1, ::-1] * 255).astype(np.uint8)      # rotated 180°: a different image
    ha, hb, hc = M.phash(a), M.phash(b), M.phash(c)
    assert M.hamming(ha, ha) == 0
    assert M.hamming(ha, hb) <= 2
    assert M.hamming(ha, hc) > 10
    pairs = M.near_duplicates([ha, hc, hb], max_distance=2)
    assert [(i, j) for i, j, _ in pairs] == [(0, 2)]
    # the matrix form equals brute force on random 64-bit hashes
    rs = np.random.default_rng(3)
    hs = [int(rs.integers(0, 2 ** 63)) for _ in range(60)]
    hs[10] = hs[3] ^ 0b101                                          # distance 2
    brute = sorted((i, j, M.hamming(hs[i], hs[j])) for i in range(60) for j in range(i + 1, 60)
                   if M.hamming(hs[i], hs[j]) <= 20)
    assert sorted(M.near_duplicates(hs, 20, chunk=7)) == brute
    assert (3, 10, 2) in brute


def test_thumbnail_separates_repeated_frames_from_moving_neighbours():
    """A repeated (re-encoded) frame is within the duplicate MAD; a frame moved by a few pixels is not."""
    import cv2

    from nvsaug.qa.config import FlagConfig

    rs = np.random.default_rng(1)
    a = cv2.GaussianBlur((rs.random((120, 160, 3)) * 255).astype(np.uint8), (0, 0), 2.0)  # textured surface
    again = cv2.imdecode(cv2.imencode(".jpg", a, [cv2.IMWRITE_JPEG_QUALITY, 90])[1], cv2.IMREAD_UNCHANGED)
    moved = np.roll(a, 6, axis=1)
    mad = lambda x, y: float(np.abs(M.thumbnail(x).astype(np.float32) - M.thumbnail(y)).mean())  # noqa: E731
    lim = FlagConfig().duplicate_max_mad
    assert M.thumbnail(a).shape == (24, 32) and M.thumbnail(a).dtype == np.uint8
    assert mad(a, again) <= lim < mad(a, moved)


def test_lpips_from_a_weights_file(tmp_path):
    from nvsaug.qa.lpips import LPIPS, LpipsWeightsError, save_random_weights

    w = save_random_weights(tmp_path / "alex.pth", "alex", seed=0)
    lp = LPIPS(w)
    assert lp.backbone == "alex"
    a = _texture(64, 64)
    rs = np.random.default_rng(0)
    small = np.clip(a + rs.normal(0, 0.03, a.shape), 0, 1)
    big = np.clip(a + rs.normal(0, 0.2, a.shape), 0, 1)
    assert lp(a, a) == pytest.approx(0.0, abs=1e-7)
    d1, d2 = lp(a, small), lp(a, big)
    assert 0 < d1 < d2
    # a file without the linear layers is refused with a message naming the file
    import torch

    sd = torch.load(w, weights_only=True)
    torch.save({k: v for k, v in sd.items() if not k.startswith("lin")}, tmp_path / "bad.pth")
    with pytest.raises(LpipsWeightsError, match="bad.pth.*lin0"):
        LPIPS(tmp_path / "bad.pth")


def test_stats_size_never_upsamples_so_a_squashed_copy_keeps_its_sharpness():
    import cv2

    from nvsaug.qa.analysis import stats_size

    real = _texture(240, 320, seed=3)
    gen = cv2.resize(real, (224, 224), interpolation=cv2.INTER_AREA)   # a D4-style 224² copy of the same frame
    assert stats_size([(320, 240), (224, 224)], 256) == (224, 168)
    assert stats_size([(320, 240), (640, 480)], 256) == (256, 192)    # nothing upsampled: the width asked for

    def ratio(W, H):
        return M.image_stats(M.resize(gen, W, H))["sharpness"] / M.image_stats(M.resize(real, W, H))["sharpness"]

    # the same frame: 0.80 (two area resamples average the pixel noise a little), against 0.46 at the old size,
    # which upsampled the copy 1.14× in x
    assert ratio(*stats_size([(320, 240), (224, 224)], 256)) > 0.75
    assert ratio(256, 192) < 0.6
