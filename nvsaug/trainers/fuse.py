"""The fuse stage: pose regressor (MC dropout) + compass + altimeter → EKF trajectory.

Library entry :func:`main`, the stage (CLI ``nvsaug fuse MODEL DATASET --out FUSED/``; :func:`fuse` computes). Inputs: a model folder from
``nvsaug train-pose`` and a dataset (``PATH`` or ``PATH:SPLIT``) whose frames are filtered in ``t_ns`` order.
Sensors come from the dataset's optional ``sensors.csv`` (columns of :data:`nvsaug.dataset.SENSOR_COLUMNS`):

- compass ``compass_qw..qz`` = body orientation in ENU → camera ``q_wc = q_wb ⊗ q_bc`` (``T_body_camera``);
- altimeter ``altimeter_range`` → body ``z = range + seabed_z`` (``--seabed-z``, else a ``seabed_z`` column,
  else ``dataset.json`` provenance ``seabed_z``); the filter maps body z to the camera centre (lever arm).

A missing file, column, value (empty/NaN), a non-unit compass quaternion, or a reading whose ``*_dt_ns``
exceeds ``max_sensor_gap_s`` is treated as "no reading" for that frame and counted in ``metrics.json``.

Writes into ``FUSED/``:

- ``poses.csv``      fused camera-to-world poses (shared format) + ``std_x,std_y,std_z`` (m), ``std_rot_deg``,
  ``source`` (``ekf`` or ``regressor`` before the filter has initialised) and the gate outcome per channel;
- ``regressor.csv``  the raw regressor prediction with its MC-dropout stds ``sx..sz`` (m), ``srx..srz`` (rad),
  reused on a rerun with the same model, data and ``mc_samples`` (``regressor.json`` holds the key);
- ``metrics.json``   ``raw`` and ``fused``: the metrics of ``nvsaug eval-pose`` (median/mean/p95 position error
  m, angle error deg, ``L = L_p + d·L_θ``); gate counts per channel; timing per frame: ``predict`` with MC
  dropout, the filter, and with ``time_baseline`` the plain prediction (what eval-pose pays) and the ratio;
- ``tune.json``      with ``tune``: the process-noise grid and the score of each point on the validation set;
- ``trajectory_3d.png``, ``trajectory_top.png``  truth, regressor and EKF.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from nvsaug.errors import ConfigError
from nvsaug.dataset import Dataset, DatasetError, Poses, read_dataset, read_poses_csv, read_sensors_csv, write_poses_csv
from nvsaug.files import atomic_write_figure, atomic_write_json
from nvsaug.geometry import invert_T, matrix_to_quat, quat_canonical, quat_multiply
from nvsaug.trainers.ekf import (
    ACCEPTED,
    CHANNELS,
    MISSING,
    REJECTED,
    RESET,
    EKFConfig,
    FilterResult,
    FrameMeasurements,
    grid_search,
    run_filter,
)
from nvsaug.trainers.evaluate import error_metrics, pose_errors

STATUS_NAMES = {MISSING: "missing", REJECTED: "rejected", ACCEPTED: "used", RESET: "reset"}
TUNE_METRICS = ("mean_L_m", "median_L_m", "mean_pos_err_m", "median_pos_err_m")


@dataclass
class FuseConfig:
    """Options of ``nvsaug fuse`` (the EKF's own tuning is in :class:`EKFConfig`)."""

    mc_samples: int = 100             # MC-dropout samples per image (0: no spread → EKFConfig defaults)
    compass_std_deg: float = 1.0      # compass 1σ per axis (sensor specification)
    altimeter_std_m: float = 0.05     # altimeter 1σ
    use_compass: bool = True
    use_altimeter: bool = True
    use_regressor_rotation: bool = True
    seabed_z: float | None = None     # None: sensors.csv column or dataset.json provenance
    max_sensor_gap_s: float = 0.5     # readings interpolated over a larger gap are not used
    d_m: float | None = None          # d of L = L_p + d·L_θ; None: the model's d
    device: str = "auto"
    batch_size: int = 32
    ekf: EKFConfig = field(default_factory=EKFConfig)
    tune_accel_psd: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
    tune_ang_accel_psd: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
    tune_metric: str = "mean_L_m"
    time_baseline: bool = False       # also time the plain prediction (eval-pose) for the ratio
    timing_repeats: int = 3

    def validate(self) -> "FuseConfig":
        if self.mc_samples < 0:
            raise ConfigError(f"mc_samples must be >= 0, got {self.mc_samples}")
        if self.compass_std_deg <= 0 or self.altimeter_std_m <= 0:
            raise ConfigError("compass and altimeter std must be > 0 (they are the sensors' 1σ)")
        if self.tune_metric not in TUNE_METRICS:
            raise ConfigError(f"tune_metric must be one of {TUNE_METRICS}, got {self.tune_metric!r}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------


def load_frames(dataset: str | Path) -> tuple[Dataset, str | None]:
    """Dataset ``PATH`` or ``PATH:SPLIT`` → a Dataset whose poses are that split's rows in ``t_ns`` order."""
    from nvsaug.trainers.data import parse_dataset_arg

    path, split = parse_dataset_arg(dataset)
    ds = read_dataset(path)
    poses = ds.poses
    if split:
        idx = poses.index()
        poses = poses.subset([idx[n] for n in ds.split(split)])
    if len(poses) == 0:
        raise DatasetError(path, f"no frames selected (split={split!r}); check poses.csv / splits/")
    order = np.argsort(poses.t_ns, kind="stable")
    return Dataset(ds.root, ds.meta, poses.subset(order)), split


@dataclass
class SensorReadings:
    compass_quat: np.ndarray | None   # (N,4) camera orientation, NaN rows = no reading
    altitude: np.ndarray | None       # (N,) body z (m), NaN = no reading
    info: dict


def read_sensors(ds: Dataset, conf: FuseConfig) -> SensorReadings:
    """Compass (as camera orientation) and altimeter (as body z) at each frame of ``ds``; see module doc."""
    n = len(ds.poses)
    info: dict = {"file": None, "compass": "off" if not conf.use_compass else "absent",
                  "altimeter": "off" if not conf.use_altimeter else "absent", "skipped": {}}
    path = ds.sensors_path()
    if not (conf.use_compass or conf.use_altimeter):
        return SensorReadings(None, None, info)
    if not path.is_file():
        info["note"] = f"{path} not found: fusing the regressor alone"
        return SensorReadings(None, None, info)
    info["file"] = str(path)
    cols = read_sensors_csv(path)
    by_name = {nm: i for i, nm in enumerate(cols["image"])}
    by_t: dict[int, int] = {}
    for i, t in enumerate(cols["t_ns"]):
        by_t.setdefault(int(t), i)
    rows = np.array([by_name.get(nm, by_t.get(int(t), -1)) for nm, t in zip(ds.poses.images, ds.poses.t_ns)])
    matched = rows >= 0
    info["frames_without_sensor_row"] = int(np.sum(~matched))
    gap_ns = conf.max_sensor_gap_s * 1e9

    def column(name: str) -> np.ndarray:
        v = np.full(n, np.nan)
        v[matched] = np.asarray(cols[name], dtype=np.float64)[rows[matched]]
        return v

    def gap_ok(sensor: str) -> np.ndarray:
        c = f"{sensor}_dt_ns"
        if c not in cols:
            return np.ones(n, dtype=bool)
        ok = column(c) <= gap_ns
        info["skipped"][f"{sensor}_gap"] = int(np.sum(matched & ~ok))
        return ok

    compass = None
    if conf.use_compass:
        qcols = ["compass_qw", "compass_qx", "compass_qy", "compass_qz"]
        if all(c in cols for c in qcols):
            qb = np.stack([column(c) for c in qcols], axis=1)
            norm = np.linalg.norm(qb, axis=1)
            good = np.isfinite(norm) & (np.abs(norm - 1.0) < 1e-2) & gap_ok("compass")
            info["skipped"]["compass_invalid"] = int(np.sum(matched & np.isfinite(norm) & (np.abs(norm - 1) >= 1e-2)))
            q_bc = matrix_to_quat(ds.meta.T_body_camera[:3, :3])
            compass = np.full((n, 4), np.nan)
            if np.any(good):
                compass[good] = quat_canonical(quat_multiply(qb[good] / norm[good, None], q_bc))
            info["compass"] = f"{int(np.sum(good))} readings"
        else:
            info["compass"] = f"no columns {qcols} in {path.name}"
    altitude = None
    if conf.use_altimeter:
        if "altimeter_range" in cols:
            seabed, src = conf.seabed_z, "option"
            if seabed is None and "seabed_z" in cols:
                seabed, src = column("seabed_z"), "sensors.csv"
            if seabed is None and ds.meta.provenance.get("seabed_z") is not None:
                seabed, src = float(ds.meta.provenance["seabed_z"]), "dataset.json provenance"
            if seabed is None:
                info["altimeter"] = ("seabed_z unknown (no --seabed-z, no seabed_z column, none in dataset.json "
                                     "provenance): altimeter not used")
            else:
                altitude = column("altimeter_range") + seabed
                altitude[~gap_ok("altimeter")] = np.nan
                info["altimeter"] = f"{int(np.sum(np.isfinite(altitude)))} readings"
                info["seabed_z_from"] = src
        else:
            info["altimeter"] = f"no column 'altimeter_range' in {path.name}"
    return SensorReadings(compass, altitude, info)


# --------------------------------------------------------------------------------------------
# Regressor predictions (cached)
# --------------------------------------------------------------------------------------------


def _file_key(p: Path) -> str:
    """The file's content digest (:mod:`nvsaug.stage`), not its path or modification time."""
    from nvsaug.stage import digest, manifest

    return digest(manifest(p))




def predictions(model: Path, ds: Dataset, mc_samples: int, device: str, batch_size: int,
                cache_dir: Path | None = None):
    """``nvsaug.trainers.predict.predict`` on ``ds``, cached as ``cache_dir/regressor.csv`` (+ ``.json``)."""
    from nvsaug.trainers.predict import PosePrediction, predict

    from nvsaug.trainers.checkpoint import model_file

    key = {"model": _file_key(model_file(model)), "poses": _file_key(ds.root / "poses.csv"),
           "images": list(ds.poses.images), "mc_samples": int(mc_samples)}
    if cache_dir is not None:
        kp, cp = cache_dir / "regressor.json", cache_dir / "regressor.csv"
        if kp.is_file() and cp.is_file():
            saved = json.loads(kp.read_text())
            if saved.get("key") == key:
                poses, extra = read_poses_csv(cp, keep_extra=True)
                std = lambda cs: (np.array([[float(extra[c][i]) for c in cs] for i in range(len(poses))])  # noqa: E731
                                  if mc_samples > 0 else None)
                return PosePrediction(poses.images, poses.t_ns, poses.positions, poses.quats,
                                      std(["sx", "sy", "sz"]), std(["srx", "sry", "srz"]),
                                      float(saved["seconds_per_image"]))
    pred = predict(Path(model), ds, mc_samples=mc_samples, device=device, batch_size=batch_size)
    if list(pred.images) != list(ds.poses.images):
        raise ValueError("predict() returned the frames in another order than the dataset rows")
    if cache_dir is not None:
        extra = {}
        if pred.position_std is not None:
            for k, c in enumerate(("sx", "sy", "sz")):
                extra[c] = [repr(float(v)) for v in pred.position_std[:, k]]
            for k, c in enumerate(("srx", "sry", "srz")):
                extra[c] = [repr(float(v)) for v in pred.rotation_std_rad[:, k]]
        write_poses_csv(cache_dir / "regressor.csv", Poses(list(pred.images), pred.t_ns, pred.position, pred.quat),
                        extra)
        atomic_write_json(cache_dir / "regressor.json", {"key": key, "seconds_per_image": pred.seconds_per_image})
    return pred


def time_predict(model: Path, ds: Dataset, mc_samples: int, device: str, batch_size: int,
                 repeats: int = 3, max_images: int = 64) -> dict:
    """Seconds per image of the plain prediction (eval-pose) and of the MC-dropout prediction (fuse) on the
    same decoded images, after a warm-up; best of ``repeats``."""
    from nvsaug.trainers.checkpoint import load_model, resolve_device
    from nvsaug.trainers.data import load_images
    from nvsaug.trainers.predict import predict_arrays

    dev = resolve_device(device)
    net, mconf, norm = load_model(model, dev)
    names = ds.poses.images[:max_images]
    imgs = load_images([ds.image_path(n) for n in names], mconf.image_size)
    predict_arrays(net, mconf, norm, imgs[:1], max(mc_samples, 1), batch_size, dev)  # warm-up
    plain, mc = [], []
    for _ in range(max(repeats, 1)):
        plain.append(predict_arrays(net, mconf, norm, imgs, 0, batch_size, dev)[-1] / len(imgs))
        mc.append(predict_arrays(net, mconf, norm, imgs, mc_samples, batch_size, dev)[-1] / len(imgs))
    return {"device": str(dev), "images": len(imgs), "batch_size": batch_size,
            "predict_plain_s_per_image": min(plain), "predict_mc_s_per_image": min(mc)}


# --------------------------------------------------------------------------------------------
# Filter, metrics, plots
# --------------------------------------------------------------------------------------------


def measurements(pred, sensors: SensorReadings, ds: Dataset, conf: FuseConfig) -> FrameMeasurements:
    """Per-frame filter inputs; ``t_cb`` = body origin in the camera frame (translation of ``T_bc⁻¹``)."""
    return FrameMeasurements(
        t_ns=pred.t_ns, position=pred.position, position_std=pred.position_std,
        quat=pred.quat if conf.use_regressor_rotation else None,
        rotation_std=pred.rotation_std_rad if conf.use_regressor_rotation else None,
        compass_quat=sensors.compass_quat,
        compass_std_rad=np.radians(conf.compass_std_deg) if sensors.compass_quat is not None else None,
        altitude=sensors.altitude, altitude_std=conf.altimeter_std_m if sensors.altitude is not None else None,
        t_cb=invert_T(ds.meta.T_body_camera)[:3, 3],
    )


def fused_poses(res: FilterResult, pred) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, quat, from_ekf mask): the EKF posterior, the raw prediction before initialisation."""
    ok = np.all(np.isfinite(res.position), axis=1)
    p = np.where(ok[:, None], res.position, pred.position)
    q = np.where(ok[:, None], np.nan_to_num(res.quat), pred.quat)
    return p, quat_canonical(q), ok


def metrics_of(ds: Dataset, p, q, d: float) -> dict:
    pe, ae = pose_errors(ds.poses.positions, ds.poses.quats, p, q)
    return error_metrics(pe, ae, d)


def tune_process_noise(meas: FrameMeasurements, pred, ds: Dataset, conf: FuseConfig, d: float
                       ) -> tuple[EKFConfig, list[dict]]:
    """Grid over ``accel_psd × ang_accel_psd`` scored by ``conf.tune_metric`` of the fused poses on ``ds``."""

    def score(res: FilterResult) -> float:
        p, q, _ = fused_poses(res, pred)
        return metrics_of(ds, p, q, d)[conf.tune_metric]

    return grid_search(meas, conf.ekf, {"accel_psd": conf.tune_accel_psd,
                                        "ang_accel_psd": conf.tune_ang_accel_psd}, score)


def plot_trajectories(out: Path, truth: np.ndarray, raw: np.ndarray, fused: np.ndarray, title: str = "",
                      gated: np.ndarray | None = None) -> list[Path]:
    """``trajectory_3d.png`` and ``trajectory_top.png`` (x east, y north) of truth, regressor and EKF;
    regressor positions rejected by the gate (``gated`` mask) are marked ×."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    styles = [("truth", truth, dict(color="k", lw=1.5)), ("regressor", raw, dict(color="tab:red", lw=0.6, alpha=0.7,
              marker=".", ms=3)), ("EKF", fused, dict(color="tab:blue", lw=1.2))]
    for name in ("trajectory_3d.png", "trajectory_top.png"):
        fig = plt.figure(figsize=(6, 5), dpi=100)
        if name == "trajectory_3d.png":
            ax = fig.add_subplot(projection="3d")
            for lab, xyz, st in styles:
                ax.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], label=lab, **st)
            if gated is not None and np.any(gated):
                ax.scatter(*raw[gated].T, marker="x", color="tab:red", s=30, label="gated")
            ax.set_zlabel("z up (m)")
        else:
            ax = fig.add_subplot()
            for lab, xyz, st in styles:
                ax.plot(xyz[:, 0], xyz[:, 1], label=lab, **st)
            if gated is not None and np.any(gated):
                ax.scatter(raw[gated, 0], raw[gated, 1], marker="x", color="tab:red", s=30, label="gated")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(alpha=0.3)
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title(title, fontsize=9)
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        paths.append(atomic_write_figure(fig, out / name))
    return paths


# --------------------------------------------------------------------------------------------
# Stage entry
# --------------------------------------------------------------------------------------------


def _model_d(model: Path) -> float:
    from nvsaug.trainers.checkpoint import read_checkpoint

    return float(read_checkpoint(model)["config"].get("d", 3.0))


def _notes(ds: Dataset, conf: FuseConfig) -> list[str]:
    notes = []
    if ds.meta.kind == "nvs":
        notes.append("dataset kind 'nvs': frame order and t_ns may not be a trajectory in time")
    if ds.meta.provenance.get("stage") == "ingest" and (conf.use_compass or conf.use_altimeter):
        notes.append("this dataset's ground truth was built from the same compass and altimeter readings "
                     "(ingest): fused orientation and z are not independently checked")
    return notes


def _tune(conf: FuseConfig, model: Path, tds: Dataset, tune: str | Path, d: float, out: Path):
    """Validation-set tuning of the process noise → ``(EKFConfig, tune.json record)``."""
    tpred = predictions(model, tds, conf.mc_samples, conf.device, conf.batch_size, out / "tune")
    tmeas = measurements(tpred, read_sensors(tds, conf), tds, conf)
    t0 = time.perf_counter()
    ekf_conf, table = tune_process_noise(tmeas, tpred, tds, conf, d)
    info = {"valset": str(tune), "metric": conf.tune_metric, "frames": len(tds.poses),
            "best": {"accel_psd": ekf_conf.accel_psd, "ang_accel_psd": ekf_conf.ang_accel_psd},
            "grid": table, "seconds": time.perf_counter() - t0}
    atomic_write_json(out / "tune.json", info)
    return ekf_conf, info


def _pose_columns(res: FilterResult, from_ekf: np.ndarray) -> dict[str, list[str]]:
    """poses.csv's extra columns: the filter's 1σ (empty before it initialised), the source, the gate per channel."""
    std_p, std_r = res.std()
    extra: dict[str, list[str]] = {"std_x": [], "std_y": [], "std_z": [], "std_rot_deg": [], "source": []}
    for i in range(len(from_ekf)):
        ok = bool(from_ekf[i])
        for k, c in enumerate(("std_x", "std_y", "std_z")):
            extra[c].append(repr(float(std_p[i, k])) if ok else "")
        extra["std_rot_deg"].append(repr(float(np.degrees(np.linalg.norm(std_r[i])))) if ok else "")
        extra["source"].append("ekf" if ok else "regressor")
    for ch in CHANNELS:
        extra[f"gate_{ch}"] = [STATUS_NAMES[int(s)] for s in res.status[ch]]
    return extra


def _timing(conf: FuseConfig, model: Path, ds: Dataset, pred, res: FilterResult) -> dict:
    timing = {"predict_mc_s_per_image": pred.seconds_per_image, "filter_s_per_frame": res.seconds_per_frame,
              "fuse_s_per_frame": pred.seconds_per_image + res.seconds_per_frame,
              "mc_samples": conf.mc_samples,
              "note": "predict: preprocessing + forward passes on decoded images (nvsaug.trainers.predict)"}
    if conf.time_baseline:
        tb = time_predict(model, ds, conf.mc_samples, conf.device, conf.batch_size, conf.timing_repeats)
        tb["filter_s_per_frame"] = res.seconds_per_frame
        tb["fuse_s_per_frame"] = tb["predict_mc_s_per_image"] + res.seconds_per_frame
        tb["fuse_over_eval_pose"] = tb["fuse_s_per_frame"] / tb["predict_plain_s_per_image"]
        timing["baseline"] = tb
    return timing


def fuse(conf: FuseConfig, model: Path, dataset: str | Path, out: Path, tune: str | Path | None = None,
         frames: tuple | None = None) -> Path:
    """Fuse ``model``'s predictions on ``dataset`` (``PATH[:SPLIT]``) into ``out`` (always computes; the
    predictions in ``out/regressor.csv`` are reused when the model, the frames and ``mc_samples`` match).
    ``frames``: ``(load_frames(dataset), load_frames(tune) or None)`` when the caller has read them already."""
    conf = conf.validate()
    model, out = Path(model), Path(out)
    frames = frames or (load_frames(dataset), load_frames(tune) if tune else None)
    (ds, split), tds = frames[0], frames[1][0] if frames[1] else None
    out.mkdir(parents=True, exist_ok=True)
    d = conf.d_m if conf.d_m is not None else _model_d(model)
    ekf_conf, tune_info = _tune(conf, model, tds, tune, d, out) if tds is not None else (conf.ekf, None)
    pred = predictions(model, ds, conf.mc_samples, conf.device, conf.batch_size, out)
    sensors = read_sensors(ds, conf)
    res = run_filter(measurements(pred, sensors, ds, conf), ekf_conf)
    p, q, from_ekf = fused_poses(res, pred)
    write_poses_csv(out / "poses.csv", Poses(list(ds.poses.images), ds.poses.t_ns, p, q), _pose_columns(res, from_ekf))
    metrics = {
        "model": str(model), "dataset": str(dataset), "split": split, "frames": len(ds.poses),
        "raw": metrics_of(ds, pred.position, pred.quat, d),
        "fused": metrics_of(ds, p, q, d),
        "frames_before_init": int(np.sum(~from_ekf)),
        "gate": {**res.counts(), "gate_prob": ekf_conf.gate_prob},
        "gated_count": int(sum(np.sum(res.status[ch] == REJECTED) for ch in CHANNELS)),
        "sensors": sensors.info,
        "ekf": ekf_conf.to_dict(),
        "tuned": tune_info["best"] if tune_info else None,
        "timing": _timing(conf, model, ds, pred, res),
        "mean_position_std_m": float(np.mean(pred.position_std)) if pred.position_std is not None else None,
        "mean_rotation_std_deg": (float(np.degrees(np.mean(pred.rotation_std_rad)))
                                  if pred.rotation_std_rad is not None else None),
        "notes": _notes(ds, conf),
    }
    plot_trajectories(out, ds.poses.positions, pred.position, p,
                      f"{ds.meta.name}{':' + split if split else ''} — fused L {metrics['fused']['L_m']:.3f} m "
                      f"(raw {metrics['raw']['L_m']:.3f} m)", gated=res.status["position"] != ACCEPTED)
    atomic_write_json(out / "metrics.json", metrics)
    return out


def _dataset_inputs(dataset: str | Path | None) -> list[Path] | None:
    """The files of a ``PATH[:SPLIT]`` dataset that fuse reads (the stage fingerprints their content)."""
    if dataset is None:
        return None
    from nvsaug.dataset import dataset_files
    from nvsaug.trainers.data import parse_dataset_arg

    return dataset_files(parse_dataset_arg(dataset)[0])


def main(conf: FuseConfig, model: Path | str, dataset: str | Path, out: Path | str,
         tune: str | Path | None = None, overwrite: bool = False) -> Path:
    """The fuse stage (:mod:`nvsaug.stage`): :func:`fuse` into ``out``; → ``out``.

    With ``tune`` (a validation dataset ``PATH[:SPLIT]``) the process noise is chosen there first. A rerun with
    the same inputs and options returns at once; other options or inputs replace ``out`` only with ``overwrite``,
    and then reuse its regressor predictions when the model, the frames and ``mc_samples`` are unchanged.
    """
    import shutil

    from nvsaug import stage
    from nvsaug.trainers.checkpoint import model_file

    conf = conf.validate()
    model, out = Path(model), Path(out)
    frames = (load_frames(dataset), load_frames(tune) if tune else None)  # bad input named before --out is looked at
    config = {"conf": conf.to_dict(), "dataset": str(dataset), "tune": None if tune is None else str(tune)}
    inputs = {"model": model_file(model), "dataset": _dataset_inputs(dataset), "tune": _dataset_inputs(tune)}

    def build(dst: Path) -> None:
        for rel in ("regressor.csv", "regressor.json", "tune/regressor.csv", "tune/regressor.json"):
            if (out / rel).is_file():  # the previous run's predictions: reused when their key matches
                (dst / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(out / rel, dst / rel)
        fuse(conf, model, dataset, dst, tune=tune, frames=frames)

    return stage.run("fuse", out, config, inputs, build, overwrite=overwrite)


def with_overrides(conf: FuseConfig, **ekf_overrides) -> FuseConfig:
    """Copy of ``conf`` with EKFConfig fields replaced (``None`` values ignored)."""
    kw = {k: v for k, v in ekf_overrides.items() if v is not None}
    return replace(conf, ekf=replace(conf.ekf, **kw)) if kw else conf
