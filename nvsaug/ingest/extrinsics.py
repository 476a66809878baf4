"""Where the camera and the position fix sit on the vehicle: ``T_body_camera`` and the position lever arm.

Body frame: FLU (x forward, y left, z up). ``T_body_camera`` maps OpenCV camera coordinates into the body.
Source of ``T_body_camera``, first that applies:

1. ``--body-camera FILE|VALUES``: a JSON 4x4 (``[[...], ...]`` or ``{"T_body_camera": [[...]]}``, OpenCV
   camera axes, as in dataset.json), or six numbers ``x, y, z, roll, pitch, yaw`` (metres, radians; text
   file, JSON ``{"xyz": [..], "rpy": [..]}`` or the numbers themselves). The six numbers are the pose of a
   REP-103 ``camera_link`` (x along the optical axis, y left, z up) in the body frame, URDF style
   ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``; the link → optical rotation is appended, so ``0.2,0,0,0,0,0`` is a
   forward-looking camera 0.2 m ahead of the body origin.
2. ``/tf_static`` (and fixed ``/tf`` edges): the chain ``--body-frame`` → the image ``header.frame_id``.
3. ``T_body_camera`` in ``run.json``.
4. The default forward-looking camera at the body origin.

The position fixes (USBL, odometry, GNSS) locate the *position frame*: ``--position-frame``, else the
``child_frame_id`` of an Odometry / the ``frame_id`` of a NavSatFix, else the body origin. When it differs
from the body frame, its offset ``t_bp`` (body frame, from tf) is removed: ``p_body = p_fix − R_wb·t_bp``
(horizontal part; z comes from the altimeter/depth sensor, taken at the body origin).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from nvsaug.geometry import DEFAULT_T_BODY_CAMERA, make_T

from .config import IngestError
from .tf import R_LINK_OPTICAL, TfTree, camera_in_body, frame_name


def _rigid(T, where: str) -> np.ndarray:
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        T = np.zeros(0)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3),
                                                                          atol=1e-6) \
            or np.linalg.det(T[:3, :3]) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise IngestError(f"{where}: expected a 4x4 rigid transform (rotation + translation, last row 0 0 0 1) or "
                          "x, y, z, roll, pitch, yaw (m, rad)")
    return T


def from_xyz_rpy(xyz, rpy) -> np.ndarray:
    """``T_body_camera`` (optical axes) of a camera_link at ``xyz`` with URDF ``rpy`` in the body frame."""
    R_link = Rotation.from_euler("xyz", np.asarray(rpy, dtype=np.float64)).as_matrix()  # = Rz·Ry·Rx
    return make_T(R_link @ R_LINK_OPTICAL, np.asarray(xyz, dtype=np.float64))


def parse_body_camera(spec: str) -> tuple[np.ndarray, str]:
    """``(T_body_camera, description)`` of a ``--body-camera`` value (see the module docstring)."""
    p = Path(spec)
    where = f"{spec} (--body-camera)"
    text = spec
    if p.is_file():
        text = p.read_text()
        where = f"{p} (--body-camera)"
    elif spec.strip().endswith((".json", ".txt", ".yaml")):
        raise IngestError(f"{where}: file not found; pass a 4x4 JSON file or x,y,z,roll,pitch,yaw")
    d = None
    try:
        d = json.loads(text)
    except json.JSONDecodeError:
        pass
    if isinstance(d, dict):
        if "T_body_camera" in d:
            return _rigid(d["T_body_camera"], f"{where}, field 'T_body_camera'"), where
        if "xyz" in d and "rpy" in d:
            try:
                xyz, rpy = [float(v) for v in d["xyz"]], [float(v) for v in d["rpy"]]
            except (TypeError, ValueError):
                xyz = rpy = []
            if len(xyz) != 3 or len(rpy) != 3:
                raise IngestError(f"{where}: 'xyz' and 'rpy' must be 3 numbers each (m, rad)")
            return from_xyz_rpy(xyz, rpy), where
        raise IngestError(f"{where}: expected 'T_body_camera' (4x4) or 'xyz' + 'rpy'; found keys {sorted(d)}")
    if isinstance(d, list) and len(d) == 4 and all(isinstance(r, list) for r in d):
        return _rigid(d, where), where
    vals = [str(v) for v in d] if isinstance(d, list) else text.replace(",", " ").split() if d is None else []
    try:
        nums = [float(v) for v in vals]
    except ValueError:
        nums = []
    if len(nums) == 6:
        return from_xyz_rpy(nums[:3], nums[3:]), where
    raise IngestError(f"{where}: expected six numbers x, y, z, roll, pitch, yaw (m, rad) or a 4x4 JSON matrix, "
                      f"got {text.strip()[:80]!r}")


@dataclass
class Extrinsics:
    T_body_camera: np.ndarray
    source: str                      # "--body-camera …" | "tf" | "run.json" | "default"
    chain: list[str] = field(default_factory=list)
    position_frame: str | None = None
    t_body_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    position_source: str = "body origin"
    warnings: list[str] = field(default_factory=list)

    def lever_arm(self) -> np.ndarray:
        """Camera centre in the body frame minus the position-fix point (m, FLU)."""
        return self.T_body_camera[:3, 3] - self.t_body_position

    def to_json(self) -> dict:
        return {"source": self.source, "chain": self.chain, "T_body_camera": self.T_body_camera.tolist(),
                "camera_in_body_m": self.T_body_camera[:3, 3].tolist(), "position_frame": self.position_frame,
                "position_in_body_m": self.t_body_position.tolist(), "position_source": self.position_source,
                "lever_arm_m": self.lever_arm().tolist()}


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.allclose(a[:3, 3], b[:3, 3], atol=1e-3) and np.allclose(a[:3, :3], b[:3, :3], atol=2e-3))


def resolve(body_camera: str | None, body_frame: str, tree: TfTree | None, camera_frame: str | None,
            run_json_T: np.ndarray | None, where_rj: str, position_frame: str | None,
            position_frame_given: bool) -> Extrinsics:
    """Pick ``T_body_camera`` and the position lever arm by the precedence of the module docstring."""
    warnings: list[str] = []
    tf_T = chain = None
    if tree is not None and tree.edges and camera_frame:
        try:
            r = camera_in_body(tree, body_frame, camera_frame)
        except ValueError as e:
            raise IngestError(f"/tf: {e}; pass --body-camera FILE with the mounting") from None
        if r is not None:
            tf_T, chain, w = r
            warnings += w
        elif body_camera is None:
            have = ", ".join(sorted(tree.frames())) or "none"
            warnings.append(f"tf has no chain {body_frame} → {camera_frame} (frames: {have}); pass --body-frame "
                            "or --body-camera")
    if body_camera is not None:
        T, where = parse_body_camera(body_camera)
        ex = Extrinsics(T, f"--body-camera {where.split(' (')[0]}")
    elif tf_T is not None:
        ex = Extrinsics(tf_T, "tf", chain)
        if run_json_T is not None and not _close(run_json_T, tf_T):
            warnings.append(f"{where_rj}: T_body_camera (camera at {np.round(run_json_T[:3, 3], 3).tolist()} m) "
                            f"differs from tf (at {np.round(tf_T[:3, 3], 3).tolist()} m); tf is used, pass "
                            "--body-camera to choose")
    elif run_json_T is not None:
        ex = Extrinsics(run_json_T, "run.json")
    else:
        ex = Extrinsics(DEFAULT_T_BODY_CAMERA.copy(), "default")
        warnings.append("T_body_camera not in run.json (nor --body-camera, nor a tf chain): using the default "
                        "forward-looking camera at the body origin (no lever arm)")
    if position_frame and frame_name(position_frame) != frame_name(body_frame):
        r = tree.chain(body_frame, position_frame) if tree is not None else None
        if r is None:
            msg = (f"position frame {position_frame!r} has no tf chain to {body_frame!r}; the fixes are taken at the "
                   "body origin")
            if position_frame_given:
                raise IngestError(f"--position-frame {position_frame}: {msg}; record it in /tf_static or drop "
                                  "--position-frame")
            warnings.append(msg)
        else:
            ex.position_frame = frame_name(position_frame)
            ex.t_body_position = r[0][:3, 3].copy()
            ex.position_source = "tf " + " → ".join(r[1])
    ex.warnings = warnings
    return ex


def body_positions(p_fix: np.ndarray, R_wb: np.ndarray, t_body_position: np.ndarray) -> np.ndarray:
    """Horizontal body-origin positions ``p_fix − (R_wb·t_bp)_xy`` (N,2) from fixes of the position frame."""
    off = np.einsum("nij,j->ni", R_wb, np.asarray(t_body_position, dtype=np.float64))
    return np.asarray(p_fix, dtype=np.float64)[:, :2] - off[:, :2]
