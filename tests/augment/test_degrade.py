"""The degradation model: fitted to a frame set with a known blur and noise, it recovers them."""

from dataclasses import replace

import numpy as np
import pytest

from nvsaug.augment.degrade import Degradation, fit, jpeg_quality_of, ratios, set_stats


def frames(n: int, size: int, seed: int = 0) -> list[np.ndarray]:
    """Clean synthetic frames: smooth shading, a few hard-edged patches and stripes (a texture like a structure's)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] / size
    out = []
    for _ in range(n):
        img = np.zeros((size, size, 3))
        for c in range(3):
            f = rng.uniform(1, 6, 2)
            img[..., c] = 0.4 + 0.2 * np.sin(2 * np.pi * (f[0] * xx + f[1] * yy) + rng.uniform(0, 6))
        for _ in range(6):
            x0, y0 = rng.integers(0, size - 8, 2)
            w, h = rng.integers(4, size // 3, 2)
            img[y0:y0 + h, x0:x0 + w] = rng.uniform(0.1, 0.9, 3)
        out.append((np.clip(img, 0, 1) * 255).astype(np.uint8))
    return out


@pytest.mark.parametrize("native,size", [(96, 96), (160, 80)])
def test_fit_recovers_a_known_blur_and_noise(native, size):
    clean = frames(30, native)
    truth = Degradation(gain=(1.1, 0.9, 1.0), offset=(4.0, -3.0, 0.0), blur_sigma=1.2, noise_sigma=4.0)
    rng = np.random.default_rng(7)
    real = [truth.apply(im, rng) for im in frames(30, native, seed=1)]  # other frames of the same kind
    got = fit(real, clean, size)
    assert got.blur_sigma == pytest.approx(1.2, rel=0.2)
    assert got.noise_sigma == pytest.approx(4.0, rel=0.2)
    assert np.allclose(got.gain, truth.gain, rtol=0.15)
    # after the fit, each statistic of the degraded clean set is within 20 % of the real one's
    after = [got.apply(im, np.random.default_rng(i)) for i, im in enumerate(clean)]
    r = ratios(set_stats(real, size), set_stats(after, size))
    for k in ("brightness", "contrast", "chroma", "sharpness", "noise"):
        assert abs(r[k] - 1.0) < 0.2, (k, r[k])
    before = ratios(set_stats(real, size), set_stats(clean, size))
    assert before["sharpness"] > 1.5 and before["noise"] < 0.5   # the clean set was sharper and cleaner


def test_fit_blurs_renders_that_are_sharper_and_noisier():
    """Aliased renders (sharper and noisier than the camera's frames): the fit blurs and adds no noise."""
    real = [Degradation(blur_sigma=0.8).apply(im, np.random.default_rng(0)) for im in frames(20, 96, 2)]
    rng = np.random.default_rng(3)
    renders = [Degradation(noise_sigma=3.0).apply(im, rng) for im in frames(20, 96, 4)]
    got = fit(real, renders, 96)
    assert got.blur_sigma > 0.5 and got.noise_sigma < 1.0


def test_jpeg_quality_is_read_from_the_file(tmp_path):
    from nvsaug.dataset import write_image

    img = frames(1, 64)[0]
    for q in (60, 85, 95):
        p = write_image(tmp_path / f"f{q}.jpg", img, jpeg_quality=q)
        assert abs(jpeg_quality_of(p) - q) <= 3
    assert jpeg_quality_of(write_image(tmp_path / "f.png", img)) is None


def test_training_time_degradation_touches_only_rendered_rows_at_the_asked_share():
    from nvsaug.augment.degrade import degrade_batch

    model = Degradation(gain=(1.2, 1.0, 0.8), offset=(5.0, 0.0, -5.0), blur_sigma=1.0, noise_sigma=6.0,
                        jpeg_quality=70)
    imgs = np.stack(frames(1, 24) * 2000)
    flags = np.arange(2000) % 2 == 0                                    # every other row is a render
    out = degrade_batch(imgs, flags, model, 0.3, np.random.default_rng(0))
    changed = np.any(out != imgs, axis=(1, 2, 3))
    assert not changed[~flags].any()                                    # camera frames are never touched
    assert changed[flags].mean() == pytest.approx(0.3, abs=0.04)        # the asked share of the renders
    assert np.array_equal(imgs, np.stack(frames(1, 24) * 2000))         # the input is not changed in place
    # the strength is drawn per image: the mean absolute change spreads from ~0 to the full model's (without the
    # codec, whose chroma subsampling changes a small image at any quality)
    model = replace(model, jpeg_quality=None)
    out = degrade_batch(imgs, flags, model, 1.0, np.random.default_rng(0))
    full = np.abs(model.apply(imgs[0], np.random.default_rng(1)).astype(int) - imgs[0]).mean()
    deltas = np.abs(out[flags].astype(int) - imgs[flags]).mean(axis=(1, 2, 3))
    assert deltas.min() < 0.25 * full and deltas.max() > 0.75 * full


def test_strength_and_scale_of_a_model():
    m = Degradation(gain=(1.2, 1.0, 0.8), offset=(4.0, 0.0, -2.0), blur_sigma=1.0, noise_sigma=6.0, jpeg_quality=60)
    assert m.at_strength(1.0) == m
    zero = m.at_strength(0.0)
    img = frames(1, 32)[0]
    assert np.array_equal(zero.apply(img, np.random.default_rng(0)), img)   # strength 0: the image itself
    half = m.at_strength(0.5)
    assert half.gain == pytest.approx((1.1, 1.0, 0.9)) and half.jpeg_quality == 80 and half.noise_sigma == 3.0
    assert m.at_scale(0.5).blur_sigma == 0.5 and m.at_scale(0.5).noise_sigma == 3.0


def test_a_bad_degradation_file_names_the_file_and_the_field(tmp_path):
    import json

    from nvsaug.augment.degrade import load_model
    from nvsaug.errors import ConfigError

    p = tmp_path / "degradation.json"
    p.write_text(json.dumps({"model": {"gain": [1, 1, 1], "offset": [0, 0, 0], "noise_sigma": 2.0}, "size": 96}))
    with pytest.raises(ConfigError, match=r"degradation.json.*'blur_sigma'"):
        load_model(p)
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="degradation.json"):
        load_model(p)
    good = Degradation(blur_sigma=0.5, noise_sigma=2.0)
    p.write_text(json.dumps({"model": good.to_dict(), "size": 96, "fitted_width": 160}))
    assert load_model(p) == (good, 160)
