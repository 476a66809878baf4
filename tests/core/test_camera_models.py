"""Lens models of dataset.json (PINHOLE, OPENCV, OPENCV_FISHEYE): the one pixel ↔ normalised map, checked against
OpenCV, COLMAP's parameter strings, and what uses them (rays, QA undistortion, frustum tests)."""

from __future__ import annotations

import numpy as np
import pytest

from nvsaug.dataset import Camera, DatasetError

FISH = Camera(320, 240, 150.0, 152.0, 161.0, 118.5, [0.05, -0.02, 0.004, -0.001], "OPENCV_FISHEYE")
BROWN = Camera(320, 240, 260.0, 262.0, 159.5, 121.0, [-0.28, 0.08, 0.001, -0.0015], "OPENCV")


def _grid(cam, n=9):
    u, v = np.meshgrid(np.linspace(0, cam.width - 1, n), np.linspace(0, cam.height - 1, n))
    return u.ravel(), v.ravel()


@pytest.mark.parametrize("cam", [FISH, BROWN, Camera(64, 48, 50.0, 50.0, 31.5, 23.5)])
def test_pixel_normalized_round_trip_and_opencv_projection(cam):
    import cv2

    u, v = _grid(cam)
    x, y = cam.pixel_to_normalized(u, v)
    u2, v2 = cam.normalized_to_pixel(x, y)
    assert np.abs(u2 - u).max() < 1e-3 and np.abs(v2 - v).max() < 1e-3
    pts = np.stack([x, y, np.ones_like(x)], -1)[:, None, :]
    if cam.is_fisheye:
        ref, _ = cv2.fisheye.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K(), np.asarray(cam.distortion))
    else:
        ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K(), np.asarray(cam.distortion))
    ref = ref.reshape(-1, 2)
    pu, pv = cam.normalized_to_pixel(x, y)
    assert np.abs(pu - ref[:, 0]).max() < 1e-6 and np.abs(pv - ref[:, 1]).max() < 1e-6


def test_fisheye_sees_wider_than_its_pinhole_reading():
    """A corner ray of the fisheye is farther off the axis than the same K read as a pinhole; the covering pinhole
    holds every ray of the lens."""
    x, y = FISH.pixel_to_normalized(np.array([0.0]), np.array([0.0]))
    pin = Camera(FISH.width, FISH.height, FISH.fx, FISH.fy, FISH.cx, FISH.cy)
    xp, yp = pin.pixel_to_normalized(np.array([0.0]), np.array([0.0]))
    assert abs(x[0]) > 1.3 * abs(xp[0]) and abs(y[0]) > 1.3 * abs(yp[0])
    cov = FISH.covering_pinhole()
    u, v = _grid(FISH, 15)
    cu, cv = cov.normalized_to_pixel(*FISH.pixel_to_normalized(u, v))
    assert cu.min() >= -1.0 and cu.max() <= cov.width and cv.min() >= -1.0 and cv.max() <= cov.height
    assert BROWN.covering_pinhole().model == "PINHOLE" and pin.covering_pinhole() is pin


def test_camera_model_is_validated():
    d = {"width": 64, "height": 48, "fx": 50, "fy": 50, "cx": 31.5, "cy": 23.5}
    assert Camera.from_dict({**d, "model": "OPENCV_FISHEYE", "distortion": [0.1, 0, 0, 0]}).is_fisheye
    with pytest.raises(DatasetError, match=r"camera.model.*'FOV'.*OPENCV_FISHEYE"):
        Camera.from_dict({**d, "model": "FOV"}, "cam.json")
    with pytest.raises(DatasetError, match=r"distortion must be 4 finite numbers"):
        Camera.from_dict({**d, "model": "OPENCV", "distortion": [0.1, 0.0, 0.0]}, "cam.json")


def test_colmap_fisheye_parameters_round_trip():
    from types import SimpleNamespace

    from nvsaug.recon.pipeline import _camera_from_colmap, _colmap_camera

    name, params = _colmap_camera(FISH)
    assert name == "OPENCV_FISHEYE"
    p = [float(v) for v in params.split(",")]
    assert p[:4] == [FISH.fx, FISH.fy, FISH.cx + 0.5, FISH.cy + 0.5] and p[4:] == FISH.distortion
    back = _camera_from_colmap(SimpleNamespace(params=p, model=SimpleNamespace(name=name), width=320, height=240), FISH)
    assert back == FISH


def test_rays_and_qa_undistortion_follow_the_lens():
    """Field rays invert the fisheye; the QA's undistortion of a frame equals cv2.undistort for OPENCV and
    cv2.fisheye.undistortImage for a fisheye (same K)."""
    import cv2

    from nvsaug.qa.analysis import _undistort
    from nvsaug.render.scene import camera_dirs

    u, v = _grid(FISH)
    d = camera_dirs(FISH, u, v)
    pu, pv = FISH.normalized_to_pixel(d[:, 0] / d[:, 2], d[:, 1] / d[:, 2])
    assert np.abs(pu - u).max() < 1e-3 and np.abs(pv - v).max() < 1e-3
    rs = np.random.default_rng(0)
    img = cv2.GaussianBlur(rs.uniform(0, 255, (240, 320, 3)).astype(np.uint8), (0, 0), 2.0)
    ref = cv2.undistort(img, BROWN.K(), np.asarray(BROWN.distortion))
    got = _undistort(img, BROWN)
    inner = (slice(20, -20), slice(20, -20))
    assert np.abs(got[inner].astype(int) - ref[inner].astype(int)).max() <= 2
    ref_f = cv2.fisheye.undistortImage(img, FISH.K(), np.asarray(FISH.distortion), Knew=FISH.K())
    got_f = _undistort(img, FISH)
    assert np.abs(got_f[inner].astype(int) - ref_f[inner].astype(int)).max() <= 2
