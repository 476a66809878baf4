"""Calibration files (OpenCV FileStorage YAML, ROS camera_info YAML) and the intrinsics plausibility check."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nvsaug.camcheck import problems
from nvsaug.dataset import Camera, read_dataset
from nvsaug.ingest import IngestConfig, IngestError, main
from nvsaug.ingest.calib import read_calibration

from .runmaker import clone, write_run

OPENCV_YAML = """%YAML:1.0
---
calibration_time: "Thu 12 Mar 2026 10:12:00 CET"
image_width: {w}
image_height: {h}
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ {fx}, 0., {cx}, 0., {fy}, {cy}, 0., 0., 1. ]
{dist_key}: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -1.2e-01, 3.0e-02, 1.0e-03, -2.0e-03, 0. ]
"""

ROS_YAML = """image_width: {w}
image_height: {h}
camera_name: rov_cam
camera_matrix:
  rows: 3
  cols: 3
  data: [{fx}, 0.0, {cx}, 0.0, {fy}, {cy}, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.12, 0.03, 0.001, -0.002, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [{fx}, 0.0, {cx}, 0.0, 0.0, {fy}, {cy}, 0.0, 0.0, 0.0, 1.0, 0.0]
"""

CAM = dict(w=64, h=48, fx=50.0, fy=51.0, cx=31.5, cy=23.5)
DIST = [-0.12, 0.03, 0.001, -0.002]


def _check(cam: Camera, fx=50.0):
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (64, 48, fx, 51.0, 31.5, 23.5)
    np.testing.assert_allclose(cam.distortion, DIST)
    assert cam.model == "OPENCV"


@pytest.mark.parametrize("dist_key", ["dist_coeff", "distortion_coefficients"])
def test_opencv_filestorage_yaml(tmp_path, dist_key):
    f = tmp_path / "camera_calibration.yaml"
    f.write_text(OPENCV_YAML.format(dist_key=dist_key, **CAM))
    cam, warn = read_calibration(f)
    _check(cam)
    assert not warn
    # as cv2.FileStorage writes it, without the image size: the frames' size is used and said so
    import cv2

    fs = cv2.FileStorage(str(tmp_path / "cv.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.array([[50.0, 0, 31.5], [0, 51.0, 23.5], [0, 0, 1]]))
    fs.write("dist_coeff", np.array([DIST + [0.0]]))
    fs.release()
    cam, warn = read_calibration(tmp_path / "cv.yml", frame_size=(64, 48))
    _check(cam)
    assert "no image size" in warn[0]
    with pytest.raises(IngestError, match=r"cv.yml: no image_width / image_height"):
        read_calibration(tmp_path / "cv.yml")


def test_ros_camera_info_yaml(tmp_path):
    f = tmp_path / "camera_info.yaml"
    f.write_text(ROS_YAML.format(**CAM))
    cam, _ = read_calibration(f)
    _check(cam)
    f.write_text(ROS_YAML.format(**CAM).replace("plumb_bob", "equidistant"))     # a fisheye: k1..k4
    fish, _ = read_calibration(f)
    assert fish.model == "OPENCV_FISHEYE" and fish.is_fisheye
    np.testing.assert_allclose(fish.distortion, DIST)
    f.write_text(ROS_YAML.format(**CAM).replace("plumb_bob", "kannala_brandt8"))
    with pytest.raises(IngestError, match=r"camera_info.yaml, field 'distortion_model': 'kannala_brandt8'"):
        read_calibration(f)
    f.write_text("image_width: 64\nfoo: [1, 2\n")
    with pytest.raises(IngestError, match=r"camera_info.yaml: invalid YAML at line"):
        read_calibration(f)


def test_plausibility_names_the_value():
    # the real pool sequence: fx = 12572 px on 1280-px frames
    cam = Camera(1280, 720, 12572.0, 12572.0, 639.5, 359.5)
    (msg,) = problems(cam, (1280, 720))
    assert "fx=12572 px on 1280-px frames = 5.8° horizontal field of view" in msg
    assert problems(Camera(1280, 720, 900.0, 900.0, 639.5, 359.5), (1280, 720)) == []
    assert "principal point (cx, cy) = (1279.5, 359.5)" in problems(Camera(640, 360, 500.0, 500.0, 1279.5, 359.5))[0]
    # a 1920x1080 calibration on 1280x720 frames: scale by 2/3
    assert "scale fx, fy, cx+0.5, cy+0.5 by 0.6667" in problems(Camera(1920, 1080, 1400, 1400, 959.5, 539.5),
                                                                 (1280, 720))[0]
    # k1 = -0.8 on a 90° lens folds over before the corners (r ≈ 1.15 normalised)
    fold = problems(Camera(640, 480, 320.0, 320.0, 319.5, 239.5, [-0.8, 0.0, 0.0, 0.0], "OPENCV"))
    assert "folds over inside the image" in fold[0]
    assert problems(Camera(640, 480, 320.0, 320.0, 319.5, 239.5, [-0.2, 0.05, 0.0, 0.0], "OPENCV")) == []


def test_csv_run_with_camera_yaml_and_ingest_intrinsics_file(mini_streams, tmp_path):
    run = write_run(clone(mini_streams), tmp_path / "run", "csv")
    (run / "camera.json").unlink()
    (run / "camera.yaml").write_text(OPENCV_YAML.format(dist_key="dist_coeff", **CAM))
    out = main(IngestConfig(), run, tmp_path / "ds", quiet=True)
    _check(read_dataset(out).meta.camera)
    assert json.loads((out / "ingest_report.json").read_text())["source"]["intrinsics_from"].endswith("camera.yaml")
    ros = tmp_path / "info.yaml"
    ros.write_text(ROS_YAML.format(**dict(CAM, fx=52.0)))
    out = main(IngestConfig(intrinsics=str(ros)), write_run(clone(mini_streams), tmp_path / "bag", "ros1"),
               tmp_path / "ds2", quiet=True)
    _check(read_dataset(out).meta.camera, fx=52.0)


def test_implausible_calibration_fails_before_any_frame_is_written(mini_streams, tmp_path):
    run = write_run(clone(mini_streams), tmp_path / "run", "ros1")
    bad = tmp_path / "camera_calibration.yaml"
    bad.write_text(OPENCV_YAML.format(dist_key="dist_coeff", **dict(CAM, fx=628.6, fy=628.6)))  # 5.8° on 64 px
    with pytest.raises(IngestError, match=r"camera_calibration.yaml: implausible intrinsics: fx=628.6 px on "
                                          r"64-px frames = 5.8° .*--intrinsics auto"):
        main(IngestConfig(intrinsics=str(bad)), run, tmp_path / "ds", quiet=True)
    assert not (tmp_path / "ds").exists() and not [p for p in tmp_path.iterdir() if ".ingest-" in p.name]
    out = main(IngestConfig(intrinsics="auto"), run, tmp_path / "auto", quiet=True)
    cam = read_dataset(out).meta.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.model) == (76.8, 76.8, 31.5, 23.5, "PINHOLE")  # 1.2·max(w, h)


def test_opencv_filestorage_fisheye_model(tmp_path):
    f = tmp_path / "fisheye.yaml"
    f.write_text(OPENCV_YAML.format(dist_key="D", **CAM).replace("calibration_time", 'distortion_model: "fisheye"\n'
                                                                                     "calibration_time"))
    cam, _ = read_calibration(f)
    assert cam.model == "OPENCV_FISHEYE"
    f.write_text(OPENCV_YAML.format(dist_key="D", **CAM).replace("calibration_time", 'distortion_model: "omni"\n'
                                                                                     "calibration_time"))
    with pytest.raises(IngestError, match=r"fisheye.yaml, field 'distortion_model': 'omni'"):
        read_calibration(f)


def test_fisheye_plausibility_uses_the_equidistant_angle():
    # θ_d = w / 2fx = 1.4 rad at the image edge: a 160° fisheye (as a pinhole the same fx would be 116°)
    fish = Camera(1280, 720, 1280 / 2.8, 1280 / 2.8, 639.5, 359.5, [0.02, -0.01, 0.0, 0.0], "OPENCV_FISHEYE")
    assert problems(fish, (1280, 720)) == []
    from nvsaug.camcheck import hfov_deg

    assert 150.0 < hfov_deg(fish) < 165.0
    too_wide = Camera(1280, 720, 250.0, 250.0, 639.5, 359.5, [0.0, 0.0, 0.0, 0.0], "OPENCV_FISHEYE")   # 293°
    assert "horizontal field of view" in problems(too_wide)[0]
    fold = Camera(1280, 720, 400.0, 400.0, 639.5, 359.5, [-0.5, 0.0, 0.0, 0.0], "OPENCV_FISHEYE")
    assert "folds over" in problems(fold)[0]
