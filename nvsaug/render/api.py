"""Public API of the field: train, load, render at any world pose.

``FIELD/`` layout (written by :func:`train_field`, see :mod:`nvsaug.render.trainer`)::

    config.json        FieldConfig, scene box {centre, scale}, source/train camera, image names, split
    checkpoints/       step_XXXXXXX.pt  (model, occupancy grid, optimiser, robust τ, step, elapsed)
    field.pt           the final state; ``FieldRenderer.digest`` is its sha256
    train_log.jsonl    per-step log lines; eval.json: final held-out PSNR/SSIM

Rendering: ``T_wc`` is camera-to-world (OpenCV camera axes, ENU world, :mod:`nvsaug.geometry`);
``depth`` is metres along the optical axis (camera z); ``appearance=None`` uses the mean embedding
of the training images, an int uses that image's (index in the training dataset's poses.csv).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nvsaug.errors import ConfigError
from nvsaug.dataset import Camera, DatasetError
from nvsaug.files import file_digest
from nvsaug.render.config import FieldConfig, preset  # noqa: F401  (re-exported)


@dataclass
class RenderOutput:
    rgb: np.ndarray          # (H, W, 3) float32 in [0, 1]
    depth: np.ndarray        # (H, W) float32, metres along the optical axis (camera z)
    accumulation: np.ndarray # (H, W) float32 in [0, 1]
    depth_std: np.ndarray    # (H, W) float32, metres


class FieldRenderer:
    """A trained field loaded for rendering (no gradients)."""

    accepts_render_options = True   # render(..., fine_samples=, coarse_stride=) (render-views passes them)

    def __init__(self, model, camera: Camera, digest: str, field_dir: Path, image_names: list[str], device,
                 train_poses: np.ndarray | None = None, train_camera: Camera | None = None):
        self.model = model
        self.camera = camera
        self.digest = digest
        self.field_dir = field_dir
        self.image_names = image_names
        self.device = device
        self.train_poses = train_poses        # (N,4,4) world camera-to-world of the training images, or None
        self.train_camera = train_camera or camera  # the size the field was trained at (its finest detail)
        self._views = None

    def training_views(self):
        """Depth maps of the training views for the trust score (:mod:`nvsaug.render.trust`), rendered once."""
        from nvsaug.render.trust import TrainingViews, TrustConfig

        if self._views is None and self.train_poses is not None and len(self.train_poses):
            self._views = TrainingViews(self, self.train_poses, self.camera, TrustConfig(), self.train_camera)
        return self._views

    def trust(self, T_wc: np.ndarray, camera: Camera, out: "RenderOutput") -> dict:
        """Per-image ``trust`` (0–1) of render ``out`` at ``T_wc`` and its cues (:func:`nvsaug.render.trust.view_trust`)."""
        from nvsaug.render.trust import view_trust

        return view_trust(self.training_views(), T_wc, camera, out)

    @property
    def box(self):
        return self.model.box

    def render(self, T_wc: np.ndarray, camera: Camera, appearance: int | None = None,
               chunk: int = 16384, coarse_stride: int | None = None,
               fine_samples: int | None = None) -> RenderOutput:
        """Render at camera-to-world ``T_wc``.

        ``fine_samples`` per ray (default: the field's training value, ``FieldConfig.fine_samples``).

        ``coarse_stride`` s shares the coarse pass over s×s pixel blocks (1 = one coarse ray per pixel); ``None``
        (default) = 2 when the short image side has ≥ 128 pixels, else 1. Measured on the
        demo field at 224×224: 49 dB PSNR from the per-pixel render, 0.9 % median depth change, 1.6× faster; at
        32×24 it costs ≈ 1 dB, hence per-pixel for small images.
        """
        import torch

        from nvsaug.render.scene import camera_dirs_grid

        T_wc = np.asarray(T_wc, dtype=np.float64)
        if T_wc.shape != (4, 4) or not np.all(np.isfinite(T_wc)):
            raise ValueError(f"render: T_wc must be a finite 4x4 camera-to-world matrix, got shape {T_wc.shape}")
        if appearance is not None and not 0 <= int(appearance) < len(self.image_names):
            raise ConfigError(f"render: appearance index {appearance} out of range 0..{len(self.image_names) - 1}")
        box = self.model.box
        dirs = camera_dirs_grid(camera)
        norm = np.linalg.norm(dirs, axis=-1, keepdims=True)
        dev = self.device
        dc = torch.from_numpy(dirs / norm).float().to(dev)
        zs = torch.from_numpy(1.0 / norm[..., 0]).float().to(dev)
        R = torch.from_numpy(T_wc[:3, :3]).float().to(dev)
        c = torch.from_numpy((T_wc[:3, 3] - box.centre) / box.scale).float().to(dev)
        with torch.no_grad():
            stride = coarse_stride
            if stride is None:
                stride = 2 if min(camera.width, camera.height) >= 128 else 1
            if fine_samples is not None and int(fine_samples) < 2:
                raise ConfigError(f"render: fine_samples must be ≥ 2, got {fine_samples}")
            r = self.model.render_image(R, c, dc, zs, appearance, chunk=chunk, coarse_stride=int(stride),
                                        fine_samples=None if fine_samples is None else int(fine_samples))
        f = lambda t: np.ascontiguousarray(t.float().cpu().numpy(), dtype=np.float32)  # noqa: E731
        return RenderOutput(rgb=np.clip(f(r["rgb"]), 0, 1), depth=f(r["depth"]),
                            accumulation=np.clip(f(r["acc"]), 0, 1), depth_std=f(r["depth_std"]))


def load_field(field_dir: Path | str, device: str = "auto", checkpoint: Path | str | None = None) -> FieldRenderer:
    """Load ``FIELD/field.pt`` (or the latest checkpoint if training has not finished, or ``checkpoint``:
    a checkpoint/snapshot file of this FIELD)."""
    import torch

    from nvsaug.files import torch_load
    from nvsaug.render.scene import SceneBox
    from nvsaug.device import resolve_device
    from nvsaug.render.model import FieldModel
    from nvsaug.render.trainer import CKPT_DIR, FINAL

    field_dir = Path(field_dir)
    cfg_path = field_dir / "config.json"
    if not cfg_path.is_file():
        raise DatasetError(cfg_path, "not found: is this a FIELD folder written by `nvsaug train-field`?")
    meta = json.loads(cfg_path.read_text())
    ck = Path(checkpoint) if checkpoint is not None else field_dir / FINAL
    if checkpoint is not None and not ck.is_file():
        raise DatasetError(ck, "checkpoint not found")
    if not ck.is_file():
        cks = sorted((field_dir / CKPT_DIR).glob("step_*.pt"))
        if not cks:
            raise DatasetError(ck, "no field.pt and no checkpoints: train the field first (`nvsaug train-field`)")
        ck = cks[-1]
    dev = resolve_device(device)
    fix = "retrain it with `nvsaug train-field` (fields load without pickles)"
    st = torch_load(ck, dev, "field checkpoint", fix)
    if not {"config", "n_images", "box", "model"} <= set(st):
        raise DatasetError(ck, f"not an nvsaug field checkpoint (keys {sorted(st)[:6]}); {fix}")
    # fields written before the lamp / the exposure model had none
    conf = FieldConfig.from_dict({"lamp": False, "exposure": False, "lamp_local": False, "exposure_colour": True, **st["config"]})
    if dev.type != "cpu":
        conf.use_fused = False
    model = FieldModel(conf, int(st["n_images"]), SceneBox.from_dict(st["box"])).to(dev)
    sd = dict(st["model"])
    sd.setdefault("grid.seen", torch.ones_like(model.grid.seen))   # fields written before the seen mask
    model.load_state_dict(sd)
    model.eval()
    cam = Camera.from_dict(meta["source_camera"], cfg_path)
    tp = meta.get("train_poses")
    tp = np.asarray(tp, dtype=np.float64).reshape(-1, 4, 4) if tp else None
    if tp is not None and not np.all(np.isfinite(tp)):
        raise DatasetError(cfg_path, "train_poses holds non-finite values; retrain the field")
    train_cam = Camera.from_dict(meta["train_camera"], cfg_path) if meta.get("train_camera") else None
    return FieldRenderer(model, cam, file_digest(ck), field_dir, list(meta["images"]), dev, tp, train_cam)


def train_field(conf: FieldConfig, recon_or_dataset: Path, out: Path, resume: bool = False,
                progress: bool = True) -> Path:
    """hloc-style main: train on ``recon_or_dataset`` (RECON or dataset folder) into ``out``; → ``out/field.pt``."""
    from nvsaug.render.trainer import train_field as _train

    return _train(conf, Path(recon_or_dataset), Path(out), resume=resume, progress=progress)


main = train_field
