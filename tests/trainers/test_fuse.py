"""The fuse stage (nvsaug.trainers.fuse) on a small generated trajectory dataset with sensors.csv."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torchvision  # noqa: F401  (before any OSMesa/pyrender import: triton's LLVM after Mesa's segfaults)

from nvsaug.dataset import (
    Camera,
    DatasetMeta,
    Poses,
    read_dataset,
    read_poses_csv,
    write_dataset_files,
    write_image,
    write_sensors_csv,
    write_splits,
)
from nvsaug.geometry import (
    DEFAULT_T_BODY_CAMERA,
    T_to_pose,
    camera_to_body_pose,
    make_T,
    pose_to_T,
    quat_angle_deg,
    yaw_pitch_roll_to_quat,
)
from nvsaug.trainers.ekf import EKFConfig, perturb_quats

N = 60
SEABED_Z = -10.0
COMPASS_STD_DEG, ALT_STD = 0.5, 0.02
T_BC = make_T(DEFAULT_T_BODY_CAMERA[:3, :3], np.array([0.3, 0.0, 0.1]))   # camera 30 cm ahead, 10 cm up


def _make_dataset(root, rng, with_sensors=True):
    """A slow ROV pass along a straight line with a gentle turn (5 Hz, one 2 s drop-out)."""
    t = np.arange(N) * 200_000_000
    t[40:] += 2_000_000_000
    s = t * 1e-9
    yaw = 0.3 + 0.02 * s
    body_p = np.stack([0.2 * s, 0.05 * s + 0.01 * s**2, -6.0 + 0.02 * np.sin(s)], axis=1)
    q_wb = yaw_pitch_roll_to_quat(yaw, 0.05 * np.ones(N), 0.02 * np.ones(N))
    T_wc = pose_to_T(body_p, q_wb) @ T_BC
    pos, quat = T_to_pose(T_wc)
    names = [f"{1_700_000_000_000_000_000 + int(x)}.png" for x in t]
    for nm in names:
        write_image(root / "images" / nm, rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
    cam = Camera(32, 24, 30.0, 30.0, 15.5, 11.5)
    meta = DatasetMeta(name=root.name, kind="camera", camera=cam, T_body_camera=T_BC,
                       provenance={"source": "test_fuse", "seabed_z": SEABED_Z})
    poses = Poses(names, t + 1_700_000_000_000_000_000, pos, quat)
    write_dataset_files(root, meta, poses)
    write_splits(root, {"val": names[:30], "test": names[30:]})
    if with_sensors:
        T_wb = camera_to_body_pose(T_wc, T_BC)
        qc = perturb_quats(T_to_pose(T_wb)[1], np.radians(COMPASS_STD_DEG), rng)
        rng_m = T_wb[:, 2, 3] - SEABED_Z + ALT_STD * rng.standard_normal(N)
        qc[5] = np.nan                       # a missing compass reading
        rng_m[7] = np.nan                    # a missing altimeter reading
        alt_dt = np.zeros(N, np.int64)
        alt_dt[9] = 900_000_000              # interpolated over a 0.9 s gap: not used
        write_sensors_csv(root / "sensors.csv", {
            "image": names, "t_ns": poses.t_ns.tolist(), "usbl_x": T_wb[:, 0, 3].tolist(),
            "usbl_y": T_wb[:, 1, 3].tolist(), "altimeter_range": rng_m.tolist(),
            "compass_qw": qc[:, 0].tolist(), "compass_qx": qc[:, 1].tolist(), "compass_qy": qc[:, 2].tolist(),
            "compass_qz": qc[:, 3].tolist(), "usbl_dt_ns": [0] * N, "altimeter_dt_ns": alt_dt.tolist(),
            "compass_dt_ns": [0] * N, "flags": [""] * N})
    return root


@pytest.fixture(scope="module")
def fuse_data(tmp_path_factory):
    """(dataset with sensors, the same without sensors.csv, tiny random resnet18 model folder)."""
    import torch

    from nvsaug.trainers.checkpoint import save_model
    from nvsaug.trainers.config import PoseTrainConfig
    from nvsaug.trainers.data import PositionNormalizer
    from nvsaug.trainers.models import PoseRegressor

    base = tmp_path_factory.mktemp("fuse")
    rng = np.random.default_rng(0)
    ds = _make_dataset(base / "run", rng)
    bare = _make_dataset(base / "bare", np.random.default_rng(0), with_sensors=False)
    torch.manual_seed(0)
    conf = PoseTrainConfig(arch="cnn", backbone="resnet18", image_size=32, feature_dim=64, dropout=0.5, d=3.0)
    model = base / "model"
    model.mkdir()
    save_model(model / "model.pt", PoseRegressor(conf).eval(), conf,
               PositionNormalizer.fit(read_dataset(ds).poses.positions), epoch=0, val_loss=0.0)
    return ds, bare, model


def _fake_predict(outliers=(12, 33, 47)):
    """A regressor stand-in: truth + known per-frame noise (its "MC std"), a few 2 m outliers."""
    from nvsaug.trainers.predict import PosePrediction

    def predict(model_dir, dataset, mc_samples=0, device="auto", batch_size=32):
        rng = np.random.default_rng(42)
        p = dataset.poses
        n = len(p)
        sp = rng.uniform(0.05, 0.15, (n, 1)) * np.ones((n, 3))
        sr = np.full((n, 3), np.radians(2.0))
        pos = p.positions + sp * rng.standard_normal((n, 3))
        for i in outliers:
            if i < n:
                pos[i] += [2.0, -1.0, 0.5]
        return PosePrediction(list(p.images), p.t_ns.copy(), pos, perturb_quats(p.quats, sr, rng),
                              sp if mc_samples else None, sr if mc_samples else None, 1e-3)

    return predict


def test_fuse_with_sensors_improves_and_gates(fuse_data, tmp_path, monkeypatch):
    from nvsaug.trainers import fuse, predict as predict_mod

    ds, _, model = fuse_data
    monkeypatch.setattr(predict_mod, "predict", _fake_predict())
    out = fuse.main(fuse.FuseConfig(compass_std_deg=COMPASS_STD_DEG, altimeter_std_m=ALT_STD, d_m=3.0),
                    model, ds, tmp_path / "fused")
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == N and m["frames_before_init"] == 0
    assert m["gate"]["position"]["rejected"] == 3 and m["gated_count"] >= 3
    assert m["gate"]["compass"]["missing"] == 1 and m["gate"]["compass"]["used"] == N - 1
    assert m["gate"]["altimeter"]["missing"] == 2            # one empty cell, one over the gap limit
    assert m["sensors"]["seabed_z_from"] == "dataset.json provenance"
    raw, fz = m["raw"], m["fused"]
    for k in ("median_pos_err_m", "mean_pos_err_m", "p95_pos_err_m", "median_ang_err_deg", "L_m"):
        assert fz[k] < raw[k], k
    assert fz["median_ang_err_deg"] < 0.6 * raw["median_ang_err_deg"]   # the 0.5° compass dominates
    assert raw["L_m"] == pytest.approx(raw["median_pos_err_m"] + 3.0 * np.radians(raw["median_ang_err_deg"]))
    fused = read_poses_csv(out / "poses.csv")
    truth = read_dataset(ds).poses
    assert fused.images == truth.images and np.array_equal(fused.t_ns, truth.t_ns)
    assert np.median(np.abs(fused.positions[:, 2] - truth.positions[:, 2])) < 0.03   # altimeter + lever arm
    assert np.median(quat_angle_deg(fused.quats, truth.quats)) == pytest.approx(fz["median_ang_err_deg"])
    _, extra = read_poses_csv(out / "poses.csv", keep_extra=True)
    assert extra["gate_position"].count("rejected") == 3 and set(extra["source"]) == {"ekf"}
    for f in ("trajectory_3d.png", "trajectory_top.png", "regressor.csv"):
        assert (out / f).stat().st_size > 1000
    t = m["timing"]
    assert t["fuse_s_per_frame"] == pytest.approx(t["predict_mc_s_per_image"] + t["filter_s_per_frame"])
    # a rerun with the same inputs is skipped; a changed option (with --overwrite) recomputes, reusing the predictions
    mtime = (out / "metrics.json").stat().st_mtime_ns
    fuse.main(fuse.FuseConfig(compass_std_deg=COMPASS_STD_DEG, altimeter_std_m=ALT_STD, d_m=3.0), model, ds, out)
    assert (out / "metrics.json").stat().st_mtime_ns == mtime
    monkeypatch.setattr(predict_mod, "predict", lambda *a, **k: pytest.fail("predictions not reused"))
    no_compass = fuse.FuseConfig(compass_std_deg=COMPASS_STD_DEG, altimeter_std_m=ALT_STD, d_m=3.0, use_compass=False)
    from nvsaug.stage import StageError

    with pytest.raises(StageError, match="--overwrite"):  # other options: the folder is replaced only when asked
        fuse.main(no_compass, model, ds, out)
    fuse.main(no_compass, model, ds, out, overwrite=True)
    m2 = json.loads((out / "metrics.json").read_text())
    assert m2["gate"]["compass"]["missing"] == N and m2["sensors"]["compass"] == "off"
    assert m2["raw"] == pytest.approx(m["raw"], rel=1e-12)
    assert m2["fused"]["median_ang_err_deg"] > fz["median_ang_err_deg"]


def test_fuse_without_sensors_split_and_tune(fuse_data, tmp_path, monkeypatch):
    from nvsaug.trainers import fuse, predict as predict_mod

    _, bare, model = fuse_data
    monkeypatch.setattr(predict_mod, "predict", _fake_predict(outliers=()))
    conf = fuse.FuseConfig(d_m=3.0, tune_accel_psd=(1e-6, 1e-2, 10.0), tune_ang_accel_psd=(1e-3,))
    out = fuse.main(conf, model, f"{bare}:test", tmp_path / "f", tune=f"{bare}:val")
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 30 and m["split"] == "test"
    assert "not found" in m["sensors"]["note"]
    assert all(m["gate"][c]["missing"] == 30 for c in ("compass", "altimeter"))
    tune = json.loads((out / "tune.json").read_text())
    assert len(tune["grid"]) == 3 and tune["frames"] == 30
    best = min(tune["grid"], key=lambda r: r["score"])
    assert m["ekf"]["accel_psd"] == best["accel_psd"] == tune["best"]["accel_psd"]
    assert m["fused"]["median_pos_err_m"] < m["raw"]["median_pos_err_m"]


def test_fuse_end_to_end_tiny_model_and_cli(fuse_data, tmp_path):
    """The real predict() with a random resnet18 (32² input, 10 MC samples) through `nvsaug fuse`."""
    from typer.testing import CliRunner

    from nvsaug.cli import app

    ds, _, model = fuse_data
    out = tmp_path / "cli"
    r = CliRunner().invoke(app, ["fuse", str(model), f"{ds}:test", "--out", str(out), "--mc-samples", "10",
                                 "--compass-std", str(COMPASS_STD_DEG), "--altimeter-std", str(ALT_STD),
                                 "--device", "cpu", "--time-baseline", "--timing-repeats", "1"])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 30 and m["mean_position_std_m"] > 0 and m["mean_rotation_std_deg"] > 0
    # an untrained regressor is far off; compass + altimeter still pin orientation and height
    assert m["fused"]["median_ang_err_deg"] < 2.0 < m["raw"]["median_ang_err_deg"]
    fused = read_poses_csv(out / "poses.csv")
    truth = read_dataset(ds).poses.subset(np.arange(30, N))   # the test split, in t_ns order
    assert np.median(np.abs(fused.positions[:, 2] - truth.positions[:, 2])) < 0.1
    b = m["timing"]["baseline"]
    assert b["predict_plain_s_per_image"] > 0 and b["fuse_over_eval_pose"] > 0
    assert "fuse / eval-pose" in r.output
    r = CliRunner().invoke(app, ["fuse", str(model), str(ds / "nope"), "--out", str(out)])
    assert r.exit_code == 2 and "dataset.json" in r.output and len(r.output.strip().splitlines()) == 1


def test_bad_sensors_file_is_named(fuse_data, tmp_path):
    import shutil

    from nvsaug.dataset import DatasetError
    from nvsaug.trainers.fuse import FuseConfig, load_frames, read_sensors

    ds, _, _ = fuse_data
    bad = tmp_path / "bad"
    shutil.copytree(ds, bad)
    txt = (bad / "sensors.csv").read_text().splitlines()
    cells = txt[3].split(",")
    cells[4] = "abc"
    txt[3] = ",".join(cells)
    (bad / "sensors.csv").write_text("\n".join(txt) + "\n")
    with pytest.raises(DatasetError, match=r"sensors.csv, row 3, column 'altimeter_range'"):
        read_sensors(load_frames(bad)[0], FuseConfig())
    # no compass columns at all → compass reported absent, altimeter still used
    cols = txt[0].split(",")
    keep = [i for i, c in enumerate(cols) if not c.startswith("compass_q")]
    lines = [",".join(ln.split(",")[i] for i in keep) for ln in [txt[0]] + txt[1:3] + txt[4:]]
    (bad / "sensors.csv").write_text("\n".join(lines) + "\n")
    s = read_sensors(load_frames(bad)[0], FuseConfig())
    assert s.compass_quat is None and "no columns" in s.info["compass"]
    assert s.info["frames_without_sensor_row"] == 1 and np.sum(np.isfinite(s.altitude)) == N - 3


def test_sensors_of_an_ingested_run_match_its_poses(basin_dataset, fuse_data, tmp_path, monkeypatch):
    """Conventions against ingest: its truth is compass ⊗ q_bc and (usbl x, y, range + seabed_z) composed with
    T_body_camera, so our camera-frame compass must equal its quaternions and our altimeter body z, mapped
    through the lever arm, its camera z. Then a noisy regressor stand-in is fused on that run."""
    from nvsaug.geometry import quat_to_matrix
    from nvsaug.trainers import fuse, predict as predict_mod
    from nvsaug.trainers.fuse import FuseConfig, load_frames, measurements, read_sensors

    ds, _ = load_frames(basin_dataset)
    s = read_sensors(ds, FuseConfig())
    assert s.info["seabed_z_from"] == "dataset.json provenance"
    assert np.max(quat_angle_deg(s.compass_quat, ds.poses.quats)) < 1e-5
    meas = measurements(predict_mod.PosePrediction(ds.poses.images, ds.poses.t_ns, ds.poses.positions,
                                                   ds.poses.quats, None, None, 0.0), s, ds, FuseConfig())
    body_z = ds.poses.positions[:, 2] + np.einsum("nij,j->ni", quat_to_matrix(ds.poses.quats), meas.t_cb)[:, 2]
    assert np.max(np.abs(body_z - s.altitude)) < 1e-9
    # fuse a regressor stand-in (truth + 0.05–0.15 m / 2° noise, two 2 m outliers) on the ingested run
    monkeypatch.setattr(predict_mod, "predict", _fake_predict(outliers=(20, 60)))
    # ingest's "truth" carries the USBL noise (0.15 m at 2 Hz, interpolated): its apparent accelerations are
    # ≈ 1.6 m/s² median, so the process noise must be larger than the default for a slow ROV
    conf = FuseConfig(d_m=3.0, ekf=EKFConfig(accel_psd=1.0))
    out = fuse.main(conf, fuse_data[2], basin_dataset, tmp_path / "f")
    m = json.loads((out / "metrics.json").read_text())
    assert m["gate"]["position"]["rejected"] == 2 and m["gate"]["compass"]["used"] == len(ds.poses)
    assert m["fused"]["median_pos_err_m"] < m["raw"]["median_pos_err_m"]
    assert m["fused"]["median_ang_err_deg"] < 0.5 * m["raw"]["median_ang_err_deg"]
    assert any("same compass and altimeter" in n for n in m["notes"])
