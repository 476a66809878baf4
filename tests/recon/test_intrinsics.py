"""Intrinsics in recon: plausibility before SfM, ``--intrinsics auto`` (one small pycolmap run), per-image
alignment weights from the message covariance."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from nvsaug.dataset import DatasetMeta, read_dataset, write_dataset_files, write_sensors_csv
from nvsaug.geometry import Sim3, yaw_pitch_roll_to_quat, quat_to_matrix
from nvsaug.recon import ReconConfig, ReconError, main
from nvsaug.recon.align import align_poses
from nvsaug.recon.pipeline import position_sigmas


def _derived(src_root, dst, names, camera):
    src = read_dataset(src_root)
    (dst / "images").mkdir(parents=True)
    for n in names:
        (dst / "images" / n).symlink_to(src.image_path(n).resolve())
    idx = src.poses.index()
    write_dataset_files(dst, DatasetMeta(src.meta.name + "-t", "camera", camera, src.meta.T_body_camera),
                        src.poses.subset([idx[n] for n in names]))
    return dst


def test_implausible_intrinsics_fail_before_sfm(basin_dataset, tmp_path):
    src = read_dataset(basin_dataset)
    cam = replace(src.meta.camera, fx=src.meta.camera.fx * 20, fy=src.meta.camera.fy * 20)  # 4° FOV
    ds = _derived(basin_dataset, tmp_path / "d", src.poses.images[:10], cam)
    with pytest.raises(ReconError, match=r"dataset.json: implausible camera intrinsics: fx=4570.* = 4\.0° .*"
                                         r"--intrinsics auto"):
        main(ReconConfig(num_threads=2), ds, tmp_path / "out")
    assert not (tmp_path / "out" / "work" / "database.db").exists()


def test_auto_intrinsics_estimates_the_focal_length(basin_dataset, tmp_path):
    """dataset.json's fx is 3x too long; --intrinsics auto ignores it, starts from 1.2·320 = 384 px and BA
    lands on the true 228.5 px (70° FOV), with near-zero radial terms (the synthetic lens has none)."""
    src = read_dataset(basin_dataset)
    true = src.meta.camera
    ds = _derived(basin_dataset, tmp_path / "d", src.poses.images, replace(true, fx=true.fx * 3, fy=true.fy * 3))
    out = main(ReconConfig(max_images=16, num_threads=2, intrinsics="auto"), ds, tmp_path / "out")
    rep = json.loads((out / "report.json").read_text())
    est = read_dataset(out / "dataset").meta.camera
    assert rep["intrinsics"]["colmap_model"] == "RADIAL" and rep["intrinsics"]["mode"] == "auto"
    assert rep["registered"] >= 14
    assert est.fx == pytest.approx(true.fx, rel=0.04) and est.fy == est.fx
    assert abs(est.distortion[0]) < 0.05 and abs(est.distortion[1]) < 0.05 and est.distortion[2:] == [0.0, 0.0]
    assert rep["intrinsics"]["camera"]["fx"] == est.fx and rep["intrinsics_check"] is None


def test_per_image_sigmas_weight_the_alignment(tmp_path):
    rng = np.random.default_rng(0)
    n = 40
    src = np.column_stack([np.linspace(0, 10, n), 2 * np.sin(np.linspace(0, 3, n)), 0.3 * rng.normal(size=n)])
    S = Sim3(2.0, quat_to_matrix(yaw_pitch_roll_to_quat(0.4, 0.05, -0.02)), np.array([5.0, -3.0, -4.0]))
    sig = np.where(np.arange(n) % 2 == 0, 0.02, 0.4)
    tgt = S.apply(src) + rng.normal(size=(n, 3)) * sig[:, None]
    names = [f"{i:03d}.jpg" for i in range(n)]
    err = {}
    for key, sp in (("flat", (0.2, 0.2, 0.2)), ("weighted", np.column_stack([sig, sig, sig]))):
        ali = align_poses(names, src, tgt, max_error=3.0, sigma_pos=sp, min_inlier_fraction=0.9)
        err[key] = np.abs(ali.sim.apply(src) - S.apply(src)).max()
    assert err["weighted"] < 0.5 * err["flat"], err
    # sensors.csv with usbl_std_x/y (written by ingest from PoseWithCovarianceStamped / NavSatFix)
    d = tmp_path / "d"
    from nvsaug.dataset import Camera, Poses

    q = np.tile([1.0, 0, 0, 0], (n, 1))
    write_dataset_files(d, DatasetMeta("t", "camera", Camera(64, 48, 50, 50, 31.5, 23.5)),
                        Poses(names, np.arange(n, dtype=np.int64), tgt, q))
    write_sensors_csv(d / "sensors.csv", {"image": names, "t_ns": list(range(n)), "usbl_std_x": sig.tolist(),
                                          "usbl_std_y": (2 * sig).tolist()})
    s, where = position_sigmas(read_dataset(d, check_images=False), names[:3], (0.15, 0.15, 0.05))
    np.testing.assert_allclose(s, [[0.02, 0.04, 0.05], [0.4, 0.8, 0.05], [0.02, 0.04, 0.05]])
    assert "per image" in where


def test_use_priors_weights_each_image_by_its_usbl_covariance(tmp_path):
    """--use-priors: the mapping priors carry each image's USBL sigma from sensors.csv (message covariance), and
    prior_std_m where there is none."""
    import pycolmap

    from nvsaug.dataset import Camera, Poses
    from nvsaug.recon.pipeline import write_position_priors

    n = 4
    names = [f"{i:03d}.jpg" for i in range(n)]
    pos = np.column_stack([np.arange(n, dtype=float), np.zeros(n), np.full(n, -2.0)])
    d = tmp_path / "d"
    write_dataset_files(d, DatasetMeta("t", "camera", Camera(64, 48, 50, 50, 31.5, 23.5)),
                        Poses(names, np.arange(n, dtype=np.int64), pos, np.tile([1.0, 0, 0, 0], (n, 1))))
    db = tmp_path / "database.db"
    with pycolmap.Database.open(db) as dbh:
        cam_id = dbh.write_camera(pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.PINHOLE, 50.0, 64, 48))
        for nm in names:
            dbh.write_image(pycolmap.Image(name=nm, camera_id=cam_id))

    def priors():
        with pycolmap.Database.open(db) as dbh:
            ims = {im.data_id: im.name for im in dbh.read_all_images()}
            return {ims[p.corr_data_id]: (np.asarray(p.position).ravel(), np.diag(np.asarray(p.position_covariance)))
                    for p in dbh.read_all_pose_priors()}

    write_position_priors(db, read_dataset(d, check_images=False), (0.15, 0.15, 0.05))
    got = priors()
    assert sorted(got) == names
    np.testing.assert_allclose(got["002.jpg"][0], pos[2])
    np.testing.assert_allclose(got["002.jpg"][1], [0.15 ** 2, 0.15 ** 2, 0.05 ** 2])
    sig = np.array([0.02, 0.4, 0.1, 0.05])
    write_sensors_csv(d / "sensors.csv", {"image": names, "t_ns": list(range(n)), "usbl_std_x": sig.tolist(),
                                          "usbl_std_y": (2 * sig).tolist()})
    write_position_priors(db, read_dataset(d, check_images=False), (0.15, 0.15, 0.05))
    got = priors()
    np.testing.assert_allclose(got["001.jpg"][1], [0.4 ** 2, 0.8 ** 2, 0.05 ** 2])
    write_position_priors(db, read_dataset(d, check_images=False), None)
    assert priors() == {}


def test_auto_intrinsics_registers_a_fisheye_run(tmp_path):
    """Frames through an equidistant fisheye (synth --lens fisheye), no usable calibration: ingest --intrinsics
    auto, recon --intrinsics auto --camera-model OPENCV_FISHEYE. From COLMAP's pinhole default (no focal prior) no
    pair verified; from the 120°-diagonal fisheye prior (191 px here) BA lands on the lens's 228.5 px."""
    from nvsaug.dataset import Camera
    from nvsaug.ingest import IngestConfig
    from nvsaug.ingest import main as ingest
    from nvsaug.camcheck import hfov_deg
    from nvsaug.recon.pipeline import fisheye_focal_prior
    from nvsaug.synth import SynthConfig
    from nvsaug.synth import main as synth

    run = synth(SynthConfig(lens="fisheye", seconds=4.0, format="csv"), tmp_path / "run", progress=False)
    true = Camera.from_dict(json.loads((run / "run.json").read_text())["camera"])
    assert true.model == "OPENCV_FISHEYE"
    ds = ingest(IngestConfig(intrinsics="auto"), run, tmp_path / "ds", quiet=True)
    assert fisheye_focal_prior(true.width, true.height) == pytest.approx(191.0, abs=0.1)
    out = main(ReconConfig(num_threads=2, intrinsics="auto", camera_model="OPENCV_FISHEYE"), ds, tmp_path / "out")
    rep = json.loads((out / "report.json").read_text())
    est = read_dataset(out / "dataset").meta.camera
    assert rep["intrinsics"]["colmap_model"] == "OPENCV_FISHEYE" and est.model == "OPENCV_FISHEYE"
    assert rep["registered"] >= 0.9 * len(read_dataset(ds).poses)
    # 20 frames pin f along the path (fx: 0.5 % off) better than across it (fy: 6 %); the field of view is right
    assert est.fx == pytest.approx(true.fx, rel=0.05) and est.fy == pytest.approx(true.fy, rel=0.1), est
    assert rep["intrinsics"]["hfov_deg"] == pytest.approx(hfov_deg(true), abs=3.0), (rep["intrinsics"], hfov_deg(true))
