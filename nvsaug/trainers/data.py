"""Datasets → tensors for the pose regressors.

- A dataset argument is ``PATH`` (all rows of ``poses.csv``) or ``PATH:SPLIT`` (``splits/SPLIT.txt``).
- Images are rescaled directly to ``S×S`` (no crop, ``cv2.INTER_AREA``) once and kept in memory (uint8).
- Pixels: ``x = (v/255 − mean)/std`` with ImageNet mean/std (grayscale: ITU-R 601 luma, channel-mean stats).
- ``rendered`` marks the rows of rendered views (``kind: nvs``; in a merged set its ``dataset_kind`` column), the
  rows that training-time degradation (:func:`nvsaug.augment.degrade.degrade_batch`) applies to.
- Positions are normalised per axis to [−1, 1] over the training set: ``p_n = (p − c)/h`` with centre
  ``c = (max + min)/2`` and half-range ``h = max((max − min)/2, h_min)``, ``h_min = max(0.05·max_axis_h, 1e-3)``
  so a flat axis (one depth) is not blown up. ``c`` and ``h`` are stored in the checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from nvsaug.dataset import SPLITS, Dataset, DatasetError, read_dataset, read_split
from nvsaug.trainers.models import GRAY_MEAN, GRAY_STD, IMAGENET_MEAN, IMAGENET_STD


def parse_dataset_arg(arg: str | Path) -> tuple[Path, str | None]:
    """``PATH`` or ``PATH:SPLIT`` → (path, split or None)."""
    s = str(arg)
    if ":" in s:
        head, tail = s.rsplit(":", 1)
        if tail in SPLITS:
            return Path(head), tail
    return Path(s), None


@dataclass
class PoseSamples:
    """Rows selected from one or more datasets (world metres, canonical quaternions)."""

    names: list[str]             # "<dataset name>/<image>" for reporting
    images: list[str]            # image names as in poses.csv
    paths: list[Path]
    t_ns: np.ndarray
    positions: np.ndarray
    quats: np.ndarray
    rendered: np.ndarray | None = None   # (N,) bool: a rendered view (module doc); None: none is

    def __len__(self) -> int:
        return len(self.paths)

    def rendered_flags(self) -> np.ndarray:
        return np.zeros(len(self), bool) if self.rendered is None else np.asarray(self.rendered, bool)


def samples_from_dataset(ds: Dataset, split: str | None = None) -> PoseSamples:
    poses = ds.poses
    rendered = _rendered_rows(ds)
    if split is not None:
        wanted = read_split(ds.root, split)
        idx = poses.index()
        rows = [idx[n] for n in wanted]
        poses, rendered = poses.subset(rows), rendered[rows]
    if len(poses) == 0:
        raise DatasetError(ds.root, f"no images selected (split={split!r}); check poses.csv / splits/")
    return PoseSamples([f"{ds.meta.name}/{n}" for n in poses.images], list(poses.images),
                       [ds.image_path(n) for n in poses.images], poses.t_ns.copy(), poses.positions.copy(),
                       poses.quats.copy(), rendered)


def _rendered_rows(ds: Dataset) -> np.ndarray:
    """(N,) bool: the rows that are rendered views (module doc)."""
    from nvsaug.dataset import read_poses_csv

    if ds.meta.kind == "camera":
        return np.zeros(len(ds.poses), bool)
    _, extra = read_poses_csv(ds.root / "poses.csv", keep_extra=True)
    if "dataset_kind" in extra:
        return np.asarray([k == "nvs" for k in extra["dataset_kind"]], bool)
    return np.ones(len(ds.poses), bool)


def load_samples(args: list[str | Path]) -> PoseSamples:
    parts = []
    for a in args:
        path, split = parse_dataset_arg(a)
        parts.append(samples_from_dataset(read_dataset(path), split))
    return PoseSamples(
        [n for p in parts for n in p.names], [n for p in parts for n in p.images],
        [x for p in parts for x in p.paths], np.concatenate([p.t_ns for p in parts]),
        np.concatenate([p.positions for p in parts]), np.concatenate([p.quats for p in parts]),
        np.concatenate([p.rendered_flags() for p in parts]))


def input_mask(paths: list[Path], size: int) -> np.ndarray | None:
    """The regressor's input mask (S, S) bool (True = use): the AND of the static-overlay masks
    (``images_mask.png``, :mod:`nvsaug.mask`) of the datasets that ``paths`` come from, each resized to S×S with
    any partly masked input pixel masked; None when no dataset has one. A burned-in clock would otherwise teach the
    network to read the time, which on a survey path tells the position."""
    import cv2

    from nvsaug.mask import dataset_mask_path, read_mask_file

    keep = None
    for root in sorted({p.parent.parent for p in paths}):   # <dataset>/images/<name>
        mp = dataset_mask_path(root)
        if mp is None:
            continue
        cam = read_dataset(root).meta.camera
        m = read_mask_file(mp, cam.width, cam.height).astype(np.float32)
        k = cv2.resize(m, (size, size), interpolation=cv2.INTER_AREA) > 0.999
        keep = k if keep is None else keep & k
    return keep


def load_images(paths: list[Path], size: int, progress: bool = False) -> np.ndarray:
    """(N, size, size, 3) uint8 RGB, each image rescaled directly (no crop)."""
    import cv2

    from nvsaug.files import decode_image

    out = np.empty((len(paths), size, size, 3), np.uint8)
    it = paths
    if progress and len(paths) > 50:
        from tqdm import tqdm

        it = tqdm(paths, desc=f"load images {size}²", unit="img", leave=False)
    for i, p in enumerate(it):
        img = decode_image(p)  # size limit from the header first; ImageError names the file
        out[i] = cv2.cvtColor(cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
    return out


@dataclass
class PositionNormalizer:
    center: np.ndarray   # (3,)
    half: np.ndarray     # (3,)

    @staticmethod
    def fit(positions: np.ndarray) -> "PositionNormalizer":
        p = np.asarray(positions, np.float64)
        lo, hi = p.min(0), p.max(0)
        half = (hi - lo) / 2.0
        floor = max(0.05 * float(half.max()), 1e-3)
        return PositionNormalizer((hi + lo) / 2.0, np.maximum(half, floor))

    def to_dict(self) -> dict:
        return {"center": self.center.tolist(), "half": self.half.tolist()}

    @staticmethod
    def from_dict(d: dict) -> "PositionNormalizer":
        return PositionNormalizer(np.asarray(d["center"], np.float64), np.asarray(d["half"], np.float64))

    def normalize(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, np.float64) - self.center) / self.half

    def denormalize(self, p_n: np.ndarray) -> np.ndarray:
        return np.asarray(p_n, np.float64) * self.half + self.center

    def denormalize_torch(self, p_n: torch.Tensor) -> torch.Tensor:
        c = torch.as_tensor(self.center, dtype=p_n.dtype, device=p_n.device)
        h = torch.as_tensor(self.half, dtype=p_n.dtype, device=p_n.device)
        return p_n * h + c


def to_input_tensor(images_u8: np.ndarray | torch.Tensor, colour: str, jitter=None) -> torch.Tensor:
    """uint8 (B, H, W, 3) → normalised float (B, C, H, W); ``jitter`` (per image) is applied before gray."""
    x = torch.as_tensor(images_u8).permute(0, 3, 1, 2).float().div_(255.0)
    if jitter is not None:
        x = torch.stack([jitter(xi) for xi in x])
    if colour == "gray":
        from torchvision.transforms.functional import rgb_to_grayscale

        x = rgb_to_grayscale(x, 1)
        mean, std = GRAY_MEAN, GRAY_STD
    else:
        mean, std = IMAGENET_MEAN, IMAGENET_STD
    m = torch.tensor(mean).view(1, -1, 1, 1)
    s = torch.tensor(std).view(1, -1, 1, 1)
    return (x - m) / s


class PoseTensorDataset(torch.utils.data.Dataset):
    """In-memory images + targets; ``__getitem__`` returns (uint8 HWC image, p_metres, q, rendered)."""

    def __init__(self, images_u8: np.ndarray, positions: np.ndarray, quats: np.ndarray, rendered: np.ndarray):
        self.images = torch.from_numpy(images_u8)
        self.positions = torch.as_tensor(positions, dtype=torch.float32)
        self.quats = torch.as_tensor(quats, dtype=torch.float32)
        self.rendered = torch.from_numpy(np.asarray(rendered, bool))

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i):
        return self.images[i], self.positions[i], self.quats[i], self.rendered[i]
