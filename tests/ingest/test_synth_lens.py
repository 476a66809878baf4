"""``nvsaug synth --lens barrel``: frames through a real radial distortion, logged with a calibration that does
not fit them; ingest refuses the calibration in a second and takes ``--intrinsics auto``."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from nvsaug.dataset import Camera, read_dataset
from nvsaug.ingest import IngestConfig, IngestError, main
from nvsaug.synth import SynthConfig
from nvsaug.synth import main as synth


def _psnr(a, b):
    return 10 * np.log10(255.0 ** 2 / np.mean((a.astype(float) - b.astype(float)) ** 2))


@pytest.fixture(scope="module")
def lens_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("lens")
    kw = dict(seconds=1.0, width=160, height=120, format="csv")
    return synth(SynthConfig(lens="barrel", **kw), root / "lens", progress=False), \
        synth(SynthConfig(**kw), root / "plain", progress=False)


def test_lens_frames_undistort_to_the_pinhole_frames(lens_runs):
    lens, plain = lens_runs
    run = json.loads((lens / "run.json").read_text())
    cam = Camera.from_dict(run["camera"])
    assert run["lens"] == "barrel" and cam.distortion == [-0.30, 0.09, 0.0, 0.0]
    name = sorted((lens / "frames").iterdir())[0].name
    a = cv2.imread(str(lens / "frames" / name))
    b = cv2.imread(str(plain / "frames" / name))
    und = cv2.undistort(a, cam.K(), np.array(cam.distortion))
    inner = (slice(10, -10), slice(10, -10))  # undistort leaves an empty rim at the edges
    assert _psnr(und[inner], b[inner]) > 27.0, _psnr(und[inner], b[inner])
    assert _psnr(a[inner], b[inner]) < _psnr(und[inner], b[inner]) - 6.0  # the distortion is real and large
    c = a[50:70, 70:90].astype(float) - b[50:70, 70:90].astype(float)  # near the centre it is nearly nil
    assert np.abs(c).mean() < 6.0


def test_the_logged_calibration_is_refused_and_auto_works(lens_runs, tmp_path):
    lens, _ = lens_runs
    with pytest.raises(IngestError, match=r"camera.json: implausible intrinsics: fx=1142.52 px on 160-px frames = 8\.0°"):
        main(IngestConfig(), lens, tmp_path / "a", quiet=True)
    with pytest.raises(IngestError, match=r"camera_calibration.yaml: implausible intrinsics: fx=1142.52 px"):
        main(IngestConfig(intrinsics=str(lens / "camera_calibration.yaml")), lens, tmp_path / "b", quiet=True)
    ds = read_dataset(main(IngestConfig(intrinsics="auto"), lens, tmp_path / "c", quiet=True))
    assert ds.meta.camera.fx == pytest.approx(1.2 * 160)


def test_fisheye_lens_frames_undistort_to_the_pinhole_frames(lens_runs, tmp_path):
    """``--lens fisheye``: the frames are the pinhole frames seen through an equidistant lens (run.json's
    OPENCV_FISHEYE camera); the QA's undistortion (Camera.normalized_to_pixel) brings them back."""
    from nvsaug.qa.analysis import _undistort

    _, plain = lens_runs
    fish = synth(SynthConfig(lens="fisheye", seconds=0.4, width=160, height=120, format="csv"), tmp_path / "fish",
                 progress=False)
    cam = Camera.from_dict(json.loads((fish / "run.json").read_text())["camera"])
    assert cam.model == "OPENCV_FISHEYE" and cam.is_fisheye
    name = sorted((fish / "frames").iterdir())[0].name
    a = cv2.imread(str(fish / "frames" / name))
    b = cv2.imread(str(plain / "frames" / name))
    und = _undistort(a, cam)
    inner = (slice(12, -12), slice(12, -12))
    assert _psnr(und[inner], b[inner]) > 27.0, _psnr(und[inner], b[inner])
    assert _psnr(a[inner], b[inner]) < _psnr(und[inner], b[inner]) - 4.0
