"""Conversions between the shared dataset format and other tools' formats.

- **Cambridge Landmarks** (the format PoseNet-family code reads): ``dataset_train.txt`` /
  ``dataset_test.txt``, three header lines then ``<image path> X Y Z W P Q R`` per image. As in the
  original Cambridge files (exported from VisualSFM NVM), ``X Y Z`` is the camera centre ``t_wc``
  and ``W P Q R`` is the quaternion of the **world-to-camera** rotation ``R_cw`` (scalar first).
- **nerfstudio / instant-ngp** ``transforms.json``: camera-to-world matrices in OpenGL camera axes
  (x right, y up, looking along −z) — converted with :func:`nvsaug.geometry.opencv_to_opengl`.

``nvsaug export`` (:func:`main`) is a stage of :mod:`nvsaug.stage`: it writes one folder (default
``<DATASET>_<format>`` beside the dataset) whose image paths point back at the dataset's ``images/``, and a rerun
with the same dataset and format returns at once.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np

from nvsaug import stage
from nvsaug.errors import ConfigError
from nvsaug.dataset import Camera, Dataset, DatasetError, DatasetMeta, Poses, read_dataset, read_split, write_dataset_files
from nvsaug.files import check_name, confined_path, atomic_write_json, atomic_write_text, staging_dir
from nvsaug.geometry import T_to_pose, opencv_to_opengl, opengl_to_opencv, quat_conjugate

CAMBRIDGE_HEADER = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"


# --------------------------------------------------------------------------------------------
# Cambridge Landmarks
# --------------------------------------------------------------------------------------------


def cambridge_lines(dataset: Dataset, names: list[str], image_prefix: str = "images/") -> str:
    idx = dataset.poses.index()
    out = [CAMBRIDGE_HEADER]
    for n in names:
        i = idx[n]
        c = dataset.poses.positions[i]
        q_cw = quat_conjugate(dataset.poses.quats[i])
        q_cw = q_cw if q_cw[0] >= 0 else -q_cw
        out.append(f"{image_prefix}{n} " + " ".join(f"{v:.9g}" for v in (*c, *q_cw)) + "\n")
    return "".join(out)


def export_cambridge(dataset_dir: Path | str, out_dir: Path | str | None = None,
                     paths_from: Path | str | None = None) -> tuple[Path, Path]:
    """Write ``dataset_train.txt`` (train + val splits) and ``dataset_test.txt`` (test split).

    Without splits every image goes to ``dataset_train.txt`` and ``dataset_test.txt`` is empty.
    Image paths are relative to ``paths_from`` (default ``out_dir``, which defaults to the dataset folder:
    ``images/<name>``).
    """
    ds = read_dataset(dataset_dir)
    out_dir = Path(out_dir) if out_dir is not None else ds.root
    if (ds.root / "splits" / "train.txt").is_file():
        train = read_split(ds.root, "train")
        if (ds.root / "splits" / "val.txt").is_file():
            train += read_split(ds.root, "val")
        test = read_split(ds.root, "test") if (ds.root / "splits" / "test.txt").is_file() else []
    else:
        train, test = list(ds.poses.images), []
    prefix = os.path.relpath(ds.image_dir, paths_from or out_dir).replace(os.sep, "/") + "/"
    p_train = atomic_write_text(out_dir / "dataset_train.txt", cambridge_lines(ds, train, prefix))
    p_test = atomic_write_text(out_dir / "dataset_test.txt", cambridge_lines(ds, test, prefix))
    return p_train, p_test


def read_cambridge(path: Path | str) -> Poses:
    """Read a Cambridge ``dataset_*.txt`` back into camera-to-world poses (t_ns = row index)."""
    path = Path(path)
    names, pos, quats = [], [], []
    for r, line in enumerate(path.read_text().splitlines()[3:], start=4):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 8:
            raise DatasetError(path, f"expected '<image> X Y Z W P Q R' (8 fields), got {len(parts)}", row=r)
        try:
            vals = [float(v) for v in parts[1:]]
        except ValueError:
            raise DatasetError(path, "non-numeric pose value", row=r) from None
        names.append(parts[0])
        pos.append(vals[:3])
        quats.append(quat_conjugate(np.array(vals[3:])))
    return Poses(names, np.arange(len(names)), np.array(pos).reshape(-1, 3), np.array(quats).reshape(-1, 4))


# --------------------------------------------------------------------------------------------
# nerfstudio / instant-ngp transforms.json
# --------------------------------------------------------------------------------------------


def export_transforms(dataset_dir: Path | str, out_path: Path | str | None = None,
                      paths_from: Path | str | None = None) -> Path:
    """Write a nerfstudio ``transforms.json`` (OPENCV camera model, OpenGL camera-to-world matrices); image
    paths are relative to ``paths_from`` (default: the file's folder)."""
    ds = read_dataset(dataset_dir)
    out_path = Path(out_path) if out_path is not None else ds.root / "transforms.json"
    cam = ds.meta.camera
    k1, k2, p1, p2 = (list(cam.distortion) + [0.0] * 4)[:4]
    rel = os.path.relpath(ds.image_dir, paths_from or out_path.parent).replace(os.sep, "/")
    frames = []
    for name, T in zip(ds.poses.images, ds.poses.matrices()):
        frames.append({"file_path": f"{rel}/{name}", "transform_matrix": opencv_to_opengl(T).tolist()})
    doc = {
        "camera_model": "OPENCV",
        "fl_x": cam.fx, "fl_y": cam.fy, "cx": cam.cx, "cy": cam.cy, "w": cam.width, "h": cam.height,
        "k1": k1, "k2": k2, "p1": p1, "p2": p2,
        "frames": frames,
    }
    return atomic_write_json(out_path, doc)


EXPORT_FORMATS = ("cambridge", "nerfstudio")


def main(dataset_dir: Path | str, fmt: str, out: Path | str | None = None, overwrite: bool = False) -> Path:
    """``nvsaug export``: ``dataset_train.txt`` + ``dataset_test.txt`` (cambridge) or ``transforms.json``
    (nerfstudio) in folder ``out`` (default ``<DATASET>_<fmt>`` beside the dataset), under the stage rule
    (:func:`nvsaug.stage.run`: same dataset and format → nothing to do). → ``out``."""
    if fmt not in EXPORT_FORMATS:
        raise ConfigError(f"--format must be one of {', '.join(EXPORT_FORMATS)}, got {fmt!r}")
    ds_dir = Path(dataset_dir)
    read_dataset(ds_dir, check_images=False)  # a clear error before anything is written
    out = Path(out) if out is not None else ds_dir.parent / f"{ds_dir.name}_{fmt}"

    def build(dst: Path) -> None:
        dst.mkdir(parents=True)
        if fmt == "cambridge":
            export_cambridge(ds_dir, dst, paths_from=out)
        else:
            export_transforms(ds_dir, dst / "transforms.json", paths_from=out)

    inputs = {"dataset": [ds_dir / n for n in ("dataset.json", "poses.csv", "splits")]}
    return stage.run("export", out, {"format": fmt}, inputs, build, overwrite=overwrite)


def _camera_from_transforms(d: dict, path: Path, first_image: Path | None) -> Camera:
    w, h = d.get("w"), d.get("h")
    if (w is None or h is None) and first_image is not None:
        from nvsaug.files import check_header

        w, h = check_header(Path(first_image).read_bytes(), first_image)  # the header only, nothing decoded
    if w is None or h is None:
        raise DatasetError(path, "no 'w'/'h' and no readable image to take the size from", column="w")
    w, h = int(w), int(h)
    fx = d.get("fl_x")
    fy = d.get("fl_y")
    if fx is None and "camera_angle_x" in d:
        fx = 0.5 * w / math.tan(0.5 * float(d["camera_angle_x"]))
    if fy is None and "camera_angle_y" in d:
        fy = 0.5 * h / math.tan(0.5 * float(d["camera_angle_y"]))
    if fx is None:
        raise DatasetError(path, "no focal length: need 'fl_x' or 'camera_angle_x'", column="fl_x")
    fy = fx if fy is None else fy
    dist = [float(d.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2")]
    return Camera(w, h, float(fx), float(fy), float(d.get("cx", w / 2)), float(d.get("cy", h / 2)), dist,
                  "OPENCV" if any(dist) else "PINHOLE")


def _resolve_frame_image(base: Path, file_path: str) -> Path | None:
    # lexical, not resolve(): the frame's name is its path under ``base``, also when a folder on the way is a link
    p = Path(os.path.normpath(base / file_path)) if not os.path.isabs(file_path) else Path(file_path)
    if p.is_file():
        return p
    for ext in (".png", ".jpg", ".jpeg", ".JPG", ".PNG"):  # NeRF-synthetic style paths omit the extension
        if p.with_name(p.name + ext).is_file():
            return p.with_name(p.name + ext)
    return None


def import_transforms(transforms_json: Path | str, out: Path | str, copy_images: bool = False,
                      overwrite: bool = False) -> tuple[Dataset, int]:
    """Import a nerfstudio / instant-ngp ``transforms.json`` as a dataset of kind ``camera``.

    Frames whose image file is missing are skipped and counted (returned with the dataset).
    Rotations are re-orthonormalised (SVD); the world frame stays the file's own (not ENU).
    Images are symlinked (or copied with ``copy_images``); ``t_ns`` is the frame's row index.
    """
    path = Path(transforms_json)
    if not path.is_file():
        raise DatasetError(path, "file not found")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(path, f"invalid JSON at line {e.lineno}: {e.msg}") from None
    frames = d.get("frames")
    if not isinstance(frames, list) or not frames:
        raise DatasetError(path, "no 'frames' list", column="frames")
    base = path.parent
    found: list[tuple[int, Path, np.ndarray]] = []
    missing = 0
    for r, fr in enumerate(frames):
        if "file_path" not in fr or "transform_matrix" not in fr:
            raise DatasetError(path, "frame needs 'file_path' and 'transform_matrix'", row=r, column="frames")
        M = np.asarray(fr["transform_matrix"], dtype=np.float64)
        if M.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(M)):
            raise DatasetError(path, f"transform_matrix must be a finite 4x4, got shape {M.shape}", row=r,
                               column="transform_matrix")
        fp = str(fr["file_path"])
        rel = os.path.normpath(fp).replace(os.sep, "/")
        check_name(rel, path, r, column="file_path", root=base)  # images stay inside the transforms.json folder
        img = _resolve_frame_image(base, rel)
        if img is None:
            missing += 1
            continue
        U, _, Vt = np.linalg.svd(M[:3, :3])
        T = np.eye(4)
        T[:3, :3] = U @ Vt
        T[:3, 3] = M[:3, 3]
        found.append((r, img, opengl_to_opencv(T)))
    if not found:
        raise DatasetError(path, f"none of the {len(frames)} frames has an image file next to it")
    cam = _camera_from_transforms(d, path, found[0][1])
    names = []
    for _, img, _ in found:
        rel = os.path.relpath(img, base).replace(os.sep, "/")
        names.append((rel[len("images/"):] if rel.startswith("images/") else rel).replace("/", "_"))
    pos, quats = T_to_pose(np.stack([T for _, _, T in found]))
    poses = Poses(names, np.array([r for r, _, _ in found], np.int64), pos, quats)
    meta = DatasetMeta(name=path.parent.name, kind="camera", camera=cam, world_frame=f"transforms.json ({path.name})",
                       provenance={"source": str(path.resolve()), "frames_listed": len(frames),
                                   "frames_missing_image": missing})
    out = Path(out)
    with staging_dir(out, overwrite=overwrite) as tmp:
        (tmp / "images").mkdir()
        for name, (_, img, _) in zip(names, found):
            dst = confined_path(tmp / "images", name)
            if copy_images:
                shutil.copy2(img, dst)
            else:
                os.symlink(img.resolve(), dst)
        write_dataset_files(tmp, meta, poses)
    return read_dataset(out), missing
