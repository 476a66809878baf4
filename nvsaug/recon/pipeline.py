"""Register a mapping run with pycolmap and align it to the dataset (USBL) frame.

Steps (each one skips itself on rerun when its inputs and settings are unchanged, like hloc's):

1. ``prepare``  pick the images (run order, ``max_images`` evenly spaced), check them (size vs intrinsics,
   blank and duplicated frames), write enhanced copies for feature extraction only.
2. ``features`` SIFT into ``work/database.db`` with the dataset's intrinsics (one camera).
3. ``matches``  sequential window + loop-closure pairs from the prior positions, or exhaustive.
4. ``model``    incremental mapping (optionally with position priors) or global SfM (``mapper``: GLOMAP's rotation
   averaging + global positioning + one bundle adjustment, in pycolmap), models in ``work/sparse/<k>``. When the
   largest model is missing, too small or split, the run is mapped from the track instead (``track_seed``,
   :mod:`nvsaug.recon.seeded`: images at their dataset poses, points triangulated, adjusted with the priors).
5. ``align``    robust Sim3 of the largest model's centres to ``poses.csv`` centres; model transformed.
6. ``prior_ba`` bundle adjustment in the world frame with the dataset's poses as 6-DoF priors, weighted by the
   USBL / altimeter / compass sigmas (:mod:`nvsaug.recon.prior_ba`); skipped without orientations.
7. ``export``   final files, each atomically (``report.json`` last, it marks a finished run).

Output ``RECON/``::

    sparse/         COLMAP binary model in the world frame (cameras, images, points3D, rigs, frames)
    dataset/        shared-format dataset (kind "camera", same camera) with the aligned SfM poses of the
                    registered images; images/ are symlinks to the source images (absolute paths), or
                    hard links / copies (``image_link``); sensors.csv is copied when present
    points3D.ply    sparse points in the world frame, binary little-endian: float x, y, z; uchar r, g, b
    alignment.json  x_world = scale·R·x_model + t, inliers, residual RMSE / median / max (target units)
    report.json     images in / used / registered, points, mean track length, mean reprojection error,
                    time per step, settings
    work/           cache: database.db, enhanced images, pairs.txt, unaligned models, state.json

Pixel convention: dataset intrinsics use OpenCV's (pixel centres at integer coordinates, as
:meth:`nvsaug.dataset.Camera.scaled`), COLMAP puts them at +0.5, so ``cx_colmap = cx + 0.5``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from nvsaug.errors import ConfigError, NvsaugError
from nvsaug.dataset import (Camera, Dataset, DatasetError, DatasetMeta, Poses, dataset_files, read_dataset,
                            write_dataset_files)
from nvsaug.files import atomic_write_bytes, atomic_write_json, atomic_write_text, confined_path, file_digest
from nvsaug.geometry import colmap_to_pose, matrix_to_quat, quat_angle_deg
from nvsaug.camcheck import hfov_deg, problems
from nvsaug.recon.align import AlignmentError, align_poses, track_agreement
from nvsaug.recon.checks import check_frames
from nvsaug.recon.enhance import METHODS, enhance
from nvsaug.recon.pairs import loop_pairs, sequential_pairs
from nvsaug.recon.verdict import run_tries

MATCHERS = ("sequential", "exhaustive", "auto")
MAPPERS = ("incremental", "global", "auto")
LINKS = ("symlink", "hardlink", "copy")
SIFT_VARIANTS = ("default", "dsp", "affine", "dsp+affine")
AUTO_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "OPENCV_FISHEYE")
STATE_VERSION = 1


class ReconError(NvsaugError):
    """The run cannot be registered or aligned; the message says why and what to try. ``cause``: one of
    :data:`nvsaug.recon.verdict.CAUSES` (what failed), ``numbers``: the figures behind it."""

    def __init__(self, message: str, cause: str = "other", numbers: dict | None = None):
        super().__init__(message)
        self.cause, self.numbers = cause, numbers or {}


@dataclass
class ReconConfig:
    """Settings of ``nvsaug recon`` (defaults suit a 320–1600 px underwater video run)."""

    matcher: str = "auto"                 # sequential | exhaustive | auto
    exhaustive_max_images: int = 60       # auto: exhaustive up to this many images, else sequential
    max_images: int | None = None         # use at most N images, evenly spaced over the run
    enhance: str = "none"                 # none | clahe | grayworld (feature extraction only)
    clahe_clip: float = 2.0
    clahe_tiles: int = 8
    use_priors: bool = False              # dataset positions as PosePriors + use_prior_position
    prior_std_m: tuple[float, float, float] = (0.15, 0.15, 0.05)  # position sigma x, y (USBL), z (altimeter):
    #                                       pose priors and alignment weights
    orientation_std_deg: float = 1.0      # compass sigma (alignment weight)
    align_orientations: bool = True       # use the dataset orientations in the alignment (see recon.align)
    min_registered: float = 0.5           # fail below this fraction of used images in the largest model
    allow_split: bool = False             # fail when the mapper makes more than one model
    overlap: int = 8                      # sequential window
    quadratic_overlap: bool = True        # also pair i with i + 2·overlap, 4·overlap, …
    loop_closure: bool = True             # add spatial pairs from the prior positions
    loop_neighbors: int = 5
    loop_max_angle_deg: float = 60.0
    loop_max_distance: float | None = None
    # COLMAP's guided matching: after a pair's geometry is verified, its features are matched again under that
    # geometry (epipolar constraint), which finds matches the ratio test rejected
    guided_matching: bool = False
    max_image_size: int = 1600            # SIFT on images downscaled to this longest side
    max_num_features: int = 8192
    sift: str = "default"                 # default | dsp (domain-size pooling) | affine (affine shape) | dsp+affine
    ba_global_ratio: float = 1.25         # global BA when the model grew by this factor (COLMAP: 1.1); with redundant
    #                                       points left out of it: 540 frames map in 323 s instead of 514 s, same model
    # each global BA: at most this many solver iterations and re-runs after retriangulation (COLMAP: 100 and 5). A
    # survey's points are tracked over tens of frames (61 on the 2,000-frame basin run), so the reduced camera system
    # is nearly dense and one global BA at 2,000 frames took ≈ 9.5 min on 2 cores; the later passes change little.
    # Not applied while intrinsics are refined (--refine-intrinsics, --intrinsics auto): with them a fisheye test run
    # split into 5 models, so COLMAP's own passes stay
    ba_global_max_iterations: int = 30
    ba_global_max_refinements: int = 2
    # incremental | global | auto. global: pycolmap's global SfM (GLOMAP), all images at once; no position priors
    # (--use-priors). auto (the default): global from global_min_images on (incremental's cost grows faster than
    # linear with the run: each global BA over a survey's long tracks is nearly dense; 1,992 frames mapped in 38 min
    # incrementally), incremental below it and whenever position priors are asked for
    mapper: str = "auto"
    global_min_images: int = 1000
    # GLOMAP's retriangulation and refinement after its BA: its own bundle adjuster with a direct solver ran for
    # over 15 minutes at 1,992 frames (one thread, loaded) where the rest of global SfM took 4.4
    global_retriangulation: bool = False
    # GLOMAP drops every track seen in more frames than this (its default: 100). A survey at 5 Hz follows a seabed
    # point over tens of frames (61 on average on the 2,000-frame basin run), so at 100 its best tracks went: the
    # 1,992-frame model kept 24 observations per image (median; incremental 398) and 43 frames were > 5 cm off
    global_max_track_views: int = 1000
    refine_intrinsics: bool = False       # refine focal/distortion in BA (else the dataset's are fixed)
    intrinsics: str = "dataset"           # dataset | auto: COLMAP's focal prior 1.2·max(w, h) (OPENCV_FISHEYE:
    #                                       fisheye_focal_prior, a 120° diagonal field of view) + camera_model,
    #                                       refined in BA; the estimate goes to the recon's dataset.json
    camera_model: str = "RADIAL"          # auto: RADIAL (f, k1, k2) | SIMPLE_RADIAL (f, k) | OPENCV (fx, fy, k1, k2,
    #                                       p1, p2) | OPENCV_FISHEYE (k1..k4). RADIAL: on a barrel lens (k1 −0.30, k2 0.09) SIMPLE_RADIAL's one
    #                                       term trades against f (+19 %) and costs 2.5° of orientation; RADIAL +1 %, 0.17°
    max_reproj_error_px: float = 2.0      # fail above this mean reprojection error (wrong intrinsics)
    intrinsics_tolerance: float | None = 0.15  # fail when BA with free focal moves fx by more (None: off; inf: run, never fail)
    # … and fits the images at least this much better (1 − e_free / e_fixed). A free fx that moves for less is not
    # determined by the run: the model is kept with a warning. Measured: a true fx on weak turbid models moved
    # +15 … +39 % for 0.6–3.2 % (sea-forward, sea-forward-deep-arm), a 1.5× fx on the clear basin for 9–17 %
    intrinsics_min_gain: float = 0.05
    align_max_error: float | None = None  # RANSAC inlier threshold, target units; None = from the data
    min_align_inlier_fraction: float = 0.5
    min_images: int = 5
    drop_bad_frames: bool = False         # drop blank/duplicated frames instead of failing
    blank_max_std: float = 2.0
    duplicate_max_mad: float = 0.5
    image_link: str = "symlink"           # symlink | hardlink | copy (output dataset images)
    num_threads: int = -1
    seed: int = 0
    # many tries, one verdict (nvsaug.recon.verdict): a model that fails a check is mapped again with mapper seed
    # seed + 1, seed + 2, … up to max_tries, and after the first try only while try_budget_s has not passed. On the
    # turbid forward-looking run of benchmarks/recon.py (sea-forward, 10 mapper seeds) 1 / 3 / 4 tries pass 4 / 9 /
    # 10 of 10; a run that maps at once costs nothing more
    max_tries: int = 4
    try_budget_s: float | None = None
    # reject a model when a tenth of its aligned camera centres lie more than this many sigmas from the track (the
    # 90th percentile over the images, recon.align.track_agreement); None: reported, never a failure
    max_track_z: float | None = None
    # bundle adjustment with the dataset's poses as priors after the alignment (nvsaug.recon.prior_ba). On the turbid
    # forward-looking run (benchmarks/recon.py sea-forward) it took the kept models from 9–15 cm median / 40–50 cm
    # worst camera error to 4 / 8 cm; sigmas: prior_std_m (or sensors.csv) and orientation_std_deg
    prior_ba: bool = True
    prior_ba_stages: tuple[float, ...] = (0.25, 1.0)   # the priors' sigmas × these, one solve each
    prior_ba_loss_px: float = 1.0                      # Cauchy scale of the reprojection residuals
    # when the mapper's largest model is too small or split, map the run from the track instead: every image at its
    # dataset pose, points triangulated from the verified matches, adjusted with the priors (nvsaug.recon.seeded).
    # Needs orientations and the dataset's intrinsics. On the turbid forward-looking run 3 of 10 first tries grew a
    # 2-frame model; seeded from the same matches they had 4.5 / 7.6 cm median / worst camera error
    track_seed: bool = True
    track_seed_rounds: int = 3
    verbose: bool = False

    def validate(self) -> None:
        if self.matcher not in MATCHERS:
            raise ConfigError(f"matcher must be one of {MATCHERS}, got {self.matcher!r}")
        if self.enhance not in METHODS:
            raise ConfigError(f"enhance must be one of {METHODS}, got {self.enhance!r}")
        if self.sift not in SIFT_VARIANTS:
            raise ConfigError(f"--sift must be one of {SIFT_VARIANTS}, got {self.sift!r}")
        if self.image_link not in LINKS:
            raise ConfigError(f"image_link must be one of {LINKS}, got {self.image_link!r}")
        if not 0.0 <= self.min_registered <= 1.0:
            raise ConfigError(f"min_registered must be in [0, 1], got {self.min_registered}")
        if self.max_images is not None and self.max_images < 2:
            raise ConfigError(f"max_images must be at least 2, got {self.max_images}")
        if self.intrinsics not in ("dataset", "auto"):
            raise ConfigError(f"--intrinsics must be dataset or auto, got {self.intrinsics!r}")
        if self.mapper not in MAPPERS:
            raise ConfigError(f"--mapper must be one of {MAPPERS}, got {self.mapper!r}")
        if self.mapper == "global" and self.use_priors:
            raise ConfigError("--use-priors needs the incremental mapper (global SfM takes no position priors): "
                              "drop --use-priors or use --mapper incremental")
        if self.camera_model not in AUTO_MODELS:
            raise ConfigError(f"--camera-model must be one of {AUTO_MODELS}, got {self.camera_model!r}")
        if self.ba_global_max_iterations < 1 or self.ba_global_max_refinements < 1:
            raise ConfigError(f"ba_global_max_iterations and ba_global_max_refinements must be at least 1, got "
                              f"{self.ba_global_max_iterations} and {self.ba_global_max_refinements}")
        if self.global_max_track_views < 3:
            raise ConfigError(f"global_max_track_views must be at least 3 (a track needs 3 views), "
                              f"got {self.global_max_track_views}")
        if not 0 <= self.intrinsics_min_gain < 1:
            raise ConfigError(f"--intrinsics-min-gain must be in [0, 1), got {self.intrinsics_min_gain}")
        if self.intrinsics_tolerance is not None and not self.intrinsics_tolerance > 0:
            raise ConfigError(f"--intrinsics-tolerance must be above 0 (inf: never fail on the focal check), "
                              f"got {self.intrinsics_tolerance}")
        if self.max_tries < 1 or (self.try_budget_s is not None and self.try_budget_s < 0):
            raise ConfigError(f"--max-tries must be at least 1 and --try-budget at least 0 s, got {self.max_tries}, "
                              f"{self.try_budget_s}")
        if self.max_track_z is not None and not self.max_track_z > 0:
            raise ConfigError(f"--max-track-z must be above 0, got {self.max_track_z}")
        if not self.prior_ba_stages or min(self.prior_ba_stages) <= 0 or not self.prior_ba_loss_px > 0:
            raise ConfigError(f"prior_ba_stages must be positive sigma scales and prior_ba_loss_px above 0, got "
                              f"{self.prior_ba_stages}, {self.prior_ba_loss_px}")
        if self.track_seed_rounds < 1:
            raise ConfigError(f"track_seed_rounds must be at least 1, got {self.track_seed_rounds}")
        if not self.ba_global_ratio > 1.0:
            raise ConfigError(f"ba_global_ratio must be above 1 (the model's growth between global BAs), "
                              f"got {self.ba_global_ratio}")


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------


def _digest(obj) -> str:
    from nvsaug.stage import digest

    return digest(obj)[:16]


def _images_digest(ds: Dataset, names: list[str]) -> str:
    """Names, sizes and modification times of the images (their content for caching purposes)."""
    parts = []
    for n in names:
        st = ds.image_path(n).stat()
        parts.append((n, st.st_size, st.st_mtime_ns))
    return _digest(parts)


def _poses_digest(ds: Dataset) -> str:
    """``poses.csv`` and ``dataset.json`` content (positions, orientations, camera)."""
    return _digest([hashlib.sha1((ds.root / f).read_bytes()).hexdigest() for f in ("dataset.json", "poses.csv")])


class _State:
    """``work/state.json``: the fingerprint each finished step was made with."""

    def __init__(self, path: Path):
        self.path = path
        self.d = {}
        if path.is_file():
            try:
                self.d = json.loads(path.read_text())
            except json.JSONDecodeError:
                self.d = {}
        if self.d.get("version") != STATE_VERSION:
            self.d = {"version": STATE_VERSION}

    def done(self, step: str, fp: str) -> bool:
        return self.d.get(step, {}).get("fp") == fp

    def get(self, step: str) -> dict:
        return self.d.get(step, {})

    def set(self, step: str, fp: str, **info) -> None:
        self.d[step] = {"fp": fp, **info}
        atomic_write_json(self.path, self.d)

    def invalidate_from(self, step: str, order=("prepare", "features", "matches", "model")) -> None:
        for s in order[order.index(step):]:
            self.d.pop(s, None)
        atomic_write_json(self.path, self.d)


#: diagonal field of view (degrees) of the equidistant focal prior of ``--intrinsics auto --camera-model OPENCV_FISHEYE``
FISHEYE_PRIOR_DIAG_FOV_DEG = 120.0


def fisheye_focal_prior(width: int, height: int) -> float:
    """``f = ½·√(w² + h²) / (½·FOV_diag)`` (equidistant ``r = f·θ``, FOV_diag = 120°).

    Without a prior focal length COLMAP verifies matches with a fundamental matrix in pixels, which a fisheye breaks
    (benchmarks/recon.py basin-fisheye-auto, 320×240, true f = 228.5 px: 0 of 1282 pairs verified). With a prior it
    verifies with an essential matrix in the lens's normalised coordinates (945 of 945 pairs, for any prior from 80 to
    480 px), and the mapper refines f, k1..k4: from 191 px (this prior) or 200 px it registered 100 of 100 frames at
    f = 228.8 px; from COLMAP's pinhole default 1.2·max(w, h) = 384 px it diverged (2 frames).
    """
    import math

    return 0.5 * math.hypot(width, height) / math.radians(0.5 * FISHEYE_PRIOR_DIAG_FOV_DEG)


def _colmap_camera(cam: Camera, auto_model: str | None = None) -> tuple[str, str]:
    """COLMAP model name and parameter string (principal point shifted by +0.5 px).

    ``auto_model``: that model with no parameters, so COLMAP sets its prior from the image size, except
    ``OPENCV_FISHEYE``, which starts from :func:`fisheye_focal_prior` at the image centre with k = 0.
    """
    if auto_model == "OPENCV_FISHEYE":
        f = fisheye_focal_prior(cam.width, cam.height)
        return auto_model, ",".join(repr(float(v)) for v in (f, f, cam.width / 2, cam.height / 2, 0, 0, 0, 0))
    if auto_model is not None:
        return auto_model, ""
    base = [cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5]
    dist = list(cam.distortion) + [0.0] * (4 - len(cam.distortion))
    if cam.is_fisheye:
        return "OPENCV_FISHEYE", ",".join(repr(float(v)) for v in base + dist[:4])
    if any(abs(v) > 0 for v in dist):
        return "OPENCV", ",".join(repr(float(v)) for v in base + dist[:4])
    return "PINHOLE", ",".join(repr(float(v)) for v in base)


def _camera_from_colmap(cam, like: Camera) -> Camera:
    """dataset.json camera of a COLMAP camera; radial models become OPENCV ``[k1, k2, 0, 0]`` (the same map)."""
    p = np.asarray(cam.params, dtype=np.float64)
    name = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
    w, h = int(getattr(cam, "width", like.width)), int(getattr(cam, "height", like.height))
    if name in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        k = (p[3:5].tolist() + [0.0, 0.0])[:2]
        return Camera(w, h, p[0], p[0], p[1] - 0.5, p[2] - 0.5, k + [0.0, 0.0], "OPENCV" if any(k) else "PINHOLE")
    if name == "PINHOLE":
        return Camera(like.width, like.height, p[0], p[1], p[2] - 0.5, p[3] - 0.5, [0.0] * 4, like.model)
    if name in ("OPENCV", "OPENCV_FISHEYE"):
        return Camera(w, h, p[0], p[1], p[2] - 0.5, p[3] - 0.5, p[4:8].tolist(), name)
    raise ReconError(f"unexpected COLMAP camera model {name}")


def _say(conf: ReconConfig, msg: str) -> None:
    from rich.console import Console

    Console(stderr=True).print(msg, highlight=False)


_LOG_PATH: list[Path | None] = [None]


@contextlib.contextmanager
def _colmap_log():
    """Send COLMAP's glog output (C++ stderr) to ``work/colmap.log`` unless verbose.

    pycolmap 4.2.1's ``logging.minloglevel`` does not silence it, so file descriptor 2 is redirected.
    """
    path = _LOG_PATH[0]
    if path is None:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with open(path, "ab") as f:
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def select_images(ds: Dataset, max_images: int | None) -> list[str]:
    """Image names in run order (by ``t_ns``); ``max_images`` of them evenly spaced over the run."""
    order = np.argsort(ds.poses.t_ns, kind="stable")
    names = [ds.poses.images[i] for i in order]
    if max_images is not None and len(names) > max_images:
        idx = np.unique(np.round(np.linspace(0, len(names) - 1, max_images)).astype(int))
        names = [names[i] for i in idx]
    return names


# --------------------------------------------------------------------------------------------
# Steps
# --------------------------------------------------------------------------------------------


def _step_prepare(conf: ReconConfig, ds: Dataset, names: list[str], state: _State) -> tuple[list[str], dict]:
    cam = ds.meta.camera
    fp = _digest(["prepare", _images_digest(ds, names), names, cam.width, cam.height, conf.blank_max_std,
                  conf.duplicate_max_mad, conf.drop_bad_frames, conf.min_images])
    if state.done("prepare", fp):
        info = state.get("prepare")
        return info["names"], {"skipped": True, **{k: v for k, v in info.items() if k not in ("fp", "names")}}
    state.invalidate_from("prepare")
    if len(names) < conf.min_images:
        raise ReconError(f"{ds.root / 'poses.csv'}: only {len(names)} image(s); SfM needs at least "
                         f"{conf.min_images} overlapping frames (lower --max-images' cut or record a longer run)")
    from rich.progress import Progress

    with Progress(transient=True) as prog:
        task = prog.add_task("checking frames", total=len(names))
        chk = check_frames(ds, names, conf.blank_max_std, conf.duplicate_max_mad,
                           progress=lambda: prog.advance(task))
    bad = chk.bad_names()
    if bad and not conf.drop_bad_frames:
        raise ReconError(f"{ds.root}: {chk.describe()}. Remove these rows from poses.csv, or rerun with "
                         "--drop-bad-frames to leave them out of the reconstruction")
    kept = [n for n in names if n not in bad]
    if len(kept) < conf.min_images:
        raise ReconError(f"{ds.root}: only {len(kept)} usable image(s) after leaving out "
                         f"{chk.describe()}; SfM needs at least {conf.min_images}")
    info = {"blank": chk.blank, "duplicates": chk.duplicates, "dropped": sorted(bad)}
    state.set("prepare", fp, names=kept, **info)
    return kept, info


def _feature_image_dir(conf: ReconConfig, ds: Dataset, work: Path) -> Path:
    return ds.image_dir if conf.enhance == "none" else work / "images"


def _step_features(conf: ReconConfig, ds: Dataset, names: list[str], work: Path, state: _State,
                   camera: Camera) -> tuple[str, dict]:
    import pycolmap

    model, params = _colmap_camera(camera, conf.camera_model if conf.intrinsics == "auto" else None)
    from nvsaug.mask import dataset_mask_path, read_dataset_mask

    mask = dataset_mask_path(ds.root)  # static-overlay mask (nvsaug.mask): no features where it is 0
    fp = _digest(["features", state.get("prepare").get("fp"), names, conf.enhance, conf.clahe_clip,
                  conf.clahe_tiles, conf.max_image_size, conf.max_num_features, model, params,
                  file_digest(mask) if mask else None] + ([conf.sift] if conf.sift != "default" else []))
    db = work / "database.db"
    if state.done("features", fp) and db.is_file():
        return fp, {"skipped": True}
    state.invalidate_from("features")
    for p in (db, work / "database.db-wal", work / "database.db-shm"):
        p.unlink(missing_ok=True)
    img_dir = _feature_image_dir(conf, ds, work)
    if conf.enhance != "none":
        from rich.progress import track

        from nvsaug.dataset import write_image

        shutil.rmtree(img_dir, ignore_errors=True)
        for n in track(names, description=f"enhance ({conf.enhance})", transient=True):
            write_image(img_dir / n, enhance(ds.load_image(n), conf.enhance, conf.clahe_clip, conf.clahe_tiles))
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = model
    reader.camera_params = params
    if mask is not None:
        read_dataset_mask(ds.root, camera.width, camera.height)  # checks its size (MaskError naming the file)
        reader.camera_mask_path = str(mask.resolve())
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = conf.num_threads
    ext.max_image_size = conf.max_image_size
    ext.sift.max_num_features = conf.max_num_features
    ext.sift.domain_size_pooling = "dsp" in conf.sift
    ext.sift.estimate_affine_shape = "affine" in conf.sift
    ext.use_gpu = False
    with _colmap_log():
        pycolmap.extract_features(db, img_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
    with pycolmap.Database.open(db) as d:
        n_img = d.num_images()
        kps = [d.num_keypoints_for_image(im.image_id) for im in d.read_all_images()]
    if n_img != len(names):
        raise ReconError(f"feature extraction read {n_img} of {len(names)} images from {img_dir}; "
                         "check that the images decode (run with --verbose for COLMAP's log)")
    info = {"num_keypoints_mean": float(np.mean(kps)) if kps else 0.0, "num_keypoints_min": int(min(kps, default=0)),
            "mask": mask.name if mask else None}
    state.set("features", fp, **info)
    return fp, info


def _resolve_matcher(conf: ReconConfig, n: int) -> str:
    if conf.matcher != "auto":
        return conf.matcher
    return "exhaustive" if n <= conf.exhaustive_max_images else "sequential"


def resolve_mapper(conf: ReconConfig, n: int) -> str:
    """The mapper that ``conf`` runs on ``n`` images (``auto``: global from ``global_min_images`` on, unless
    position priors are asked for, which only the incremental mapper uses)."""
    if conf.mapper != "auto":
        return conf.mapper
    return "global" if n >= conf.global_min_images and not conf.use_priors else "incremental"


def _pipeline_options(cls, conf: ReconConfig, min_model: int):
    """``cls()`` (pycolmap's Incremental/GlobalPipelineOptions) with the settings both mappers share."""
    opts = cls()
    opts.num_threads = conf.num_threads
    opts.random_seed = conf.seed
    opts.min_model_size = min_model
    opts.multiple_models = True
    return opts


def _global_options(conf: ReconConfig, min_model: int, refine: bool):
    import pycolmap

    opts = _pipeline_options(pycolmap.GlobalPipelineOptions, conf, min_model)
    opts.mapper.skip_retriangulation = not conf.global_retriangulation
    opts.mapper.track_max_num_views_per_track = conf.global_max_track_views
    ba = opts.mapper.bundle_adjustment
    ba.refine_focal_length = refine
    ba.refine_extra_params = refine
    ba.refine_principal_point = False
    # Ceres' solver by problem size (COLMAP's choice: iterative Schur above 1,000 images). A survey's long tracks
    # make the reduced camera system nearly dense: GLOMAP's fixed SPARSE_SCHUR took 9.5 min per BA pass at 1,992
    # frames, the iterative solver 39.5 s for all three
    ba.ceres.auto_select_solver_type = True
    return opts


def _step_matches(conf: ReconConfig, ds: Dataset, names: list[str], work: Path, state: _State,
                  feat_fp: str) -> tuple[str, dict]:
    import pycolmap

    matcher = _resolve_matcher(conf, len(names))
    use_loops = matcher == "sequential" and conf.loop_closure
    fp = _digest(["matches", feat_fp, matcher, conf.overlap, conf.quadratic_overlap, use_loops,
                  [_poses_digest(ds), conf.loop_neighbors, conf.loop_max_angle_deg, conf.loop_max_distance]
                  if use_loops else None, *(["guided"] if conf.guided_matching else [])])
    db = work / "database.db"
    if state.done("matches", fp):
        return fp, {"skipped": True, **{k: v for k, v in state.get("matches").items() if k != "fp"}}
    state.invalidate_from("matches")
    with pycolmap.Database.open(db) as d:
        d.clear_matches()
        d.clear_two_view_geometries()
    mopt = pycolmap.FeatureMatchingOptions()
    mopt.num_threads = conf.num_threads
    mopt.use_gpu = False
    mopt.guided_matching = conf.guided_matching
    ver = pycolmap.TwoViewGeometryOptions()
    ver.ransac.random_seed = conf.seed
    if matcher == "exhaustive":
        n_pairs = len(names) * (len(names) - 1) // 2
        with _colmap_log():
            pycolmap.match_exhaustive(db, matching_options=mopt, verification_options=ver,
                                      device=pycolmap.Device.cpu)
        n_loop = 0
    else:
        idx = ds.poses.index()
        rows = np.array([idx[n] for n in names])
        pairs = sequential_pairs(len(names), conf.overlap, conf.quadratic_overlap)
        loops = set()
        if conf.loop_closure:
            loops = loop_pairs(ds.poses.positions[rows], ds.poses.quats[rows], conf.loop_neighbors,
                               conf.overlap, conf.loop_max_angle_deg, conf.loop_max_distance) - pairs
        allp = sorted(pairs | loops)
        n_pairs, n_loop = len(allp), len(loops)
        atomic_write_text(work / "pairs.txt", "".join(f"{names[i]} {names[j]}\n" for i, j in allp))
        popt = pycolmap.ImportedPairingOptions()
        popt.match_list_path = str(work / "pairs.txt")
        with _colmap_log():
            pycolmap.match_image_pairs(db, matching_options=mopt, pairing_options=popt, verification_options=ver,
                                       device=pycolmap.Device.cpu)
    with pycolmap.Database.open(db) as d:  # num_verified_image_pairs() also counts failed pairs
        _, geoms = d.read_two_view_geometries()
        n_ver = sum(1 for g in geoms if len(g.inlier_matches) >= ver.min_num_inliers)
    info = {"matcher": matcher, "num_pairs": n_pairs, "num_loop_pairs": n_loop, "num_verified_pairs": n_ver}
    state.set("matches", fp, **info)
    return fp, info


def _step_model(conf: ReconConfig, ds: Dataset, names: list[str], work: Path, state: _State,
                match_fp: str, img_dir: Path) -> tuple[list, dict]:
    import pycolmap

    min_model = max(3, min(10, len(names) // 5))
    mapper = resolve_mapper(conf, len(names))
    # (the incremental mapper's fingerprint is the one from before the option: its finished models stay valid)
    glob = ["global", conf.global_retriangulation, conf.global_max_track_views] if mapper == "global" else []
    fp = _digest(["model", match_fp, *glob, conf.use_priors, [_poses_digest(ds), list(conf.prior_std_m),
                                                      file_digest(ds.sensors_path()) if ds.sensors_path().is_file()
                                                      else None]
                  if conf.use_priors else None, conf.refine_intrinsics, conf.intrinsics, conf.seed, min_model,
                  conf.ba_global_ratio, conf.ba_global_max_iterations, conf.ba_global_max_refinements])
    sparse = work / "sparse"
    if state.done("model", fp) and all((sparse / k / "images.bin").is_file() for k in state.get("model")["dirs"]):
        models = [pycolmap.Reconstruction(str(sparse / k)) for k in state.get("model")["dirs"]]
        return models, {"skipped": True}
    state.invalidate_from("model")
    db = work / "database.db"
    write_position_priors(db, ds, conf.prior_std_m if conf.use_priors else None)
    refine = conf.refine_intrinsics or conf.intrinsics == "auto"
    shutil.rmtree(sparse, ignore_errors=True)
    sparse.mkdir(parents=True)
    pycolmap.set_random_seed(conf.seed)
    run_mapper, options = ((pycolmap.global_mapping, _global_options) if mapper == "global"
                           else (pycolmap.incremental_mapping, _incremental_options))
    with _colmap_log():
        recs = run_mapper(db, img_dir, sparse, options=options(conf, min_model, refine))
    models = sorted(recs.values(), key=lambda r: -r.num_reg_images())
    dirs = []
    shutil.rmtree(sparse, ignore_errors=True)  # rewrite in size order: sparse/0 is the largest
    for k, r in enumerate(models):
        (sparse / str(k)).mkdir(parents=True)
        r.write(str(sparse / str(k)))
        dirs.append(str(k))
    info = {"mapper": mapper, "num_models": len(models), "model_sizes": [int(r.num_reg_images()) for r in models]}
    state.set("model", fp, dirs=dirs, **info)
    return models, info


def _incremental_options(conf: ReconConfig, min_model: int, refine: bool):
    import pycolmap

    opts = _pipeline_options(pycolmap.IncrementalPipelineOptions, conf, min_model)
    opts.ba_global_frames_ratio = opts.ba_global_points_ratio = conf.ba_global_ratio
    opts.mapper.ba_global_ignore_redundant_points3D = True
    if not refine:     # a camera model being estimated needs COLMAP's full passes (a fisheye test run split 5 ways)
        opts.ba_global_max_num_iterations = conf.ba_global_max_iterations
        opts.ba_global_max_refinements = conf.ba_global_max_refinements
    opts.ba_refine_focal_length = refine
    opts.ba_refine_extra_params = refine
    opts.ba_refine_principal_point = False
    opts.mapper.abs_pose_refine_focal_length = refine
    opts.mapper.abs_pose_refine_extra_params = refine
    if conf.use_priors:
        opts.use_prior_position = True
        opts.use_robust_loss_on_prior_position = True
    return opts


# --------------------------------------------------------------------------------------------
# Checks of the model, alignment and export
# --------------------------------------------------------------------------------------------


_ADVICE_SFM = "try --enhance clahe (turbid water), --matcher exhaustive, a larger --overlap, --use-priors"
_ADVICE = (_ADVICE_SFM + ", or check the intrinsics in dataset.json (fx, fy, cx, cy, distortion; --intrinsics auto "
           "estimates them with radial distortion)")


def _check_mapped(models: list, names: list[str], ds: Dataset, diag: str = "") -> None:
    """Fail with advice when the mapper made no model at all."""
    if not models:
        raise ReconError(
            f"{ds.root}: the mapper found no initial image pair among {len(names)} images (too few verified matches "
            f"or too little parallax{diag}). Causes: low texture or turbidity, too little overlap, wrong "
            "intrinsics; " + _ADVICE, "few_matches", {"registered": 0})


def _check_coverage(conf: ReconConfig, models: list, names: list[str], ds: Dataset) -> None:
    """Fail with advice on a split run or too few registered images. Runs before the intrinsics check: a free
    focal length on a 2-image model moved +18 % and blamed the calibration for a run of 87 frames that did not map."""
    n = len(names)
    main_names = {models[0].images[i].name for i in models[0].reg_image_ids()}
    others = [{r.images[i].name for i in r.reg_image_ids()} - main_names for r in models[1:]]
    others = [o for o in others if len(o) >= max(3, int(np.ceil(0.05 * n)))]
    if others and not conf.allow_split:
        def span(s):
            s = sorted(s)
            return f"{len(s)} images ({s[0]} … {s[-1]})"
        raise ReconError(
            f"{ds.root}: the reconstruction split into {1 + len(others)} models: "
            + "; ".join(span(s) for s in [main_names, *others][:5])
            + ". The run has a gap without overlap (turn, turbidity, blank frames) between them; " + _ADVICE
            + ", or pass --allow-split to keep only the largest model", "split",
            {"model_sizes": [len(main_names), *[len(o) for o in others]]})
    frac = len(main_names) / n
    if frac < conf.min_registered:
        raise ReconError(
            f"{ds.root}: only {len(main_names)}/{n} images ({100 * frac:.0f} %) registered in the largest model, "
            f"below --min-registered {conf.min_registered:g}; " + _ADVICE, "few_matches",
            {"registered": len(main_names), "registered_fraction": frac})


def _check_reprojection(conf: ReconConfig, rec, ds: Dataset) -> None:
    """Fail on a mean reprojection error above ``max_reproj_error_px`` (after the intrinsics check, whose message
    is more specific)."""
    err = rec.compute_mean_reprojection_error()
    if err > conf.max_reproj_error_px:
        raise ReconError(
            f"{ds.root}: mean reprojection error {err:.2f} px is above {conf.max_reproj_error_px:g} px, which "
            "usually means wrong intrinsics (fx, fy, cx, cy or distortion in dataset.json do not match the "
            "images); fix them, or rerun with --refine-intrinsics", "reprojection", {"reproj_px": float(err)})


def focal_check(rec) -> dict:
    """Refine focal length and distortion of a copy of ``rec`` by bundle adjustment.

    Returns ``{"fx_given", "fx_refined", "ratio", "reproj_px_fixed", "reproj_px_refined", "reproj_gain"}`` with
    ``reproj_gain = 1 − e_refined / e_fixed`` (mean reprojection errors); a ratio far from 1 means the dataset's
    intrinsics do not fit the images (a wrong fx gives a model that still registers but is distorted in depth), or
    a weak model that hardly constrains the focal length (a small gain; :func:`_check_intrinsics`).
    """
    import pycolmap

    cp = pycolmap.Reconstruction(rec)
    cam_id = next(iter(cp.cameras))
    f0 = float(cp.cameras[cam_id].params[0])
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = True
    opts.refine_extra_params = True
    opts.refine_principal_point = False
    opts.print_summary = False
    # the model has converged already; only f and the distortion move: 1e-6 relative cost change stops it in a few
    # iterations (540 frames: 21 s instead of 124 s for the same f to 1e-4)
    opts.ceres.solver_options.function_tolerance = 1e-6
    opts.ceres.solver_options.max_num_iterations = 25
    with _colmap_log():
        pycolmap.bundle_adjustment(cp, opts)
    f1 = float(cp.cameras[cam_id].params[0])
    e0, e1 = float(rec.compute_mean_reprojection_error()), float(cp.compute_mean_reprojection_error())
    return {"fx_given": f0, "fx_refined": f1, "ratio": f1 / f0, "reproj_px_fixed": e0, "reproj_px_refined": e1,
            "reproj_gain": 1.0 - e1 / e0 if e0 > 0 else 0.0}


def _check_intrinsics(conf: ReconConfig, rec, ds: Dataset) -> dict | None:
    """:func:`focal_check` against ``intrinsics_tolerance``; the error names both causes with reference gains: a wrong fx makes the free one fit clearly
    better (fx ×1.5 on basin runs: −9 % at 16 frames, −17 % at 87); a weak model lets a true fx drift for little
    (the forward-looking sea run, `synth --pitch 8 --turbidity sea`, 97 observations per image: 9 models from 15 mapper
    runs moved it +4 % to +54 % for −0.7 % to −6.1 %; the four that moved it most had 64–104 cm camera error at most,
    the other five 20–66 cm)."""
    if conf.refine_intrinsics or conf.intrinsics == "auto" or conf.intrinsics_tolerance is None:
        return None
    fc = focal_check(rec)
    moved = abs(fc["ratio"] - 1.0) > conf.intrinsics_tolerance
    fc["undetermined"] = moved and fc["reproj_gain"] < conf.intrinsics_min_gain   # kept, with a warning
    if moved and not fc["undetermined"]:
        raise ReconError(
            f"{ds.root / 'dataset.json'}: camera.fx = {fc['fx_given']:.1f} px does not fit the images: bundle "
            f"adjustment with a free focal length moves it to {fc['fx_refined']:.1f} px "
            f"({100 * (fc['ratio'] - 1):+.0f} %, tolerance {100 * conf.intrinsics_tolerance:.0f} %) and the mean "
            f"reprojection error from {fc['reproj_px_fixed']:.2f} to {fc['reproj_px_refined']:.2f} px "
            f"({-100 * fc['reproj_gain']:+.0f} %). Either the intrinsics are wrong (fx, fy, cx, cy, or intrinsics "
            "of another resolution; a wrong fx fits clearly better when freed, 1.5x too long: -9 % to -17 %): fix "
            "them in dataset.json, or rerun with --refine-intrinsics or --intrinsics auto. Or the model is weak "
            f"({rec.compute_mean_observations_per_reg_image():.0f} observations per image: features on haze, marine "
            "snow or fish, or too little parallax) and lets a true fx drift for a small gain (-1 % to -6 % on a "
            "forward-looking run in turbid water): " + _ADVICE_SFM + "; if dataset.json holds a real calibration "
            "of this camera, keep it with --intrinsics-tolerance inf", "focal",
            {k: fc[k] for k in ("ratio", "reproj_gain")} | {"obs_per_image": float(
                rec.compute_mean_observations_per_reg_image())})
    return fc


def _check_camera(conf: ReconConfig, ds: Dataset, names: list[str]) -> None:
    """Plausibility of dataset.json's camera (:mod:`nvsaug.camcheck`), before SfM; the frame size is checked
    against it by :func:`nvsaug.recon.checks.check_frames`."""
    if conf.intrinsics == "auto" or not names:
        return
    bad = problems(ds.meta.camera)
    if bad:
        raise ReconError(f"{ds.root / 'dataset.json'}: implausible camera intrinsics: {'; '.join(bad)}. Fix 'camera' "
                         "(or re-ingest with --intrinsics FILE calibrated for these frames), or rerun with "
                         "--intrinsics auto to estimate them")


def write_position_priors(db: Path, ds: Dataset, default_std: tuple[float, float, float] | None) -> None:
    """Replace the database's pose priors: each image's dataset position with covariance ``diag(σ²)``, σ from
    :func:`position_sigmas` (the USBL messages' per-image covariance where ingest kept it, else ``default_std``);
    ``None``: no priors."""
    import pycolmap

    idx = ds.poses.index()
    with pycolmap.Database.open(db) as d:
        d.clear_pose_priors()
        if default_std is None:
            return
        ims = list(d.read_all_images())
        sig, _ = position_sigmas(ds, [im.name for im in ims], default_std)
        sig = np.broadcast_to(np.asarray(sig, dtype=np.float64), (len(ims), 3))
        for im, sd in zip(ims, sig):
            pos = ds.poses.positions[idx[im.name]]
            d.write_pose_prior(pycolmap.PosePrior(
                corr_data_id=im.data_id, position=pos.reshape(3, 1), position_covariance=np.diag(np.square(sd)),
                coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN))


def position_sigmas(ds: Dataset, names: list[str], default: tuple[float, float, float]):
    """Alignment position sigmas: per image ``(usbl_std_x, usbl_std_y, default z)`` from sensors.csv when ingest
    wrote them (message covariance), else ``default``. Returns ``(sigmas, where from)``."""
    p = ds.sensors_path()
    if p.is_file():
        from nvsaug.dataset import read_sensors_csv

        cols = read_sensors_csv(p)
        if "usbl_std_x" in cols and "usbl_std_y" in cols:
            row = {n: i for i, n in enumerate(cols["image"])}
            if all(n in row for n in names):
                i = [row[n] for n in names]
                sx, sy = cols["usbl_std_x"][i], cols["usbl_std_y"][i]
                if np.all(np.isfinite(sx) & (sx > 0) & np.isfinite(sy) & (sy > 0)):
                    return (np.column_stack([sx, sy, np.full(len(i), float(default[2]))]),
                            f"{p.name} usbl_std_x, usbl_std_y (per image); z {default[2]:g}")
    return tuple(default), f"prior_std_m {list(default)}"


def _model_poses(rec) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Registered image name → (centre, q_wc) camera-to-world."""
    out = {}
    for iid in rec.reg_image_ids():
        im = rec.images[iid]
        M = np.asarray(im.cam_from_world().matrix())
        c, q = colmap_to_pose(matrix_to_quat(M[:3, :3]), M[:3, 3])
        out[im.name] = (c, q)
    return out


def _ply_bytes(xyz: np.ndarray, rgb: np.ndarray) -> bytes:
    from nvsaug.ply import ply_bytes

    return ply_bytes(xyz, rgb, "nvsaug recon sparse points, world frame")


def read_points_ply(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """Read ``points3D.ply``: (xyz float64 (N,3), rgb uint8 (N,3)) (:func:`nvsaug.ply.read_ply`)."""
    from nvsaug.ply import read_ply

    xyz, rgb = read_ply(path)
    return xyz, (rgb if rgb is not None else np.zeros((len(xyz), 3), np.uint8))


def _link(src: Path, dst: Path, how: str) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if how == "symlink":
        os.symlink(src.resolve(), dst)
    elif how == "hardlink":
        try:
            os.link(src, dst)
        except OSError:  # another file system
            shutil.copy2(src, dst)
    else:
        shutil.copy2(src, dst)


def _replace_dir(staged: Path, final: Path) -> None:
    from nvsaug.stage import swap_in

    swap_in(staged, final)


# --------------------------------------------------------------------------------------------
# Steps of main after the model: checks, alignment, export
# --------------------------------------------------------------------------------------------


@dataclass
class _Alignment:
    """The largest model aligned to ``poses.csv``: registered names, model poses before / world poses after."""

    reg: list[str]
    idx: dict[str, int]
    mpose: dict
    wpose: dict
    ali: object
    ang: np.ndarray
    weights_from: object
    sigma: object                  # the centres' sigmas (position_sigmas): (N, 3) per image or (3,)
    track: dict
    prior_ba: dict | None = None   # the prior-weighted adjustment's summary (None: not run)


def _is_up_to_date(out: Path, report_path: Path, final_fp: str | None) -> bool:
    """Every final output exists and ``report.json`` was made with ``final_fp`` (any, when None)."""
    if report_path.is_file() and all((out / p).exists() for p in ("sparse", "dataset", "points3D.ply",
                                                                   "alignment.json")):
        try:
            if final_fp is None or json.loads(report_path.read_text()).get("fingerprint") == final_fp:
                return True
        except json.JSONDecodeError:
            pass
    return False


def _check_covers(conf: ReconConfig, state: _State, models: list, names: list[str], ds: Dataset) -> None:
    """Fail on no model, a split run or too few mapped images; the error gives the keypoints and verified pairs."""
    diag = ""
    kp, nv = state.get("features").get("num_keypoints_mean"), state.get("matches").get("num_verified_pairs")
    if kp is not None and nv is not None:
        diag = f"; {kp:.0f} SIFT keypoints per image, {nv} of {state.get('matches').get('num_pairs')} pairs verified"
    _check_mapped(models, names, ds, diag)
    _check_coverage(conf, models, names, ds)


def _check_model(conf: ReconConfig, rec, ds: Dataset, times: dict[str, float]) -> dict:
    """Fail on a moved focal length or a high reprojection error (the coverage is checked in :func:`_map_or_seed`)."""
    t0 = time.perf_counter()
    fcheck = _check_intrinsics(conf, rec, ds)
    times["intrinsics_check"] = round(time.perf_counter() - t0, 3)
    _check_reprojection(conf, rec, ds)
    return fcheck


def _map_or_seed(conf: ReconConfig, ds: Dataset, names: list[str], work: Path, state: _State, match_fp: str,
                 img_dir: Path, times: dict[str, float], key: str) -> tuple[list, dict]:
    """The mapper's models (:func:`_step_model`, timed as ``times[key]``), or the model seeded from the track when
    they do not cover the run (:func:`_seed_if_unmapped`)."""
    t0 = time.perf_counter()
    _say(conf, f"[bold]recon[/] {key} …")
    models, info = _step_model(conf, ds, names, work, state, match_fp, img_dir)
    times[key] = round(time.perf_counter() - t0, 3)
    return _seed_if_unmapped(conf, ds, names, work, state, models, info, img_dir, times)


def _seed_if_unmapped(conf: ReconConfig, ds: Dataset, names: list[str], work: Path, state: _State, models: list,
                      info: dict, img_dir: Path, times: dict[str, float]) -> tuple[list, dict]:
    """``(models, info)`` unchanged when the mapper's largest model covers the run; when it is missing, too small or
    split (and ``track_seed`` is on, with orientations and the dataset's intrinsics), the model seeded from the
    track (:mod:`nvsaug.recon.seeded`) instead, with the mapper's failure in ``info["mapper_failure"]``."""
    try:
        _check_covers(conf, state, models, names, ds)
        return models, info
    except ReconError as e:
        if not (conf.track_seed and conf.align_orientations and conf.intrinsics == "dataset"):
            raise
        failure = {"cause": e.cause, "numbers": e.numbers, "message": str(e)[:300]}
    from nvsaug.recon.seeded import SeededConfig, seeded_model

    t0 = time.perf_counter()
    _say(conf, f"[bold]recon[/] the mapper's model does not cover the run ({failure['cause'].replace('_', ' ')}): "
               "mapping it from the track")
    rows = [ds.poses.index()[n] for n in names]
    sigma, _ = position_sigmas(ds, names, conf.prior_std_m)
    with _colmap_log():
        rec, sinfo = seeded_model(work / "database.db", img_dir, work / "seeded", names, ds.poses.positions[rows],
                                  ds.poses.quats[rows], sigma, conf.orientation_std_deg,
                                  _incremental_options(conf, 3, False),
                                  SeededConfig(rounds=conf.track_seed_rounds, num_threads=conf.num_threads))
    times["track_seed"] = round(time.perf_counter() - t0, 3)
    _say(conf, f"[bold]recon[/] seeded from the track: {sinfo['registered']}/{len(names)} images observe "
               f"≥ {sinfo['min_points']} points")
    try:
        _check_covers(replace(conf, allow_split=True), state, [rec] if rec.num_reg_images() else [], names, ds)
    except ReconError as e:
        raise ReconError(f"{failure['message']} … and mapped from the track, only {sinfo['registered']}/{len(names)} "
                         f"images observe ≥ {sinfo['min_points']} points ({e.cause.replace('_', ' ')})",
                         failure["cause"], failure["numbers"] | {"track_seeded": sinfo}) from None
    return [rec], info | {"source": "track_seeded", "mapper_failure": failure, "track_seeded": sinfo}


def _align_model(conf: ReconConfig, ds: Dataset, rec, names: list[str]) -> _Alignment:
    """Robust Sim3 of the model's centres (and orientations) to ``poses.csv``; ``rec`` is transformed in place."""
    mpose = _model_poses(rec)
    idx = ds.poses.index()
    reg = [n for n in names if n in mpose]
    src = np.array([mpose[n][0] for n in reg])
    tgt = ds.poses.positions[[idx[n] for n in reg]]
    try:
        qs = np.array([mpose[n][1] for n in reg]) if conf.align_orientations else None
        qt = ds.poses.quats[[idx[n] for n in reg]] if conf.align_orientations else None
        sigma, weights_from = position_sigmas(ds, reg, conf.prior_std_m)
        ali = align_poses(reg, src, tgt, qs, qt, conf.align_max_error, sigma,
                          conf.orientation_std_deg, 3, conf.min_align_inlier_fraction, conf.seed)
    except AlignmentError as e:
        raise ReconError(f"{ds.root}: alignment to poses.csv failed: {e}", "track") from None
    import pycolmap

    S = ali.sim
    rec.transform(pycolmap.Sim3d(float(S.scale), pycolmap.Rotation3d(S.R), S.t.reshape(3, 1)))
    with _colmap_log():
        rec.extract_colors_for_all_images(str(ds.image_dir))
    wpose = _model_poses(rec)
    check = np.array([wpose[n][0] for n in reg])
    if not np.allclose(check, S.apply(src), atol=1e-6 * max(1.0, S.scale * np.abs(src).max())):
        raise ReconError("internal: transformed model does not match the alignment (pycolmap Sim3d convention)")
    ang = quat_angle_deg(np.array([wpose[n][1] for n in reg]), ds.poses.quats[[idx[n] for n in reg]])
    track = track_agreement(check, tgt, sigma)
    if conf.max_track_z is not None and track["p90_z"] > conf.max_track_z:
        raise ReconError(
            f"{ds.root}: the model's shape disagrees with the vehicle's track: aligned to poses.csv, a tenth of its "
            f"camera centres lie more than {track['p90_z']:.1f} σ from the track (90th percentile over {len(reg)} "
            f"images; median {track['median_z']:.1f} σ; RMS x / y / z {', '.join(f'{v:.2f}' for v in track['rms_m'])} "
            f"m; limit --max-track-z {conf.max_track_z:g}). A distorted model (weak geometry in haze or too little "
            "parallax), "
            "or a wrong lever arm or USBL sigma: " + _ADVICE_SFM, "track", track)
    return _Alignment(reg, idx, mpose, wpose, ali, ang, weights_from, sigma, track)


def _refine_with_priors(conf: ReconConfig, ds: Dataset, rec, al: _Alignment) -> _Alignment:
    """Adjust the aligned model with the dataset's poses as priors (:mod:`nvsaug.recon.prior_ba`); → ``al`` with
    the adjusted world poses and the summary. Skipped (``al`` unchanged) when off or without orientations."""
    if not conf.prior_ba or not conf.align_orientations:
        return al
    from nvsaug.recon.prior_ba import PriorBAConfig, refine_with_priors

    rows = [al.idx[n] for n in al.reg]
    sigma = al.sigma
    pconf = PriorBAConfig(stages=tuple(conf.prior_ba_stages), loss_px=conf.prior_ba_loss_px,
                          num_threads=conf.num_threads)
    with _colmap_log():
        info = refine_with_priors(rec, al.reg, ds.poses.positions[rows], ds.poses.quats[rows], sigma,
                                  conf.orientation_std_deg, pconf)
    wpose = _model_poses(rec)
    after = np.array([wpose[n][0] for n in al.reg])
    info["track_agreement"] = track_agreement(after, ds.poses.positions[rows], sigma)
    _say(conf, f"[bold]recon[/] prior-weighted BA: centres moved {100 * info['centre_moved_m']['median']:.1f} cm "
               f"median ({100 * info['centre_moved_m']['max']:.1f} max), orientations turned "
               f"{info['orientation_turned_deg']['median']:.2f}° ({info['orientation_turned_deg']['max']:.2f}° max)")
    return replace(al, wpose=wpose, prior_ba=info)


def _model_warnings(conf: ReconConfig, ang: np.ndarray, tries: list[dict] | None = None,
                    fcheck: dict | None = None) -> list[str]:
    """Warn (and print) when the aligned orientations differ from ``poses.csv`` by more than 5° (median), and when
    an earlier try failed the focal check: the run then constrains the focal length weakly, so the check that the
    kept model passed cannot vouch for the calibration (benchmarks/recon.py sea-forward-fx1.5: with fx 1.5× too
    long, 4 of 10 first tries pass it, and the free focal length moves up, not back to the true one)."""
    warnings = []
    if float(np.median(ang)) > 5.0:
        warnings.append(f"aligned SfM orientations differ from poses.csv by {float(np.median(ang)):.1f} deg (median): "
                        "check T_body_camera / compass in the dataset, or the intrinsics")
    if fcheck and fcheck.get("undetermined"):
        warnings.append(f"this run does not determine the focal length: freed in bundle adjustment, fx moves "
                        f"{100 * (fcheck['ratio'] - 1):+.0f} % for a reprojection gain of {100 * fcheck['reproj_gain']:.1f} "
                        f"% (under --intrinsics-min-gain {100 * conf.intrinsics_min_gain:.0f} %), so the given "
                        "calibration is kept but not confirmed; make sure dataset.json holds a real calibration of "
                        "this camera")
    focal = [t for t in tries or [] if t.get("cause") == "focal"]
    if focal:
        ratios = ", ".join(f"{t['numbers']['ratio']:.2f}" for t in focal)
        warnings.append(f"{len(focal)} of {len(tries)} mapper tries failed the focal check (free fx / given: {ratios}): "
                        "this run constrains the focal length weakly, so the kept model cannot confirm the "
                        "calibration; make sure dataset.json holds a real calibration of this camera")
    for w in warnings:
        _say(conf, f"[yellow]warning:[/] {w}")
    return warnings


def _stage_outputs(conf: ReconConfig, ds: Dataset, rec, al: _Alignment, names: list[str],
                   staging: Path) -> tuple[dict, dict]:
    """Write sparse/, dataset/, points3D.ply and alignment.json into ``staging``; returns (intrinsics, alignment)."""
    reg, idx, wpose, ali, ang = al.reg, al.idx, al.wpose, al.ali, al.ang
    (staging / "sparse").mkdir(parents=True)
    rec.write(str(staging / "sparse"))
    camera = ds.meta.camera
    if conf.refine_intrinsics or conf.intrinsics == "auto":
        camera = _camera_from_colmap(next(iter(rec.cameras.values())), ds.meta.camera)
    cm = next(iter(rec.cameras.values()))
    intr = {"mode": conf.intrinsics, "refined": conf.refine_intrinsics or conf.intrinsics == "auto",
            "colmap_model": cm.model.name if hasattr(cm.model, "name") else str(cm.model),
            "colmap_params": [float(v) for v in cm.params], "camera": asdict(camera),
            "hfov_deg": hfov_deg(camera), "given": asdict(ds.meta.camera)}
    dsdir = staging / "dataset"
    for n in reg:
        _link(ds.image_path(n), confined_path(dsdir / "images", n), conf.image_link)
    if ds.sensors_path().is_file():
        shutil.copy2(ds.sensors_path(), dsdir / "sensors.csv")
    from nvsaug.mask import dataset_mask_path

    if dataset_mask_path(ds.root) is not None:  # the field's training skips masked pixels too
        shutil.copy2(dataset_mask_path(ds.root), dsdir / dataset_mask_path(ds.root).name)
    out_poses = Poses(reg, ds.poses.t_ns[[idx[n] for n in reg]], np.array([wpose[n][0] for n in reg]),
                      np.array([wpose[n][1] for n in reg]))
    meta = DatasetMeta(
        name=f"{ds.meta.name}-recon", kind="camera", camera=camera, T_body_camera=ds.meta.T_body_camera,
        world_frame=ds.meta.world_frame,
        provenance={**ds.meta.provenance, "stage": "recon", "source_dataset": str(ds.root.resolve()),
                    "source_name": ds.meta.name, "image_link": conf.image_link,
                    "alignment_rmse": ali.stats(ali.inliers)["rmse"], "intrinsics": conf.intrinsics,
                    "registered": f"{len(reg)}/{len(names)}"})
    write_dataset_files(dsdir, meta, out_poses)
    pts = rec.points3D
    xyz = np.array([p.xyz for p in pts.values()], dtype=np.float64).reshape(-1, 3)
    rgb = np.array([p.color for p in pts.values()], dtype=np.uint8).reshape(-1, 3)
    atomic_write_bytes(staging / "points3D.ply", _ply_bytes(xyz, rgb))
    ajson = {**ali.to_json(), "target": f"{ds.root / 'poses.csv'} camera centres (x, y, z)",
             "orientation_vs_dataset_deg": {"median": float(np.median(ang)), "max": float(ang.max())}}
    atomic_write_json(staging / "alignment.json", ajson)
    return intr, ajson


def _recon_report(conf: ReconConfig, ds: Dataset, names: list[str], models: list, al: _Alignment, intr: dict,
                  ajson: dict, fcheck: dict, warnings: list[str], steps: dict[str, dict], times: dict[str, float],
                  final_fp: str) -> dict:
    """``report.json`` content; ``time_s`` is ``times`` itself (the export time is filled in afterwards)."""
    import pycolmap

    rec, reg = models[0], al.reg
    unreg = [n for n in names if n not in al.mpose]
    return {
        "fingerprint": final_fp,
        "dataset": str(ds.root.resolve()),
        "images_in": len(ds.poses),
        "images_used": len(names),
        "images_dropped": steps["prepare"].get("dropped", []),
        "registered": len(reg),
        "registered_fraction": len(reg) / len(names),
        "unregistered": unreg,
        "num_models": len(models),
        "model_sizes": [int(r.num_reg_images()) for r in models],
        "points": int(rec.num_points3D()),
        "mean_track_length": float(rec.compute_mean_track_length()),
        "mean_observations_per_image": float(rec.compute_mean_observations_per_reg_image()),
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
        "intrinsics_check": fcheck,
        "intrinsics": intr,
        "alignment_weights": al.weights_from,
        "track_agreement": al.track,
        "prior_ba": al.prior_ba,
        "warnings": warnings,
        "matcher": steps["matches"].get("matcher", _resolve_matcher(conf, len(names))),
        "num_pairs": steps["matches"].get("num_pairs"),
        "num_verified_pairs": steps["matches"].get("num_verified_pairs"),
        "alignment": {"scale": ajson["scale"], "num_inliers": ajson["num_inliers"],
                      "residual_inliers": ajson["residual_inliers"],
                      "orientation_vs_dataset_deg": ajson["orientation_vs_dataset_deg"]},
        "steps": steps,
        "time_s": times,
        "config": {k: v for k, v in asdict(conf).items()},
        "pycolmap": pycolmap.__version__,
    }


def _say_summary(conf: ReconConfig, out: Path, intr: dict, report: dict, ajson: dict, al: _Alignment,
                 n_names: int) -> None:
    """Print the intrinsics estimate (when refined) and the registration / alignment summary."""
    if intr["refined"]:
        c = intr["camera"]
        _say(conf, f"[bold]recon[/] intrinsics estimate ({intr['colmap_model']}): fx {c['fx']:.1f} fy {c['fy']:.1f} "
                   f"cx {c['cx']:.1f} cy {c['cy']:.1f} px, distortion {[round(v, 4) for v in c['distortion']]}, "
                   f"{intr['hfov_deg']:.1f}° horizontal FOV → {out / 'dataset' / 'dataset.json'}")
    _say(conf, f"[bold]recon[/] {len(al.reg)}/{n_names} registered, {report['points']} points, "
               f"{report['mean_reprojection_error_px']:.2f} px, alignment RMSE "
               f"{ajson['residual_inliers']['rmse']:.3g} ({al.ali.num_inliers} inliers) → {out}")


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------


def _stage_key(conf: ReconConfig, dataset: Path) -> tuple[dict, dict]:
    """(config, inputs) of the recon stage's fingerprint (:mod:`nvsaug.stage`): the options that change the
    result and the content of the dataset's files."""
    config = asdict(conf) | {"verbose": None}
    inputs = {"dataset": dataset_files(dataset)}
    return config, inputs




def main(conf: ReconConfig, dataset: Path, out: Path, overwrite: bool = False) -> Path:
    """The recon stage: register ``dataset`` with SfM and write ``out/`` (see the module docstring); → ``out``.

    The stage rule of :mod:`nvsaug.stage`: a finished run with the same options and dataset content returns at
    once; an ``out`` made from others is used only with ``overwrite``. Recon builds in place, so its per-step
    cache (``work/``) is the inner resume: an interrupted or overwritten run redoes only the steps whose inputs
    changed. Raises :class:`ReconError` (a ValueError) with advice when the run cannot be registered or aligned,
    and :class:`nvsaug.dataset.DatasetError` for bad input files. Final files are only replaced when the whole
    run succeeded.
    """
    from nvsaug import stage

    conf.validate()
    dataset, out = Path(dataset), Path(out)
    ds = read_dataset(dataset)
    if len(ds.poses) == 0:
        raise ReconError(f"{dataset / 'poses.csv'}: no images listed")
    config, inputs = _stage_key(conf, dataset)
    fp = stage.fingerprint(config, inputs)
    if stage.is_finished(out, fp) and _is_up_to_date(out, out / "report.json", None):
        _say(conf, f"[bold]recon[/] {out} is up to date")
        return out
    stage.claim(out, fp, overwrite, partial=lambda o: (o / "work" / "state.json").is_file())
    (out / stage.MARKER).unlink(missing_ok=True)  # written again when this run has finished
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    state = _State(work / "state.json")
    _LOG_PATH[0] = None if conf.verbose else work / "colmap.log"
    times: dict[str, float] = {}
    steps: dict[str, dict] = {}

    def timed(name, fn, *a):
        t0 = time.perf_counter()
        _say(conf, f"[bold]recon[/] {name} …")
        r = fn(*a)
        times[name] = round(time.perf_counter() - t0, 3)
        return r

    names_all = select_images(ds, conf.max_images)
    _check_camera(conf, ds, names_all)
    names, steps["prepare"] = timed("prepare", _step_prepare, conf, ds, names_all, state)
    feat_fp, steps["features"] = timed("features", _step_features, conf, ds, names, work, state, ds.meta.camera)
    match_fp, steps["matches"] = timed("matches", _step_matches, conf, ds, names, work, state, feat_fp)
    img_dir = _feature_image_dir(conf, ds, work)

    def attempt(k: int):
        c = replace(conf, seed=conf.seed + k)
        if k:
            _say(conf, f"[bold]recon[/] try {k + 1} of {conf.max_tries}: mapper seed {c.seed}")
        models, info = _map_or_seed(c, ds, names, work, state, match_fp, img_dir, times,
                                    "model" if k == 0 else f"model_try{k + 1}")
        fcheck = _check_model(c, models[0], ds, times)
        al = timed("align", _align_model, c, ds, models[0], names)
        al = timed("prior_ba", _refine_with_priors, c, ds, models[0], al)
        return models, info, fcheck, al

    def describe(res) -> dict:
        models, _, fcheck, al = res
        return {"source": res[1].get("source", "mapper"), "registered": len(al.reg),
                "reproj_px": float(models[0].compute_mean_reprojection_error()),
                "focal": None if fcheck is None else {k: fcheck[k] for k in ("ratio", "reproj_gain")},
                "track": al.track}

    (models, steps["model"], fcheck, al), tries = run_tries(attempt, conf.max_tries, conf.try_budget_s, conf.seed,
                                                            describe, ReconError)
    rec = models[0]
    final_fp = _digest(["final", state.get("model").get("fp"), _poses_digest(ds), asdict(conf) | {"verbose": None}])
    report_path = out / "report.json"
    if _is_up_to_date(out, report_path, final_fp):
        _say(conf, f"[bold]recon[/] {out} is up to date")
        stage.mark(out, "recon", fp, config, inputs)
        return out
    warnings = _model_warnings(conf, al.ang, tries, fcheck)

    intr, report, ajson = _export(conf, ds, rec, al, names, out, lambda intr, ajson: _recon_report(
        conf, ds, names, models, al, intr, ajson, fcheck, warnings, steps, times, final_fp) | {"tries": tries},
        times)
    stage.mark(out, "recon", fp, config, inputs)
    _say_summary(conf, out, intr, report, ajson, al, len(names))
    return out


def _export(conf: ReconConfig, ds, rec, al, names: list[str], out: Path, make_report, times: dict):
    """Stage every output in ``out/.staging-PID``, then replace the final files (``report.json`` from
    ``make_report(intr, ajson)`` last, so a run stopped half-way leaves no report); → (intr, report, ajson)."""
    t0 = time.perf_counter()
    staging = out / f".staging-{os.getpid()}"
    report_path = out / "report.json"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        intr, ajson = _stage_outputs(conf, ds, rec, al, names, staging)
        report = make_report(intr, ajson)
        times["export"] = 0.0  # filled below; the dict is shared with report
        # replace final outputs: drop the old completion marker first, report.json last
        report_path.unlink(missing_ok=True)
        _replace_dir(staging / "sparse", out / "sparse")
        _replace_dir(staging / "dataset", out / "dataset")
        os.replace(staging / "points3D.ply", out / "points3D.ply")
        os.replace(staging / "alignment.json", out / "alignment.json")
        times["export"] = round(time.perf_counter() - t0, 3)
        atomic_write_json(report_path, report)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return intr, report, ajson


def load_report(out: Path | str) -> dict:
    p = Path(out) / "report.json"
    if not p.is_file():
        raise DatasetError(p, "not found: run `nvsaug recon` first")
    return json.loads(p.read_text())
