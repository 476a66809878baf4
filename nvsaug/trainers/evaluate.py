"""Evaluation of a pose model on a dataset (library entry :func:`main`, CLI ``nvsaug eval-pose``).

Writes into ``EVAL/``:

- ``predictions.csv``  ``image,x,y,z,qw,qx,qy,qz,px,py,pz,pqw,pqx,pqy,pqz,pos_err_m,ang_err_deg``
  (truth, prediction, errors; ``ang_err_deg`` from :func:`nvsaug.geometry.quat_angle_deg`, the exact θ);
- ``predictions_mc.csv`` (only with ``mc_samples > 0``) ``image,t_ns,sx,sy,sz,srx,sry,srz`` MC-dropout stds
  (metres, radians; see :mod:`nvsaug.trainers.predict`);
- ``metrics.json``  median/mean/p95 of the position (m) and angular (deg) errors, ``d_m``,
  ``L_m = median L_p + d·median θ`` (θ in rad) and ``median_L_m`` (median of per-image ``L_p + d·θ``),
  inference time per image (ms) at batch 1 and batched, with the device;
- ``cdf_position.png``, ``cdf_orientation.png``  empirical CDFs of the errors.
"""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path

import numpy as np

from nvsaug.dataset import dataset_files, read_dataset
from nvsaug.files import atomic_write_figure, atomic_write_json, atomic_write_text
from nvsaug.geometry import quat_angle_deg

PRED_HEADER = ["image", "x", "y", "z", "qw", "qx", "qy", "qz", "px", "py", "pz", "pqw", "pqx", "pqy", "pqz",
               "pos_err_m", "ang_err_deg"]


def pose_errors(p_true, q_true, p_pred, q_pred) -> tuple[np.ndarray, np.ndarray]:
    """(position error m, angular error deg) per row; the angle is the exact θ of docs/conventions.md."""
    return (np.linalg.norm(np.asarray(p_true) - np.asarray(p_pred), axis=1),
            quat_angle_deg(np.asarray(q_true), np.asarray(q_pred)))


def error_metrics(pos_err: np.ndarray, ang_err_deg: np.ndarray, d: float) -> dict:
    rad = np.radians(ang_err_deg)
    med_p, med_a = float(np.median(pos_err)), float(np.median(ang_err_deg))
    return {
        "n_images": int(len(pos_err)),
        "median_pos_err_m": med_p, "median_ang_err_deg": med_a,
        "mean_pos_err_m": float(np.mean(pos_err)), "mean_ang_err_deg": float(np.mean(ang_err_deg)),
        "p95_pos_err_m": float(np.percentile(pos_err, 95)), "p95_ang_err_deg": float(np.percentile(ang_err_deg, 95)),
        "d_m": float(d), "L_m": med_p + float(d) * float(np.radians(med_a)),
        "median_L_m": float(np.median(pos_err + d * rad)), "mean_L_m": float(np.mean(pos_err + d * rad)),
    }


def write_predictions_csv(path: Path, images, p_true, q_true, p_pred, q_pred, pos_err, ang_err) -> Path:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(PRED_HEADER)
    for i, name in enumerate(images):
        w.writerow([name] + [repr(float(v)) for v in (*p_true[i], *q_true[i], *p_pred[i], *q_pred[i])]
                   + [repr(float(pos_err[i])), repr(float(ang_err[i]))])
    return atomic_write_text(path, buf.getvalue())


def plot_cdfs(out: Path, pos_err: np.ndarray, ang_err: np.ndarray, label: str = "") -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for err, fname, xlabel in ((pos_err, "cdf_position.png", "position error (m)"),
                               (ang_err, "cdf_orientation.png", "orientation error (deg)")):
        fig, ax = plt.subplots(figsize=(5, 3.5), dpi=100)
        x = np.sort(err)
        ax.step(x, np.arange(1, len(x) + 1) / len(x), where="post", label=label or None)
        ax.axvline(np.median(err), ls="--", lw=0.8, color="gray")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fraction of images")
        ax.set_ylim(0, 1.01)
        ax.grid(alpha=0.3)
        if label:
            ax.legend(loc="lower right")
        fig.tight_layout()
        paths.append(atomic_write_figure(fig, out / fname))
    return paths


def time_inference(model, conf, norm, images_u8: np.ndarray, batch_size: int, device, n_single: int = 20) -> dict:
    """ms per image: batch 1 over up to ``n_single`` images (after one warm-up) and batched over all."""
    from nvsaug.trainers.predict import predict_arrays

    predict_arrays(model, conf, norm, images_u8[:1], 0, 1, device)  # warm-up
    k = min(n_single, len(images_u8))
    *_, s1 = predict_arrays(model, conf, norm, images_u8[:k], 0, 1, device)
    *_, sb = predict_arrays(model, conf, norm, images_u8, 0, batch_size, device)
    return {"inference_ms_per_image_batch1": 1e3 * s1 / k, "inference_ms_per_image_batched": 1e3 * sb / len(images_u8),
            "inference_batch_size": int(batch_size), "inference_device": str(device),
            "inference_note": "preprocessing + forward passes on decoded, resized images (no disk I/O)"}


def evaluate(model_dir: Path | str, dataset: str | Path, out: Path | str, mc_samples: int = 0, device: str = "auto",
             batch_size: int = 32, d: float | None = None, split: str | None = None, timing: bool = True) -> Path:
    """Evaluate ``model_dir`` on ``dataset`` (``PATH`` or ``PATH:SPLIT``) into ``out`` (always computes); → ``out``."""
    from nvsaug.trainers.checkpoint import load_model, resolve_device
    from nvsaug.trainers.data import load_images, parse_dataset_arg
    from nvsaug.trainers.predict import predict_arrays

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path, sp = parse_dataset_arg(dataset)
    split = split or sp
    ds = read_dataset(path)
    poses = ds.poses
    if split:
        idx = poses.index()
        poses = poses.subset([idx[n] for n in ds.split(split)])
    dev = resolve_device(device)
    model, conf, norm = load_model(model_dir, dev)
    d = conf.d if d is None else float(d)
    imgs = load_images([ds.image_path(n) for n in poses.images], conf.image_size, progress=True)
    t0 = time.perf_counter()
    p, q, ps, rs, secs = predict_arrays(model, conf, norm, imgs, mc_samples, batch_size, dev)
    pos_err, ang_err = pose_errors(poses.positions, poses.quats, p, q)
    write_predictions_csv(out / "predictions.csv", poses.images, poses.positions, poses.quats, p, q, pos_err, ang_err)
    if mc_samples > 0:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["image", "t_ns", "sx", "sy", "sz", "srx", "sry", "srz"])
        for i, n in enumerate(poses.images):
            w.writerow([n, int(poses.t_ns[i])] + [repr(float(v)) for v in (*ps[i], *rs[i])])
        atomic_write_text(out / "predictions_mc.csv", buf.getvalue())
    metrics = error_metrics(pos_err, ang_err, d)
    metrics.update({"model": str(model_dir), "dataset": str(path), "split": split, "config": conf.name,
                    "arch": conf.arch, "backbone": conf.backbone, "colour": conf.colour, "loss": conf.loss,
                    "mc_samples": int(mc_samples), "seconds_per_image_predict": secs / max(len(imgs), 1),
                    "eval_wall_s": time.perf_counter() - t0})
    if mc_samples > 0:
        metrics["mean_position_std_m"] = float(np.mean(ps))
        metrics["mean_rotation_std_deg"] = float(np.degrees(np.mean(rs)))
    if timing:
        metrics.update(time_inference(model, conf, norm, imgs, batch_size, dev))
    atomic_write_json(out / "metrics.json", metrics)
    plot_cdfs(out, pos_err, ang_err, f"{conf.name} on {ds.meta.name}")
    return out


def main(model_dir: Path | str, dataset: str | Path, out: Path | str, mc_samples: int = 0, device: str = "auto",
         batch_size: int = 32, d: float | None = None, split: str | None = None, timing: bool = True,
         overwrite: bool = False) -> Path:
    """The eval-pose stage (:mod:`nvsaug.stage`): :func:`evaluate` into ``out``; → ``out``. A rerun with the same
    model, frames and options returns at once; an ``out`` made from others is replaced only with ``overwrite``."""
    from nvsaug import stage
    from nvsaug.trainers.checkpoint import model_file
    from nvsaug.trainers.data import parse_dataset_arg

    path, sp = parse_dataset_arg(dataset)
    root = Path(path)
    read_dataset(root, check_images=False)  # bad input is named before the output folder is looked at
    config = {"dataset": str(dataset), "split": split or sp, "mc_samples": int(mc_samples), "batch_size": batch_size,
              "d": d, "timing": timing}  # the device is not a result parameter
    inputs = {"model": model_file(model_dir),
              "dataset": dataset_files(root)}
    return stage.run("eval-pose", out, config, inputs,
                     lambda dst: evaluate(model_dir, dataset, dst, mc_samples=mc_samples, device=device,
                                          batch_size=batch_size, d=d, split=split, timing=timing),
                     overwrite=overwrite)


def read_metrics(eval_dir: Path | str) -> dict:
    return json.loads((Path(eval_dir) / "metrics.json").read_text())
