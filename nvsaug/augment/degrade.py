"""Make rendered views look like the real camera's: a degradation model fitted to real frames, then applied.

The model, applied in this order to an RGB image ``x`` (0–255) at its own size:

1. colour, per channel ``c``: ``x_c ← g_c·x_c + o_c`` (gain and offset; brightness, contrast and cast);
2. optics: a Gaussian blur of ``blur_sigma`` pixels;
3. sensor: additive Gaussian noise of ``noise_sigma`` (0–255 units, independent per pixel and channel);
4. codec: a JPEG round trip at ``jpeg_quality`` (None: none).

**Fit** (:func:`fit`), with both sets compared at the pose regressor's input size ``size²`` (area resampling):
the colour gains and offsets match each channel's mean and standard deviation; blur and noise are found by a
coarse-then-fine grid search that applies candidate ``(σ_b, σ_n)`` to the generated images and minimises
``ln²(S/S_r) + ln²(N/N_r)`` with sharpness ``S`` (variance of the Laplacian) and noise ``N`` (Immerkær's
estimate, :func:`nvsaug.metrics.noise_sigma`) averaged over the images; the JPEG quality is read from the
real files' luminance quantisation table (IJG scaling; PNG frames: none). If the renders are sharper than the
frames the fit blurs them (anti-aliasing); if they are cleaner it adds noise.

:func:`set_stats` gives the statistics compared (brightness, contrast, chroma, cast, sharpness, noise at the
input size; blockiness at the files' own size) and :func:`ratios` the generated/real ratios reported before and
after (``degradation.json``).

``main`` is the stage ``nvsaug degrade GEN --match REAL --out OUT``: OUT is GEN with every image degraded
(names, poses, extra columns and splits kept), its ``dataset.json`` provenance records the model.

**At training time** (``train-pose --degrade-model OUT/degradation.json``, :func:`load_model`): the rendered
images get the model afresh in every epoch, each with probability ``p`` and at a strength ``s ~ U(0, 1)``
(:meth:`Degradation.at_strength`: gains and offsets ``1 + s(g − 1)``, ``s·o``; ``s·σ_b``, ``s·σ_n``; JPEG quality
``100 − s(100 − q)``), at the input size (:meth:`Degradation.at_scale`: σ_b and σ_n scale with the image width).
"""

from __future__ import annotations

import shutil
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from nvsaug.errors import ConfigError

SEARCH_IMAGES = 24  #: generated images the blur / noise search degrades per candidate
STAT_KEYS = ("brightness", "contrast", "chroma", "sharpness", "noise", "blockiness")
#: IJG's standard luminance quantisation table (quality 50), row-major
_IJG_LUMA = np.array([
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56,
    14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92,
    49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99], np.float64)


@dataclass
class Degradation:
    """A camera's look (module doc): colour gain / offset per channel, blur σ (px), noise σ (0–255), JPEG."""

    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    blur_sigma: float = 0.0
    noise_sigma: float = 0.0
    jpeg_quality: int | None = None

    def apply(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The degraded uint8 copy of an RGB uint8 image."""
        import cv2

        x = np.asarray(rgb, np.float32) * np.asarray(self.gain, np.float32) + np.asarray(self.offset, np.float32)
        if self.blur_sigma > 0:
            x = cv2.GaussianBlur(x, (0, 0), float(self.blur_sigma), borderType=cv2.BORDER_REFLECT)
        if self.noise_sigma > 0:
            x = x + rng.standard_normal(x.shape, dtype=np.float32) * np.float32(self.noise_sigma)
        out = np.clip(x + 0.5, 0, 255).astype(np.uint8)
        if self.jpeg_quality:
            ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(self.jpeg_quality)])
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy() if ok else out
        return out

    def to_dict(self) -> dict:
        return asdict(self)

    def at_strength(self, s: float) -> "Degradation":
        """The model ``s`` of the way from no degradation (s = 0) to this one (s = 1), module doc."""
        q = None if self.jpeg_quality is None or s <= 0 else int(round(100 - s * (100 - self.jpeg_quality)))
        return Degradation(tuple(1.0 + s * (g - 1.0) for g in self.gain), tuple(s * o for o in self.offset),
                           s * self.blur_sigma, s * self.noise_sigma, q)

    def at_scale(self, k: float) -> "Degradation":
        """The model for an image ``k`` times the width it was fitted at: σ_b·k, and σ_n·k (area resampling by
        1/k averages 1/k² pixels, so independent noise falls by 1/k)."""
        return replace(self, blur_sigma=self.blur_sigma * k, noise_sigma=self.noise_sigma * k)

    @staticmethod
    def from_dict(d: dict, where: str = "degradation") -> "Degradation":
        """From :meth:`to_dict`; a missing or malformed field is a :class:`ConfigError` naming it."""
        try:
            gain = tuple(float(v) for v in d["gain"])
            offset = tuple(float(v) for v in d["offset"])
            blur, noise = float(d["blur_sigma"]), float(d["noise_sigma"])
            q = d.get("jpeg_quality")
            q = None if q is None else int(q)
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"{where}: field {e} is missing or not a number; write it with `nvsaug degrade`") \
                from None
        if len(gain) != 3 or len(offset) != 3 or blur < 0 or noise < 0 or (q is not None and not 1 <= q <= 100):
            raise ConfigError(f"{where}: gain / offset need 3 values, blur_sigma and noise_sigma >= 0, jpeg_quality "
                              f"1–100; write it with `nvsaug degrade`")
        return Degradation(gain, offset, blur, noise, q)


def image_seed(name: str, seed: int) -> int:
    """A per-image noise seed that does not depend on the order of the images."""
    return zlib.crc32(name.encode()) ^ (seed * 0x9E3779B1 & 0xFFFFFFFF)


def _small(img: np.ndarray, size: int) -> np.ndarray:
    import cv2

    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)


def _sharp_noise(imgs: list[np.ndarray]) -> tuple[float, float]:
    import cv2

    from nvsaug import metrics as M

    s, n = [], []
    for im in imgs:
        y = 255.0 * M.luma(im).astype(np.float64)
        s.append(float(cv2.Laplacian(y, cv2.CV_64F, ksize=1).var()))
        n.append(M.noise_sigma(y))
    return float(np.mean(s)), float(np.mean(n))


def image_stats(img_small: np.ndarray, img_native: np.ndarray) -> dict[str, float]:
    """The compared statistics of one image (module doc): QA's brightness, contrast, cast and sharpness
    (:func:`nvsaug.metrics.image_stats`), mean chroma ``√(a*² + b*²)`` and noise at the input size; blockiness at
    the file's own size."""
    import cv2

    from nvsaug import metrics as M

    s = M.image_stats(img_small)
    f = M.to_float(img_small)
    lab = cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2LAB)
    return {"brightness": s["brightness"], "contrast": s["contrast"], "cast_a": s["cast_a"], "cast_b": s["cast_b"],
            "chroma": float(np.hypot(lab[..., 1], lab[..., 2]).mean()), "sharpness": s["sharpness"],
            "noise": M.noise_sigma(255.0 * (f @ M.LUMA)), "blockiness": M.blockiness(img_native)}


def set_stats(natives: list[np.ndarray], size: int) -> dict[str, float]:
    """Mean of :func:`image_stats` over a set of images."""
    rows = [image_stats(_small(im, size), im) for im in natives]
    return {k: float(np.nanmean([r[k] for r in rows])) for k in STAT_KEYS}


def ratios(real: dict[str, float], gen: dict[str, float]) -> dict[str, float | None]:
    """Generated / real of each statistic (None where the real one is 0)."""
    return {k: (gen[k] / real[k] if real.get(k) else None) for k in STAT_KEYS}


def jpeg_quality_of(path: Path) -> int | None:
    """The IJG quality (1–100) whose luminance table is nearest the file's; None for a file that is no JPEG."""
    from PIL import Image

    with Image.open(path) as im:
        if im.format != "JPEG" or not getattr(im, "quantization", None):
            return None
        q = np.asarray(im.quantization[0], np.float64)
    # PIL lists the table in zig-zag order; the ratio to the standard table is taken on the sorted values, which
    # does not depend on the order, within IJG's rounding
    scale = 100.0 * float(np.median(np.sort(q) / np.sort(_IJG_LUMA)))
    quality = 5000.0 / scale if scale > 100.0 else (200.0 - scale) / 2.0
    return int(np.clip(round(quality), 1, 100))


def _colour(real_small: np.ndarray, gen_small: np.ndarray) -> tuple[tuple, tuple]:
    r = real_small.reshape(-1, 3).astype(np.float64)
    g = gen_small.reshape(-1, 3).astype(np.float64)
    gain = r.std(0) / np.maximum(g.std(0), 1e-6)
    offset = r.mean(0) - gain * g.mean(0)
    return tuple(float(v) for v in gain), tuple(float(v) for v in offset)


def _search(gen: list[np.ndarray], target: tuple[float, float], base: Degradation, size: int, blurs, noises,
            seed: int) -> tuple[float, float, float]:
    best = (np.inf, 0.0, 0.0)
    for b in blurs:
        for n in noises:
            d = Degradation(base.gain, base.offset, float(b), float(n), base.jpeg_quality)
            rng = np.random.default_rng(seed)
            s, nz = _sharp_noise([_small(d.apply(im, rng), size) for im in gen])
            err = np.log(max(s, 1e-9) / target[0]) ** 2 + np.log(max(nz, 1e-9) / target[1]) ** 2
            if err < best[0]:
                best = (float(err), float(b), float(n))
    return best


def fit(real: list[np.ndarray], gen: list[np.ndarray], size: int, jpeg_quality: int | None = None,
        seed: int = 0, max_blur: float = 3.0, max_noise: float = 12.0) -> Degradation:
    """The :class:`Degradation` that maps the generated images onto the real ones' statistics (module doc)."""
    if not real or not gen:
        raise ConfigError("degrade: both the real and the generated set need at least one image")
    real_s = np.stack([_small(im, size) for im in real])
    gen_s = np.stack([_small(im, size) for im in gen])
    gain, offset = _colour(real_s, gen_s)
    base = Degradation(gain, offset, 0.0, 0.0, jpeg_quality)
    target = _sharp_noise(list(real_s))
    target = (max(target[0], 1e-9), max(target[1], 1e-9))
    gen = [gen[i] for i in np.unique(np.linspace(0, len(gen) - 1, min(len(gen), SEARCH_IMAGES)).round().astype(int))]
    _, b, n = _search(gen, target, base, size, np.arange(0.0, max_blur + 1e-9, 0.25),
                      np.arange(0.0, max_noise + 1e-9, 0.5), seed)
    _, b, n = _search(gen, target, base, size, np.clip(b + np.arange(-0.2, 0.21, 0.05), 0, None),
                      np.clip(n + np.arange(-0.4, 0.41, 0.1), 0, None), seed)
    return Degradation(gain, offset, b, n, jpeg_quality)


def load_model(path: Path | str) -> tuple[Degradation, int]:
    """``(model, fitted width)`` from a ``degradation.json`` that :func:`build` wrote (JSON only; the fitted width is
    the generated set's image width, or ``size`` for a file without it)."""
    import json

    path = Path(path)
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: not a readable degradation.json ({e}); write it with `nvsaug degrade`") from None
    if not isinstance(report, dict) or not isinstance(report.get("model"), dict):
        raise ConfigError(f"{path}: field 'model' is missing; write it with `nvsaug degrade`")
    width = report.get("fitted_width", report.get("size"))
    if not isinstance(width, int) or width < 1:
        raise ConfigError(f"{path}: field 'fitted_width' must be a positive integer")
    return Degradation.from_dict(report["model"], f"{path} field 'model'"), width


def degrade_batch(images: np.ndarray, flags: np.ndarray, model: Degradation, prob: float,
                  rng: np.random.Generator) -> np.ndarray:
    """Training-time degradation (module doc): each image whose flag is set gets, with probability ``prob``, the
    model at a strength drawn from U(0, 1). ``images`` (B, H, W, 3) uint8 is not changed; a copy is returned."""
    out = np.array(images, copy=True)
    for i in np.flatnonzero(flags):
        if rng.random() < prob:
            out[i] = model.at_strength(float(rng.random())).apply(out[i], rng)
    return out


@dataclass
class DegradeConfig:
    size: int = 224                 #: the pose regressor's input size (statistics are compared at size²)
    max_images: int = 60            #: images of each set used for the fit (evenly spaced)
    seed: int = 0
    overwrite: bool = False

    def __post_init__(self):
        if self.size < 8 or self.max_images < 1:
            raise ConfigError(f"degrade: size must be >= 8 and max_images >= 1, got {self.size}, {self.max_images}")


def _sample(ds, k: int) -> list[str]:
    names = list(ds.poses.images)
    pick = np.unique(np.linspace(0, len(names) - 1, min(k, len(names))).round().astype(int))
    return [names[i] for i in pick]


def build(conf: DegradeConfig, gen_dir: Path, real_dir: Path, out: Path, progress: bool = True) -> Path:
    """Fit on ``real_dir`` vs ``gen_dir`` and write the degraded copy of ``gen_dir`` into ``out`` (a new folder)."""
    from tqdm import tqdm

    from nvsaug.dataset import encode_image, read_dataset, read_poses_csv, write_dataset_files
    from nvsaug.files import atomic_write_bytes, atomic_write_json, confined_path

    gen_ds, real_ds = read_dataset(gen_dir), read_dataset(real_dir)
    real_names = _sample(real_ds, conf.max_images)
    real = [real_ds.load_image(n) for n in real_names]
    gen_fit = [gen_ds.load_image(n) for n in _sample(gen_ds, conf.max_images)]
    q = jpeg_quality_of(real_ds.image_path(real_names[0]))
    model = fit(real, gen_fit, conf.size, q, conf.seed)
    out.mkdir(parents=True, exist_ok=True)
    names = list(gen_ds.poses.images)
    after_fit = []
    fit_set = set(_sample(gen_ds, conf.max_images))
    for name in tqdm(names, desc="degrade", unit="img", disable=not progress):
        img = model.apply(gen_ds.load_image(name), np.random.default_rng(image_seed(name, conf.seed)))
        if name in fit_set:
            after_fit.append(img)
        atomic_write_bytes(confined_path(out, f"images/{name}"), encode_image(name, img))
    stats = {"real": set_stats(real, conf.size), "generated": set_stats(gen_fit, conf.size),
             "degraded": set_stats(after_fit, conf.size)}
    report = {"model": model.to_dict(), "size": conf.size, "fitted_width": int(gen_ds.meta.camera.width),
              "real_dataset": str(real_dir),
              "generated_dataset": str(gen_dir), "stats": stats,
              "ratio_before": ratios(stats["real"], stats["generated"]),
              "ratio_after": ratios(stats["real"], stats["degraded"])}
    poses, extra = read_poses_csv(gen_dir / "poses.csv", keep_extra=True)
    meta = gen_ds.meta
    meta.name = out.name
    meta.provenance = {**meta.provenance, "degradation": report}
    if (gen_dir / "splits").is_dir():
        shutil.copytree(gen_dir / "splits", out / "splits", dirs_exist_ok=True)
    write_dataset_files(out, meta, poses, extra)
    atomic_write_json(out / "degradation.json", report)
    return out


def main(conf: DegradeConfig, gen_dir: Path | str, real_dir: Path | str, out: Path | str,
         progress: bool = True) -> Path:
    """The stage: skips a finished run with the same inputs and settings (:mod:`nvsaug.stage`); → ``out``."""
    from nvsaug import stage

    gen_dir, real_dir, out = Path(gen_dir), Path(real_dir), Path(out)
    config = {k: v for k, v in asdict(conf).items() if k != "overwrite"}
    inputs = {"generated": [gen_dir / "dataset.json", gen_dir / "poses.csv", gen_dir / "images"],
              "real": [real_dir / "dataset.json", real_dir / "poses.csv", real_dir / "images"]}
    return stage.run("degrade", out, config, inputs, lambda dst: build(conf, gen_dir, real_dir, dst, progress),
                     overwrite=conf.overwrite)
