"""Merge datasets into one training set with per-image provenance, and write train/val/test splits.

Merged layout = the shared dataset format, plus

- image names ``<tag>__<name>`` (``tag`` = the input dataset's name, made unique with ``_2``, ``_3``…;
  ``/`` in a name becomes ``__``), images hard-linked (copied across file systems);
- ``poses.csv`` extra columns ``dataset`` (tag), ``dataset_image`` (the name inside that dataset),
  ``dataset_kind`` (camera | nvs), then the inputs' own extra columns (union, empty where absent);
- ``provenance.json``: per input its path, name, kind, count, camera, T_body_camera, provenance and the
  sha256 of its poses.csv;
- ``images_mask.png`` when an input has a static-overlay mask: the AND of the inputs' masks (:func:`merged_mask`).

The merged ``kind`` is ``camera`` when every input is a camera set, else ``nvs``; the camera is the first
input's. Inputs whose intrinsics are not the same camera up to an image rescale
(``fx/W, fy/H, (cx+½)/W, (cy+½)/H``, distortion and lens model equal) are refused unless ``allow_mixed_cameras``.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from nvsaug.errors import ConfigError
from nvsaug.dataset import DatasetError, DatasetMeta, Poses, random_splits, read_dataset, read_poses_csv, write_dataset_files, write_splits
from nvsaug.files import atomic_write_json, confined_path, staging_dir

BASE_COLUMNS = ("dataset", "dataset_image", "dataset_kind")


@dataclass
class MergeConfig:
    link: str = "hardlink"              #: hardlink (copy when not possible) | copy | symlink
    allow_mixed_cameras: bool = False
    overwrite: bool = False
    name: str | None = None             #: merged dataset name (default: the folder name)

    def __post_init__(self):
        if self.link not in ("hardlink", "copy", "symlink"):
            raise ConfigError(f"link must be hardlink, copy or symlink, got {self.link!r}")


def _tag(name: str) -> str:
    t = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_.") or "ds"
    return t


def _norm_intrinsics(cam) -> np.ndarray:
    """Size-free intrinsics and the lens: ``fx/W, fy/H, (cx+½)/W, (cy+½)/H``, the distortion, and 1 for a fisheye."""
    return np.array([cam.fx / cam.width, cam.fy / cam.height, (cam.cx + 0.5) / cam.width,
                     (cam.cy + 0.5) / cam.height, *(list(cam.distortion) + [0.0] * 4)[:4], float(cam.is_fisheye)])


def _place(src: Path, dst: Path, how: str) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if how == "symlink":
        os.symlink(src.resolve(), dst)
        return
    if how == "hardlink":
        try:
            os.link(src, dst)
            return
        except OSError:
            pass
    shutil.copy2(src, dst)


def merge(inputs: list[Path], out: Path, conf: MergeConfig | None = None) -> Path:
    """Merge ``inputs`` into ``out`` (built under a temporary name, renamed when complete)."""
    conf = conf or MergeConfig()
    if len(inputs) < 1:
        raise ConfigError("merge needs at least one input dataset")
    out = Path(out)
    dss = [read_dataset(p) for p in inputs]
    extras = [read_poses_csv(Path(p) / "poses.csv", keep_extra=True)[1] for p in inputs]
    ref = dss[0].meta.camera
    for p, ds in zip(inputs, dss):
        if not np.allclose(_norm_intrinsics(ds.meta.camera), _norm_intrinsics(ref), rtol=1e-3, atol=1e-6) \
                and not conf.allow_mixed_cameras:
            raise DatasetError(Path(p) / "dataset.json", f"camera {asdict(ds.meta.camera)} is not the first "
                               f"input's camera {asdict(ref)} up to a rescale; pass --allow-mixed-cameras "
                               "to merge anyway", column="camera")
    tags, seen = [], {}
    for ds in dss:
        t = _tag(ds.meta.name)
        seen[t] = seen.get(t, 0) + 1
        tags.append(t if seen[t] == 1 else f"{t}_{seen[t]}")

    extra_cols: list[str] = []
    for ex in extras:
        extra_cols += [c for c in ex if c not in extra_cols and c not in BASE_COLUMNS]
    names, parts = [], []
    cols: dict[str, list] = {c: [] for c in (*BASE_COLUMNS, *extra_cols)}
    with staging_dir(out, overwrite=conf.overwrite) as tmp:
        for ds, tag, ex in zip(dss, tags, extras):
            for i, n in enumerate(ds.poses.images):
                new = f"{tag}__{n.replace('/', '__')}"
                _place(ds.image_path(n), confined_path(tmp / "images", new), conf.link)
                names.append(new)
                cols["dataset"].append(tag)
                cols["dataset_image"].append(n)
                cols["dataset_kind"].append(ds.meta.kind)
                for c in extra_cols:
                    cols[c].append(ex[c][i] if c in ex else "")
            parts.append(ds.poses)
        allp = Poses.concat(parts)
        poses = Poses(names, allp.t_ns, allp.positions, allp.quats)
        kind = "camera" if all(ds.meta.kind == "camera" for ds in dss) else "nvs"
        inputs_info = [{
            "tag": tag, "path": str(Path(p).resolve()), "name": ds.meta.name, "kind": ds.meta.kind,
            "count": len(ds.poses), "camera": asdict(ds.meta.camera),
            "T_body_camera": np.asarray(ds.meta.T_body_camera).tolist(), "provenance": ds.meta.provenance,
            "poses_sha256": hashlib.sha256((Path(p) / "poses.csv").read_bytes()).hexdigest(),
        } for p, ds, tag in zip(inputs, dss, tags)]
        atomic_write_json(tmp / "provenance.json", {"inputs": inputs_info})
        meta = DatasetMeta(conf.name or out.name, kind, ref, T_body_camera=dss[0].meta.T_body_camera,
                           provenance={"merged_from": [{"tag": i["tag"], "path": i["path"], "kind": i["kind"],
                                                        "count": i["count"]} for i in inputs_info],
                                       "provenance_file": "provenance.json",
                                       "per_image_columns": list(BASE_COLUMNS)})
        write_dataset_files(tmp, meta, poses, cols)
        keep = merged_mask(dss, ref)
        if keep is not None:
            from nvsaug.mask import MASK_NAME, write_mask

            write_mask(tmp / MASK_NAME, keep)
    return out


def merged_mask(dss, cam) -> np.ndarray | None:
    """The merged static-overlay mask at ``cam``'s size: the AND of the inputs' ``images_mask.png`` (each resized,
    nearest), None when no input has one. It covers the renders too: a pose regressor then sees the same blank
    where a real frame shows its clock (:func:`nvsaug.trainers.data.input_mask`)."""
    import cv2

    from nvsaug.mask import read_dataset_mask

    keep = None
    for ds in dss:
        c = ds.meta.camera
        m = read_dataset_mask(ds.root, c.width, c.height)
        if m is None:
            continue
        m = cv2.resize(m.astype(np.uint8), (cam.width, cam.height), interpolation=cv2.INTER_NEAREST) > 0
        keep = m if keep is None else keep & m
    return keep


def split(dataset: Path, mode: str = "random", fractions: tuple[float, float, float] = (0.6, 0.2, 0.2),
          seed: int = 0, test_datasets: tuple[str, ...] = (), val_datasets: tuple[str, ...] = (),
          val_fraction: float = 0.0) -> dict[str, list[str]]:
    """Write ``splits/{train,val,test}.txt``.

    ``random``: a seeded ``fractions`` split (the paper's interpolation test, 60/20/20).
    ``by-dataset``: images of ``test_datasets`` → test, of ``val_datasets`` → val, the rest → train, with
    ``val_fraction`` of train moved to val when no val datasets are named (the generalisation test).
    The dataset tags come from the merged ``dataset`` column.
    """
    dataset = Path(dataset)
    ds = read_dataset(dataset, check_images=False)
    names = ds.poses.images
    if mode == "random":
        sp = random_splits(names, fractions, seed)
    elif mode == "by-dataset":
        _, extra = read_poses_csv(dataset / "poses.csv", keep_extra=True)
        if "dataset" not in extra:
            raise DatasetError(dataset / "poses.csv", "no 'dataset' column: split by dataset needs a merged "
                               "dataset (`nvsaug merge`)", row=0, column="dataset")
        tags = extra["dataset"]
        known = sorted(set(tags))
        for t in (*test_datasets, *val_datasets):
            if t not in known:
                raise ConfigError(f"{dataset}: no dataset tagged {t!r}; tags are {known}")
        if not test_datasets:
            raise ConfigError("split by dataset needs at least one test dataset (--test D3)")
        test = [n for n, t in zip(names, tags) if t in test_datasets]
        val = [n for n, t in zip(names, tags) if t in val_datasets]
        train = [n for n, t in zip(names, tags) if t not in test_datasets and t not in val_datasets]
        if not val_datasets and val_fraction > 0:
            s = random_splits(train, (1 - val_fraction, val_fraction, 0.0), seed)
            train, val = s["train"], s["val"]
        sp = {"train": train, "val": val, "test": test}
    else:
        raise ConfigError(f"split mode must be 'random' or 'by-dataset', got {mode!r}")
    write_splits(dataset, sp)
    return sp


def run(conf, datasets: Sequence[Path | str], out: Path | str) -> Path:
    """Merge ``datasets`` into ``out``; → ``out``."""
    from dataclasses import replace

    from nvsaug import stage

    config = {k: v for k, v in asdict(conf).items() if k != "overwrite"}
    return stage.run("merge", out, config, {"datasets": [Path(d) for d in datasets]},
                     lambda dst: merge(list(datasets), dst, replace(conf, overwrite=False, name=conf.name or Path(out).name)),
                     overwrite=conf.overwrite)
