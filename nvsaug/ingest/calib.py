"""Read a camera calibration file: ``camera.json``, an OpenCV FileStorage YAML or a ROS ``camera_info`` YAML.

* ``camera.json``: ``{"width", "height", "fx", "fy", "cx", "cy", "distortion": [k1, k2, p1, p2]}`` (or ``"model":
  "OPENCV_FISHEYE"`` with ``"distortion": [k1, k2, k3, k4]``).
* OpenCV FileStorage (``%YAML:1.0``, ``!!opencv-matrix``; read with ``cv2.FileStorage``), as written by
  OpenCV's calibration sample: ``camera_matrix`` (3x3), ``dist_coeff`` | ``distortion_coefficients`` |
  ``dist_coeffs`` | ``D`` (k1, k2, p1, p2[, k3 …]), ``image_width`` / ``image_height`` (optional: the frame
  size is used when missing), ``distortion_model`` (optional; ``fisheye`` / ``equidistant``: ``cv2.fisheye``'s
  k1..k4).
* ROS ``camera_info`` YAML (camera_calibration_parsers): ``image_width``, ``image_height``,
  ``camera_matrix.data`` (9), ``distortion_model`` (plumb_bob | rational_polynomial | equidistant: fisheye k1..k4),
  ``distortion_coefficients.data``.

Pixel convention of all three: OpenCV / ROS, pixel centres at integer coordinates (as dataset.json).
Terms beyond the first four (k1, k2, p1, p2; a fisheye's k1..k4) are dropped with a warning when non-zero
(dataset.json carries four; models in :class:`nvsaug.dataset.Camera`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nvsaug.dataset import Camera, DatasetError

from .config import IngestError

DIST_KEYS = ("dist_coeff", "distortion_coefficients", "dist_coeffs", "distortion", "D")
FISHEYE_NAMES = ("equidistant", "fisheye")   # distortion_model of a fisheye (k1..k4) calibration
CALIB_NAMES = ("camera.json", "camera.yaml", "camera.yml", "camera_info.yaml")


def lens_model(dist: list[float], fisheye: bool) -> str:
    """dataset.json model of a calibration: OPENCV_FISHEYE (equidistant), OPENCV, or PINHOLE without distortion."""
    return "OPENCV_FISHEYE" if fisheye else ("OPENCV" if any(dist) else "PINHOLE")


def _camera(path: Path, w, h, K, D, warnings: list[str], frame_size, fisheye: bool = False) -> Camera:
    K = np.asarray(K, dtype=np.float64).reshape(-1)
    if K.size != 9 or not np.all(np.isfinite(K)):
        raise IngestError(f"{path}, field 'camera_matrix': expected 9 numbers (3x3), got {K.tolist()}")
    D = [float(v) for v in np.asarray(D if D is not None else [], dtype=np.float64).reshape(-1)]
    if w is None or h is None:
        if frame_size is None:
            raise IngestError(f"{path}: no image_width / image_height; add them (the calibration's image size)")
        w, h = frame_size
        warnings.append(f"{path}: no image size in the file; taken as the frames' {w}x{h}")
    if abs(K[1]) > 1e-9 * max(abs(K[0]), 1.0):
        warnings.append(f"{path}: camera_matrix skew {K[1]:g} is ignored")
    dist = (D + [0.0] * 4)[:4]
    if any(abs(v) > 1e-12 for v in D[4:]):
        warnings.append(f"{path}: distortion terms beyond {'k1..k4' if fisheye else 'k1,k2,p1,p2'} ({D[4:]}) are "
                        "ignored")
    return Camera(int(w), int(h), float(K[0]), float(K[4]), float(K[2]), float(K[5]), dist, lens_model(dist, fisheye))


def _read_opencv(path: Path, warnings: list[str], frame_size) -> Camera:
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise IngestError(f"{path}: OpenCV cannot parse this FileStorage YAML; check the %YAML:1.0 header")
        node = fs.getNode("camera_matrix")
        K = node.mat() if not node.empty() else None
        if K is None:
            raise IngestError(f"{path}: no 'camera_matrix' (keys: {', '.join(fs.root().keys())}); an OpenCV "
                              "calibration file needs camera_matrix and dist_coeff")
        D = None
        for k in DIST_KEYS:
            n = fs.getNode(k)
            if not n.empty():
                D = n.mat()
                break
        if D is None:
            warnings.append(f"{path}: no distortion coefficients ({' / '.join(DIST_KEYS)}); taken as zero")

        def num(key):
            n = fs.getNode(key)
            return None if n.empty() else int(n.real())
        mn = fs.getNode("distortion_model")
        model = (mn.string() if not mn.empty() and mn.isString() else "plumb_bob").strip() or "plumb_bob"
        if model not in FISHEYE_NAMES + ("plumb_bob", "rational_polynomial", "radtan"):
            raise IngestError(f"{path}, field 'distortion_model': {model!r} is not supported (plumb_bob, "
                              f"rational_polynomial, {' / '.join(FISHEYE_NAMES)})")
        return _camera(path, num("image_width"), num("image_height"), K, D, warnings, frame_size,
                       fisheye=model in FISHEYE_NAMES)
    finally:
        fs.release()


def _read_ros(path: Path, d: dict, warnings: list[str], frame_size) -> Camera:
    def data(key):
        v = d.get(key)
        if isinstance(v, dict):
            v = v.get("data")
        return v

    K = data("camera_matrix")
    if K is None:
        raise IngestError(f"{path}: no 'camera_matrix' (keys: {', '.join(map(str, d))}); expected a ROS camera_info "
                          "YAML (image_width, image_height, camera_matrix.data, distortion_coefficients.data) or an "
                          "OpenCV FileStorage YAML")
    model = str(d.get("distortion_model", "plumb_bob") or "plumb_bob").strip()
    if model not in FISHEYE_NAMES + ("plumb_bob", "rational_polynomial"):
        raise IngestError(f"{path}, field 'distortion_model': {model!r} is not supported (plumb_bob, "
                          f"rational_polynomial, {' / '.join(FISHEYE_NAMES)}); undistort the images, or recalibrate "
                          "with plumb_bob")
    try:
        return _camera(path, d.get("image_width"), d.get("image_height"), K, data("distortion_coefficients"),
                       warnings, frame_size, fisheye=model in FISHEYE_NAMES)
    except (TypeError, ValueError) as e:
        raise IngestError(f"{path}: non-numeric calibration value ({e})") from None

def read_camera_json(path: Path) -> Camera:
    """The camera of a ``camera.json`` (``{"width","height","fx","fy","cx","cy","distortion":[k1,k2,p1,p2]}``)."""
    if not path.is_file():
        raise IngestError(f"{path}: intrinsics file not found; write camera.json "
                          '{"width","height","fx","fy","cx","cy","distortion":[k1,k2,p1,p2]}')
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise IngestError(f"{path}: invalid JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    try:
        cam = Camera.from_dict(d.get("camera", d), path)
    except DatasetError as e:
        raise IngestError(str(e)) from None
    if len(cam.distortion) != 4:
        raise IngestError(f"{path}: distortion must be [k1, k2, p1, p2], got {cam.distortion}")
    if any(cam.distortion) and cam.model == "PINHOLE":
        cam.model = "OPENCV"
    return cam


def read_calibration(path: Path, frame_size: tuple[int, int] | None = None) -> tuple[Camera, list[str]]:
    """``(camera, warnings)`` of a calibration file (format from its content; see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise IngestError(f"{path}: calibration file not found; pass camera.json, an OpenCV calibration YAML or "
                          "a ROS camera_info YAML")
    warnings: list[str] = []
    if path.suffix.lower() == ".json":
        return read_camera_json(path), warnings
    text = path.read_text(errors="replace")
    if text.lstrip().startswith("%YAML:1.") or "!!opencv-matrix" in text:
        return _read_opencv(path, warnings, frame_size), warnings
    import yaml

    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise IngestError(f"{path}: invalid YAML{at}: {getattr(e, 'problem', e)}") from None
    if not isinstance(d, dict):
        raise IngestError(f"{path}: expected a YAML mapping (camera_matrix, ...)")
    return _read_ros(path, d, warnings, frame_size), warnings


def find_calibration(run_dir: Path) -> Path | None:
    """The calibration file of a CSV run folder (first of :data:`CALIB_NAMES` present)."""
    for n in CALIB_NAMES:
        if (run_dir / n).is_file():
            return run_dir / n
    return None
